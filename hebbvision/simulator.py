"""The batched simulator: dynamics + eye + world + renderer + photoreceptors, one object.

    sim = Simulator(load_config("configs/forest.yaml"))
    goal = sim.goal()                                  # the goal image g at the world's goal pose
    obs = sim.reset(*sim.random_free_poses(256))       # bodies at rest, clear of every surface
    obs = sim.step(tau, f)                             # (B, 3) body-frame torque and force

Each step renders what every eye sees, passes it through the photoreceptor filter, quantizes it to
8 bits (optionally adds shot noise), and estimates ``y_dot`` as the paper does: the finite difference
``(y(t) - y(t - dt)) / dt`` of what the eye reports.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .config import Config
from .dynamics import BodyState, RigidBody
from .eye import Eye, fibonacci, get_eye
from .geometry import matrix_to_quat, random_rotations
from .optics import make_filter, quantize_8bit, shot_noise
from .render.renderer import make_renderer

__all__ = ["Goal", "Observation", "Simulator", "eye_from_config", "world_from_config"]


@dataclass(frozen=True)
class Observation:
    """What the simulator returns after a reset or a step (B bodies, n ommatidia).

    y:     (B, n) luminance the eye reports (filtered, quantized, noisy as configured)
    y_dot: (B, n) (y(t) - y(t - dt)) / dt, 1/s; zero right after a reset
    mu:    (B, n) true nearness along each axis, 1/m (0 = sky); NaN if not rendered
    state: the bodies' true state (BodyState)
    """

    y: torch.Tensor
    y_dot: torch.Tensor
    mu: torch.Tensor
    state: BodyState


@dataclass(frozen=True)
class Goal:
    """The goal image: y (n,) as the eye reports it at rest there, mu (n,), and the goal pose."""

    y: torch.Tensor
    mu: torch.Tensor
    rotation: torch.Tensor
    position: torch.Tensor


def eye_from_config(cfg: Config) -> Eye:
    """The configured eye (permuted if ``eye.permute_seed`` is set)."""
    e = cfg.eye
    options = {
        "icosphere": {"subdivisions": e.subdivisions},
        "fibonacci": {"n": e.n},
        "pinhole": {"width": e.width, "height": e.height, "fov_deg": e.fov_deg},
        "csv": {"path": e.path},
        "compoundray": {"path": e.path},
    }.get(e.name, {})
    eye = get_eye(e.name, **options)
    return eye if e.permute_seed is None else eye.permuted(e.permute_seed)


def world_from_config(cfg: Config):
    """The configured world: a registered procedural world, or a mesh file."""
    from .scenes import get_world, load_world

    w = cfg.world
    if w.name == "mesh":
        return load_world(w.path, sky_luminance=w.sky_luminance, default_luminance=w.default_luminance)
    return get_world(w.name, seed=w.seed)


class Simulator:
    """B flies in one world, seen through one eye; device and dtype from ``cfg.run``."""

    def __init__(self, cfg: Config, world=None, eye: Eye | None = None):
        self.cfg = cfg
        self.device = torch.device(cfg.run.device)
        self.dtype = getattr(torch, cfg.run.dtype)
        self.eye = eye if eye is not None else eye_from_config(cfg)
        self.renderer = None
        self.set_world(world if world is not None else world_from_config(cfg))
        self.body = RigidBody(
            cfg.dynamics.body_params(self.dtype, self.device),
            cfg.dynamics.dt,
            check=cfg.dynamics.check_finite,
        )
        self.dt = cfg.dynamics.dt
        self._probe = fibonacci(256).directions.to(self.device, self.dtype)
        self.state: BodyState | None = None
        self._y: torch.Tensor | None = None
        self._filter = None

    def set_world(self, world) -> None:
        """Fly in another world from now on (the renderer is rebuilt; call reset next)."""
        cfg = self.cfg
        if self.renderer is not None:
            self.renderer.close()
        options = (
            {}
            if cfg.render.workers is None or cfg.render.backend != "embree-mp"
            else {"num_workers": cfg.render.workers}
        )
        self.world = world
        self.renderer = make_renderer(
            world,
            self.eye,
            cfg.optics.subrays,
            cfg.render.backend,
            cfg.optics.subray_seed,
            self.device,
            self.dtype,
            mipmap=cfg.optics.mipmap,
            **options,
        )
        self.state = None

    # ---- poses ---------------------------------------------------------------------------------
    def clear_of_surfaces(self, rotation: torch.Tensor, position: torch.Tensor) -> torch.Tensor:
        """(B, 3, 3), (B, 3) -> (B,) bool: no surface within ``sim.clearance`` along 256 directions.

        Whether a spot is *inside* a closed object is not tested (face winding in loaded meshes is too
        often inconsistent to trust); the world's flight box is what keeps poses in open space.
        """
        hits = self.renderer.cast(rotation, position, self._probe)  # (B, 256)
        return ~(hits.t < self.cfg.sim.clearance).any(-1)

    def random_free_poses(self, n: int, generator: torch.Generator | None = None, max_tries: int = 50):
        """-> (n, 3, 3) uniform random attitudes, (n, 3) positions uniform in the world's flight box,
        clear of surfaces by ``sim.clearance`` (rejection sampling)."""
        gen = generator or torch.Generator().manual_seed(self.cfg.run.seed)
        lo, hi = (torch.as_tensor(b, dtype=self.dtype) for b in self.world.flight_box)
        rot = random_rotations(n, gen, self.dtype).to(self.device)
        pos = torch.empty(n, 3, dtype=self.dtype, device=self.device)
        todo = torch.arange(n, device=self.device)
        for _ in range(max_tries):
            cand = (lo + (hi - lo) * torch.rand(len(todo), 3, generator=gen, dtype=self.dtype)).to(
                self.device
            )
            ok = self.clear_of_surfaces(rot[todo], cand)
            pos[todo[ok]] = cand[ok]
            todo = todo[~ok]
            if len(todo) == 0:
                return rot, pos
        raise RuntimeError(
            f"{len(todo)} of {n} random poses found no spot {self.cfg.sim.clearance} m clear of surfaces in "
            f"{max_tries} tries inside the flight box {self.world.flight_box.tolist()}: lower sim.clearance "
            "or give the world a roomier flight box."
        )

    # ---- images --------------------------------------------------------------------------------
    def _report(self, y: torch.Tensor) -> torch.Tensor:
        """What the photoreceptors report: filtered, then quantized, then noisy."""
        out = self._filter(y)
        if self.cfg.optics.quantize:
            out = quantize_8bit(out)
        if self.cfg.optics.shot_noise_photons > 0:
            out = shot_noise(out, self.cfg.optics.shot_noise_photons)
        return out

    def _new_filter(self):
        o = self.cfg.optics
        params = {
            "lognormal": {"peak_time": o.peak_time, "sigma": o.sigma},
            "lowpass": {"tau": o.lowpass_tau},
        }.get(o.filter, {})
        return make_filter(o.filter, self.dt, **params)

    def goal(self, rotation: torch.Tensor | None = None, position: torch.Tensor | None = None) -> Goal:
        """The goal image at a pose (default: the world's goal position, identity attitude), as the eye
        reports it after resting there (the filter's steady state is its input); no noise."""
        r = torch.eye(3, dtype=self.dtype, device=self.device) if rotation is None else rotation
        p = torch.as_tensor(self.world.goal_position if position is None else position)
        p = p.to(self.device, self.dtype)
        view = self.renderer.render(r[None], p[None])
        y = quantize_8bit(view.y[0]) if self.cfg.optics.quantize else view.y[0]
        return Goal(y=y, mu=view.mu[0], rotation=r, position=p)

    def reset(self, rotation: torch.Tensor, position: torch.Tensor, nearness: bool = True) -> Observation:
        """(B, 3, 3), (B, 3): bodies at rest there; the filter starts at its steady state."""
        self.state = BodyState.at_rest(
            matrix_to_quat(rotation.to(self.device, self.dtype)), position.to(self.device, self.dtype)
        )
        view = self.renderer.render(self.state.rotation, self.state.p, nearness)
        self._filter = self._new_filter()
        self._filter.reset(view.y)
        self._y = self._report(view.y)
        return Observation(self._y, torch.zeros_like(self._y), view.mu, self.state)

    def step(self, a: torch.Tensor, b: torch.Tensor, nearness: bool = True) -> Observation:
        """Second order: torque ``a`` and force ``b`` (B, 3, body frame); first order (dynamics.order):
        commanded body angular and linear velocity. Advances dt, renders, returns the Observation."""
        if self.state is None:
            raise RuntimeError("call reset(rotation, position) before step()")
        a, b = a.to(self.device, self.dtype), b.to(self.device, self.dtype)
        if self.cfg.dynamics.order == "second":
            self.state = self.body.step(self.state, a, b)
        else:
            self.state = self.body.step_velocity(self.state, a, b)
        view = self.renderer.render(self.state.rotation, self.state.p, nearness)
        y = self._report(view.y)
        y_dot = (y - self._y) / self.dt
        self._y = y
        return Observation(y, y_dot, view.mu, self.state)

    def close(self) -> None:
        self.renderer.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()
