"""Eye faults: the true eye of a nominal map whose real geometry or photoreceptors differ from it.

    true = apply_faults(get_eye("buchner71"), [FaultConfig("jitter", 3.0, seed=1)])
    true.nominal            # the map an uncalibrated engineer believes in (the known-geometry laws)
    eye_from_config(cfg.eye)   # the configured true eye: the map, its faults, then the permutation

Geometry faults change the true axes or acceptance (the renderer looks through them); sensor faults
(gain, offset, dead, stuck) change what the photoreceptors report (``SensorFaults``, applied by the
simulator where the photoreceptor output is formed). Each fault is drawn from its own generator, seeded
by (kind, seed) alone, so the same spec always gives the same eye, and composes with the others in the
order given. The true eye's identity includes the faults: a learned tensor fits the eye it was learned
with, and the checkpoint records which faults that was.
"""

from __future__ import annotations

import dataclasses
import hashlib
from collections.abc import Sequence

import numpy as np
import torch

from ..body.geometry import so3_exp
from ..config import EyeConfig, FaultConfig
from .registry import Eye, SensorFaults, make_eye, map_from_config
from .sphere import exp_map, sinc_pi, tangent_part

__all__ = [
    "apply_faults",
    "calibrated_eye",
    "eye_from_config",
    "fault_generator",
    "mirror_field",
    "miswiring",
    "mount_rotation",
]

MOUNT_AXES = {"mount_roll": 0, "mount_pitch": 1, "mount_yaw": 2}
"""The body axis (x, y, z) each mount fault turns the eye about."""
MOVED = ("jitter", "mirror", "miswire", *MOUNT_AXES)
"""Faults that move the axes: the true eye's neighbours and solid angles are derived anew."""
GEOMETRY = (*MOVED, "acceptance")
"""Faults of where the ommatidia look and how wide (the rest are faults of the photoreceptors)."""

MIRROR_DEGREE = 2
"""The mirror warp is a random polynomial vector field of this degree, projected on the sphere: smooth
at the scale of the whole eye (a curved mirror's distortion), not at the scale of one ommatidium."""


def fault_generator(kind: str, seed: int) -> torch.Generator:
    """The CPU generator of one fault's draw: seeded by (kind, seed) alone."""
    digest = hashlib.sha256(f"hebbvision-fault:{kind}:{seed}".encode()).digest()
    return torch.Generator().manual_seed(int.from_bytes(digest[:7], "little"))


def miswiring(n: int, fraction: float, generator: torch.Generator) -> torch.Tensor:
    """(n,) int64 sigma: output i carries ommatidium sigma[i]. round(fraction n) ommatidia, drawn at random,
    are wired in a random cycle (each of them to another's output, none to its own); the rest are
    sigma[i] = i."""
    sigma = torch.arange(n)
    chosen = torch.randperm(n, generator=generator)[: round(fraction * n)]
    if len(chosen) >= 2:
        sigma[chosen] = chosen.roll(1)
    return sigma


def mount_rotation(kind: str, degrees: float) -> torch.Tensor:
    """(3, 3) float64: the rotation of the eye in the body, ``degrees`` about the body axis of ``kind``."""
    axis = torch.zeros(3, dtype=torch.float64)
    axis[MOUNT_AXES[kind]] = np.radians(degrees)
    return so3_exp(axis)


