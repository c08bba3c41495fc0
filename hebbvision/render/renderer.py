"""The compound-eye renderer: poses (B) -> luminance y (B, n) and nearness mu (B, n).

Composed of parts, as pytorch3d's renderer is: a ray caster (any registered backend) returns ``Hits``,
the ``LuminanceShader`` turns hits into luminance, and the acceptance reduction averages each
ommatidium's K sub-rays with their quadrature weights (a Gaussian acceptance of FWHM Δρ, see
``optics.acceptance_subrays``). Nearness is ``1 / distance`` along each ommatidium's axis, 0 for sky.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from ..optics import acceptance_subrays
from .raycast import Hits, make_raycaster
from .shader import LuminanceShader
from .views import EyeRays, pose_rows

__all__ = ["EyeRenderer", "View"]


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


class EyeRenderer:
    """Renders one world through one eye for batches of body poses.

    ``subrays`` is K, the sub-rays per ommatidium (K = 1: the axis alone). ``mipmap``: textures are
    looked up prefiltered at each sub-ray's footprint, ~1.47 FWHM_i / sqrt(K) (the linear size of a sub-ray's
    share of the acceptance area, see below), so K = 1 still blurs texture at the ommatidium's scale and
    larger K converge to the Gaussian acceptance with far less Monte Carlo noise. ``backend`` names a
    registered ray caster (``embree``, ``embree-mp``, ``warp``, ...); ``backend_options`` go to it.
    ``shader``: ``fused`` hands the CPU ray casters only the poses and they render whole views (rays,
    cast, numba shading, K-reduction, nearness; all cores with ``embree-mp``, see ``views.py``);
    ``torch`` builds rays, shades and reduces with torch (the device-agnostic path, GPU, and the
    reference the fused one is tested against); ``auto`` picks fused on the CPU.
    Results are ``dtype`` tensors on ``device``; the ray caster may run elsewhere (Embree on the CPU).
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
        shader: str = "auto",
        **backend_options,
    ):
        self.world, self.eye = world, eye
        self.device, self.dtype = torch.device(device), dtype
        self.caster = make_raycaster(backend, world.vertices, world.faces, **backend_options)
        self.shader = LuminanceShader(world, self.device, dtype)
        fusable = hasattr(self.caster, "render_views") and self.device.type == "cpu"
        if shader not in ("auto", "torch", "fused"):
            raise ValueError(f"shader = {shader!r}: choose auto, torch or fused")
        if shader == "fused" and not fusable:
            raise ValueError(
                f"shader = 'fused' needs a CPU ray caster with render_views (embree, "
                f"embree-mp); backend {backend!r} on {self.device} has none: use shader='torch'"
            )
        self.fused = fusable and shader != "torch"
        rays, weights = acceptance_subrays(eye, subrays, seed)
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
        self._eye_rays = self._make_eye_rays() if self.fused else None

    def _make_eye_rays(self) -> EyeRays:
        """The body-frame geometry and shading tables the fused path gives the ray caster once."""

        def np32(x):
            return None if x is None else np.ascontiguousarray(x.detach().cpu().numpy(), np.float32)

        fp = None if self.footprint is None else self.footprint[:, 0]
        return EyeRays(
            np32(self.subray_directions),
            np32(self.subray_weights),
            np32(fp),
            np32(self.axes),
            self.shader.tables(),
        )

    @property
    def n(self) -> int:
        return self.eye.n

    def cast(self, rotation: torch.Tensor, position: torch.Tensor, directions_body: torch.Tensor) -> Hits:
        """(B, 3, 3) r_world_body, (B, 3) world positions, (..., 3) body-frame directions ->
        Hits (B, ...) for rays from each body along each direction."""
        return self._cast(rotation, position, directions_body)[0]

    def _cast(self, rotation, position, directions_body) -> tuple[Hits, torch.Tensor]:
        rotation, position = rotation.to(self.device, self.dtype), position.to(self.device, self.dtype)
        lead = (rotation.shape[0], *directions_body.shape[:-1])
        world_dirs = torch.einsum("bij,rj->bri", rotation, directions_body.reshape(-1, 3))  # (B, R, 3)
        origins = position[:, None, :].expand_as(world_dirs)
        hits = self.caster.cast(origins, world_dirs)
        return hits.reshape(lead), world_dirs.reshape((*lead, 3))

    def render(self, rotation: torch.Tensor, position: torch.Tensor, nearness: bool = True) -> View:
        """(B, 3, 3) r_world_body, (B, 3) positions (world, m) -> View (B, n).

        ``nearness=False`` skips the extra axis rays when K > 1 and mu is not needed (mu is then NaN).
        """
        if self.fused:
            return self._render_fused(rotation, position, nearness)
        hits, dirs = self._cast(rotation, position, self.subray_directions)  # (B, n, K)
        lum = self.shader(hits, dirs, self.footprint)
        y = (lum.to(self.dtype) * self.subray_weights).sum(-1)
        if self.subrays == 1:
            distance = hits.t[..., 0]
        elif nearness:
            distance = self.cast(rotation, position, self.axes).t
        else:
            distance = torch.full_like(y, float("nan"))
        distance = distance.to(self.device, self.dtype)
        mu = distance.reciprocal()  # 1 / inf = 0 for sky, NaN stays NaN
        return View(y=y, mu=mu, distance=distance)

    def _render_fused(self, rotation: torch.Tensor, position: torch.Tensor, nearness: bool) -> View:
        # numpy, not torch, on the way in and out: the arrays are small, and torch's OpenMP threads
        # spin after a parallel op and take the core a worker needs (see parallel.py)
        poses = pose_rows(rotation.detach().cpu().numpy(), position.detach().cpu().numpy())
        out = self.caster.render_views(self._eye_rays, poses, nearness)
        y, mu, distance = (torch.from_numpy(a).to(self.dtype) for a in (out.y, out.mu, out.distance))
        return View(y=y, mu=mu, distance=distance)

    def close(self) -> None:
        """Stop the ray caster's workers, if any."""
        self.caster.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()
