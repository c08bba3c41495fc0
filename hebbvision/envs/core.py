"""The batched core of the Gymnasium environments: B bodies of one ``Simulator`` as episodes of pose
stabilization, with spaces, reward and termination (the ``env`` config section). Both gymnasium forms
(``PoseStabilizationEnv``, B = 1, and ``PoseStabilizationVectorEnv``) are thin shells around it.

Observations (a dict, each (n,) per body, the run's dtype): ``y`` the image the eye reports (filtered,
8-bit, noisy as configured; in [0, 1]), ``y_dot`` its finite difference (1/s; within +-1/dt), ``goal``
the goal image g; with ``env.nearness`` ``mu`` (1/m), with ``env.state`` ``state`` (12,): the true state
relative to the goal, phi = Log(r_goal^T r) (rad), p_b = r^T (p - p_goal) (m, body frame), omega (rad/s)
and v (m/s) in the body frame (the backprop teacher's coordinates).

Actions (6,): [torque (3), force (3)] in the body frame (second order) or [omega, v] commands (first
order); ``env.actions = normalized`` scales [-1, 1] (clipped) by ``max_angular`` and ``max_linear``
(torque = |I| a max_angular, force = m a max_linear), ``units`` takes N m and N (rad/s and m/s).

A step is one ``sim.episodes.guarded_step``: the simulator step with the divergence guards of every loop in
hebbvision. Then a body terminates when it diverged (non-finite or runaway), collided (a surface within
``env.collision_distance``) or left the world's flight box; it is truncated after ``env.duration`` s.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from gymnasium import spaces

from ..animation import ChaseCamera
from ..body.dynamics import BodyParams
from ..body.geometry import DEG, random_poses_around, rotation_distance, so3_log
from ..evaluation import check_goal
from ..sim.episodes import MAX_OMEGA, MAX_V, guarded_step
from ..sim.simulator import Simulator

__all__ = ["PoseStabilization"]


class PoseStabilization:
    """``num_envs`` bodies in one simulator of ``cfg`` (world and eye may be given prebuilt)."""

    def __init__(self, cfg, num_envs: int, world=None, eye=None, render: bool = False):
        self.cfg, self.ec, self.num_envs = cfg, cfg.env, num_envs
        self.sim = Simulator(cfg, world=world, eye=eye)
        self.goal = self.sim.goal()
        check_goal(self.sim, self.goal)
        self.dt, self.n = self.sim.dt, self.sim.eye.n
        self.max_steps = max(1, round(self.ec.duration / self.dt))
        self.np_dtype = np.dtype(cfg.run.dtype)
        self.scale = self._action_scale()
        self.single_observation_space, self.single_action_space = self._spaces()
        self.steps = torch.zeros(num_envs, dtype=torch.long)
        self.diverged = torch.zeros(num_envs, dtype=torch.bool, device=self.sim.device)
        self.camera = (
            ChaseCamera(
                self.sim.world, cfg.animation, self.goal.rotation, self.goal.position, _camera_backend(cfg)
            )
            if render
            else None
        )
        self.trails: list[list[np.ndarray]] = [[] for _ in range(num_envs)]
        self.obs = None

    # ---- spaces -----------------------------------------------------------------------------------
    def _action_scale(self) -> torch.Tensor:
        """(6,) what an action of 1 is in physical units (``env`` docstring)."""
        ec = self.ec
        if self.cfg.dynamics.order == "second":
            params = BodyParams.from_config(self.cfg.dynamics)
            rot, trans = ec.max_angular * params.inertia_norm, ec.max_linear * params.mass
        else:
            rot, trans = ec.max_angular, ec.max_linear
        return torch.tensor([rot] * 3 + [trans] * 3, dtype=self.sim.dtype, device=self.sim.device)

    def _spaces(self) -> tuple[spaces.Dict, spaces.Box]:
        n, dtype = self.n, self.np_dtype
        obs = {
            "y": spaces.Box(0.0, 1.0, (n,), dtype),
            "y_dot": spaces.Box(-1.0 / self.dt, 1.0 / self.dt, (n,), dtype),
            "goal": spaces.Box(0.0, 1.0, (n,), dtype),
        }
        if self.ec.nearness:
            obs["mu"] = spaces.Box(0.0, np.inf, (n,), dtype)
        if self.ec.state:
            lo, hi = (np.asarray(b, np.float64) for b in self.sim.world.flight_box)
            reach = float(np.linalg.norm(hi - lo)) + MAX_V * self.dt  # a guarded step stays this close
            high = np.array([math.pi] * 3 + [reach] * 3 + [MAX_OMEGA] * 3 + [MAX_V] * 3, dtype)
            obs["state"] = spaces.Box(-high, high, (12,), dtype)
        bound = 1.0 if self.ec.actions == "normalized" else np.inf
        return spaces.Dict(obs), spaces.Box(-bound, bound, (6,), dtype)

    # ---- resets -----------------------------------------------------------------------------------
    def sample_starts(self, k: int, generator: torch.Generator, max_tries: int = 50):
        """-> (k, 3, 3), (k, 3) world poses: rotation error uniform in [0, max_rot_deg] about a random
        axis, position uniform in the ball of max_trans_m around the goal, redrawn until inside the
        flight box and sim.clearance from surfaces."""
        ec, sim = self.ec, self.sim
        r_goal, p_goal = self.goal.rotation.cpu(), self.goal.position.cpu()

        def draw(count):
            return random_poses_around(
                r_goal, p_goal, count, ec.max_rot_deg * DEG, ec.max_trans_m, exact=False, generator=generator
            )

        r, p = draw(k)
        lo, hi = (torch.as_tensor(b, dtype=p.dtype) for b in sim.world.flight_box)
        for _ in range(max_tries):
            inside = ((p >= lo) & (p <= hi)).all(-1)
            bad = ~(inside & sim.clear_of_surfaces(r.to(sim.device), p.to(sim.device)).cpu())
            if not bool(bad.any()):
                return r, p
            p = torch.where(bad[:, None], draw(k)[1], p)
        raise RuntimeError(
            f"no start within env.max_trans_m = {ec.max_trans_m} m of the goal lies inside the flight box "
            f"and {sim.cfg.sim.clearance} m clear of surfaces after {max_tries} draws: lower env.max_trans_m"
        )

    def reset(self, generator: torch.Generator, rotation=None, position=None) -> tuple[dict, dict]:
        """Every body to a new start (sampled, or the given (B, 3, 3), (B, 3) world poses)."""
        if rotation is None:
            rotation, position = self.sample_starts(self.num_envs, generator)
        rotation, position = _batch(rotation, self.num_envs, 3), _batch(position, self.num_envs, 2)
        self.obs = self.sim.reset(rotation, position, nearness=self.ec.nearness)
        self.steps.zero_()
        self.diverged = torch.zeros_like(self.diverged)
        self.trails = [[] for _ in range(self.num_envs)]
        self._trail()
        return self.observations(), self.infos(*self.flags())

    def reset_some(self, bodies: torch.Tensor, generator: torch.Generator) -> None:
        """Bodies (B,) bool to new sampled starts; the others go on."""
        k = int(bodies.sum())
        rotation, position = self.sample_starts(k, generator)
        new = self.sim.reset_bodies(bodies, rotation, position, nearness=self.ec.nearness)
        rows = bodies.nonzero().squeeze(-1).to(self.obs.y.device)
        merged = {k: getattr(self.obs, k).index_copy(0, rows, getattr(new, k)) for k in ("y", "y_dot", "mu")}
        self.obs = type(self.obs)(**merged, state=self.sim.state)
        self.steps[bodies] = 0
        self.diverged = self.diverged & ~bodies.to(self.diverged.device)
        for i in rows.tolist():
            self.trails[i] = []
        self._trail()

    # ---- steps ------------------------------------------------------------------------------------
    def step(self, actions) -> tuple[dict, np.ndarray, np.ndarray, np.ndarray, dict]:
        """(B, 6) actions -> observations, rewards (B,), terminated (B,), truncated (B,), infos."""
        a = torch.as_tensor(np.asarray(actions)).to(self.sim.device, self.sim.dtype).reshape(self.num_envs, 6)
        normalized = a.clamp(-1.0, 1.0) if self.ec.actions == "normalized" else a / self.scale
        command = normalized * self.scale if self.ec.actions == "normalized" else a
        self.obs, self.diverged = guarded_step(
            self.sim, command[:, :3], command[:, 3:], self.diverged, self.ec.nearness
        )
        self.steps += 1
        self._trail()
        rot, trans, collided, left = self.flags()
        terminated = self.diverged | collided | left
        ec = self.ec
        reward = -(ec.rot_weight * rot + ec.trans_weight * trans)
        if ec.action_weight:
            reward = reward - ec.action_weight * normalized.square().mean(-1)
        reward = torch.where(terminated, reward + ec.termination_reward, reward)
        truncated = (self.steps.to(terminated.device) >= self.max_steps) & ~terminated
        return (
            self.observations(),
            _np(reward, np.float64),
            _np(terminated, bool),
            _np(truncated, bool),
            self.infos(rot, trans, collided, left),
        )

    def flags(self):
        """-> rotation error (rad), distance to the goal (m), collided, left the flight box; each (B,)."""
        s, sim, goal = self.sim.state, self.sim, self.goal
        rot = rotation_distance(goal.rotation.expand(s.batch_size, 3, 3), s.rotation)
        trans = (s.p - goal.position).norm(dim=-1)
        lo, hi = (torch.as_tensor(b, dtype=s.p.dtype, device=s.p.device) for b in sim.world.flight_box)
        left = ~((s.p >= lo) & (s.p <= hi)).all(-1)
        if self.ec.collision_distance > 0:
            collided = ~sim.clear_of_surfaces(s.rotation, s.p, self.ec.collision_distance).to(left.device)
        else:
            collided = torch.zeros_like(left)
        return rot, trans, collided, left

    def observations(self) -> dict[str, np.ndarray]:
        """The latest observation of every body, fresh numpy arrays (B, ...)."""
        obs, dtype = self.obs, self.np_dtype
        out = {
            "y": _np(obs.y, dtype),
            "y_dot": _np(obs.y_dot, dtype),
            "goal": np.repeat(_np(self.goal.y, dtype)[None], self.num_envs, 0),
        }
        if self.ec.nearness:
            out["mu"] = _np(obs.mu, dtype)
        if self.ec.state:
            out["state"] = _np(self.relative_state(), dtype)
        return out

    def relative_state(self) -> torch.Tensor:
        """(B, 12) [phi, p_b, omega, v] (module docstring)."""
        s, goal = self.sim.state, self.goal
        r = s.rotation
        phi = so3_log(goal.rotation.expand_as(r).transpose(-1, -2) @ r)
        p_b = (r.transpose(-1, -2) @ (s.p - goal.position)[..., None])[..., 0]
        return torch.cat([phi, p_b, s.omega, s.v], -1)

    def infos(self, rot, trans, collided, left) -> dict[str, np.ndarray]:
        """Per body: errors to the goal (deg, m) and why it terminated (B,) each."""
        return {
            "rot_err_deg": _np(rot / DEG, np.float64),
            "trans_err_m": _np(trans, np.float64),
            "diverged": _np(self.diverged, bool),
            "collided": _np(collided, bool),
            "left_box": _np(left, bool),
        }

    # ---- rendering --------------------------------------------------------------------------------
    def _trail(self) -> None:
        if self.camera is not None:
            for trail, p in zip(self.trails, self.sim.state.p.detach().cpu().double().numpy()):
                trail.append(p)

    def render(self) -> np.ndarray:
        """(B, H, W, 3) uint8 chase-camera frames of the bodies now, each with its trail since its reset."""
        s = self.sim.state
        return self.camera.frames(s.rotation, s.p, trails=[np.stack(t) for t in self.trails])

    def close(self) -> None:
        if self.camera is not None:
            self.camera.close()
        self.sim.close()


def _camera_backend(cfg) -> str:
    """One core for the chase camera: a frame at a time costs less than starting render workers."""
    return "embree" if cfg.render.backend == "embree-mp" else cfg.render.backend


def _batch(x, num_envs: int, dims: int) -> torch.Tensor:
    """A given pose for one body ((3, 3) or (3,)) or for all; -> (B, ...) tensor."""
    x = torch.as_tensor(np.asarray(x), dtype=torch.float64)
    if x.dim() == dims - 1:
        x = x[None]
    if x.shape[0] != num_envs:
        raise ValueError(f"reset options: {x.shape[0]} poses given for {num_envs} environments")
    return x


def _np(x: torch.Tensor, dtype) -> np.ndarray:
    """A fresh numpy copy (callers keep what they get: gymnasium's checker tests that)."""
    return np.array(x.detach().cpu().numpy(), dtype=dtype, copy=True)
