"""Worker processes that share each call's work through shared memory, with one job protocol.

Why processes: embreex holds the GIL for the whole `scene.run`, so threads cannot overlap; processes
can. A `WorkerPool` starts `n_workers` processes; each builds its state once, ``setup(**arrays,
**options)`` -> dict, from arrays the parent copied into shared memory (an Embree scene from the mesh).
Then every call is one job ``(fn, role, args)``: each worker, and the calling process with its own
state, runs ``fn(state, buf, counter, *args)``, where ``buf`` is the parent's shared block of that
``role`` (grown on demand, re-attached by the workers when it grew) and ``counter`` a shared counter,
reset per job, off which they pull work items (``next_chunk``) until none are left: dynamic
scheduling, because rays that miss are far cheaper than rays that hit. ``fn`` is pickled by name, so
it must be a module-level function. ``put(key, value)`` stores a value in every worker's state (a job
like any other). The pool knows nothing of rays or views: the casters and renderers bring the jobs.

Workers stop on `close()` (the owner's `weakref.finalize` also runs it on garbage collection and at
interpreter exit). A worker that dies, hangs or raises makes the job raise a `RuntimeError` /
`TimeoutError` naming it instead of blocking; any failed job closes the pool (its workers are in an
unknown state), and the owner starts a new one on its next call.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import signal
import time
import traceback
from collections.abc import Callable
from multiprocessing import connection, shared_memory

import numpy as np
import torch
from threadpoolctl import threadpool_limits

__all__ = ["STARTUP_TIMEOUT", "WorkerPool", "WorkersNotReady", "next_chunk", "one_core"]


@contextlib.contextmanager
def one_core():
    """This process's torch and BLAS thread pools on one thread while the workers cast.

    Why: the pool has a worker per core but one, so this process's fair share while they cast is one
    core; a second torch or OpenBLAS thread takes a worker's core, and the threads of a parallel kernel
    wait for each other at every barrier, so both sides slow down (benchmarks/README.md).
    """
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        with threadpool_limits(limits=1, user_api="blas"):
            yield
    finally:
        torch.set_num_threads(threads)


def next_chunk(counter) -> int:
    """The next work item's index off a job's shared counter (0, 1, 2, ... across all processes)."""
    with counter.get_lock():
        k = counter.value
        counter.value = k + 1
    return k


def _array_layout(arrays: dict[str, np.ndarray]) -> tuple[list, int]:
    """[(name, dtype, shape, offset)] of `arrays` packed into one block (8-byte aligned), total bytes."""
    layout, offset = [], 0
    for name, a in arrays.items():
        layout.append((name, a.dtype.str, a.shape, offset))
        offset += -(-a.nbytes // 8) * 8
    return layout, max(1, offset)


def _array_views(buf: memoryview, layout: list) -> dict[str, np.ndarray]:
    return {name: np.ndarray(shape, dtype, buffer=buf, offset=off) for name, dtype, shape, off in layout}


def _attach(blocks: dict, role: str, name: str) -> memoryview:
    """The worker's mapping of the parent's current block for ``role`` (re-attached when it grew)."""
    block = blocks.get(role)
    if block is None or block.name != name:
        if block is not None:
            block.close()
        block = blocks[role] = shared_memory.SharedMemory(name=name)
    return block.buf


def _put(state: dict, buf, counter, key: str, value) -> None:
    state[key] = value


def _worker_main(conn, setup: Callable, arrays_name: str, layout: list, options: dict, counter) -> None:
    """Worker process: build the state once, then serve jobs until told to stop (None) or orphaned."""
    # a scheduler's stop (SIGTERM to every process of the job, SLURM's SIGUSR1) is the parent's to act
    # on: it finishes its checkpoint, then closes the pool; a worker that died at once would fail it first
    for stop in (signal.SIGTERM, signal.SIGUSR1):
        signal.signal(stop, signal.SIG_IGN)
    parent = os.getppid()
    blocks: dict[str, shared_memory.SharedMemory] = {}
    try:
        arrays = shared_memory.SharedMemory(name=arrays_name)
        state = setup(**_array_views(arrays.buf, layout), **options)
        with contextlib.suppress(BufferError):  # a setup that kept views keeps the mapping
            arrays.close()
        conn.send(("ready", os.getpid()))
        while True:
            # poll with a timeout so an orphan (parent killed) notices and exits instead of lingering
            if not conn.poll(1.0):
                if os.getppid() != parent:
                    return
                continue
            msg = conn.recv()
            if msg is None:
                return
            fn, role, name, args = msg
            # the views a job makes die with its frame, so a grown block can be closed on the next job
            buf = None if role is None else _attach(blocks, role, name)
            conn.send(("done", fn(state, buf, counter, *args)))
            buf = None
    except (EOFError, BrokenPipeError, KeyboardInterrupt):
        return
    except BaseException:
        with contextlib.suppress(OSError):
            conn.send(("error", traceback.format_exc()))
    finally:
        for block in blocks.values():
            with contextlib.suppress(BufferError):  # a traceback may still pin a view; we exit anyway
                block.close()


STARTUP_TIMEOUT = 60.0
"""Seconds a new worker has to report ready before it is replaced (once); a fork then a scene build takes
milliseconds, a spawn a few seconds of imports."""


class WorkersNotReady(TimeoutError):
    """Workers that gave no answer within the timeout: ``workers``, their indices."""

    def __init__(self, message: str, workers: list[int]):
        super().__init__(message)
        self.workers = workers


class WorkerPool:
    """``n_workers`` processes, their pipes, a shared chunk counter and the shared blocks by role."""

    def __init__(
        self,
        setup: Callable[..., dict],
        arrays: dict[str, np.ndarray],
        n_workers: int,
        *,
        options: dict | None = None,
        start_method: str = "fork",
        timeout: float = 120.0,
        name: str = "hebbvision-worker",
    ):
        ctx = mp.get_context(start_method)
        self.timeout, self.label = timeout, name
        self.counter = ctx.Value("q", 0)
        self.procs, self.conns = [], []
        self._blocks: dict[str, shared_memory.SharedMemory] = {}
        layout, nbytes = _array_layout(arrays)
        block = shared_memory.SharedMemory(create=True, size=nbytes)
        try:
            for (key, *_), view in zip(layout, _array_views(block.buf, layout).values()):
                view[...] = arrays[key]
            view = None  # the views must die before the block can close
            args = (setup, block.name, layout, options or {}, self.counter)
            self.procs, self.conns = [None] * n_workers, [None] * n_workers
            for i in range(n_workers):
                self._start(i, ctx, name, args)
            try:
                self._wait_all("ready", timeout=min(self.timeout, STARTUP_TIMEOUT))
            except WorkersNotReady as late:
                # a worker that never starts (seen once, forked under heavy load in CI) is replaced, once
                for i in late.workers:
                    self._start(i, ctx, name, args)
                self._wait_all("ready", workers=late.workers)
        except BaseException:
            self.close()
            raise
        finally:
            # every worker has its state (or failed): nobody needs the block by name any more
            with contextlib.suppress(BufferError):
                block.close()
            block.unlink()

    def _start(self, i: int, ctx, name: str, args: tuple) -> None:
        """Start worker ``i`` (killing the one there, if any)."""
        if self.procs[i] is not None:
            self.procs[i].kill()
            self.procs[i].join(timeout=2.0)
            self.conns[i].close()
        here, there = ctx.Pipe()
        p = ctx.Process(target=_worker_main, daemon=True, name=name, args=(there, *args))
        p.start()
        there.close()
        self.procs[i], self.conns[i] = p, here

    @property
    def closed(self) -> bool:
        return not self.procs

    def block(self, role: str, nbytes: int) -> memoryview:
        """The shared block for ``role``, at least ``nbytes``, grown by doubling. Views of an older
        block must be dropped before this call grows it (they pin its mapping)."""
        block = self._blocks.get(role)
        if block is None or block.size < nbytes:
            size = max(nbytes, 2 * block.size if block is not None else 1)
            self._free_block(role)
            block = self._blocks[role] = shared_memory.SharedMemory(create=True, size=size)
        return block.buf

    def run(
        self,
        fn: Callable,
        role: str | None,
        *args,
        local: dict | None = None,
        alongside: Callable[[], object] | None = None,
    ) -> list:
        """Job ``fn(state, buf, counter, *args)`` in every worker and, with state ``local``, here too;
        returns the results, this process's first (None without ``local``). ``alongside()``: other work
        this process does first, while the workers have started (it then takes what work items are left).
        Closes the pool on failure."""
        self.counter.value = 0
        block = None if role is None else self._blocks[role]
        name, buf = (None, None) if block is None else (block.name, block.buf)
        try:
            self._send_all((fn, role, name, args))
            if alongside is not None:
                with one_core():
                    alongside()
            mine = None if local is None else fn(local, buf, self.counter, *args)
            return [mine, *self._wait_all("done")]
        except BaseException:
            self.close()
            raise

    def put(self, key: str, value) -> None:
        """``state[key] = value`` in every worker (``value`` pickled once per worker)."""
        self.run(_put, None, key, value)

    def _send_all(self, msg) -> None:
        for i, conn in enumerate(self.conns):
            try:
                conn.send(msg)
            except OSError as e:  # the pipe breaks when the worker has died since the last job
                raise self._died(i) from e

    def _wait_all(self, expected: str, timeout: float | None = None, workers: list | None = None) -> list:
        """Every worker's (or those of ``workers``) answer ``expected``; raise on a worker error, death or
        the timeout (default: the pool's)."""
        ids = range(len(self.conns)) if workers is None else workers
        pending, results = {i: self.conns[i] for i in ids}, [None] * len(self.conns)
        timeout = self.timeout if timeout is None else timeout
        deadline = time.monotonic() + timeout
        while pending:
            sentinels = {self.procs[i].sentinel: i for i in pending}
            left = max(0.0, deadline - time.monotonic())
            ready = connection.wait([*pending.values(), *sentinels], timeout=left)
            if not ready:
                raise WorkersNotReady(
                    f"{self.label}: workers {sorted(pending)} gave no {expected!r} within {timeout:.0f} s",
                    sorted(pending),
                )
            for obj in ready:
                i = sentinels.get(obj)
                if i is not None and i in pending and not pending[i].poll():
                    raise self._died(i)
                if i is None:
                    i = self.conns.index(obj)
                    try:
                        kind, payload = obj.recv()
                    except EOFError as e:  # the worker closed its end by dying
                        raise self._died(i) from e
                    if kind == "error":
                        raise RuntimeError(f"{self.label}: worker {i} failed:\n{payload}")
                    results[i] = payload
                    pending.pop(i)
        return results

    def _died(self, i: int) -> RuntimeError:
        p = self.procs[i]
        p.join(timeout=1.0)
        return RuntimeError(f"{self.label}: worker {i} (pid {p.pid}) died, exit code {p.exitcode}")

    def _free_block(self, role: str) -> None:
        block = self._blocks.pop(role, None)
        if block is not None:
            block.unlink()  # first: a view still alive somewhere must not leak the segment
            with contextlib.suppress(BufferError):
                block.close()

    def close(self) -> None:
        """Stop the workers (politely, then by force), reap them, free shared memory. Idempotent."""
        self.procs = [p for p in self.procs if p is not None]  # a start-up that failed half-way
        self.conns = [c for c in self.conns if c is not None]
        for conn in self.conns:
            with contextlib.suppress(OSError, ValueError):
                conn.send(None)
        for p in self.procs:
            p.join(timeout=2.0)
            if p.is_alive():
                p.kill()
                p.join(timeout=2.0)
        for conn in self.conns:
            conn.close()
        self.procs, self.conns = [], []
        for role in list(self._blocks):
            self._free_block(role)
