"""Closed-loop runs: a batch of bodies from rest at given poses, servoing towards the goal image.

    traj = closed_loop(sim, controller, r0, p0, duration=10.0)      # (B, 3, 3), (B, 3) initial poses
    ok = success(traj, Criteria(rot_deg=1.0, trans_m=0.1, fraction=0.2, settle_window_s=1.0))  # (B,)

Each step is the real loop (render -> photoreceptors -> controller -> dynamics), flown by the one
episode runner (``hebbvision.episodes.fly``): the controller only sees ``y``, ``y_dot``, the goal image
``g`` and, if it is an oracle (photometric servo, exact flow), the true nearness ``mu``. Errors are
measured against the goal pose of ``sim.goal()``: rotation as the geodesic angle ``||Log(r_goal^T r)||``
in degrees, translation as ``|p - p_goal|`` in metres.

A body whose command or state becomes NaN/inf, or whose speed runs away, is stopped by the runner's
guards and marked ``diverged``; with ``flight_box`` given, a body that leaves it is stopped there and
marked ``left_box``. Both count as failures, and the rest of the batch goes on.

Success (``Criteria``): not diverged, inside the box, and the settled errors (the largest over the last
window) at most ``max(rot_deg, fraction * theta_0)`` and ``max(trans_m, fraction * d_0)``, with
theta_0, d_0 the run's initial errors: small in absolute terms and most of the way back.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ..control import NoControl, needs_nearness
from ..episodes import Start, controlled_by, fly
from ..geometry import DEG, rotation_distance

__all__ = ["Criteria", "Trajectory", "closed_loop", "final_errors", "settling_time", "success"]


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
        rot0, trans0 = traj.rot_err_deg[0], traj.trans_err_m[0]
        return rot0.mul(self.fraction).clamp(min=self.rot_deg), trans0.mul(self.fraction).clamp(
            min=self.trans_m
        )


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
    """

    t: torch.Tensor
    rot_err_deg: torch.Tensor
    trans_err_m: torch.Tensor
    omega: torch.Tensor | None
    v: torch.Tensor | None
    diverged: torch.Tensor
    left_box: torch.Tensor | None = None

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

    def add(self, state) -> None:
        r_goal = self.goal.rotation.expand(state.batch_size, 3, 3)
        self.rot.append(rotation_distance(r_goal, state.rotation) / DEG)
        self.trans.append((state.p - self.goal.position).norm(dim=-1))
        if self.record:
            self.omega.append(state.omega)
            self.v.append(state.v)

    def trajectory(
        self, dt: float, diverged: torch.Tensor, left_box: torch.Tensor | None = None
    ) -> Trajectory:
        rot = torch.stack(self.rot)
        t = dt * torch.arange(rot.shape[0], dtype=torch.float64)
        vel = (torch.stack(self.omega), torch.stack(self.v)) if self.record else (None, None)
        return Trajectory(t, rot, torch.stack(self.trans), *vel, diverged=diverged, left_box=left_box)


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
) -> Trajectory:
    """Run ``controller`` in closed loop for ``duration`` s from rest at (B, 3, 3), (B, 3) world poses.

    ``goal``: a ``Goal`` (default ``sim.goal()``; pass it to compute the goal image once per world).
    ``record``: keep the velocities too (the errors are always kept: success and settling need them).
    ``on_step()`` is called after each step (progress bars). ``observe(t, obs)`` sees every observation
    (t = 0 the reset; an animation's ``FlightRecorder``). The controller runs under ``no_grad``.
    ``flight_box`` (2, 3) world [low, high]: stop and mark the runs that leave it.
    """
    goal = goal if goal is not None else sim.goal()
    steps = max(1, round(duration / sim.dt))
    rec = _Recorder(goal, record)
    if isinstance(controller, NoControl):
        return _coast(sim, rotation, position, steps, rec, on_step, observe)
    nearness = needs_nearness(controller)

    def seen(t: int, obs) -> None:
        rec.add(obs.state)
        if observe is not None:
            observe(t, obs)
        if t and on_step is not None:
            on_step()

    halt = None
    if flight_box is not None:
        lo, hi = (b.to(sim.device, sim.dtype) for b in torch.as_tensor(flight_box))

        def halt(obs):
            return ~((obs.state.p >= lo) & (obs.state.p <= hi)).all(-1)

    policy = controlled_by(controller, goal, nearness)
    flight = fly(sim, Start(rotation, position), steps, policy, observe=seen, halt=halt, nearness=nearness)
    left = flight.halted.cpu() if flight_box is not None else None
    return rec.trajectory(sim.dt, flight.diverged.cpu(), left)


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
    the last ``settle_window_s`` seconds (inf for diverged runs)."""
    n = max(1, round(settle_window_s / traj.dt) + 1) if traj.dt else 1
    rot = traj.rot_err_deg[-n:].amax(0)
    trans = traj.trans_err_m[-n:].amax(0)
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
