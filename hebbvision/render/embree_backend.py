"""Intel Embree: the CPU ray casters, `embree` (one core) and `embree-mp` (all cores).

Each process casts through a ``NativeScene`` (Embree's C API on the library embreex ships,
``embree_native``) where one loads, else through `embreex`, which takes float32 (R, 3) numpy rays and
returns, with `output=1`, per-ray `primID` (−1 on a miss), `tfar` (1e37 on a miss) and Embree's (u, v):
the same hits either way. `cast_into` writes them as t (+inf miss), face (−1), bary (0), whichever the
scene, so the casters agree bit for bit.

`embree-mp` runs a `pool.WorkerPool` of processes, each with its own scenes (its ``scene_state``),
inherited from the parent through fork or built once from a shared-memory copy of the mesh. Per cast the
parent writes the rays into one shared block, every process (the parent too) pulls fixed-size chunks off
the job's counter until none are left and writes finished hits straight into the same block: the same
`cast_into` on the same scene data, ray by ray. The pool is also what the fused renderer (``fused.py``)
runs its view jobs on.
"""

from __future__ import annotations

import math
import os
import weakref

import numpy as np
import torch

from .embree_native import FAR, EmbreeNotFound, NativeScene, cast_rays, rayhit_buffer
from .pool import WorkerPool, next_chunk
from .raycast import Hits, RayCaster, RayCasterBase, register_raycaster

__all__ = [
    "EmbreeRayCaster",
    "ParallelEmbreeRayCaster",
    "build_scene",
    "cast_into",
    "embreex_scene",
    "hits_from_numpy",
    "state_scene",
    "write_hits",
]

_INF_BITS = np.array(np.inf, np.float32).view(np.int32)


def build_scene(vertices: np.ndarray, faces: np.ndarray, *, robust: bool = False):
    """Committed `EmbreeScene` over `vertices` (V, 3) float32 and `faces` (F, 3) int32."""
    # imported here: the registry treats embreex as optional (requires="embreex"), so this module, which
    # every make_raycaster call imports, must import without it
    from embreex import rtcore_scene
    from embreex.mesh_construction import TriangleMesh

    scene = rtcore_scene.EmbreeScene(robust=robust)
    TriangleMesh(
        scene=scene,
        vertices=np.ascontiguousarray(vertices, dtype=np.float32),
        indices=np.ascontiguousarray(faces, dtype=np.int32),
    )
    # embreex commits (builds the BVH) lazily on the first run; do it now so timing and forking see a
    # finished scene, and a degenerate mesh fails here rather than in the first frame
    scene.run(np.zeros((1, 3), np.float32), np.ones((1, 3), np.float32))
    return scene


def write_hits(result: dict, t_out: np.ndarray, face_out: np.ndarray, bary_out: np.ndarray) -> None:
    """Embree's `run(..., output=1)` dict for r rays → t (r,) f32, face (r,) i64, bary (r, 2) f32, in place.

    Misses get t = +inf, face = −1, bary = 0: embreex leaves `tfar` at its 1e37 sentinel and u, v
    unspecified there. The clean-up is done on the float bits with a 0 / all-ones mask because masked
    writes (`t[miss] = inf`) on scattered misses cost ~10 % of the Embree time itself; this costs ~4 %.
    """
    prim = result["primID"]
    keep = (prim >= 0).astype(np.int32)
    np.negative(keep, out=keep)  # hit → −1 (all bits set), miss → 0
    np.copyto(face_out, prim, casting="unsafe")
    t_bits = t_out.view(np.int32)
    np.bitwise_and(result["tfar"].view(np.int32), keep, out=t_bits)
    np.bitwise_or(t_bits, np.bitwise_and(~keep, _INF_BITS), out=t_bits)
    np.stack([result["u"], result["v"]], axis=1, out=bary_out)
    bary_bits = bary_out.view(np.int32)
    np.bitwise_and(bary_bits, keep[:, None], out=bary_bits)


