"""What an animation needs of a flight, recorded only when animations are on: one body's pose and the
image its eye reported, at the frame times.

    stride, frames = frame_schedule(cfg.animation, sim.dt, duration)
    recorder = FlightRecorder(stride, frames)                  # an observe(t, obs) hook for episodes.fly
    fly(sim, start, steps, policy, observe=recorder)
    flight = recorder.record(sim.dt)                            # FlightRecord, numpy, on the CPU
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ..body.geometry import quat_to_matrix

__all__ = ["FlightRecord", "FlightRecorder", "frame_schedule"]


@dataclass(frozen=True)
class FlightRecord:
    """One body's flight at F frame times.

    t:        (F,) time since the reset, s
    rotation: (F, 3, 3) r_world_body
    position: (F, 3) world position, m
    y:        (F, n) the image the eye reported (filtered, quantized, as the controller saw it)
    """

    t: np.ndarray
    rotation: np.ndarray
    position: np.ndarray
    y: np.ndarray

    def __len__(self) -> int:
        return len(self.t)


def frame_schedule(anim, dt: float, run_duration: float) -> tuple[int, int]:
    """-> (stride, frames): a frame every ``stride`` steps of ``dt`` (the nearest to ``anim.speed /
    anim.fps`` s, at least one step), ``frames`` of them from t = 0 over ``anim.duration`` (None: the
    run) but never past the run's ``run_duration``."""
    stride = max(1, round(anim.speed / (anim.fps * dt)))
    shown = run_duration if anim.duration is None else min(anim.duration, run_duration)
    steps = max(0, round(shown / dt))
    return stride, steps // stride + 1


class FlightRecorder:
    """``observe(t, obs)`` hook: keeps body ``body``'s pose and image at t = 0, stride, 2 stride, ...
    (``frames`` in all). Copies stay on the simulator's device until ``record``: no host round trip in
    the step."""

    def __init__(self, stride: int, frames: int, body: int = 0):
        self.stride, self.frames, self.body = stride, frames, body
        self._q, self._p, self._y, self._t = [], [], [], []

    def __call__(self, t: int, obs) -> None:
        if t % self.stride or len(self._t) >= self.frames:
            return
        i = self.body
        self._q.append(obs.state.q[i].clone())
        self._p.append(obs.state.p[i].clone())
        self._y.append(obs.y[i].clone())
        self._t.append(t)

    def record(self, dt: float) -> FlightRecord:
        """The frames kept so far as a FlightRecord (numpy)."""

        def stacked(values):
            return torch.stack(values).detach().cpu().double()

        return FlightRecord(
            t=dt * np.asarray(self._t, dtype=np.float64),
            rotation=quat_to_matrix(stacked(self._q)).numpy(),
            position=stacked(self._p).numpy(),
            y=stacked(self._y).float().numpy(),
        )
