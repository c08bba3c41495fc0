"""Embree on several cores: worker processes plus the calling process share the rays of one call.

embreex holds the GIL for the whole `scene.run`, so threads cannot overlap; processes can. Each worker
builds its own `EmbreeScene` once from a shared-memory copy of the mesh. Per call the parent writes the
rays into one shared-memory block, every process (the parent too) pulls fixed-size chunks off a shared
counter until none are left — dynamic scheduling, because rays that miss are far cheaper than rays that
hit — and writes finished hits straight into the same block. Results are bit-identical to `embree`:
the same `cast_into` on the same scene data, ray by ray.

`render_views` does the same for whole eye views (see `views.py`): per call the parent writes only the
poses (B, 12) into a shared block; every process pulls chunks of bodies, makes their rays, casts,
shades and reduces them, and writes finished rows of y, distance and mu into the same block. The eye's
rays and the shading tables go to each worker once per renderer (`EyeRays`, pickled).

Workers start on the first large cast and stop on `close()`, on context-manager exit, when the caster is
garbage-collected, and at interpreter exit (`weakref.finalize`); a worker that dies or hangs raises a
`RuntimeError`/`TimeoutError` naming it instead of blocking, and the pool restarts on the next cast.
"""

from __future__ import annotations

import contextlib
import math
import multiprocessing as mp
import os
import time
import traceback
import weakref
from multiprocessing import connection, shared_memory

import numpy as np
import torch

from .embree_backend import EmbreeRayCaster, build_scene, cast_into
from .raycast import Hits, RayCaster, RayCasterBase, register_raycaster
from .views import EyeRays, Scratch, ViewArrays, render_bodies

__all__ = ["ParallelEmbreeRayCaster"]

# ray buffer layout per ray, int64 first so every field stays aligned whatever the capacity
_RAY_FIELDS = (
    ("face", np.int64, ()),
    ("origins", np.float32, (3,)),
    ("directions", np.float32, (3,)),
    ("t", np.float32, ()),
    ("bary", np.float32, (2,)),
)
_RAY_BYTES = sum(np.dtype(dt).itemsize * math.prod(tail) for _, dt, tail in _RAY_FIELDS)


def _ray_views(buf: memoryview, capacity: int) -> dict[str, np.ndarray]:
    """Named numpy views (capacity, ...) of one shared ray block."""
    views, offset = {}, 0
    for name, dtype, tail in _RAY_FIELDS:
        views[name] = np.ndarray((capacity, *tail), dtype, buffer=buf, offset=offset)
        offset += views[name].nbytes
    return views


def _view_arrays(buf: memoryview, bodies: int, n: int) -> tuple[np.ndarray, ViewArrays]:
    """(B, 12) float32 poses and the ViewArrays (B, n) of one shared view block."""
    poses = np.ndarray((bodies, 12), np.float32, buffer=buf)
    views = [
        np.ndarray((bodies, n), np.float32, buffer=buf, offset=poses.nbytes + 4 * bodies * n * i)
        for i in range(3)
    ]
    return poses, ViewArrays(*views)


def _view_bytes(bodies: int, n: int) -> int:
    return 4 * bodies * (12 + 3 * n)


def _mesh_views(buf: memoryview, n_vertices: int, n_faces: int) -> tuple[np.ndarray, np.ndarray]:
    """(V, 3) float32 vertices and (F, 3) int32 faces viewed in one shared mesh block."""
    vertices = np.ndarray((n_vertices, 3), np.float32, buffer=buf)
    faces = np.ndarray((n_faces, 3), np.int32, buffer=buf, offset=vertices.nbytes)
    return vertices, faces


def _fill_mesh(buf: memoryview, vertices: np.ndarray, faces: np.ndarray) -> None:
    """Copy the mesh into a shared block; the views die with this frame, so the block can close."""
    v, f = _mesh_views(buf, len(vertices), len(faces))
    v[:], f[:] = vertices, faces


def _next_chunk(counter) -> int:
    with counter.get_lock():
        k = counter.value
        counter.value = k + 1
    return k


def _run_chunks(scene, views: dict[str, np.ndarray], n_rays: int, chunk: int, counter) -> int:
    """Cast chunks [k·chunk, (k+1)·chunk) of the shared block until the counter passes the end."""
    done = 0
    while True:
        k = _next_chunk(counter)
        lo, hi = k * chunk, min((k + 1) * chunk, n_rays)
        if lo >= n_rays:
            return done
        cast_into(
            scene,
            views["origins"][lo:hi],
            views["directions"][lo:hi],
            views["t"][lo:hi],
            views["face"][lo:hi],
            views["bary"][lo:hi],
        )
        done += hi - lo


