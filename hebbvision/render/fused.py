"""The fused CPU renderer: whole views rendered from poses inside the Embree casters' processes.

Why: building B·n·K world rays in the parent, copying them to the workers and copying hits and
luminance back costs as much as a fifth of the cast itself, and it is serial. ``FusedEyeRenderer``
hands its processes only the poses; whoever renders a chunk of bodies (this process with `embree`;
any process of the `embree-mp` pool, this one included) makes that chunk's world rays, casts them,
shades every hit and reduces each ommatidium's K sub-rays (``views.render_bodies``), and writes
finished rows of y, distance and mu into one shared block. The eye's body-frame rays and the shading
tables (``views.EyeRays``) go to each worker once per renderer and pool (``WorkerPool.put``).

Same constructor, ``render``, ``cast`` and ``close`` as ``EyeRenderer``, whose torch rule it follows
and is tested against; ``renderer.make_renderer`` picks it on the CPU.
"""

from __future__ import annotations

import math
import sys

import numpy as np
import torch

from .base import RendererBase, View
from .embree_backend import state_scene
from .pool import WorkerPool, next_chunk
from .shader import LuminanceShader
from .views import EyeRays, Scratch, ViewArrays, pose_rows, render_bodies, render_views

__all__ = ["FUSED_BACKENDS", "FusedEyeRenderer"]

FUSED_BACKENDS = ("embree", "embree-mp")
"""The ray casters whose processes hold an Embree scene that the fused renderer can render in."""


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


def body_bounds(bodies: int, chunk: int, processes: int) -> tuple[int, ...]:
    """Chunk boundaries 0 = c0 < c1 < ... = bodies: ``chunk`` bodies each, tapering near the end
    (guided scheduling: about remaining / (2 · processes), at least 2) so that the processes run out
    of work within a small chunk of each other instead of one waiting for a whole large one."""
    bounds, lo = [0], 0
    while lo < bodies:
        size = min(chunk, max(2, math.ceil((bodies - lo) / (2 * processes))))
        lo = min(bodies, lo + size)
        bounds.append(lo)
    return tuple(bounds)


def _render_job(state: dict, buf: memoryview, counter, bodies: int, bounds: tuple, nearness: bool) -> int:
    """Pool job: render chunks [bounds[k], bounds[k + 1]) of the shared view block until the counter
    passes the end; returns the bodies this process rendered. ``state``: "scene", "eye", "scratch"."""
    eye = state["eye"]
    scratch = state.setdefault("scratch", Scratch())
    poses, out = _view_arrays(buf, bodies, eye.n)
    done, last = 0, len(bounds) - 1
    while True:
        k = next_chunk(counter)
        if k >= last:
            return done
        lo, hi = bounds[k], bounds[k + 1]
        render_bodies(state_scene(state), eye, poses, lo, hi, out, nearness, scratch)
        done += hi - lo


class FusedEyeRenderer(RendererBase):
    """Renders one world through one eye for batches of body poses, whole views in the processes of
    an `embree` / `embree-mp` ray caster on the CPU (see ``RendererBase`` for the arguments)."""

    def __init__(self, world, eye, *args, **kwargs):
        super().__init__(world, eye, *args, **kwargs)
        if self.backend not in FUSED_BACKENDS or self.device.type != "cpu":
            self.caster.close()
            raise ValueError(
                f"FusedEyeRenderer needs a CPU Embree ray caster ({', '.join(FUSED_BACKENDS)}); backend "
                f"{self.backend!r} on {self.device} has none: use EyeRenderer (the torch path)"
            )
        self.eye_rays = self._make_eye_rays()
        # this process's own state for its share of a pool job, as each worker holds its own
        self._local = {**self.caster.state, "eye": self.eye_rays, "scratch": Scratch()}
        self._eye_pool: WorkerPool | None = None  # the pool whose workers hold eye_rays

    def _make_eye_rays(self) -> EyeRays:
        """The body-frame geometry and shading tables every rendering process gets once."""

        def np32(x):
            return None if x is None else np.ascontiguousarray(x.detach().cpu().numpy(), np.float32)

        fp = None if self.footprint is None else self.footprint[:, 0]
        tables = LuminanceShader(self.world, self.device, self.dtype).tables()
        directions, weights, axes = np32(self.subray_directions), np32(self.subray_weights), np32(self.axes)
        return EyeRays(directions, weights, np32(fp), axes, tables)

    def render(
        self, rotation: torch.Tensor, position: torch.Tensor, nearness: bool = True, alongside=None
    ) -> View:
        """(B, 3, 3) r_world_body, (B, 3) positions (world, m) -> View (B, n).

        ``nearness=False`` skips the extra axis rays when K > 1 and mu is not needed (mu is then NaN).
        ``alongside()``: the caller's other work, done here while the workers render (then this process
        renders what is left), or first where there are no workers.
        """
        # numpy, not torch, on the way in and out: the arrays are small, and torch's OpenMP threads
        # spin after a parallel op and take the core a worker needs (see embree_backend.py)
        poses = pose_rows(rotation.detach().cpu().numpy(), position.detach().cpu().numpy())
        out = self.render_views(poses, nearness, alongside)
        y, mu, distance = (torch.from_numpy(a).to(self.dtype) for a in (out.y, out.mu, out.distance))
        return View(y=y, mu=mu, distance=distance)

    def render_views(self, poses: np.ndarray, nearness: bool = True, alongside=None) -> ViewArrays:
        """(B, 12) float32 poses (``views.pose_rows``) -> fresh ViewArrays (B, n): every process of the
        caster renders whole chunks of bodies, this one among them (after ``alongside()``, if given)."""
        er, bodies = self.eye_rays, len(poses)
        pool = self._pool_for(bodies * er.n * er.subrays)
        if pool is None:
            if alongside is not None:
                alongside()
            return render_views(state_scene(self._local), er, poses, nearness, self._local["scratch"])
        shared, out = _view_arrays(pool.block("render", _view_bytes(bodies, er.n)), bodies, er.n)
        shared[:] = poses
        processes = len(pool.procs) + 1
        bounds = body_bounds(bodies, er.chunk_bodies(bodies, processes), processes)
        pool.run(_render_job, "render", bodies, bounds, nearness, local=self._local, alongside=alongside)
        # copies, because the shared block is overwritten by the next render
        return ViewArrays(out.y.copy(), out.distance.copy(), out.mu.copy())

    def _pool_for(self, rays: int) -> WorkerPool | None:
        """The caster's pool for a render of ``rays`` (``pool_for``), its workers holding the eye."""
        pool = self.caster.pool_for(rays)
        if pool is not None and self._eye_pool is not pool:  # a new pool (first, or after a failure)
            pool.put("eye", self.eye_rays)
            self._eye_pool = pool
        return pool

    def _start_pool(self) -> None:
        self._pool_for(sys.maxsize)  # started, and holding the eye

    def close(self) -> None:
        """Stop the ray caster's workers, if any; the next large render starts them again."""
        self._eye_pool = None
        super().close()
