"""The batched simulator: dynamics + eye + world + renderer + photoreceptors, one object.

    sim = Simulator(load_config("configs/forest.yaml"))
    goal = sim.goal()                                  # the goal image g at the world's goal pose
    obs = sim.reset(*sim.random_free_poses(256))       # bodies at rest, clear of every surface
    obs = sim.step(tau, f)                             # (B, 3) body-frame torque and force

Each step renders what every eye sees and passes it through the photoreceptor stage
(``hebbvision.eye.photoreceptors.Photoreceptors``: the scene's lighting, the true eye's sensor faults,
light adaptation, the temporal filter, 8-bit quantization, shot noise), which also forms ``y_dot`` as
the paper does: the finite difference ``(y(t) - y(t - dt)) / dt`` of what the eye reports.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch

from ..body.dynamics import BodyParams, BodyState, RigidBody
from ..body.geometry import matrix_to_quat, random_rotations
from ..config import Config
from ..eye.faults import eye_from_config
from ..eye.map import Eye
from ..eye.photoreceptors import Lighting, Photoreceptors
from ..eye.registry import fibonacci
from ..render.renderer import make_renderer
from ..render.world_switch import WorldRenderers
from ..scenes import World, world_from_config

__all__ = ["Goal", "Lighting", "NoFreePoseError", "Observation", "Simulator"]


class NoFreePoseError(RuntimeError):
    """No random pose clear of surfaces by ``sim.clearance`` inside the world's flight box."""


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


