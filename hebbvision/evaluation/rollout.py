"""Closed-loop runs: a batch of bodies from rest at given poses, servoing towards the goal image.

    traj = closed_loop(sim, controller, r0, p0, duration=10.0)      # (B, 3, 3), (B, 3) initial poses
    ok = success(traj, Criteria(rot_deg=1.0, trans_m=0.1, fraction=0.2, settle_window_s=1.0))  # (B,)

Each step is the real loop (render -> photoreceptors -> controller -> dynamics), flown by the one
episode runner (``hebbvision.sim.episodes.fly``): the controller only sees ``y``, ``y_dot``, the goal image
``g`` and, if it is an oracle (photometric servo, exact flow), the true nearness ``mu``. Errors are
measured against the goal pose of ``sim.goal()``: rotation as the geodesic angle ``||Log(r_goal^T r)||``
in degrees, translation as ``|p - p_goal|`` in metres.

A body whose command or state becomes NaN/inf, or whose speed runs away, is stopped by the runner's
guards and marked ``diverged``; with ``flight_box`` given, a body that leaves it is stopped there and
marked ``left_box``. Both count as failures, and the rest of the batch goes on.

Success (``Criteria``): not diverged, inside the box, and the settled errors (the largest over the last
window) at most ``max(rot_deg, fraction * theta_0)`` and ``max(trans_m, fraction * d_0)``, with
theta_0, d_0 the run's initial errors: small in absolute terms and most of the way back.

A run whose success is decided early is stopped there too (``SettleRule``): once both errors have stayed
inside a tube well within its thresholds for a hold time, it is held at rest and marked ``settled``; its
settled errors are those of the window that ends at the stop. The rule is judged on full-length runs
(``reproduce/settle_rule.py``: how many runs it stops that fail at full length); the stopped bodies are
not rendered again, and a batch whose bodies have all stopped ends.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from ..body.geometry import DEG, rotation_distance
from ..control import NoControl, needs_nearness
from ..sim.episodes import Start, controlled_by, fly
from .queued import queued_loop

__all__ = [
    "Criteria",
    "SettleRule",
    "Trajectory",
    "closed_loop",
    "final_errors",
    "settled_step",
    "settling_time",
    "success",
]


@dataclass(frozen=True)
class Criteria:
    """What counts as a success: absolute thresholds (deg, m), the fraction of the initial error that
    also passes, and the window (s) at the end over which the largest error is the settled one."""

    rot_deg: float
    trans_m: float
    fraction: float
    settle_window_s: float

    @staticmethod
    def from_config(ev) -> Criteria:
        """The ``eval`` section's criteria."""
        return Criteria(ev.success_rot_deg, ev.success_trans_m, ev.success_fraction, ev.settle_window)

    def thresholds(self, traj: Trajectory) -> tuple[torch.Tensor, torch.Tensor]:
        """(B,) per-run rotation and translation thresholds (from the runs' initial errors)."""
        return self.thresholds_from(traj.rot_err_deg[0], traj.trans_err_m[0])

    def thresholds_from(self, rot0: torch.Tensor, trans0: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B,) initial rotation (deg) and translation (m) errors -> (B,) rotation and translation
        thresholds: max(absolute, fraction x initial)."""
        rot_max = rot0.mul(self.fraction).clamp(min=self.rot_deg)
        return rot_max, trans0.mul(self.fraction).clamp(min=self.trans_m)


@dataclass(frozen=True)
class SettleRule:
    """When a run's success is decided before its end: both errors within ``tube`` x the run's success
    thresholds (``Criteria.thresholds``) at every step of the last ``hold_s`` seconds. ``hold_s`` is at
    least the criteria's settle window, so the stopped run's settled errors lie inside the tube."""

    criteria: Criteria
    tube: float
    hold_s: float

    def hold_steps(self, dt: float) -> int:
        """Steps of the hold: at least those of the settle window (``final_errors``' window)."""
        window = round(self.criteria.settle_window_s / dt) + 1
        return max(window, math.ceil(self.hold_s / dt - 1e-9))


@dataclass(frozen=True)
class Trajectory:
    """A batch of B closed-loop runs sampled at T = steps + 1 times (t = 0 is the reset).

    t:           (T,) time, s
    rot_err_deg: (T, B) geodesic rotation error to the goal attitude, deg
    trans_err_m: (T, B) distance to the goal position, m
    omega:       (T, B, 3) body-frame angular velocity, rad/s (None unless recorded)
    v:           (T, B, 3) body-frame linear velocity, m/s (None unless recorded)
    diverged:    (B,) bool: the run's command or state became non-finite or ran away (a failure)
    left_box:    (B,) bool: the body left the flight box and was stopped there (a failure)
    settled_at:  (B,) int64: the step at which a ``SettleRule`` stopped the run (held at rest since;
                 its settled errors are those of the window ending there), -1 where it did not
    """

    t: torch.Tensor
    rot_err_deg: torch.Tensor
    trans_err_m: torch.Tensor
    omega: torch.Tensor | None
    v: torch.Tensor | None
    diverged: torch.Tensor
    left_box: torch.Tensor | None = None
    settled_at: torch.Tensor | None = None

    @property
    def failed(self) -> torch.Tensor:
        """(B,) bool: diverged or left the box."""
        return self.diverged if self.left_box is None else self.diverged | self.left_box

    @property
    def dt(self) -> float:
        return float(self.t[1] - self.t[0]) if len(self.t) > 1 else 0.0

    @property
    def batch_size(self) -> int:
        return self.rot_err_deg.shape[1]


class _Recorder:
    """Collects the per-step errors (and velocities if ``record``) against one goal pose."""

    def __init__(self, goal, record: bool):
        self.goal, self.record = goal, record
        self.rot, self.trans, self.omega, self.v = [], [], [], []

    def errors(self, state) -> tuple[torch.Tensor, torch.Tensor]:
        """(B,) rotation error (deg) and translation error (m) of ``state`` to the goal."""
        return self.errors_at(state.rotation, state.p)

    def errors_at(self, rotation: torch.Tensor, position: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B,) rotation error (deg) and translation error (m) of (B, 3, 3), (B, 3) world poses."""
        r_goal = self.goal.rotation.expand(len(rotation), 3, 3)
        return rotation_distance(r_goal, rotation) / DEG, (position - self.goal.position).norm(dim=-1)

    def add(self, state) -> None:
        rot, trans = self.errors(state)
        self.rot.append(rot)
        self.trans.append(trans)
        if self.record:
            self.omega.append(state.omega)
            self.v.append(state.v)

    def trajectory(
        self,
        dt: float,
        diverged: torch.Tensor,
        left_box: torch.Tensor | None = None,
        samples: int | None = None,
        settled_at: torch.Tensor | None = None,
    ) -> Trajectory:
        """The recorded run, padded to ``samples`` rows with its last one where the flight ended early
        (every body stopped: each is held where it was)."""
        pad = 0 if samples is None else samples - len(self.rot)
        rows = (self.rot, self.trans) + ((self.omega, self.v) if self.record else ())
        rows = [torch.stack(r + r[-1:] * pad) for r in rows]
        t = dt * torch.arange(rows[0].shape[0], dtype=torch.float64)
        vel = (rows[2], rows[3]) if self.record else (None, None)
        return Trajectory(
            t, rows[0], rows[1], *vel, diverged=diverged, left_box=left_box, settled_at=settled_at
        )


class _Hold:
    """Counts, per run, the consecutive steps inside a tube; a run is decided at the step its count
    reaches ``steps`` (once). Serves the stop taken during a flight, its full-length reference and a
    queue of starts (``queued``), whose bodies start new runs."""

    def __init__(self, steps: int):
        self.steps, self.count, self.at = steps, None, None

    def update(self, t, inside: torch.Tensor, restart: torch.Tensor | None = None) -> torch.Tensor:
        """(B,) bool inside the tube at step t (an int, or (B,) each body's own step) -> (B,) bool:
        decided at this step; ``at`` holds each run's step of decision (-1: not yet). ``restart`` (B,)
        bool: bodies whose run begins with this step (counted afresh, undecided)."""
        if restart is not None and self.count is not None:
            self.count, self.at = self.count.masked_fill(restart, 0), self.at.masked_fill(restart, -1)
        self.count = inside.long() if self.count is None else (self.count + 1) * inside
        if self.at is None:
            self.at = torch.full_like(self.count, -1)
        decided = (self.count >= self.steps) & (self.at < 0)
        self.at = torch.where(decided, t, self.at)
        return decided


class _SettleWatch:
    """Per step, the runs a ``SettleRule`` decides: inside the tube for its hold, not ``exempt``."""

    def __init__(self, rule: SettleRule, rec: _Recorder, dt: float, exempt: torch.Tensor | None):
        self.rule, self.rec, self.hold = rule, rec, _Hold(rule.hold_steps(dt))
        self.exempt, self.tube, self.t = exempt, None, 0

    @property
    def at(self) -> torch.Tensor:
        """(B,) int64: each run's step of decision (-1: none); set from the first step on."""
        return self.hold.at

    def __call__(self, state) -> torch.Tensor:
        """(B,) bool: the runs decided at this step (call once per step, t = 1, 2, ...)."""
        self.t += 1
        if self.tube is None:  # from the initial errors, recorded at the reset
            rot_max, trans_max = self.rule.criteria.thresholds_from(self.rec.rot[0], self.rec.trans[0])
            self.tube = (self.rule.tube * rot_max, self.rule.tube * trans_max)
        rot, trans = self.rec.errors(state)
        inside = (rot <= self.tube[0]) & (trans <= self.tube[1])
        if self.exempt is not None:
            inside &= ~self.exempt.to(inside.device)
        return self.hold.update(self.t, inside)


def settled_step(traj: Trajectory, rule: SettleRule) -> torch.Tensor:
    """(B,) int64: the step at which ``rule`` would stop each run of a full-length ``traj`` (-1: never),
    the reference for the stop taken during the flight (``closed_loop(settle=...)``); diverged runs and
    runs that left the box are never stopped as settled."""
    rot_max, trans_max = (x * rule.tube for x in rule.criteria.thresholds(traj))
    inside = ((traj.rot_err_deg <= rot_max) & (traj.trans_err_m <= trans_max))[1:]  # (steps, B), t >= 1
    hold = _Hold(rule.hold_steps(traj.dt))
    for t, now in enumerate(inside, start=1):
        hold.update(t, now)
    return torch.where(traj.failed.to(hold.at.device), -1, hold.at)


def closed_loop(
    sim,
    controller,
    rotation: torch.Tensor,
    position: torch.Tensor,
    duration: float,
    record: bool = True,
    goal=None,
    on_step=None,
    flight_box: torch.Tensor | None = None,
    observe=None,
    settle: SettleRule | None = None,
    exempt: torch.Tensor | None = None,
    slots: int | None = None,
) -> Trajectory:
    """Run ``controller`` in closed loop for ``duration`` s from rest at (B, 3, 3), (B, 3) world poses.

    ``goal``: a ``Goal`` (default ``sim.goal()``; pass it to compute the goal image once per world).
    ``record``: keep the velocities too (the errors are always kept: success and settling need them).
    ``on_step()`` is called after each step (progress bars). ``observe(t, obs)`` sees every observation
    (t = 0 the reset; an animation's ``FlightRecorder``). The controller runs under ``no_grad``.
    ``flight_box`` (2, 3) world [low, high]: stop and mark the runs that leave it.
    ``settle``: stop the runs whose success it decides (module docstring), except the (B,) bool
    ``exempt`` ones (a run whose whole trajectory is wanted). The trajectory always has steps + 1 rows:
    a stopped run's last row repeated. ``slots``: fly the B runs through that many simulator bodies, a
    queue of starts (``queued.queued_loop``; ``observe`` then sees run 0 only, in body 0).
    """
    goal = goal if goal is not None else sim.goal()
    steps = max(1, round(duration / sim.dt))
    rec = _Recorder(goal, record)
    if isinstance(controller, NoControl):
        return _coast(sim, rotation, position, steps, rec, on_step, observe)
    nearness = needs_nearness(controller)
    if slots is not None and slots < len(position):
        box = None if flight_box is None else torch.as_tensor(flight_box).to(sim.device, sim.dtype)
        rows = queued_loop(
            sim,
            controller,
            Start(rotation, position),
            steps,
            rec,
            slots,
            nearness,
            on_step,
            box,
            observe,
            settle,
            exempt,
            None if settle is None else _Hold(settle.hold_steps(sim.dt)),
        )
        return Trajectory(sim.dt * torch.arange(steps + 1, dtype=torch.float64), *rows)

    def seen(t: int, obs) -> None:
        rec.add(obs.state)
        if observe is not None:
            observe(t, obs)
        if t and on_step is not None:
            on_step()

    stops = []
    if flight_box is not None:
        lo, hi = (b.to(sim.device, sim.dtype) for b in torch.as_tensor(flight_box))
        stops.append(lambda state: ~((state.p >= lo) & (state.p <= hi)).all(-1))
    watch = _SettleWatch(settle, rec, sim.dt, exempt) if settle is not None else None
    if watch is not None:
        stops.append(watch)

    def halt(obs):
        out = stops[0](obs.state)
        for more in stops[1:]:
            out = out | more(obs.state)
        return out

    policy = controlled_by(controller, goal, nearness)
    flight = fly(
        sim,
        Start(rotation, position),
        steps,
        policy,
        observe=seen,
        halt=halt if stops else None,
        nearness=nearness,
    )
    if on_step is not None:
        for _ in range(steps + 1 - len(rec.rot)):  # the steps a batch that ended early did not fly
            on_step()
    settled_at = None  # watch.at is set at step 1 (steps >= 1); a body that diverged is no success
    if watch is not None:
        settled_at = torch.where(flight.diverged, -1, watch.at).cpu()
    left = None
    if flight_box is not None:
        left = flight.halted.cpu() if settled_at is None else flight.halted.cpu() & (settled_at < 0)
    return rec.trajectory(sim.dt, flight.diverged.cpu(), left, steps + 1, settled_at)


def _coast(sim, rotation, position, steps, rec, on_step, observe=None) -> Trajectory:
    """No control: from rest with zero input eq. 1 keeps the body exactly at rest (v' = v x w - eps v
    = 0), so the trajectory is the initial pose throughout; nothing needs rendering (a test checks this
    against the rendered loop). ``observe`` sees the reset's observation at every t."""
    obs = sim.reset(rotation, position, nearness=False)
    for t in range(steps + 1):
        rec.add(sim.state)
        if observe is not None:
            observe(t, obs)
    if on_step is not None:
        for _ in range(steps):
            on_step()
    none = torch.zeros(rotation.shape[0], dtype=torch.bool)
    return rec.trajectory(sim.dt, none, none.clone())


def final_errors(traj: Trajectory, settle_window_s: float) -> tuple[torch.Tensor, torch.Tensor]:
    """-> (B,) rotation (deg) and (B,) translation (m) error settled at the end: the largest value over
    the last ``settle_window_s`` seconds (for a run a ``SettleRule`` stopped, the window that ends at its
    stop; inf for diverged runs)."""
    n = max(1, round(settle_window_s / traj.dt) + 1) if traj.dt else 1
    rot_rows, trans_rows = traj.rot_err_deg, traj.trans_err_m
    if traj.settled_at is not None and bool((traj.settled_at >= 0).any()):
        T = rot_rows.shape[0]
        end = torch.where(traj.settled_at >= 0, traj.settled_at, T - 1).to(rot_rows.device)  # (B,)
        idx = torch.arange(T, device=rot_rows.device)[:, None]
        window = (idx <= end) & (idx > end - n)  # (T, B)
        rot = torch.where(window, rot_rows, float("-inf")).amax(0)
        trans = torch.where(window, trans_rows, float("-inf")).amax(0)
    else:
        rot, trans = rot_rows[-n:].amax(0), trans_rows[-n:].amax(0)
    inf = torch.tensor(float("inf"), dtype=rot.dtype)
    d = traj.diverged.to(rot.device)
    return torch.where(d, inf, rot), torch.where(d, inf.to(trans.dtype), trans)


def success(traj: Trajectory, criteria: Criteria) -> torch.Tensor:
    """(B,) bool: not failed, and both settled errors within the run's thresholds (``Criteria``)."""
    rot, trans = final_errors(traj, criteria.settle_window_s)
    rot_max, trans_max = criteria.thresholds(traj)
    return (rot <= rot_max) & (trans <= trans_max) & ~traj.failed.to(rot.device)


def settling_time(traj: Trajectory, criteria: Criteria) -> torch.Tensor:
    """(B,) s: the first time from which both errors stay within the run's thresholds to the end of the
    run; NaN if the run ends outside them (or failed)."""
    rot_max, trans_max = criteria.thresholds(traj)
    inside = (traj.rot_err_deg <= rot_max) & (traj.trans_err_m <= trans_max)  # (T, B)
    # index of the last sample outside, +1; a run inside from t = 0 settles at 0
    T = inside.shape[0]
    outside = ~inside
    idx = torch.arange(T, device=inside.device)[:, None].expand_as(inside)
    last_out = torch.where(outside, idx, torch.full_like(idx, -1)).amax(0)
    first_in = last_out + 1
    t = traj.t.to(inside.device)
    settled = (first_in < T) & ~traj.failed.to(inside.device)
    return torch.where(settled, t[first_in.clamp(max=T - 1)], torch.tensor(float("nan"), dtype=t.dtype))