def _body_bounds(bodies: int, chunk: int, processes: int) -> tuple[int, ...]:
    """Chunk boundaries 0 = c0 < c1 < ... = bodies: ``chunk`` bodies each, tapering near the end
    (guided scheduling: about remaining / (2 · processes), at least 2) so that the processes run out
    of work within a small chunk of each other instead of one waiting for a whole large one."""
    bounds, lo = [0], 0
    while lo < bodies:
        size = min(chunk, max(2, math.ceil((bodies - lo) / (2 * processes))))
        lo = min(bodies, lo + size)
        bounds.append(lo)
    return tuple(bounds)


def _render_chunks(
    scene,
    eye: EyeRays,
    poses: np.ndarray,
    out: ViewArrays,
    bounds: tuple[int, ...],
    counter,
    nearness: bool,
    scratch: Scratch,
) -> int:
    """Render chunks [bounds[k], bounds[k + 1]) of the shared view block until the counter passes the end."""
    done, last = 0, len(bounds) - 1
    while True:
        k = _next_chunk(counter)
        if k >= last:
            return done
        lo, hi = bounds[k], bounds[k + 1]
        render_bodies(scene, eye, poses, lo, hi, out, nearness, scratch)
        done += hi - lo


def _attach(blocks: dict, role: str, name: str) -> memoryview:
    """The worker's mapping of the parent's current block for ``role`` (re-attached when it grew)."""
    block = blocks.get(role)
    if block is None or block.name != name:
        if block is not None:
            block.close()
        block = blocks[role] = shared_memory.SharedMemory(name=name)
    return block.buf


def _serve(scene, msg, blocks: dict, eye: EyeRays | None, counter, scratch: Scratch) -> int:
    """One ("cast", block, capacity, n, chunk) or ("render", block, bodies, bounds, nearness) message;
    the views die with this frame, so a grown block can be closed on the next message."""
    kind, name, *args = msg
    buf = _attach(blocks, kind, name)
    if kind == "cast":
        capacity, n_rays, chunk = args
        return _run_chunks(scene, _ray_views(buf, capacity), n_rays, chunk, counter)
    bodies, bounds, nearness = args
    poses, out = _view_arrays(buf, bodies, eye.n)
    return _render_chunks(scene, eye, poses, out, bounds, counter, nearness, scratch)


def _worker_main(conn, mesh_name: str, n_vertices: int, n_faces: int, counter, robust: bool) -> None:
    """Worker process: build the scene once, then serve "eye", "cast" and "render" messages."""
    parent = os.getppid()
    blocks, eye, scratch = {}, None, Scratch()
    try:
        mesh = shared_memory.SharedMemory(name=mesh_name)
        scene = build_scene(*_mesh_views(mesh.buf, n_vertices, n_faces), robust=robust)
        mesh.close()  # embreex copied the geometry into Embree's own buffers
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
            if msg[0] == "eye":  # the eye's rays and shading tables, sent once per renderer
                eye = msg[1]
                conn.send(("ready", os.getpid()))
                continue
            conn.send(("done", _serve(scene, msg, blocks, eye, counter, scratch)))
    except (EOFError, BrokenPipeError, KeyboardInterrupt):
        return
    except BaseException:
        with contextlib.suppress(OSError):
            conn.send(("error", traceback.format_exc()))
    finally:
        for block in blocks.values():
            with contextlib.suppress(BufferError):  # a traceback may still pin a view; we exit anyway
                block.close()