def mirror_field(d: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
    """(n, 3) a random smooth tangent field at the directions d: a polynomial vector field of degree
    ``MIRROR_DEGREE`` with standard normal coefficients, projected on the tangent planes, unit RMS."""
    x, y, z = d.unbind(-1)
    monomials = [torch.ones_like(x)]
    for degree in range(1, MIRROR_DEGREE + 1):
        for i in range(degree + 1):
            for j in range(degree + 1 - i):
                monomials.append(x**i * y**j * z ** (degree - i - j))
    basis = torch.stack(monomials, -1)  # (n, M)
    coef = torch.randn(basis.shape[1], 3, generator=generator, dtype=torch.float64)
    t = tangent_part(d, basis @ coef)
    return t / t.square().sum(-1).mean().sqrt()


def apply_faults(nominal: Eye, faults: Sequence[FaultConfig]) -> Eye:
    """The true eye: ``nominal`` with ``faults`` applied in order (see FaultConfig for each kind).

    Jitter, the mirror, miswiring and the mount move the axes (the true eye's neighbours and solid angles
    are derived anew from them, as a calibration would); miswiring moves each chosen ommatidium's
    acceptance and photoreceptor with it; acceptance scales each FWHM; gain, offset, dead and stuck set
    the photoreceptors' ``SensorFaults``. No faults: ``nominal`` itself.
    """
    if not faults:
        return nominal
    d = nominal.directions.detach().cpu().double().clone()
    fwhm = nominal.acceptance_fwhm.detach().cpu().double().clone()
    n = nominal.n
    gain, offset = torch.ones(n, dtype=torch.float64), torch.zeros(n, dtype=torch.float64)
    stuck, value = torch.zeros(n, dtype=torch.bool), torch.zeros(n, dtype=torch.float64)
    for f in faults:
        gen = fault_generator(f.kind, f.seed)
        if f.kind == "jitter":  # an isotropic 3D normal projected on the tangent plane: sigma per axis
            noise = torch.randn(n, 3, generator=gen, dtype=torch.float64)
            d = exp_map(d, tangent_part(d, noise) * np.radians(f.level), sinc=sinc_pi)
        elif f.kind == "mirror":
            d = exp_map(d, mirror_field(d, gen) * np.radians(f.level), sinc=sinc_pi)
        elif f.kind == "miswire":
            sigma = miswiring(n, f.level, gen)
            d, fwhm, gain, offset = d[sigma], fwhm[sigma], gain[sigma], offset[sigma]
            stuck, value = stuck[sigma], value[sigma]
        elif f.kind in MOUNT_AXES:
            d = d @ mount_rotation(f.kind, f.level).T
        elif f.kind == "acceptance":
            fwhm = fwhm * torch.exp(f.level * torch.randn(n, generator=gen, dtype=torch.float64))
        elif f.kind == "gain":
            gain = gain * torch.exp(f.level * torch.randn(n, generator=gen, dtype=torch.float64))
        elif f.kind == "offset":
            offset = offset + f.level * torch.randn(n, generator=gen, dtype=torch.float64)
        else:  # dead, stuck: exactly round(level n) ommatidia, a later fault overriding an earlier one
            chosen = torch.randperm(n, generator=gen)[: round(f.level * n)]
            levels = torch.rand(n, generator=gen, dtype=torch.float64)
            stuck[chosen] = True
            value[chosen] = 0.0 if f.kind == "dead" else levels[chosen]
    kinds = {f.kind for f in faults}
    if kinds & set(MOVED):
        true = make_eye(nominal.name, d.numpy(), acceptance_fwhm=fwhm.numpy())
    else:
        true = dataclasses.replace(nominal, acceptance_fwhm=fwhm)
    sensor = SensorFaults(gain, offset, stuck, value) if kinds - set(GEOMETRY) else None
    device = nominal.directions.device
    return dataclasses.replace(
        true.to(device),
        sensor=None if sensor is None else sensor.to(device),
        faults=tuple((f.kind, float(f.level), int(f.seed)) for f in faults),
        nominal=nominal,
    )


def eye_from_config(eye: EyeConfig) -> Eye:
    """The true eye of an ``eye`` config section: the registered map with its options, its faults
    (``eye.faults``), then permuted if ``permute_seed`` is set (the uncalibrated eye). Its ``nominal``
    (``nominal_map()``) is the same map without the faults, in the same order."""
    true = apply_faults(map_from_config(eye), eye.faults)
    return true if eye.permute_seed is None else true.permuted(eye.permute_seed)


def calibrated_eye(eye: Eye) -> Eye:
    """What a calibration of the true ``eye`` would give the known-geometry laws: its true axes and
    acceptance, and ommatidia that are dead or stuck left out (no neighbour edges, zero solid angle).
    Gains and offsets are undone by the caller (``evaluation.controllers``); no faults of its own."""
    plain = dataclasses.replace(eye, sensor=None, faults=(), nominal=None)
    if eye.sensor is None or not bool(eye.sensor.stuck.any()):
        return plain
    bad = eye.sensor.stuck.to(eye.neighbors.device)
    keep = ~(bad[eye.neighbors[0]] | bad[eye.neighbors[1]])
    weights = torch.where(bad.to(eye.solid_angles.device), 0.0, eye.solid_angles)
    return dataclasses.replace(plain, neighbors=eye.neighbors[:, keep], solid_angles=weights)