class Simulator:
    """B flies in one world, seen through one eye (the true eye: ``eye.sensor`` faults included) under
    ``lighting``; device and dtype from ``cfg.run``."""

    def __init__(self, cfg: Config, world=None, eye: Eye | None = None, lighting: Lighting | None = None):
        self.cfg = cfg
        self.device = torch.device(cfg.run.device)
        self.dtype = getattr(torch, cfg.run.dtype)
        self.eye = eye if eye is not None else eye_from_config(cfg.eye)
        self._renderers = WorldRenderers(self._make_renderer)  # the world flown in's, the previous one's
        self.set_world(world if world is not None else world_from_config(cfg.world))
        self.body = RigidBody(
            BodyParams.from_config(cfg.dynamics, self.dtype, self.device),
            cfg.dynamics.dt,
            check=cfg.dynamics.check_finite,
        )
        self.dt = cfg.dynamics.dt
        self.photoreceptors = Photoreceptors(cfg.optics, self.dt, self.eye.sensor, lighting)
        """The photoreceptor stage between the renderer and what ``reset`` and ``step`` return."""
        self._probe = fibonacci(256).directions.to(self.device, self.dtype)
        self.state: BodyState | None = None
        # bodies stopped (``stop``) are held at rest until reset; once rendered at their rest pose their
        # view is reused instead of cast again (an evaluation's bodies that left the box cost nothing)
        self._held: torch.Tensor | None = None  # (B,) bool
        self._seen_held: torch.Tensor | None = None  # (B,) bool: held, and their last view is at rest
        self._view: tuple[torch.Tensor, torch.Tensor, bool] | None = None  # last y, mu (B, n), nearness
        self.views_cast = 0
        """Body views cast so far by resets and steps (a held body's reused view is not counted)."""

    def set_world(self, world: World) -> None:
        """Fly in ``world`` from now on (call reset next). A no-op when it is the world already flown in
        (the same object). The previous world's renderer is kept open and taken back when that world
        comes again next; a new one takes the older one's workers (``render.world_switch``)."""
        if world is not self.world:
            self._renderers.switch(world)
            self.state = None

    @property
    def lighting(self) -> Lighting:
        """The scene's illumination (the photoreceptor stage's)."""
        return self.photoreceptors.lighting

    @property
    def world(self) -> World | None:
        """The world flown in."""
        return self._renderers.world

    @property
    def renderer(self):
        """The renderer of the world flown in."""
        return self._renderers.renderer

    def prepare_world(self, world: World) -> None:
        """Build ``world``'s renderer and start its workers now, so that ``set_world(world)`` later finds
        it ready (``WorldRenderers.prepare``)."""
        self._renderers.prepare(world)

    def _make_renderer(self, world: World):
        cfg = self.cfg
        options = (
            {}
            if cfg.render.workers is None or cfg.render.backend != "embree-mp"
            else {"num_workers": cfg.render.workers}
        )
        return make_renderer(
            world,
            self.eye,
            cfg.optics.subrays,
            cfg.render.backend,
            cfg.optics.subray_seed,
            self.device,
            self.dtype,
            mipmap=cfg.optics.mipmap,
            pattern=cfg.optics.subray_pattern,
            **options,
        )

    # ---- poses ---------------------------------------------------------------------------------
    def clear_of_surfaces(
        self, rotation: torch.Tensor, position: torch.Tensor, clearance: float | None = None
    ) -> torch.Tensor:
        """(B, 3, 3), (B, 3) -> (B,) bool: no surface within ``clearance`` (default ``sim.clearance``)
        along 256 directions.

        Whether a spot is *inside* a closed object is not tested (face winding in loaded meshes is too
        often inconsistent to trust); the world's flight box is what keeps poses in open space.
        """
        clearance = self.cfg.sim.clearance if clearance is None else clearance
        # rays only as long as the clearance: Embree stops there, and the test is the same
        hits = self.renderer.cast(rotation, position, self._probe, max_distance=clearance)  # (B, 256)
        return ~(hits.t < clearance).any(-1)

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
        box = self.world.flight_box.round(3).tolist()
        raise NoFreePoseError(
            f"{len(todo)} of {n} random poses found no spot {self.cfg.sim.clearance} m clear of surfaces in "
            f"{max_tries} tries inside the flight box {box}: lower sim.clearance or give the world a roomier "
            "flight box."
        )

    def goal(self, rotation: torch.Tensor | None = None, position: torch.Tensor | None = None) -> Goal:
        """The goal image at a pose (default: the world's goal position, identity attitude), as the eye
        reports it after resting there (adapted, and the filter's steady state is its input) in the light
        at the start of a run; no noise."""
        r = torch.eye(3, dtype=self.dtype, device=self.device) if rotation is None else rotation
        p = torch.as_tensor(self.world.goal_position if position is None else position)
        p = p.to(self.device, self.dtype)
        view = self.renderer.render(r[None], p[None])
        return Goal(y=self.photoreceptors.steady(view.y)[0], mu=view.mu[0], rotation=r, position=p)

    def _start_state(self, rotation, position, omega, v) -> BodyState:
        """(k, 3, 3), (k, 3) world poses -> bodies there, at rest unless body-frame ``omega``, ``v`` given."""
        state = BodyState.at_rest(
            matrix_to_quat(rotation.to(self.device, self.dtype)), position.to(self.device, self.dtype)
        )
        moving = {k: x.to(self.device, self.dtype) for k, x in (("omega", omega), ("v", v)) if x is not None}
        return state.replace(**moving) if moving else state

    def reset(
        self,
        rotation: torch.Tensor,
        position: torch.Tensor,
        *,
        omega: torch.Tensor | None = None,
        v: torch.Tensor | None = None,
        nearness: bool = True,
    ) -> Observation:
        """(B, 3, 3), (B, 3) world poses: bodies there, at rest unless body-frame velocities ``omega``,
        ``v`` (B, 3) are given; the photoreceptor filter starts at its steady state for the first view."""
        self.state = self._start_state(rotation, position, omega, v)
        self._held = self._seen_held = None
        y, mu = self._render(nearness)
        y = self.photoreceptors.reset(y)
        return Observation(y, torch.zeros_like(y), mu, self.state)

    def reset_bodies(
        self,
        bodies: torch.Tensor,
        rotation: torch.Tensor,
        position: torch.Tensor,
        *,
        omega: torch.Tensor | None = None,
        v: torch.Tensor | None = None,
        nearness: bool = True,
    ) -> Observation:
        """Reset only ``bodies`` ((B,) bool, k of them True) to (k, 3, 3), (k, 3) world poses, at rest
        unless body-frame ``omega``, ``v`` (k, 3) are given; their photoreceptor filters start at the
        steady state of the new view (as ``reset``'s do). The other bodies keep their state, filter
        history and last image, so their next ``y_dot`` is unchanged. -> the k reset bodies' Observation
        (``y_dot`` zero)."""
        if self.state is None:
            raise RuntimeError("call reset(rotation, position) before reset_bodies()")
        self.photoreceptors.require_row_resets()  # refused before anything changes
        rows = bodies.to(self.device).nonzero().squeeze(-1)  # a host round trip, at resets only
        new = self._start_state(rotation, position, omega, v)
        fields = ("q", "p", "omega", "v")
        self.state = self.state.replace(
            **{k: getattr(self.state, k).index_copy(0, rows, getattr(new, k)) for k in fields}
        )
        view = self.renderer.render(new.rotation, new.p, nearness)
        self.views_cast += len(rows)
        if self._held is not None:  # released; their next step renders them
            self._held = self._held.index_fill(0, rows, False)
            self._seen_held = self._seen_held.index_fill(0, rows, False)
        y = self.photoreceptors.reset_rows(rows, view.y)
        return Observation(y, torch.zeros_like(y), view.mu, new)

    def step(self, a: torch.Tensor, b: torch.Tensor, nearness: bool = True) -> Observation:
        """Second order: torque ``a`` and force ``b`` (B, 3, body frame); first order (dynamics.order):
        commanded body angular and linear velocity. Advances dt, renders, returns the Observation."""
        if self.state is None:
            raise RuntimeError("call reset(rotation, position) before step()")
        a, b = a.to(self.device, self.dtype), b.to(self.device, self.dtype)
        before = self.state
        self.state = self._advance(self.state, a, b)
        if self._held is not None:  # held bodies stay exactly where they were stopped, whatever the command
            held = self._held[:, None]
            self.state = BodyState(
                *(
                    torch.where(held, getattr(before, k), getattr(self.state, k))
                    for k in ("q", "p", "omega", "v")
                )
            )
        rendered, mu = self._render(nearness)
        return Observation(*self.photoreceptors.step(rendered), mu, self.state)

    def _advance(self, state: BodyState, a: torch.Tensor, b: torch.Tensor) -> BodyState:
        """One dt of the dynamics (dynamics.order: torque and force, or commanded velocities)."""
        if self.cfg.dynamics.order == "second":
            return self.body.step(state, a, b)
        return self.body.step_velocity(state, a, b)

    def constant_trajectory(
        self,
        rotation: torch.Tensor,
        position: torch.Tensor,
        a: torch.Tensor,
        b: torch.Tensor,
        steps: int,
        *,
        omega: torch.Tensor | None = None,
        v: torch.Tensor | None = None,
    ) -> list[BodyState]:
        """(B, 3, 3), (B, 3) start poses, constant commands (B, 3), (B, 3) -> the states t = 0..steps
        that ``reset`` then ``steps`` x ``step(a, b)`` pass through, the simulator untouched (the dynamics
        raise ``NonFiniteStateError`` as in ``step``). Open-loop commands do not depend on the images,
        so a flight's dynamics can come first and its views after, all at once (``fly_states``)."""
        a, b = a.to(self.device, self.dtype), b.to(self.device, self.dtype)
        states = [self._start_state(rotation, position, omega, v)]
        for _ in range(steps):
            states.append(self._advance(states[-1], a, b))
        return states

    def fly_states(
        self, states: list[BodyState], nearness: bool = True, alongside: Callable[[], object] | None = None
    ) -> list[Observation]:
        """The states t = 0..T of B bodies (``constant_trajectory``) -> their Observations, bit for bit
        what ``reset`` at the first then ``step`` to each next one return, the simulator left as they
        leave it; the (T + 1) B views in one render (one worker job, no serial gaps), during which
        ``alongside()`` runs."""
        count, bodies = len(states), len(states[0].p)
        view = self.renderer.render(
            torch.cat([s.rotation for s in states]), torch.cat([s.p for s in states]), nearness, alongside
        )
        ys, mus = view.y.reshape(count, bodies, -1), view.mu.reshape(count, bodies, -1)
        # from here what reset and step do with each view
        self.state, self._held, self._seen_held = states[0], None, None
        y = self.photoreceptors.reset(ys[0])
        out = [Observation(y, torch.zeros_like(y), mus[0], states[0])]
        for t in range(1, count):
            self.state = states[t]
            out.append(Observation(*self.photoreceptors.step(ys[t]), mus[t], states[t]))
        self._view = (ys[-1], mus[-1], nearness)
        self.views_cast += count * bodies
        return out

    def stop(self, bodies: torch.Tensor, before: BodyState | None = None) -> None:
        """Bring ``bodies`` (B,) bool to rest: where they are, or at their pose in the state ``before``
        the last step (a runaway step may have flung them 1e20 m away), and hold them there until they are
        reset (``reset``, ``reset_bodies``): later commands do not move them, and after one more render at
        the rest pose their view is reused, not cast again. The others are untouched."""
        s, keep = self.state, ~bodies[:, None]
        pose = (s.q, s.p) if before is None else (before.q, before.p)
        q, p = torch.where(keep, s.q, pose[0]), torch.where(keep, s.p, pose[1])
        self.state = s.replace(q=q, p=p, omega=torch.where(keep, s.omega, 0.0), v=torch.where(keep, s.v, 0.0))
        bodies = bodies.to(self.device)
        self._held = bodies if self._held is None else self._held | bodies
        if self._seen_held is None:
            self._seen_held = torch.zeros_like(bodies)

    def _render(self, nearness: bool) -> tuple[torch.Tensor, torch.Tensor]:
        """-> y, mu (B, n): the view of every body at its current pose. Held bodies already rendered at
        their rest pose keep their last view; the others are cast (all of them when none is held)."""
        skip, last = self._seen_held, self._view
        # one host round trip per step once some body was stopped: the casters are host code anyway
        if skip is None or last is None or last[2] != nearness or not bool(skip.any()):
            view = self.renderer.render(self.state.rotation, self.state.p, nearness)
            y, mu = view.y, view.mu
            self.views_cast += len(y)
        else:
            rows = (~skip).nonzero().squeeze(-1)
            y, mu, _ = last
            if len(rows):
                view = self.renderer.render(self.state.rotation[rows], self.state.p[rows], nearness)
                y, mu = y.index_copy(0, rows, view.y), mu.index_copy(0, rows, view.mu)
                self.views_cast += len(rows)
        self._view = (y, mu, nearness)
        if self._held is not None:
            self._seen_held = self._held.clone()  # rendered now at the pose they are held at
        return y, mu

    def close(self) -> None:
        """Close the renderer and the previous world's kept one (their worker processes stop)."""
        self._renderers.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()