class _Pool:
    """The worker processes, their pipes and the shared ray block; knows nothing of the caster."""

    def __init__(
        self,
        vertices: np.ndarray,
        faces: np.ndarray,
        n_workers: int,
        start_method: str,
        timeout: float,
        robust: bool,
    ):
        ctx = mp.get_context(start_method)
        self.timeout = timeout
        self.counter = ctx.Value("q", 0)
        self.procs, self.conns = [], []
        self.blocks: dict[str, shared_memory.SharedMemory] = {}  # "cast" rays, "render" poses + views
        self.views, self.capacity = None, 0  # the parent's views of the ray block
        mesh = shared_memory.SharedMemory(create=True, size=max(1, vertices.nbytes + faces.nbytes))
        try:
            _fill_mesh(mesh.buf, vertices, faces)
            for _ in range(n_workers):
                here, there = ctx.Pipe()
                p = ctx.Process(
                    target=_worker_main,
                    daemon=True,
                    name="hebbvision-embree-worker",
                    args=(there, mesh.name, len(vertices), len(faces), self.counter, robust),
                )
                p.start()
                there.close()
                self.procs.append(p)
                self.conns.append(here)
            self._wait_all("ready")
        except BaseException:
            self.close()
            raise
        finally:
            # every worker has its scene (or failed): the mesh block is no longer needed by anyone
            mesh.close()
            mesh.unlink()

    def _block(self, role: str, nbytes: int) -> shared_memory.SharedMemory:
        """The shared block for `role`, at least `nbytes`, grown by doubling."""
        block = self.blocks.get(role)
        if block is None or block.size < nbytes:
            size = max(nbytes, 2 * block.size if block is not None else 1)
            self._free_block(role)
            block = self.blocks[role] = shared_memory.SharedMemory(create=True, size=size)
        return block

    def ray_views(self, n_rays: int) -> dict[str, np.ndarray]:
        """Views of a shared ray block holding at least `n_rays`."""
        if n_rays > self.capacity:
            self.views = None
            block = self._block("cast", n_rays * _RAY_BYTES)
            self.capacity = block.size // _RAY_BYTES
            self.views = _ray_views(block.buf, self.capacity)
        return self.views

    def view_arrays(self, bodies: int, n: int) -> tuple[np.ndarray, ViewArrays]:
        """(B, 12) poses and ViewArrays (B, n) in the shared view block; drop them before close()."""
        return _view_arrays(self._block("render", _view_bytes(bodies, n)).buf, bodies, n)

    def start_cast(self, n_rays: int, chunk: int) -> None:
        """Reset the chunk counter and wake every worker on the current ray block."""
        self.counter.value = 0
        self._send_all(("cast", self.blocks["cast"].name, self.capacity, n_rays, chunk))

    def start_render(self, bodies: int, bounds: tuple[int, ...], nearness: bool) -> None:
        """Reset the chunk counter and wake every worker on the view block's poses."""
        self.counter.value = 0
        self._send_all(("render", self.blocks["render"].name, bodies, bounds, nearness))

    def set_eye(self, eye: EyeRays) -> None:
        """Give every worker the eye's rays and shading tables (pickled once); wait until all have them."""
        self._send_all(("eye", eye))
        self._wait_all("ready")

    def _send_all(self, msg) -> None:
        for i, conn in enumerate(self.conns):
            try:
                conn.send(msg)
            except OSError as e:  # the pipe breaks when the worker has died since the last cast
                raise self._died(i) from e

    def _wait_all(self, expected: str) -> None:
        """Block until every worker answers `expected`; raise on a worker error, death or the timeout."""
        pending = dict(enumerate(self.conns))
        deadline = time.monotonic() + self.timeout
        while pending:
            sentinels = {self.procs[i].sentinel: i for i in pending}
            left = max(0.0, deadline - time.monotonic())
            ready = connection.wait([*pending.values(), *sentinels], timeout=left)
            if not ready:
                raise TimeoutError(
                    f"embree-mp: workers {sorted(pending)} gave no {expected!r} within {self.timeout:.0f} s"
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
                        raise RuntimeError(f"embree-mp: worker {i} failed:\n{payload}")
                    pending.pop(i)

    def _died(self, i: int) -> RuntimeError:
        p = self.procs[i]
        p.join(timeout=1.0)
        return RuntimeError(f"embree-mp: worker {i} (pid {p.pid}) died, exit code {p.exitcode}")

    def finish(self) -> None:
        """Wait for every worker to run out of chunks."""
        self._wait_all("done")

    def _free_block(self, role: str) -> None:
        if role == "cast":
            self.views, self.capacity = None, 0  # numpy views pin the mapping; drop them before closing it
        block = self.blocks.pop(role, None)
        if block is not None:
            block.unlink()  # first: a view still alive somewhere must not leak the segment
            with contextlib.suppress(BufferError):
                block.close()

    def close(self) -> None:
        """Stop the workers (politely, then by force), reap them, free shared memory. Idempotent."""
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
        for role in list(self.blocks):
            self._free_block(role)


class ParallelEmbreeRayCaster(RayCasterBase):
    """(R, 3) rays → `Hits`, Embree on `num_workers` worker processes plus the calling one.

    Not thread-safe: one cast at a time per caster. Casts below `min_parallel_rays` stay in-process,
    where the round trip to the workers would cost more than it saves.
    """

    def __init__(
        self,
        vertices: np.ndarray,
        faces: np.ndarray,
        *,
        num_workers: int | None = None,
        start_method: str = "fork",
        timeout: float = 120.0,
        chunk_rays: int = 8192,
        min_parallel_rays: int = 32768,
        robust: bool = False,
    ):
        if num_workers is None:
            num_workers = max(0, len(os.sched_getaffinity(0)) - 1)
        self.num_workers, self.start_method, self.timeout = num_workers, start_method, timeout
        self.chunk_rays, self.min_parallel_rays, self.robust = chunk_rays, min_parallel_rays, robust
        self._vertices, self._faces = vertices, faces
        self._local = EmbreeRayCaster(vertices, faces, robust=robust)  # the parent's own share
        self._pool: _Pool | None = None
        self._finalizer: weakref.finalize | None = None
        self._eye: EyeRays | None = None  # the eye rays and shading tables the workers hold
        self._scratch = Scratch()  # the parent's ray arrays for its chunks of bodies

    def _ensure_pool(self) -> _Pool:
        if self._pool is None:
            self._pool = _Pool(
                self._vertices, self._faces, self.num_workers, self.start_method, self.timeout, self.robust
            )
            # runs pool.close on close(), on garbage collection and at interpreter exit, whichever first
            self._finalizer = weakref.finalize(self, self._pool.close)
        return self._pool

    def _cast_flat(self, origins: torch.Tensor, directions: torch.Tensor) -> Hits:
        n, dev = len(origins), origins.device
        if self.num_workers == 0 or n < self.min_parallel_rays:
            return self._local.cast(origins, directions)
        pool = self._ensure_pool()
        views = pool.ray_views(n)
        # numpy copies, not torch ones: torch's OpenMP threads keep spinning after a parallel copy and
        # take the core the worker is about to need (measured: mp fell to 0.5× one core)
        views["origins"][:n] = origins.detach().cpu().numpy()
        views["directions"][:n] = directions.detach().cpu().numpy()
        try:
            pool.start_cast(n, self.chunk_rays)
            _run_chunks(self._local.scene, views, n, self.chunk_rays, pool.counter)
            pool.finish()
        except BaseException:
            views = None  # the views pin the block, which close() frees
            self.close()  # a half-finished cast leaves workers in an unknown state: start afresh next time
            raise
        # copies, because the shared block is overwritten by the next cast
        t, face, bary = (torch.from_numpy(views[k][:n].copy()) for k in ("t", "face", "bary"))
        return Hits(t.to(dev), face.to(dev), bary.to(dev))

    def render_views(self, eye: EyeRays, poses: np.ndarray, nearness: bool = True) -> ViewArrays:
        """(B, 12) float32 poses (``views.pose_rows``) -> ViewArrays (B, n) of ``eye``: every process
        renders whole chunks of bodies (rays, cast, shading, K-reduction), the parent one of them."""
        bodies = len(poses)
        if self.num_workers == 0 or bodies * eye.n * eye.subrays < self.min_parallel_rays:
            return self._local.render_views(eye, poses, nearness)
        pool = self._ensure_pool()
        if self._eye is not eye:
            pool.set_eye(eye)
            self._eye = eye
        shared, out = pool.view_arrays(bodies, eye.n)
        shared[:] = poses
        processes = self.num_workers + 1
        bounds = _body_bounds(bodies, eye.chunk_bodies(bodies, processes), processes)
        try:
            pool.start_render(bodies, bounds, nearness)
            _render_chunks(self._local.scene, eye, shared, out, bounds, pool.counter, nearness, self._scratch)
            pool.finish()
            # copies, because the shared block is overwritten by the next render
            return ViewArrays(out.y.copy(), out.distance.copy(), out.mu.copy())
        except BaseException:
            shared = out = None  # the views pin the block, which close() frees
            self.close()  # a half-finished render leaves workers in an unknown state: start afresh next time
            raise

    def close(self) -> None:
        """Stop the worker processes and free shared memory; the next cast starts them again."""
        self._eye = None
        if self._finalizer is not None:
            self._finalizer()
        self._pool, self._finalizer = None, None


@register_raycaster("embree-mp", requires="embreex")
def _make_embree_mp(vertices: np.ndarray, faces: np.ndarray, **options) -> RayCaster:
    return ParallelEmbreeRayCaster(vertices, faces, **options)
