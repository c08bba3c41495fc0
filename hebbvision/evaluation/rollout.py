"""Closed-loop runs: a batch of bodies from rest at given poses, servoing towards the goal image.

    traj = closed_loop(sim, controller, r0, p0, duration=10.0)       # (B, 3, 3), (B, 3) initial poses
    ok = success(traj, rot_deg=2.0, trans_m=0.1, settle_window_s=1.0)  # (B,) bool

Each step is the real loop (render -> photoreceptors -> controller -> dynamics), flown by the one
episode runner (``hebbvision.episodes.fly``): the controller only sees ``y``, ``y_dot``, the goal image
``g`` and, if it is an oracle (photometric servo, exact flow), the true nearness ``mu``. Errors are
measured against the goal pose of ``sim.goal()``: rotation as the geodesic angle ``||Log(r_goal^T r)||``
in degrees, translation as ``|p - p_goal|`` in metres.

A body whose command or state becomes NaN/inf, or whose speed runs away, is stopped by the runner's
guards and marked ``diverged``: it counts as a failure, and the rest of the batch goes on.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ..control import NoControl, needs_nearness
from ..episodes import Start, controlled_by, fly
from ..geometry import DEG, rotation_distance

__all__ = ["Trajectory", "closed_loop", "final_errors", "settling_time", "success"]


@dataclass(frozen=True)
class Trajectory:
    """A batch of B closed-loop runs sampled at T = steps + 1 times (t = 0 is the reset).

    t:           (T,) time, s
    rot_err_deg: (T, B) geodesic rotation error to the goal attitude, deg
    trans_err_m: (T, B) distance to the goal position, m
    omega:       (T, B, 3) body-frame angular velocity, rad/s (None unless recorded)
    v:           (T, B, 3) body-frame linear velocity, m/s (None unless recorded)
    diverged:    (B,) bool: the run's command or state became non-finite or ran away (a failure)
    """

    t: torch.Tensor
    rot_err_deg: torch.Tensor
    trans_err_m: torch.Tensor
    omega: torch.Tensor | None
    v: torch.Tensor | None
    diverged: torch.Tensor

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

    def trajectory(self, dt: float, diverged: torch.Tensor) -> Trajectory:
        rot = torch.stack(self.rot)
        t = dt * torch.arange(rot.shape[0], dtype=torch.float64)
        vel = (torch.stack(self.omega), torch.stack(self.v)) if self.record else (None, None)
        return Trajectory(t, rot, torch.stack(self.trans), *vel, diverged=diverged)


def closed_loop(
    sim,
    controller,
    rotation: torch.Tensor,
    position: torch.Tensor,
    duration: float,
    record: bool = True,
    goal=None,
    on_step=None,
    observe=None,
) -> Trajectory:
    """Run ``controller`` in closed loop for ``duration`` s from rest at (B, 3, 3), (B, 3) world poses.

    ``goal``: a ``Goal`` (default ``sim.goal()``; pass it to compute the goal image once per world).
    ``record``: keep the velocities too (the errors are always kept: success and settling need them).
    ``on_step()`` is called after each step (progress bars). ``observe(t, obs)`` sees every observation
    (t = 0 the reset; an animation's ``FlightRecorder``). The controller runs under ``no_grad``.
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

    policy = controlled_by(controller, goal, nearness)
    flight = fly(sim, Start(rotation, position), steps, policy, observe=seen, nearness=nearness)
    return rec.trajectory(sim.dt, flight.diverged.cpu())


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
    return rec.trajectory(sim.dt, torch.zeros(rotation.shape[0], dtype=torch.bool))


def final_errors(traj: Trajectory, settle_window_s: float) -> tuple[torch.Tensor, torch.Tensor]:
    """-> (B,) rotation (deg) and (B,) translation (m) error settled at the end: the largest value over
    the last ``settle_window_s`` seconds (inf for diverged runs)."""
    n = max(1, round(settle_window_s / traj.dt) + 1) if traj.dt else 1
    rot = traj.rot_err_deg[-n:].amax(0)
    trans = traj.trans_err_m[-n:].amax(0)
    inf = torch.tensor(float("inf"), dtype=rot.dtype)
    d = traj.diverged.to(rot.device)
    return torch.where(d, inf, rot), torch.where(d, inf.to(trans.dtype), trans)


def success(traj: Trajectory, rot_deg: float, trans_m: float, settle_window_s: float) -> torch.Tensor:
    """(B,) bool: not diverged, and both errors stayed within the thresholds over the last window."""
    rot, trans = final_errors(traj, settle_window_s)
    return (rot <= rot_deg) & (trans <= trans_m)


def settling_time(traj: Trajectory, rot_deg: float, trans_m: float) -> torch.Tensor:
    """(B,) s: the first time from which both errors stay within the thresholds to the end of the run;
    NaN if the run ends outside them (or diverged)."""
    inside = (traj.rot_err_deg <= rot_deg) & (traj.trans_err_m <= trans_m)  # (T, B)
    # index of the last sample outside, +1; a run inside from t = 0 settles at 0
    T = inside.shape[0]
    outside = ~inside
    idx = torch.arange(T, device=inside.device)[:, None].expand_as(inside)
    last_out = torch.where(outside, idx, torch.full_like(idx, -1)).amax(0)
    first_in = last_out + 1
    t = traj.t.to(inside.device)
    settled = (first_in < T) & ~traj.diverged.to(inside.device)
    return torch.where(settled, t[first_in.clamp(max=T - 1)], torch.tensor(float("nan"), dtype=t.dtype))