def cast_into(
    scene,
    origins: np.ndarray,
    directions: np.ndarray,
    t_out: np.ndarray,
    face_out: np.ndarray,
    bary_out: np.ndarray,
    max_distance: float | None = None,
) -> None:
    """(r, 3), (r, 3) float32 C-contiguous rays through `scene` (a ``NativeScene``, or embreex's
    ``EmbreeScene``: the same hits) → the (r,) output slices, in place. ``max_distance``: Embree stops
    looking beyond it (a short ray costs a fraction of a long one) and farther hits are misses."""
    far = FAR if max_distance is None else np.float32(max_distance)
    if isinstance(scene, NativeScene):
        fn, handle = scene.intersect1, scene.handle
        cast_rays(fn, handle, rayhit_buffer(), origins, directions, t_out, face_out, bary_out, far)
    else:
        write_hits(scene.run(origins, directions, dists=float(far), output=1), t_out, face_out, bary_out)


def hits_from_numpy(t: np.ndarray, face: np.ndarray, bary: np.ndarray, device: torch.device) -> Hits:
    """t (R,) f32, face (R,) i64, bary (R, 2) f32 numpy → `Hits` on `device`, sharing memory on the CPU."""
    return Hits(
        torch.from_numpy(t).to(device), torch.from_numpy(face).to(device), torch.from_numpy(bary).to(device)
    )


def scene_state(
    vertices: np.ndarray,
    faces: np.ndarray,
    robust: bool = False,
    inherited=None,
    inherited_native=None,
) -> dict:
    """A pool worker's state (``WorkerPool`` setup): ``{"native": a NativeScene or None, "scene": an
    embreex EmbreeScene or None, "mesh"}``, the parent's own ``inherited_native`` / ``inherited`` through
    fork if given (their BVH pages stay shared copy-on-write: casting only reads them), else a
    NativeScene built here from the mesh; the embreex scene only where no NativeScene loads, and then
    on first use (``state_scene``)."""
    native = inherited_native
    if native is None:
        native = native_scene_or_none(vertices, faces, robust)
    return {"native": native, "scene": inherited, "mesh": (vertices, faces, robust)}


def _load_scene(state: dict, buf, counter, vertices: np.ndarray, faces: np.ndarray, robust: bool) -> None:
    """Pool job: replace the worker's state by a ``scene_state`` of another mesh (a world switch)."""
    state.clear()
    state.update(scene_state(vertices, faces, robust))


def state_scene(state: dict):
    """The scene a pool job (or a caster's own share) casts through: the ``scene_state``'s
    ``NativeScene``, else its embreex scene (``embreex_scene``)."""
    return state["native"] if state.get("native") is not None else embreex_scene(state)


def embreex_scene(state: dict):
    """The ``scene_state``'s embreex ``EmbreeScene``, built from its mesh on first use."""
    if state.get("scene") is None:
        vertices, faces, robust = state["mesh"]
        state["scene"] = build_scene(vertices, faces, robust=robust)
    return state["scene"]


def native_scene_or_none(vertices: np.ndarray, faces: np.ndarray, robust: bool = False) -> NativeScene | None:
    """A ``NativeScene`` of the mesh, or None where no Embree 4 library loads through ctypes (the casters
    then cast through embreex: the same hits, ~5 % slower)."""
    try:
        return NativeScene(vertices, faces, robust=robust)
    except EmbreeNotFound:
        return None


