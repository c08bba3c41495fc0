"""The one episode runner: start states flown for a number of steps under a policy.

    flight = fly(sim, Start(r0, p0), steps, constant(tau, f), keep=("y", "y_dot"))
    flight = fly(sim, Start(r0, p0), steps, controlled_by(controller, goal), observe=recorder)

Every loop over ``Simulator.step`` in hebbvision is this one: Hebbian bootstrapping, both backprop
recipes, held-out states, the eval program's closed loops and the learning-curve comparison. The
Gymnasium environment, whose loop is its user's, takes each step through the same guards
(``guarded_step``). A *policy*
maps the latest ``Observation`` to the next command (torque and force, or body velocities for the
first-order system): ``constant`` commands or a controller in closed loop (``controlled_by``).
``keep`` stacks fields of every step's observation (``y``, ``y_dot``, ``mu``) or state (``omega``,
``v``, ``rotation``, ``p``) into (steps, B, ...) tensors; ``observe(t, obs)`` sees every observation
(t = 0 is the reset, t = 1..steps the steps) for anything else a caller needs.

Divergence guards, on every step: a body whose command or state becomes NaN/inf, or whose speed runs
away (> ``MAX_OMEGA`` rad/s or ``MAX_V`` m/s), is stopped where it was (at rest, its commands zeroed from
then on) and marked in ``Flight.diverged``; the rest of the batch goes on. With nothing diverging the
guards change no bit of the flight. ``halt(obs)`` may stop bodies for a reason of the caller's (the
evaluator's: left the flight box, or success decided) the same way, marked in ``Flight.halted``; once
every body of a flight with ``halt`` has halted or diverged, the flight ends there (its records and
``observe`` stop at that step). The simulator's state changes only through its own methods.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch

from ..body.dynamics import NonFiniteStateError
from .simulator import Goal, Observation, Simulator

__all__ = [
    "MAX_OMEGA",
    "MAX_V",
    "Constant",
    "Flight",
    "Policy",
    "QueuedFlight",
    "Start",
    "constant",
    "controlled_by",
    "fly",
    "fly_queue",
    "guarded_step",
]

MAX_OMEGA = 1.0e3
"""rad/s: far beyond any fly (saccades peak near 30 rad/s); a body spinning faster has diverged."""
MAX_V = 1.0e3
"""m/s: likewise for translation (a fruit fly flies at most ~1.2 m/s)."""

Policy = Callable[[Observation], tuple[torch.Tensor, torch.Tensor]]
"""The latest observation -> the next command (a, b), each (B, 3), body frame."""

_STATE_FIELDS = ("omega", "v", "rotation", "p")
_OBSERVATION_FIELDS = ("y", "y_dot", "mu")


@dataclass(frozen=True)
class Start:
    """Start states of B bodies: world poses (B, 3, 3) ``rotation``, (B, 3) ``position``; body-frame
    velocities ``omega``, ``v`` (B, 3), or None for bodies at rest."""

    rotation: torch.Tensor
    position: torch.Tensor
    omega: torch.Tensor | None = None
    v: torch.Tensor | None = None


@dataclass(frozen=True)
class Flight:
    """One flown batch.

    records:  name -> (steps, B, ...) the fields named in ``keep``, at t = 1..steps (fewer steps where
              every body of a flight with ``halt`` stopped before the end)
    diverged: (B,) bool: the body's command or state became non-finite or ran away (stopped since)
    halted:   (B,) bool: stopped by the caller's ``halt`` (and not diverged)
    last:     the last Observation
    """

    records: dict[str, torch.Tensor]
    diverged: torch.Tensor
    halted: torch.Tensor
    last: Observation


@dataclass(frozen=True)
class Constant:
    """The same command (B, 3), (B, 3) at every step: open loop, so ``fly`` renders all its steps at once."""

    a: torch.Tensor
    b: torch.Tensor

    def __call__(self, obs: Observation) -> tuple[torch.Tensor, torch.Tensor]:
        return self.a, self.b


def constant(a: torch.Tensor, b: torch.Tensor) -> Policy:
    """The same command (B, 3), (B, 3) at every step."""
    return Constant(a, b)


def controlled_by(controller, goal: Goal, nearness: bool = False) -> Policy:
    """``controller(y, y_dot, g[, mu])`` in closed loop towards ``goal``'s image (``nearness``: pass the
    true nearness, for the oracle laws)."""
    return lambda obs: controller(obs.y, obs.y_dot, goal.y, obs.mu if nearness else None)


def fly(
    sim: Simulator,
    start: Start,
    steps: int,
    policy: Policy,
    *,
    keep: tuple[str, ...] = (),
    observe: Callable[[int, Observation], None] | None = None,
    halt: Callable[[Observation], torch.Tensor] | None = None,
    nearness: bool = False,
    alongside: Callable[[], object] | None = None,
) -> Flight:
    """Reset ``sim`` to ``start`` and fly ``steps`` steps under ``policy`` (see the module docstring);
    under ``torch.no_grad``. ``halt(obs) -> (B,) bool``: bodies to stop from now on (checked after every
    step). ``nearness``: render the true nearness mu (else NaN when K > 1). ``alongside()``: other work
    of the caller's, run once: while the workers render an open-loop flight, else first.

    A ``constant`` policy without ``halt`` is flown open loop (``_open_loop``): every step's dynamics,
    then all views in one render, the same observations bit for bit (``observe`` then sees them after
    the flight, in order); if a body diverges there, the flight is flown step by step, guarded."""
    unknown = set(keep) - set(_STATE_FIELDS) - set(_OBSERVATION_FIELDS)
    if unknown:
        fields = _OBSERVATION_FIELDS + _STATE_FIELDS
        raise ValueError(f"keep: unknown field(s) {sorted(unknown)}; any of {fields}")
    if isinstance(policy, Constant) and halt is None:
        seen = _open_loop(sim, start, steps, policy, nearness, alongside)
        if seen is not None:
            return _flight_of(seen, keep, observe)
    if alongside is not None:
        alongside()
    records: dict[str, list[torch.Tensor]] = {name: [] for name in keep}
    with torch.no_grad():
        obs = sim.reset(start.rotation, start.position, omega=start.omega, v=start.v, nearness=nearness)
        diverged = torch.zeros(obs.y.shape[0], dtype=torch.bool, device=obs.y.device)
        halted = torch.zeros_like(diverged)
        if observe is not None:
            observe(0, obs)
        for t in range(1, steps + 1):
            a, b = policy(obs)
            obs, diverged = guarded_step(sim, a, b, diverged | halted, nearness)
            diverged = diverged & ~halted
            if halt is not None:
                newly = halt(obs) & ~diverged & ~halted
                sim.stop(newly)  # unconditionally (a no-op for an all-False mask): no host round trip
                halted = halted | newly
                obs = Observation(obs.y, obs.y_dot, obs.mu, sim.state)
            for name, values in records.items():
                values.append(getattr(obs.state if name in _STATE_FIELDS else obs, name))
            if observe is not None:
                observe(t, obs)
            if halt is not None and bool((halted | diverged).all()):
                break  # every body held where it stopped: nothing left to fly
    records = {name: torch.stack(values) for name, values in records.items()}
    return Flight(records, diverged, halted, obs)


@torch.no_grad()
def _open_loop(sim: Simulator, start: Start, steps: int, policy: Constant, nearness: bool, alongside):
    """The Observations t = 0..steps of a constant policy's flight, dynamics first then one render; None,
    the simulator untouched, where a guard would fire (a command or state not finite, a runaway)."""
    a, b = policy.a.to(sim.device, sim.dtype), policy.b.to(sim.device, sim.dtype)
    if not bool(_finite_commands(a, b).all()):
        return None
    try:
        states = sim.constant_trajectory(
            start.rotation, start.position, a, b, steps, omega=start.omega, v=start.v
        )
    except NonFiniteStateError:
        return None
    if steps and bool(torch.stack([_runaway(s) for s in states[1:]]).any()):
        return None
    return sim.fly_states(states, nearness, alongside)


def _finite_commands(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """(B, 3), (B, 3) commands -> (B,) bool: both finite."""
    return torch.isfinite(a).all(-1) & torch.isfinite(b).all(-1)


def _runaway(state) -> torch.Tensor:
    """(B,) bool: the body spins faster than MAX_OMEGA or moves faster than MAX_V."""
    return (state.omega.norm(dim=-1) > MAX_OMEGA) | (state.v.norm(dim=-1) > MAX_V)


def _flight_of(seen: list[Observation], keep: tuple[str, ...], observe) -> Flight:
    """The Flight of observations t = 0..steps of a flight in which nothing diverged or halted."""
    with torch.no_grad():
        if observe is not None:
            for t, obs in enumerate(seen):
                observe(t, obs)
        records = {
            name: torch.stack([getattr(o.state if name in _STATE_FIELDS else o, name) for o in seen[1:]])
            for name in keep
        }
    none = torch.zeros(seen[0].y.shape[0], dtype=torch.bool, device=seen[0].y.device)
    return Flight(records, none, none.clone(), seen[-1])


def guarded_step(sim: Simulator, a, b, diverged: torch.Tensor, nearness: bool = False):
    """One simulator step with the divergence guards (module docstring): commands (B, 3), (B, 3); the
    bodies already ``diverged`` (B,) bool get zero commands. -> (obs, diverged so far)."""
    bad = ~_finite_commands(a, b)
    diverged, before = diverged | bad, sim.state
    for _ in range(3):
        a = torch.where(diverged[:, None], 0.0, a)
        b = torch.where(diverged[:, None], 0.0, b)
        try:
            obs = sim.step(a, b, nearness)
            break
        except NonFiniteStateError as err:  # finite but huge commands: the state of those bodies overflowed
            newly = torch.zeros_like(diverged)
            newly[err.bodies] = True
            diverged = diverged | newly
            sim.stop(diverged)
    else:
        raise RuntimeError("the simulator kept producing non-finite states after stopping the bad bodies")
    runaway = _runaway(obs.state)
    # unconditionally (a no-op for the usual all-False mask): no host round trip in the step
    sim.stop(runaway & ~diverged, before)
    return Observation(obs.y, obs.y_dot, obs.mu, sim.state), diverged | runaway


@dataclass(frozen=True)
class QueuedFlight:
    """A queue of N starts flown through fewer simulator bodies (``fly_queue``).

    diverged: (N,) bool: the run's command or state became non-finite or ran away
    halted:   (N,) bool: stopped by the caller's ``halt`` (and not diverged)
    ended:    (N,) int64: the run's own step at which it ended (``steps``: flown to the end)
    """

    diverged: torch.Tensor
    halted: torch.Tensor
    ended: torch.Tensor


def fly_queue(
    sim: Simulator,
    start: Start,
    steps: int,
    policy: Policy,
    slots: int,
    *,
    observe: Callable[[torch.Tensor, torch.Tensor, torch.Tensor, Observation], None] | None = None,
    halt: Callable[[torch.Tensor, torch.Tensor, Observation], torch.Tensor] | None = None,
    nearness: bool = False,
) -> QueuedFlight:
    """Fly each of the N runs of ``start`` for ``steps`` steps through ``slots`` simulator bodies: a run
    that ends (its steps flown, diverged, or stopped by ``halt``) frees its body for the next start, whose
    flight begins at its own t = 0 (``Simulator.reset_bodies``), so the renderer's batch stays full until
    the queue is empty. Each run is flown as ``fly`` flies it (a body's flight does not depend on its
    batch), with the same guards; under ``torch.no_grad``.

    ``observe(rows, runs, t, obs)``: after the reset, every step and every refill, with (B,) bool ``rows``
    the bodies reported now, (B,) int64 ``runs`` the run each body flies and ``t`` the run's own step
    (refilled bodies at t = 0). ``halt(runs, t, obs) -> (B,) bool``: bodies to stop, as in ``fly``.
    Refused (ValueError) under a lighting ramp or light adaptation: their clock is the batch's, not a
    run's."""
    if sim.lighting.ramp != 0.0 or sim.cfg.optics.adaptation != "none":
        raise ValueError(
            "fly_queue: a lighting ramp or light adaptation runs on the batch's clock, so a run started "
            "later would see other light: fly the runs as one batch (fly), e.g. eval.queue_slots null"
        )
    n_runs = start.position.shape[0]
    size = min(slots, n_runs)

    def pick(idx: torch.Tensor) -> Start:
        """The starts of runs ``idx``."""
        return Start(
            *(None if x is None else x[idx] for x in (start.rotation, start.position, start.omega, start.v))
        )

    diverged_run = torch.zeros(n_runs, dtype=torch.bool)
    halted_run = torch.zeros_like(diverged_run)
    ended = torch.full((n_runs,), steps, dtype=torch.long)
    with torch.no_grad():
        first = pick(torch.arange(size))
        obs = sim.reset(first.rotation, first.position, omega=first.omega, v=first.v, nearness=nearness)
        device = obs.y.device
        runs = torch.arange(size, device=device)
        t = torch.zeros(size, dtype=torch.long, device=device)
        diverged = torch.zeros(size, dtype=torch.bool, device=device)
        halted, idle = torch.zeros_like(diverged), torch.zeros_like(diverged)
        queued = size
        if observe is not None:
            observe(~idle, runs, t, obs)
        while not bool(idle.all()):
            a, b = policy(obs)
            obs, diverged = guarded_step(sim, a, b, diverged | halted | idle, nearness)
            diverged = diverged & ~halted & ~idle
            t = t + (~idle).long()
            if halt is not None:
                newly = halt(runs, t, obs) & ~diverged & ~halted & ~idle
                sim.stop(newly)
                halted = halted | newly
                obs = Observation(obs.y, obs.y_dot, obs.mu, sim.state)
            if observe is not None:
                observe(~idle, runs, t, obs)
            done = ~idle & (diverged | halted | (t >= steps))
            if not bool(done.any()):
                continue
            rows = done.nonzero().squeeze(-1)
            finished = runs[rows].cpu()
            diverged_run[finished], halted_run[finished] = diverged[rows].cpu(), halted[rows].cpu()
            ended[finished] = t[rows].cpu()
            count = min(len(rows), n_runs - queued)
            refill, rest = rows[:count], rows[count:]
            if count:
                new = torch.arange(queued, queued + count)
                queued += count
                mask = torch.zeros_like(idle).index_fill(0, refill, True)
                nxt = pick(new)
                seen = sim.reset_bodies(
                    mask, nxt.rotation, nxt.position, omega=nxt.omega, v=nxt.v, nearness=nearness
                )
                mu = obs.mu if obs.mu is None else obs.mu.index_copy(0, refill, seen.mu.to(obs.mu.dtype))
                obs = Observation(
                    obs.y.index_copy(0, refill, seen.y),
                    obs.y_dot.index_copy(0, refill, seen.y_dot),
                    mu,
                    sim.state,
                )
                runs = runs.index_copy(0, refill, new.to(device))
                t = t.index_fill(0, refill, 0)
                diverged, halted = diverged.index_fill(0, refill, False), halted.index_fill(0, refill, False)
                if observe is not None:
                    observe(mask, runs, t, obs)
            if len(rest):
                idle = idle.index_fill(0, rest, True)
                sim.stop(idle)
    return QueuedFlight(diverged_run, halted_run, ended)
