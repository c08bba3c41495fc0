"""What both eye renderers share: the eye's sub-rays and weights, the mip footprint, the ray caster,
``cast`` and ``close``; and the ``View`` record they return."""

from __future__ import annotations

import math
import sys
from collections.abc import Callable
from dataclasses import dataclass

import torch

from ..eye.acceptance import acceptance_subrays
from .raycast import Hits, make_raycaster

__all__ = ["RendererBase", "View"]


@dataclass(frozen=True)
class View:
    """What B eyes see at one instant (before photoreceptor filtering and quantization).

    y:        (B, n) acceptance-weighted luminance in [0, 1]
    mu:       (B, n) nearness 1/distance along each axis, 1/m; 0 where the axis sees sky
    distance: (B, n) distance along each axis, m; +inf for sky
    """

    y: torch.Tensor
    mu: torch.Tensor
    distance: torch.Tensor


class RendererBase:
    """One world through one eye: the geometry of the eye's K sub-rays per ommatidium and a ray caster.

    ``subrays`` is K, the sub-rays per ommatidium (K = 1: the axis alone). ``mipmap``: textures are
    looked up prefiltered at each sub-ray's footprint, ~1.47 FWHM_i / sqrt(K) (the linear size of a
    sub-ray's share of the acceptance area, see below), so K = 1 still blurs texture at the ommatidium's
    scale and larger K converge to the Gaussian acceptance with far less Monte Carlo noise. ``backend``
    names a registered ray caster (``embree``, ``embree-mp``, ``warp``, ...); ``backend_options`` go to
    it. Results are ``dtype`` tensors on ``device``; the ray caster may run elsewhere (Embree on the CPU).
    Subclasses add ``render(rotation, position, nearness=True) -> View``.
    """

    def __init__(
        self,
        world,
        eye,
        subrays: int = 1,
        backend: str = "embree",
        seed: int = 0,
        device="cpu",
        dtype=torch.float32,
        mipmap: bool = True,
        pattern: str = "random",
        **backend_options,
    ):
        self.world, self.eye = world, eye
        self.device, self.dtype = torch.device(device), dtype
        self.backend = backend
        self.caster = make_raycaster(backend, world.vertices, world.faces, **backend_options)
        rays, weights = acceptance_subrays(eye, subrays, seed, pattern)
        self.subray_directions = rays.to(self.device, dtype)  # (n, K, 3) body frame
        self.subray_weights = weights.to(self.device, dtype)  # (n, K)
        self.axes = eye.directions.to(self.device, dtype)  # (n, 3) body frame
        self.subrays = subrays
        # Box prefilter width per sub-ray: sqrt(12) sigma / sqrt(K) (the box alone has the acceptance's
        # sigma at K = 1; each sub-ray covers its 1/K share of the acceptance area), but never below
        # FWHM / 2: a narrower prefilter leaves fine texture whose derivative each sub-ray samples, so
        # the Monte Carlo noise of y_dot would not fall with K. Total blur sigma grows by <= 6 %.
        fwhm = eye.acceptance_fwhm.to(self.device, dtype)
        width = torch.maximum(fwhm * (12 / (8 * math.log(2)) / subrays) ** 0.5, 0.5 * fwhm)
        self.footprint = width[:, None] if mipmap else None  # (n, 1) radians

    @property
    def n(self) -> int:
        return self.eye.n

    def cast(
        self,
        rotation: torch.Tensor,
        position: torch.Tensor,
        directions_body: torch.Tensor,
        max_distance: float | None = None,
    ) -> Hits:
        """(B, 3, 3) r_world_body, (B, 3) world positions, (..., 3) body-frame directions ->
        Hits (B, ...) for rays from each body along each direction; farther than ``max_distance`` (if
        given) is a miss, and the ray caster may stop looking there."""
        return self._cast(rotation, position, directions_body, max_distance)[0]

    def _cast(self, rotation, position, directions_body, max_distance=None) -> tuple[Hits, torch.Tensor]:
        rotation, position = rotation.to(self.device, self.dtype), position.to(self.device, self.dtype)
        lead = (rotation.shape[0], *directions_body.shape[:-1])
        world_dirs = torch.einsum("bij,rj->bri", rotation, directions_body.reshape(-1, 3))  # (B, R, 3)
        origins = position[:, None, :].expand_as(world_dirs)
        hits = self.caster.cast(origins, world_dirs, max_distance)
        return hits.reshape(lead), world_dirs.reshape((*lead, 3))

    def render(
        self,
        rotation: torch.Tensor,
        position: torch.Tensor,
        nearness: bool = True,
        alongside: Callable[[], object] | None = None,
    ) -> View:
        """(B, 3, 3) r_world_body, (B, 3) positions (world, m) -> View (B, n).

        ``nearness=False`` skips the extra axis rays when K > 1 and mu is not needed (mu is then NaN).
        ``alongside()``: the caller's other work, done while this render's worker processes cast (by a
        renderer that has some; otherwise first).
        """
        raise NotImplementedError

    def start_workers(self) -> None:
        """Start the ray caster's worker processes now, as the first large render would, so that a render
        soon after pays no start-up. First a one-ray cast and a one-body render here: they load this
        process's compiled kernels (numba, from its cache: ~0.3 s each, once per process), which forked
        workers then inherit instead of each loading its own on its first job."""
        rotation = torch.eye(3, dtype=self.dtype, device=self.device)[None]
        position = torch.as_tensor(self.world.goal_position, dtype=self.dtype, device=self.device)[None]
        self.cast(rotation, position, self.axes[:1])
        self.render(rotation, position)
        self._start_pool()

    def _start_pool(self) -> None:
        pool_for = getattr(self.caster, "pool_for", None)
        if pool_for is not None:
            pool_for(sys.maxsize)

    def take_workers(self, other: RendererBase) -> bool:
        """Take over ``other``'s running worker processes for this renderer's world, where both casters
        can (``take_workers`` of embree-mp): a world switch without a fork. False where nothing was taken."""
        take = getattr(self.caster, "take_workers", None)
        return bool(take is not None and take(other.caster))

    def close(self) -> None:
        """Stop the ray caster's workers, if any."""
        self.caster.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()
