"""The compound-eye renderers: poses (B) -> luminance y (B, n) and nearness mu (B, n), and the factory.

``EyeRenderer`` is composed of parts, as pytorch3d's renderer is: a ray caster (any registered backend)
returns ``Hits``, the torch ``LuminanceShader`` turns hits into luminance, and the acceptance reduction
averages each ommatidium's K sub-rays with their quadrature weights (a Gaussian acceptance of FWHM Δρ,
see ``hebbvision.eye.acceptance.acceptance_subrays``). Nearness is ``1 / distance`` along each
ommatidium's axis, 0 for sky. It runs on any device (GPU with ``warp``) and is the reference the fused
CPU renderer (``fused.FusedEyeRenderer``, the same rule in numba inside the Embree casters' processes) is
tested against. ``make_renderer`` picks between them.
"""

from __future__ import annotations

import inspect

import torch

from .base import RendererBase, View
from .fused import FUSED_BACKENDS, FusedEyeRenderer
from .shader import LuminanceShader

__all__ = ["EyeRenderer", "View", "make_renderer"]


class EyeRenderer(RendererBase):
    """Renders one world through one eye for batches of body poses with torch: world rays, the ray
    caster's ``cast``, the torch shader and the K-reduction (see ``RendererBase`` for the arguments)."""

    def __init__(self, world, eye, *args, **kwargs):
        super().__init__(world, eye, *args, **kwargs)
        self.shader = LuminanceShader(world, self.device, self.dtype)

    def render(
        self, rotation: torch.Tensor, position: torch.Tensor, nearness: bool = True, alongside=None
    ) -> View:
        """(B, 3, 3) r_world_body, (B, 3) positions (world, m) -> View (B, n).

        ``nearness=False`` skips the extra axis rays when K > 1 and mu is not needed (mu is then NaN).
        ``alongside()`` is run first (this renderer has no workers to overlap it with).
        """
        if alongside is not None:
            alongside()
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


def make_renderer(world, eye, *args, shader: str = "auto", **kwargs) -> EyeRenderer | FusedEyeRenderer:
    """The renderer of ``world`` through ``eye``; the other arguments are ``RendererBase``'s (subrays,
    backend, seed, device, dtype, mipmap; the rest go to the ray caster). ``shader``: ``fused`` renders
    whole views inside the CPU Embree casters (rays, cast, numba shading, K-reduction, nearness; all
    cores with ``embree-mp``): ``FusedEyeRenderer``; ``torch`` builds rays, shades and reduces with torch
    (the device-agnostic path, GPU, and the reference the fused one is tested against): ``EyeRenderer``;
    ``auto`` picks fused where it can (``embree`` / ``embree-mp`` on the CPU)."""
    given = inspect.signature(RendererBase.__init__).bind(None, world, eye, *args, **kwargs)
    given.apply_defaults()
    backend, device = given.arguments["backend"], given.arguments["device"]
    if shader not in ("auto", "torch", "fused"):
        raise ValueError(f"shader = {shader!r}: choose auto, torch or fused")
    fusable = backend in FUSED_BACKENDS and torch.device(device).type == "cpu"
    if shader == "fused" and not fusable:
        raise ValueError(
            f"shader = 'fused' needs a CPU Embree ray caster ({', '.join(FUSED_BACKENDS)}); backend "
            f"{backend!r} on {torch.device(device)} has none: use shader='torch'"
        )
    cls = FusedEyeRenderer if fusable and shader != "torch" else EyeRenderer
    return cls(world, eye, *args, **kwargs)
