"""Shared timing helpers of the benchmark scripts (run them as ``python benchmarks/NAME.py``)."""

import multiprocessing as mp
import time

import numpy as np

from hebbvision.render.embree_backend import build_scene


def best_seconds(fn, repeats: int = 5) -> float:
    """Best wall time of ``repeats`` calls after one warm-up call (worker start, caches, JIT)."""
    fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def _raw_process(vertices, faces, o, d, start, finish, times, slot) -> None:
    """Child of `RawProcesses`: its own scene; per round wait at `start`, cast all rays, log the times."""
    scene = build_scene(vertices, faces)
    scene.run(o[:1024], d[:1024], output=1)  # warm
    while True:
        start.wait()
        if times[2 * slot] < 0:  # told to stop
            return
        t0 = time.perf_counter()
        scene.run(o, d, output=1)
        times[2 * slot], times[2 * slot + 1] = t0, time.perf_counter()
        finish.wait()


class RawProcesses:
    """The machine's limit for N processes: calling it runs raw `scene.run` on all the rays (o, d) in
    each of N forked processes, each with its own scene, released together by a barrier, and returns
    the wall interval from the first start to the last end (perf_counter is one clock for all), so
    N x len(o) rays / that interval is what N processes can cast side by side here. Below N x one
    process wherever cores share caches, memory bandwidth or a hypervisor's time."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, o: np.ndarray, d: np.ndarray, n: int):
        ctx = mp.get_context("fork")
        self.n = n
        self._start, self._finish = ctx.Barrier(n + 1), ctx.Barrier(n + 1)
        self._times = ctx.RawArray("d", 2 * n)
        args = (vertices, faces, o, d, self._start, self._finish, self._times)
        self._procs = [ctx.Process(target=_raw_process, args=(*args, i), daemon=True) for i in range(n)]
        for p in self._procs:
            p.start()

    def __call__(self) -> float:
        self._start.wait()
        self._finish.wait()
        t = np.frombuffer(self._times, np.float64)
        return float(t[1::2].max() - t[0::2].min())

    def close(self) -> None:
        self._times[0::2] = [-1.0] * self.n
        self._start.wait()
        for p in self._procs:
            p.join(timeout=10)
