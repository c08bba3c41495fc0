"""A queue of starts in closed loop: ``closed_loop(slots=...)``'s runs flown through fewer bodies
(``episodes.fly_queue``), each body refilled with the next start when its run ends, so the renderer's
batch stays full while runs stop at different times."""

from __future__ import annotations

import torch

from ..sim.episodes import controlled_by, fly_queue

__all__ = ["queued_loop"]


def queued_loop(
    sim, controller, start, steps, rec, slots, nearness, on_step, box, observe, settle, exempt, hold
):
    """``closed_loop``'s runs through ``slots`` bodies (``episodes.fly_queue``): the errors are kept per
    run at the run's own steps, the settled stop's hold is counted per body from each run's first step on.

    ``rec``: closed_loop's recorder (its goal, ``errors``, ``record``); ``hold``: the settled stop's hold
    counter (``rollout._Hold``, None without ``settle``). -> the fields of the runs'
    ``Trajectory`` after ``t``: rotation and translation errors (T, N), angular and linear velocities
    (T, N, 3) or None, and (N,) diverged, left the box (None without a box), settled at (None without
    ``settle``)."""
    n_runs, rows_t = len(start.position), steps + 1
    rot_rows = torch.zeros(rows_t, n_runs, dtype=sim.dtype)
    trans_rows = torch.zeros_like(rot_rows)
    vel = [torch.zeros(rows_t, n_runs, 3, dtype=sim.dtype) for _ in range(2)] if rec.record else None
    tube = None
    if settle is not None:
        goal = rec.goal.rotation
        rot0, trans0 = (x.cpu() for x in rec.errors_at(start.rotation.to(goal), start.position.to(goal)))
        tube = [settle.tube * x for x in settle.criteria.thresholds_from(rot0, trans0)]
    settled_at = torch.full((n_runs,), -1, dtype=torch.long)
    exempt = torch.zeros(n_runs, dtype=torch.bool) if exempt is None else exempt.cpu()
    bar = [0]  # steps reported to on_step: one a flown step, at most steps in all

    def seen(rows, runs, t, obs):
        if on_step is not None and bar[0] < steps and bool(rows.all()) and bool((t > 0).any()):
            bar[0] += 1
            on_step()
        sel = rows.nonzero().squeeze(-1)
        r, tt = runs[sel].cpu(), t[sel].cpu()
        rot, trans = rec.errors(obs.state)
        rot_rows[tt, r], trans_rows[tt, r] = rot[sel].cpu(), trans[sel].cpu()
        if vel is not None:
            vel[0][tt, r], vel[1][tt, r] = obs.state.omega[sel].cpu(), obs.state.v[sel].cpu()
        if observe is not None and bool(rows[0]) and int(runs[0]) == 0:  # run 0 flies in body 0
            observe(int(t[0]), obs)

    def halt(runs, t, obs):
        out = torch.zeros_like(t, dtype=torch.bool)
        if box is not None:
            out |= ~((obs.state.p >= box[0]) & (obs.state.p <= box[1])).all(-1)
        if tube is not None:
            rot, trans = rec.errors(obs.state)
            r = runs.clamp(min=0).cpu()
            inside = (rot.cpu() <= tube[0][r]) & (trans.cpu() <= tube[1][r]) & ~exempt[r]
            inside &= runs.cpu() >= 0  # an idle body (-1) flies no run: it must not decide run 0's
            own = t.cpu()
            decided = hold.update(own, inside, restart=own == 1)  # a body's run begins at its step 1
            settled_at[r[decided]] = own[decided]
            out |= decided.to(out.device)
        return out

    policy = controlled_by(controller, rec.goal, nearness)
    flight = fly_queue(sim, start, steps, policy, slots, observe=seen, halt=halt, nearness=nearness)
    for _ in range(steps - bar[0] if on_step is not None else 0):
        on_step()
    idx = torch.minimum(torch.arange(rows_t)[:, None], flight.ended[None, :])  # a stopped run held still
    rot_rows, trans_rows = rot_rows.gather(0, idx), trans_rows.gather(0, idx)
    if vel is not None:
        vel = [v.gather(0, idx[..., None].expand_as(v)) for v in vel]
    settled_at = torch.where(flight.diverged, -1, settled_at)
    left = None if box is None else flight.halted & (settled_at < 0)
    vel = vel or (None, None)
    return rot_rows, trans_rows, *vel, flight.diverged, left, settled_at if settle is not None else None