class EmbreeRayCaster(RayCasterBase):
    """(R, 3) rays → `Hits` on one CPU core; CUDA rays round-trip through host memory.

    Casts through a ``NativeScene`` (Embree's C API, ``embree_native``) where one loads, else through
    embreex, whose scene (``scene``) is then built; either way the same hits. Rays go to Embree
    `chunk_rays` at a time: embreex allocates its own output arrays on every call, and at cache-sized
    chunks those (and the clean-up's temporaries) are recycled memory, not fresh pages; one 2.5M-ray call
    spends ~15 % over raw `scene.run` on page faults and memory traffic, chunks ~2 %.
    """

    def __init__(
        self, vertices: np.ndarray, faces: np.ndarray, *, robust: bool = False, chunk_rays: int = 32768
    ):
        self.chunk_rays = chunk_rays
        # one scene per process normally: the native one; embreex's is built only where that is missing
        # or a caller asks for it (``scene``)
        self.state = scene_state(vertices, faces, robust)
        """This process's ``scene_state``, the same as a pool worker's."""
        state_scene(self.state)  # commits now, so a degenerate mesh fails here, not in the first frame

    @property
    def scene(self):
        """The committed `embreex.rtcore_scene.EmbreeScene` of the mesh (built on first use), for callers
        that cast numpy rays through embreex directly."""
        return embreex_scene(self.state)

    def native_scene(self) -> NativeScene | None:
        """The mesh as a ``NativeScene``, or None where no Embree 4 library loads."""
        return self.state["native"]

    casts_max_distance = True

    def _cast_flat(self, origins: torch.Tensor, directions: torch.Tensor, max_distance=None) -> Hits:
        # .numpy() of a contiguous float32 CPU tensor is a view, so the only copies are Embree's own
        o = origins.detach().cpu().numpy()
        d = directions.detach().cpu().numpy()
        n = len(o)
        t, face, bary = np.empty(n, np.float32), np.empty(n, np.int64), np.empty((n, 2), np.float32)
        for lo in range(0, n, self.chunk_rays):
            s = slice(lo, lo + self.chunk_rays)
            cast_into(state_scene(self.state), o[s], d[s], t[s], face[s], bary[s], max_distance)
        return hits_from_numpy(t, face, bary, origins.device)

    def pool_for(self, n_rays: int) -> None:
        """The worker pool that shares a call of ``n_rays``: none, this caster is one process."""
        return None


@register_raycaster("embree", requires="embreex")
def _make_embree(vertices: np.ndarray, faces: np.ndarray, **options) -> RayCaster:
    return EmbreeRayCaster(vertices, faces, **options)


# --- embree-mp ------------------------------------------------------------------------------------------

# ray block layout per ray, int64 first so every field stays aligned whatever the capacity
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


def _cast_job(
    state: dict, buf: memoryview, counter, capacity: int, n_rays: int, chunk: int, max_distance=None
) -> int:
    """Pool job: cast chunks [k·chunk, (k+1)·chunk) of the shared ray block until the counter passes
    the end; returns the rays this process cast."""
    views, scene, done = _ray_views(buf, capacity), state_scene(state), 0
    while True:
        k = next_chunk(counter)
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
            max_distance,
        )
        done += hi - lo


