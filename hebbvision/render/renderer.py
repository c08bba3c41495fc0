"""The compound-eye renderer: poses (B) -> luminance y (B, n) and nearness mu (B, n).

Composed of parts, as pytorch3d's renderer is: a ray caster (any registered backend) returns ``Hits``,
the ``LuminanceShader`` turns hits into luminance, and the acceptance reduction averages each
ommatidium's K sub-rays with their quadrature weights (a Gaussian acceptance of FWHM Δρ, see
``optics.acceptance_subrays``). Nearness is ``1 / distance`` along each ommatidium's axis, 0 for sky.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from ..optics import acceptance_subrays
from .raycast import Hits, make_raycaster
from .shader import LuminanceShader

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
    ``shader``: ``fused`` shades inside the CPU ray casters with the numba kernel (all cores),
    ``torch`` uses the device-agnostic LuminanceShader (the GPU path), ``auto`` picks fused on the CPU.
    Results are ``dtype`` tensors on ``device``; the ray caster may run elsewhere (Embree on the CPU).
    """

    def __init__(self, world, eye, subrays: int = 1, backend: str = "embree", seed: int = 0,
                 device="cpu", dtype=torch.float32, mipmap: bool = True, shader: str = "auto",
                 **backend_options):
        self.world, self.eye = world, eye
        self.device, self.dtype = torch.device(device), dtype
        self.caster = make_raycaster(backend, world.vertices, world.faces, **backend_options)
        self.shader = LuminanceShader(world, self.device, dtype)
        fusable = hasattr(self.caster, "cast_shaded") and self.device.type == "cpu"
        if shader not in ("auto", "torch", "fused"):
            raise ValueError(f"shader = {shader!r}: choose auto, torch or fused")
        if shader == "fused" and not fusable:
            raise ValueError(f"shader = 'fused' needs a CPU ray caster with cast_shaded (embree, embree-mp); "
                             f"backend {backend!r} on {self.device} has none: use shader='torch'")
        # fused: the CPU casters shade each chunk with the numba kernel as they cast it (all cores);
        # torch: the device-agnostic LuminanceShader after the cast (the GPU path)
        self.fused = fusable and shader != "torch"
        self._tables = self.shader.tables() if self.fused else None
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

    def _cast_shaded(self, rotation, position) -> tuple[Hits, torch.Tensor]:
        rotation, position = rotation.to(self.device, self.dtype), position.to(self.device, self.dtype)
        lead = (rotation.shape[0], self.n, self.subrays)
        dirs = torch.einsum("bij,nkj->bnki", rotation, self.subray_directions)
        origins = position[:, None, None, :].expand_as(dirs)
        footprint = None if self.footprint is None else self.footprint.expand(lead)
        hits, lum = self.caster.cast_shaded(origins, dirs, footprint, self._tables)
        return hits.reshape(lead), lum.reshape(lead)

    def render(self, rotation: torch.Tensor, position: torch.Tensor, nearness: bool = True) -> View:
        """(B, 3, 3) r_world_body, (B, 3) positions (world, m) -> View (B, n).

        ``nearness=False`` skips the extra axis rays when K > 1 and mu is not needed (mu is then NaN).
        """
        if self.fused:
            hits, lum = self._cast_shaded(rotation, position)
        else:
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
        mu = torch.where(torch.isfinite(distance), 1.0 / distance, torch.zeros_like(distance))
        return View(y=y, mu=mu, distance=distance)

    def close(self) -> None:
        """Stop the ray caster's workers, if any."""
        self.caster.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()
