"""Config sections of the simulated system: run, dynamics, eye, optics, world, renderer, simulator and
control law (one dataclass each; every field has a one-line docstring that ``--help`` shows)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Literal

import torch

from .base import ConfigError, require, symmetric_positive_definite

__all__ = [
    "ControlConfig",
    "DynamicsConfig",
    "EyeConfig",
    "FaultConfig",
    "OpticsConfig",
    "RenderConfig",
    "RunConfig",
    "SimConfig",
    "WorldConfig",
]


@dataclass
class RunConfig:
    """Where and how a program runs."""

    seed: int = 0
    """Seed of every random draw of the run (poses, inputs, worlds)."""
    device: str = "cpu"
    """Torch device for tensors: cpu, cuda, cuda:1, ..."""
    dtype: Literal["float32", "float64"] = "float32"
    """Floating-point type of the simulation."""

    def __post_init__(self):
        require(
            "device",
            self.device,
            self.device.split(":")[0] in {"cpu", "cuda", "mps"},
            "a torch device string such as cpu, cuda or cuda:0",
        )


@dataclass
class DynamicsConfig:
    """Fully actuated rigid body (eq. 1), SI units, fly-like scale by default."""

    order: Literal["second", "first"] = "second"
    """second: force/torque inputs (eq. 1); first: commanded body velocities."""
    dt: float = 0.01
    """Integration and control step, s (one render per step)."""
    mass: float = 1.0e-6
    """Body mass m, kg (Drosophila: about 1 mg)."""
    inertia: list[float] = field(default_factory=lambda: [4.0e-13, 4.0e-13, 4.0e-13])
    """Inertia I in the body frame, kg m^2: 3 values (diagonal) or 9 (row-major, symmetric)."""
    damping_rot: float = 4.0e-13
    """Natural rotational damping eps_w, N m s (default: time constant I/eps_w = 1 s)."""
    damping_trans: float = 1.0e-6
    """Natural translational damping eps_v, N s/m (default: time constant m/eps_v = 1 s)."""
    check_finite: bool = True
    """Raise a clear error naming the bodies whose state or input became NaN/inf."""

    def __post_init__(self):
        require("dt", self.dt, math.isfinite(self.dt) and self.dt > 0, "a time step > 0 s")
        require("mass", self.mass, math.isfinite(self.mass) and self.mass > 0, "a mass > 0 kg")
        require("damping_rot", self.damping_rot, self.damping_rot >= 0, "eps_w >= 0 N m s")
        require("damping_trans", self.damping_trans, self.damping_trans >= 0, "eps_v >= 0 N s/m")
        require(
            "inertia",
            self.inertia,
            len(self.inertia) in (3, 9) and symmetric_positive_definite(self.inertia),
            "3 positive diagonal values or 9 values of a symmetric positive-definite matrix, kg m^2",
        )

    def inertia_matrix(self) -> torch.Tensor:
        """(3, 3) float64 tensor."""
        vals = torch.tensor(self.inertia, dtype=torch.float64)
        return torch.diag(vals) if vals.numel() == 3 else vals.reshape(3, 3)


FAULT_KINDS = ("jitter", "mirror", "acceptance", "gain", "offset", "dead", "stuck")
"""Eye faults (``hebbvision.eye.faults``): geometry (jitter, mirror, acceptance) and sensor (the rest)."""

_FAULT_LEVELS = {  # kind: (largest level, what the level is)
    "jitter": (45.0, "a direction jitter sigma in [0, 45] deg (per tangent axis)"),
    "mirror": (20.0, "a mirror warp's RMS displacement in [0, 20] deg (beyond, the warp folds)"),
    "acceptance": (2.0, "an acceptance-FWHM spread sigma in [0, 2] (of ln FWHM)"),
    "gain": (2.0, "a gain spread sigma in [0, 2] (of ln gain)"),
    "offset": (1.0, "an offset sigma in [0, 1] (luminance units)"),
    "miswire": (1.0, "a fraction of miswired ommatidia in [0, 1]"),
    "mount_roll": (180.0, "a mount rotation in [0, 180] deg"),
    "mount_pitch": (180.0, "a mount rotation in [0, 180] deg"),
    "mount_yaw": (180.0, "a mount rotation in [0, 180] deg"),
}


@dataclass
class FaultConfig:
    """One eye fault: what differs between the eye the engineer believes in (the nominal map) and the
    true eye. Geometry: ``jitter`` (every axis moved by an isotropic Gaussian tangent offset of sigma
    ``level`` deg per axis), ``mirror`` (a smooth random warp of the axes, RMS displacement ``level`` deg),
    ``acceptance`` (each FWHM times exp(level z)), ``miswire`` (a fraction ``level`` of the ommatidia,
    each with its photoreceptor, wired to one another's outputs), ``mount_roll`` / ``mount_pitch`` /
    ``mount_yaw`` (the whole eye turned in the body by ``level`` deg about the body's x / y / z axis: a
    head not straight, a camera mounted askew); sensor: ``gain`` (each output times exp(level z):
    vignetting), ``offset`` (plus level z luminance: fixed-pattern noise), ``dead`` (a fraction ``level``
    of the ommatidia report 0), ``stuck`` (a fraction reports a constant in [0, 1])."""

    kind: Literal[
        "jitter", "mirror", "acceptance", "miswire", "mount_roll", "mount_pitch", "mount_yaw",
        "gain", "offset", "dead", "stuck",
    ]  # fmt: skip
    """jitter, mirror, acceptance, miswire, mount_* (geometry, optics, wiring); gain, offset, dead, stuck
    (sensor)."""
    level: float = 0.0
    """jitter, mirror, mount_*: deg; acceptance, gain: sigma of the log; offset: luminance; miswire, dead,
    stuck: fraction."""
    seed: int = 0
    """Seed of this fault's random draw (the same kind, level and seed: the same eye)."""

    def check(self, key: str) -> None:
        """ConfigError naming ``key`` (e.g. ``faults[1]``) for an impossible level or seed."""
        if self.kind in ("dead", "stuck"):
            ok, allowed = 0 <= self.level < 1, f"a fraction of {self.kind} ommatidia in [0, 1)"
        else:
            top, allowed = _FAULT_LEVELS[self.kind]
            ok = 0 <= self.level <= top
        require(f"{key}.level", self.level, ok, allowed)
        require(f"{key}.seed", self.seed, self.seed >= 0, "a seed >= 0")


def _fault(value, key: str) -> FaultConfig:
    """A FaultConfig from a parsed mapping (YAML, a checkpoint's config) or itself."""
    if isinstance(value, FaultConfig):
        return value
    names = [f.name for f in fields(FaultConfig)]
    if not isinstance(value, dict) or set(value) - set(names) or "kind" not in value:
        raise ConfigError(f"{key} = {value!r} is not allowed: a mapping with kind and optionally level, seed")
    require(f"{key}.kind", value["kind"], value["kind"] in FAULT_KINDS, f"one of {', '.join(FAULT_KINDS)}")
    return FaultConfig(**value)


@dataclass
class EyeConfig:
    """Which eye: a registered eye map and its options (see ``hebbvision.eye.registry.available_eyes``)."""

    name: str = "buchner71"
    """buchner71 (Drosophila, 1,398 ommatidia), icosphere, fibonacci, irregular, pinhole, csv, compoundray."""
    subdivisions: int = 3
    """icosphere: subdivision level (3 -> 642 directions)."""
    n: int = 1398
    """fibonacci, irregular: number of directions."""
    map_seed: int = 0
    """irregular: seed of its random directions."""
    width: int = 64
    """pinhole: image width, pixels."""
    height: int = 48
    """pinhole: image height, pixels."""
    fov_deg: float = 90.0
    """pinhole: horizontal field of view, degrees."""
    path: str | None = None
    """csv / compoundray: the file of directions."""
    permute_seed: int | None = None
    """If set, the ommatidia in a seeded random order: the uncalibrated eye of the paper's claim."""
    faults: list[FaultConfig] = field(default_factory=list)
    """Faults of the true eye, applied in order on the nominal map, e.g. [{kind: jitter, level: 3, seed: 1},
    {kind: dead, level: 0.1}] (see FaultConfig; the learned tensors fit the true eye)."""

    def __post_init__(self):
        self.faults = [_fault(f, f"faults[{i}]") for i, f in enumerate(self.faults)]
        for i, f in enumerate(self.faults):
            f.check(f"faults[{i}]")
        require("subdivisions", self.subdivisions, 0 <= self.subdivisions <= 6, "an integer in [0, 6]")
        require("n", self.n, self.n >= 12, "at least 12 directions")
        require("fov_deg", self.fov_deg, 0 < self.fov_deg < 180, "a field of view in (0, 180) degrees")
        require(
            "path",
            self.path,
            self.name not in ("csv", "compoundray") or self.path is not None,
            f"a file path: eye '{self.name}' is read from a file",
        )


@dataclass
class OpticsConfig:
    """Acceptance blur, photoreceptor filter, quantization and noise (fsee's model)."""

    subrays: int = 7
    """K sub-rays per ommatidium sampling its Gaussian acceptance (1: the axis alone, no blur)."""
    subray_seed: int = 0
    """Seed of the fixed sub-ray quadrature."""
    subray_pattern: Literal["random", "ring"] = "random"
    """random: K Gaussian draws per ommatidium (Monte Carlo); ring: K points evenly spaced on the circle
    of the Gaussian's RMS radius at a random phase, every ommatidium blurred alike."""
    mipmap: bool = True
    """Prefilter textures at each sub-ray's footprint (FWHM/sqrt(K)), as a rasterizer's mipmaps do."""
    filter: Literal["none", "lognormal", "lowpass"] = "lognormal"
    """Photoreceptor temporal filter: fsee's log-normal impulse response, a first-order low-pass, or none."""
    peak_time: float = 0.020
    """lognormal: peak time of the impulse response, s."""
    sigma: float = 0.355
    """lognormal: width parameter of the impulse response."""
    lowpass_tau: float = 0.010
    """lowpass: time constant, s."""
    quantize: bool = True
    """Report 8-bit luminance (256 levels in [0, 1]), as the paper's simulation does."""
    shot_noise_photons: float = 0.0
    """Photons per unit luminance per step for shot noise; 0 turns noise off."""
    adaptation: Literal["none", "divisive"] = "none"
    """Light adaptation before the temporal filter: divisive = each image divided by a running mean of its
    mean luminance (time constant adaptation_tau) and scaled to adaptation_level: invariant to a global
    change of illumination once adapted."""
    adaptation_tau: float = 1.0
    """divisive: time constant of the running mean luminance, s."""
    adaptation_level: float = 0.4
    """divisive: the mean luminance an adapted image has (the forest's goal image has 0.45)."""

    def __post_init__(self):
        require("subrays", self.subrays, self.subrays >= 1, "an integer >= 1")
        require("adaptation_tau", self.adaptation_tau, self.adaptation_tau > 0, "a time constant > 0 s")
        require(
            "adaptation_level", self.adaptation_level, 0 < self.adaptation_level <= 1, "a luminance in (0, 1]"
        )
        require("peak_time", self.peak_time, self.peak_time > 0, "a time > 0 s")
        require("sigma", self.sigma, self.sigma > 0, "a width > 0")
        require("lowpass_tau", self.lowpass_tau, self.lowpass_tau > 0, "a time constant > 0 s")
        require(
            "shot_noise_photons",
            self.shot_noise_photons,
            self.shot_noise_photons >= 0,
            "photons per unit luminance >= 0 (0 = off)",
        )


@dataclass
class WorldConfig:
    """The 3D world: a procedural one or any mesh file trimesh loads."""

    name: str = "forest"
    """forest, house, random (a seeded random layout) or mesh (the file in world.path)."""
    seed: int = 0
    """Seed of the procedural world."""
    path: str | None = None
    """mesh: the file to load (OBJ, PLY, GLB/glTF, STL, ...)."""
    sky_luminance: float = 0.9
    """mesh: luminance of rays that hit nothing (procedural worlds choose their own)."""
    default_luminance: float | None = None
    """mesh: shade a mesh without colours or texture uniformly at this luminance (else it is an error)."""
    up_axis: str | None = None
    """mesh: the file's up direction, +Z or +Y (null: the format's own, +Y for glTF / GLB, +Z otherwise)."""

    def __post_init__(self):
        require(
            "path",
            self.path,
            self.name != "mesh" or self.path is not None,
            "a mesh file path when world.name is mesh",
        )
        require("sky_luminance", self.sky_luminance, 0 <= self.sky_luminance <= 1, "a luminance in [0, 1]")
        require(
            "default_luminance",
            self.default_luminance,
            self.default_luminance is None or 0 <= self.default_luminance <= 1,
            "None or a luminance in [0, 1]",
        )
        require("up_axis", self.up_axis, self.up_axis in (None, "+Z", "+Y", "+z", "+y"), "null, +Z or +Y")


@dataclass
class RenderConfig:
    """The ray-cast backend."""

    backend: str = "embree-mp"
    """embree (one core), embree-mp (all cores, worker processes), warp (CUDA or CPU)."""
    workers: int | None = None
    """embree-mp: worker processes besides the main one (default: cores - 1)."""

    def __post_init__(self):
        require("workers", self.workers, self.workers is None or self.workers >= 0, "an integer >= 0")


@dataclass
class SimConfig:
    """The batched simulator."""

    batch_size: int = 256
    """Number of bodies simulated together."""
    clearance: float = 0.3
    """Random poses keep at least this distance from every surface, m."""

    def __post_init__(self):
        require("batch_size", self.batch_size, self.batch_size >= 1, "an integer >= 1")
        require("clearance", self.clearance, self.clearance >= 0, "a distance >= 0 m")


@dataclass
class ControlConfig:
    """The control law and its gains (e = k_p (g - y) - k_d y_dot; see hebbvision.control.laws)."""

    law: str = "pd"
    """none, damping-rot, damping-trans, damping, flow-exact, flow, pd, photometric (known geometry)."""
    k_p: float = 1.0
    """Proportional gain (the photometric servo's lambda)."""
    k_d: float = 0.5
    """Derivative gain, s."""
    alpha: float = 0.2
    """alpha of Condition 3 / Props. 4, 6, 7, 1/m: stands in for the unknown nearness."""
    lm_damping: float = 0.01
    """photometric: Levenberg-Marquardt damping of the Gauss-Newton step."""
    precision: Literal["auto", "float32", "bfloat16"] = "auto"
    """Learned (dense) laws: dtype of the (B, n) @ (n, 3n) product. bfloat16 (float32 accumulation) is
    native on CPUs with AMX/AVX512-BF16 and on GPUs of compute capability >= 8, where auto picks it, and
    float32 elsewhere; the flights differ from float32's only slightly (benchmarks/README.md)."""

    def __post_init__(self):
        require("k_p", self.k_p, self.k_p >= 0, "a gain >= 0")
        require("k_d", self.k_d, self.k_d >= 0, "a gain >= 0 s")
        require("alpha", self.alpha, self.alpha > 0, "alpha > 0 1/m")
        require("lm_damping", self.lm_damping, self.lm_damping >= 0, "a damping >= 0")
