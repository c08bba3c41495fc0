"""The Gymnasium forms of pose stabilization: ``PoseStabilizationEnv`` (one body, ``gymnasium.Env``)
and ``PoseStabilizationVectorEnv`` (``num_envs`` bodies of one batched simulator, ``VectorEnv``, with
next-step autoreset). Observations, actions, reward and termination: ``core.py`` and the ``env`` config
section.

    env = gymnasium.make("hebbvision/PoseStabilization-v0", config="smoke")
    envs = gymnasium.make_vec("hebbvision/PoseStabilization-v0", num_envs=64, config="forest")

``config``: a ``Config``, a YAML path or None (the defaults), with ``overrides`` as on the command line
(``["--world.name", "house"]``); ``world`` / ``eye``: prebuilt ones (building the forest takes seconds).
``reset(seed=...)`` seeds every start drawn from then on (autoresets included); ``reset(options=
{"rotation": r, "position": p})`` starts from given world poses ((3, 3), (3,); (B, 3, 3), (B, 3)
for the vector form). ``render()`` with ``render_mode="rgb_array"`` returns the chase-camera frame
((H, W, 3) uint8; a tuple of them for the vector form), drawn as the ``animation`` section says.
"""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import ClassVar

import gymnasium
import numpy as np
import torch
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from ..config import Config, load_config, save_config
from .core import PoseStabilization

__all__ = ["PoseStabilizationEnv", "PoseStabilizationVectorEnv", "resolve_config"]

RENDER_MODES = ["rgb_array"]


def resolve_config(config=None, overrides=()) -> Config:
    """A Config, a YAML path or None (defaults), with command-line style ``overrides`` applied (through
    the config parser: the same checks as the CLI)."""
    if isinstance(config, Config):
        if not overrides:
            return config
        with tempfile.TemporaryDirectory() as tmp:
            return load_config(save_config(config, Path(tmp) / "config.yaml"), list(overrides))
    return load_config(config, list(overrides))


def _generator(np_random: np.random.Generator) -> torch.Generator:
    """The torch generator of the starts, seeded from gymnasium's np_random (itself from reset's seed)."""
    return torch.Generator().manual_seed(int(np_random.integers(0, 2**62)))


def _check_mode(render_mode):
    if render_mode is not None and render_mode not in RENDER_MODES:
        raise ValueError(f"render_mode = {render_mode!r}: choose one of {RENDER_MODES} or None")
    return render_mode


class PoseStabilizationEnv(gymnasium.Env):
    """One body: the single-environment form (gymnasium's env checker, Stable-Baselines3, ...)."""

    metadata: ClassVar[dict] = {"render_modes": RENDER_MODES, "render_fps": 100}

    def __init__(self, config=None, overrides=(), render_mode=None, world=None, eye=None):
        cfg = resolve_config(config, overrides)
        self.render_mode = _check_mode(render_mode)
        self.core = PoseStabilization(cfg, 1, world, eye, render=render_mode is not None)
        self.metadata = {**self.metadata, "render_fps": round(1 / self.core.dt)}
        self.observation_space = self.core.single_observation_space
        self.action_space = self.core.single_action_space
        self._starts: torch.Generator | None = None

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        if seed is not None or self._starts is None:
            self._starts = _generator(self.np_random)
        options = options or {}
        obs, info = self.core.reset(self._starts, options.get("rotation"), options.get("position"))
        return _first(obs), _first(info)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.core.step(np.asarray(action)[None])
        return _first(obs), float(reward[0]), bool(terminated[0]), bool(truncated[0]), _first(info)

    def render(self):
        return self.core.render()[0] if self.render_mode == "rgb_array" else None

    def close(self):
        self.core.close()
        super().close()


class PoseStabilizationVectorEnv(VectorEnv):
    """``num_envs`` bodies simulated as one batch (default ``sim.batch_size``); a body that terminated
    or was truncated is reset on the next step (its action ignored, reward 0: next-step autoreset)."""

    metadata: ClassVar[dict] = {
        "render_modes": RENDER_MODES,
        "render_fps": 100,
        "autoreset_mode": AutoresetMode.NEXT_STEP,
    }

    def __init__(
        self, num_envs: int | None = None, config=None, overrides=(), render_mode=None, world=None, eye=None
    ):
        cfg = resolve_config(config, overrides)
        self.num_envs = cfg.sim.batch_size if num_envs is None else int(num_envs)
        self.render_mode = _check_mode(render_mode)
        self.core = PoseStabilization(cfg, self.num_envs, world, eye, render=render_mode is not None)
        self.metadata = {**self.metadata, "render_fps": round(1 / self.core.dt)}
        self.single_observation_space = self.core.single_observation_space
        self.single_action_space = self.core.single_action_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._starts: torch.Generator | None = None
        self._autoreset = np.zeros(self.num_envs, dtype=bool)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        if seed is not None or self._starts is None:
            self._starts = _generator(self.np_random)
        options = options or {}
        self._autoreset[:] = False
        obs, info = self.core.reset(self._starts, options.get("rotation"), options.get("position"))
        return obs, _masked(info)

    def step(self, actions):
        actions = np.array(actions, copy=True).reshape(self.num_envs, 6)
        resetting = self._autoreset.copy()
        actions[resetting] = 0.0
        obs, reward, terminated, truncated, info = self.core.step(actions)
        if resetting.any():
            self.core.reset_some(torch.from_numpy(resetting), self._starts)
            obs, info = self.core.observations(), self.core.infos(*self.core.flags())
            reward[resetting], terminated[resetting], truncated[resetting] = 0.0, False, False
        self._autoreset = terminated | truncated
        return obs, reward, terminated, truncated, _masked(info)

    def render(self):
        return tuple(self.core.render()) if self.render_mode == "rgb_array" else None

    def close_extras(self, **kwargs):
        self.core.close()


def _masked(info: dict) -> dict:
    """Vector infos with gymnasium's ``_key`` masks (every body has every key)."""
    return {**info, **{f"_{k}": np.ones(len(v), dtype=bool) for k, v in info.items()}}


def _first(batch: dict) -> dict:
    """Body 0 of a batch of observations or infos (fresh arrays; Python scalars for the infos' (1,))."""
    return {k: (v[0].copy() if v.ndim > 1 else v[0].item()) for k, v in batch.items()}