class ParallelEmbreeRayCaster(RayCasterBase):
    """(R, 3) rays → `Hits`, Embree on `num_workers` worker processes plus the calling one.

    Not thread-safe: one cast at a time per caster. Casts below `min_parallel_rays` stay in-process,
    where the round trip to the workers would cost more than it saves. ``share_scene`` (fork only):
    the workers cast through the parent's scene, inherited copy-on-write, so every process reads one
    physical copy of the BVH (less cache and memory traffic on shared-cache cores); else each builds
    its own from a shared-memory copy of the mesh (always with spawn: a scene does not pickle).
    Workers start on the first large cast and stop on `close()`, on context-manager exit, when the
    caster is garbage-collected and at interpreter exit (`weakref.finalize`); after a failed cast the
    next one starts them afresh.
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
        share_scene: bool = True,
    ):
        if num_workers is None:
            num_workers = max(0, len(os.sched_getaffinity(0)) - 1)
        self.num_workers, self.start_method, self.timeout = num_workers, start_method, timeout
        self.chunk_rays, self.min_parallel_rays, self.robust = chunk_rays, min_parallel_rays, robust
        self.share_scene = share_scene and start_method == "fork"
        self._mesh = {"vertices": vertices, "faces": faces}
        self._local = EmbreeRayCaster(vertices, faces, robust=robust)  # the parent's own share
        self._pool: WorkerPool | None = None
        self._finalizer: weakref.finalize | None = None

    @property
    def scene(self):
        """The parent's embreex `EmbreeScene` (see ``EmbreeRayCaster.scene``)."""
        return self._local.scene

    @property
    def state(self) -> dict:
        """The parent's ``scene_state``, as each worker holds its own."""
        return self._local.state

    def native_scene(self) -> NativeScene | None:
        """The parent's ``NativeScene`` (see ``EmbreeRayCaster.native_scene``); each worker's state
        holds its own as ``"native"``."""
        return self._local.native_scene()

    def take_workers(self, other) -> bool:
        """Take over ``other``'s running workers (``other`` is left without), which load this caster's
        mesh by a job instead of this caster forking its own: after a fork the parent pays a
        copy-on-write fault on every page it writes next (benchmarks/README.md). The workers then build
        their own scene (no ``share_scene``). False, nothing taken, where this caster has workers, or
        ``other`` none of the same kind (count, start method, timeout, robustness)."""
        kind = ("num_workers", "start_method", "timeout", "robust")
        pool = getattr(other, "_pool", None)
        if (
            not isinstance(other, ParallelEmbreeRayCaster)
            or pool is None
            or pool.closed
            or (self._pool is not None and not self._pool.closed)
            or any(getattr(self, k) != getattr(other, k) for k in kind)
        ):
            return False
        other._finalizer.detach()
        other._pool, other._finalizer = None, None
        vertices, faces = self._mesh["vertices"], self._mesh["faces"]
        pool.run(_load_scene, None, vertices, faces, self.robust)  # on failure the pool closes, and raises
        self._pool, self._finalizer = pool, weakref.finalize(self, pool.close)
        return True

    def pool_for(self, n_rays: int) -> WorkerPool | None:
        """The running worker pool (started now if need be) when a call of ``n_rays`` is worth sharing,
        else None: no workers, or too few rays."""
        if self.num_workers == 0 or n_rays < self.min_parallel_rays:
            return None
        if self._pool is None or self._pool.closed:
            self.close()
            self._pool = WorkerPool(
                scene_state,
                self._mesh,
                self.num_workers,
                options={
                    "robust": self.robust,
                    "inherited": self._local.state["scene"] if self.share_scene else None,
                    "inherited_native": self._local.native_scene() if self.share_scene else None,
                },
                start_method=self.start_method,
                timeout=self.timeout,
                name="hebbvision-embree-worker",
            )
            # runs pool.close on close(), on garbage collection and at interpreter exit, whichever first
            self._finalizer = weakref.finalize(self, self._pool.close)
        return self._pool

    casts_max_distance = True

    def _cast_flat(self, origins: torch.Tensor, directions: torch.Tensor, max_distance=None) -> Hits:
        n, dev = len(origins), origins.device
        pool = self.pool_for(n)
        if pool is None:
            return self._local.cast(origins, directions, max_distance)
        buf = pool.block("cast", n * _RAY_BYTES)
        capacity = len(buf) // _RAY_BYTES
        views = _ray_views(buf, capacity)
        # numpy copies, not torch ones: torch's OpenMP threads keep spinning after a parallel copy and
        # take the core the worker is about to need
        views["origins"][:n] = origins.detach().cpu().numpy()
        views["directions"][:n] = directions.detach().cpu().numpy()
        pool.run(_cast_job, "cast", capacity, n, self.chunk_rays, max_distance, local=self._local.state)
        # copies, because the shared block is overwritten by the next cast
        t, face, bary = (torch.from_numpy(views[k][:n].copy()) for k in ("t", "face", "bary"))
        return Hits(t.to(dev), face.to(dev), bary.to(dev))

    def close(self) -> None:
        """Stop the worker processes and free shared memory; the next large cast starts them again."""
        if self._finalizer is not None:
            self._finalizer()
        self._pool, self._finalizer = None, None


@register_raycaster("embree-mp", requires="embreex")
def _make_embree_mp(vertices: np.ndarray, faces: np.ndarray, **options) -> RayCaster:
    return ParallelEmbreeRayCaster(vertices, faces, **options)
