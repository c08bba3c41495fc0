"""Typed configuration: one dataclass per section, YAML files, command-line overrides.

The parser is ``jsonargparse`` (types and unknown keys are checked by it, from these dataclasses);
the impossible-value checks live in each section's ``__post_init__`` and name the key, the value and
what is allowed. The same parser serves the CLI and Python (``load_config``), so a YAML file, a
``--section.key value`` override and a Python call all resolve the same way.
"""

from __future__ import annotations

import dataclasses
import math
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import yaml

__all__ = [
    "BackpropConfig",
    "BootstrapConfig",
    "Config",
    "ConfigError",
    "ControlConfig",
    "DynamicsConfig",
    "EvalConfig",
    "EyeConfig",
    "OpticsConfig",
    "RenderConfig",
    "RunConfig",
    "SimConfig",
    "WorldConfig",
    "build_parser",
    "config_from_dict",
    "config_to_dict",
    "config_yaml",
    "load_config",
    "save_config",
]


class ConfigError(ValueError):
    """A configuration value that is impossible; the message names key, value and what is allowed."""


def require(key: str, value, ok: bool, allowed: str) -> None:
    """Raise ConfigError ``key = value: allowed`` unless ``ok``."""
    if not ok:
        raise ConfigError(f"{key} = {value!r} is not allowed: {allowed}")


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
            len(self.inertia) in (3, 9) and _spd(self.inertia),
            "3 positive diagonal values or 9 values of a symmetric positive-definite matrix, kg m^2",
        )

    def inertia_matrix(self):
        """(3, 3) float64 tensor."""
        import torch

        vals = torch.tensor(self.inertia, dtype=torch.float64)
        return torch.diag(vals) if vals.numel() == 3 else vals.reshape(3, 3)

    def body_params(self, dtype=None, device=None):
        """The ``BodyParams`` of this section."""
        from .dynamics import BodyParams

        inertia = self.inertia_matrix().to(dtype=dtype, device=device)
        return BodyParams(inertia, self.mass, self.damping_rot, self.damping_trans)


@dataclass
class EyeConfig:
    """Which eye: a registered eye map and its options (see ``hebbvision.eye.available_eyes``)."""

    name: str = "buchner71"
    """buchner71 (Drosophila, 1,398 ommatidia), icosphere, fibonacci, pinhole, csv, compoundray."""
    subdivisions: int = 3
    """icosphere: subdivision level (3 -> 642 directions)."""
    n: int = 1398
    """fibonacci: number of directions."""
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

    def __post_init__(self):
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

    def __post_init__(self):
        require("subrays", self.subrays, self.subrays >= 1, "an integer >= 1")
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

    def __post_init__(self):
        require(
            "path",
            self.path,
            self.name != "mesh" or self.path is not None,
            "a mesh file path when world.name is mesh",
        )
        require("sky_luminance", self.sky_luminance, 0 <= self.sky_luminance <= 1, "a luminance in [0, 1]")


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
    ~5x faster on CPUs with AMX/AVX512-BF16 and on GPUs of compute capability >= 8; auto picks it there
    and float32 elsewhere. Measured on the forest checkpoint (48 runs from 10 deg / 0.25 m, 10 s):
    per-run final errors differ from float32 by 0.003 deg / 0.2 mm (median), 0.09 deg / 1.1 cm (max)."""

    def __post_init__(self):
        require("k_p", self.k_p, self.k_p >= 0, "a gain >= 0")
        require("k_d", self.k_d, self.k_d >= 0, "a gain >= 0 s")
        require("alpha", self.alpha, self.alpha > 0, "alpha > 0 1/m")
        require("lm_damping", self.lm_damping, self.lm_damping >= 0, "a damping >= 0")


@dataclass
class BackpropConfig:
    """The backprop comparison (bootstrap.method = backprop): the same controller's tensors learned by
    gradient descent on interaction data from the same simulator and worlds (hebbvision.learning.backprop).

    An episode is one start state flown for bootstrap.duration, as a Hebbian episode is, so budgets in
    episodes compare at equal simulator cost; the policy recipe flies bootstrap.episodes +
    bootstrap.force_episodes episodes (each teaches both tensors), the model recipe exactly the Hebbian
    episodes."""

    recipe: Literal["policy", "model"] = "policy"
    """policy: regress the controller's (tau, f) on a true-state PD teacher near the goal (supervised, as
    the CDC 2009 prior work); model: fit the bilinear forward model y_dot ~ W (command x y) on the Hebbian
    episodes, then form A, B as Algorithm 1 does (index swap, efference-copy calibration)."""
    optimizer: Literal["adam", "sgd"] = "adam"
    """Optimizer of the trainable tensors (sgd: with Nesterov momentum 0.9)."""
    lr: float | None = None
    """Peak learning rate, dimensionless: in units of the step that moves an output by its rms when all
    its features agree (Adam), or of 1 / the loss's largest-curvature bound (SGD), set from the first
    batch so one value serves any eye size. None: 3 for policy, 1 for model (measured)."""
    lr_schedule: Literal["constant", "cosine"] = "cosine"
    """constant, or cosine decay from lr to lr * lr_final over the run's planned optimizer steps."""
    lr_final: float = 0.05
    """cosine: the final learning rate as a fraction of lr."""
    steps_per_batch: int = 32
    """Optimizer steps on each new batch of episodes (minibatches drawn from that batch's samples; 32 x
    512 is about 3 passes over a batch of 256 episodes; measured: 4x the default 8 raised the cosine at
    2,048 episodes from 0.55 to 0.70 (model) and at 1,024 from 0.80 to 0.88 (policy), at ~3x the time)."""
    minibatch: int = 512
    """Samples (time steps of episodes) per optimizer step."""
    weight_decay: float = 1.0e-2
    """L2 penalty on the tensors relative to the mean squared feature, so the fitted model's optimum is
    the Hebbian estimate with bootstrap.ridge = weight_decay (P^-1 normalization). 0 turns it off."""
    teacher_k_p: float | None = None
    """policy: the teacher's proportional gain, 1/s (None: control.k_p, the student's own)."""
    teacher_k_d: float | None = None
    """policy: the teacher's derivative gain, s (None: control.k_d; the student's e fixes the ratio)."""
    rot_range_deg: float = 10.0
    """policy: start attitudes uniform in geodesic distance up to this from the goal, degrees."""
    trans_range: float = 0.2
    """policy: start positions uniform in the ball of this radius around the goal, m."""
    omega_std: float = 0.5
    """policy: start body angular velocity, std of each component, rad/s."""
    v_std: float = 0.1
    """policy: start body linear velocity, std of each component, m/s."""
    settle_steps: int = 5
    """policy: leading steps of each episode not trained on, while the photoreceptor filter (reset to
    rest) catches up with the motion (5 steps: 99 % of the log-normal filter's mass)."""
    val_episodes: int = 64
    """Held-out episodes (their own seeds) for the validation losses."""

    def __post_init__(self):
        require(
            "lr", self.lr, self.lr is None or (math.isfinite(self.lr) and self.lr > 0), "None or a rate > 0"
        )
        require("lr_final", self.lr_final, 0 <= self.lr_final <= 1, "a fraction in [0, 1]")
        require("steps_per_batch", self.steps_per_batch, self.steps_per_batch >= 1, "an integer >= 1")
        require("minibatch", self.minibatch, self.minibatch >= 1, "an integer >= 1")
        require("weight_decay", self.weight_decay, self.weight_decay >= 0, "a relative penalty >= 0")
        for key in ("teacher_k_p", "teacher_k_d"):
            value = getattr(self, key)
            require(key, value, value is None or value >= 0, "None or a gain >= 0")
        require("rot_range_deg", self.rot_range_deg, 0 <= self.rot_range_deg <= 180, "an angle in [0, 180]")
        require("trans_range", self.trans_range, self.trans_range >= 0, "a distance >= 0 m")
        require("omega_std", self.omega_std, self.omega_std >= 0, "a speed >= 0 rad/s")
        require("v_std", self.v_std, self.v_std >= 0, "a speed >= 0 m/s")
        require("settle_steps", self.settle_steps, self.settle_steps >= 0, "an integer >= 0")
        require("val_episodes", self.val_episodes, self.val_episodes >= 1, "an integer >= 1")


@dataclass
class BootstrapConfig:
    """Hebbian bootstrapping (Algorithm 1) and the train program."""

    method: Literal["hebbian", "backprop"] = "hebbian"
    """The train program's learning rule: hebbian (Algorithm 1) or backprop (see the backprop section)."""

    episodes: int = 20000
    """Torque episodes (learn M) in the main world."""
    force_episodes: int = 20000
    """Force episodes (learn N), in worlds of the random collection unless force_worlds = main."""
    duration: float = 0.2
    """T: how long each constant random command is applied, s (from rest)."""
    torque_std: float = 4.0e-12
    """sigma of each torque component, N m (default: ~1.8 rad/s after T for the default body)."""
    force_std: float = 5.0e-6
    """sigma of each force component, N (default: ~0.9 m/s after T, near a fly's top speed)."""
    force_worlds: Literal["collection", "main"] = "collection"
    """Where force episodes run: a random world collection (varied nearness; default) or the main world."""
    collection_size: int = 64
    """Number of worlds in the random collection (cycled)."""
    remark2: bool = False
    """Paper's shortcut (Remark 2): correlate the sensed velocities omega, v instead of tau, f."""
    remark3: bool = False
    """Paper's shortcut (Remark 3): N = s x M from the known directions (so not uncalibrated)."""
    normalization: Literal["covariance", "inverse-covariance", "none"] = "inverse-covariance"
    """A = P M (Algorithm 1), A = P^-1 M (whitened, as Censi & Murray's bilinear bootstrapping), or A = M."""
    ridge: float = 1.0e-2
    """inverse-covariance: ridge added to P, relative to its mean variance."""
    decay: float = 1.0
    """Per-batch forgetting factor of the running means (1: plain means)."""
    subrays: int | None = 1
    """Sub-rays per ommatidium while learning (None: optics.subrays). K = 1 is 7x cheaper than the default
    K = 7 and still blurs texture at the acceptance scale through the mip prefilter."""
    centered: bool = True
    """Centre the correlations on the mean image (M = E[a y_dot (y - ybar)]): removes a rank-one error."""
    calibration_samples: int = 2048
    """Learning samples kept to settle the sign and scale of the learned tensors."""
    heldout_states: int = 64
    """Held-out states near the goal for the cosine to the known-geometry law."""
    log_every: int = 8
    """Batches between TensorBoard evaluations (Prop. 9 correlations, cosines, images)."""
    checkpoint_every: int = 32
    """Batches between checkpoints (and at the end and on Ctrl-C)."""

    def __post_init__(self):
        require("episodes", self.episodes, self.episodes >= 1, "an integer >= 1")
        require("force_episodes", self.force_episodes, self.force_episodes >= 0, "an integer >= 0")
        require("duration", self.duration, self.duration > 0, "a duration > 0 s")
        require("torque_std", self.torque_std, self.torque_std > 0, "a torque > 0 N m")
        require("force_std", self.force_std, self.force_std > 0, "a force > 0 N")
        require("collection_size", self.collection_size, self.collection_size >= 1, "an integer >= 1")
        require("decay", self.decay, 0 < self.decay <= 1, "a factor in (0, 1]")
        require("ridge", self.ridge, self.ridge > 0, "a ridge > 0")
        require(
            "calibration_samples", self.calibration_samples, self.calibration_samples >= 16, "at least 16"
        )
        require("heldout_states", self.heldout_states, self.heldout_states >= 1, "an integer >= 1")
        require("subrays", self.subrays, self.subrays is None or self.subrays >= 1, "None or an integer >= 1")
        require("log_every", self.log_every, self.log_every >= 1, "an integer >= 1")
        require("checkpoint_every", self.checkpoint_every, self.checkpoint_every >= 1, "an integer >= 1")


@dataclass
class EvalConfig:
    """The eval program: convergent examples and the Monte Carlo region of attraction (see
    hebbvision.evaluation). Every controller sees the same initial conditions (seeded by run.seed)."""

    controllers: list[str] = field(default_factory=lambda: ["checkpoint", "pd", "photometric", "none"])
    """Controllers to compare: checkpoint (every --checkpoint given) and law names (hebbvision.control)."""
    duration: float = 10.0
    """Length of every run, s, from rest (translation is slow: PD from 0.8 m is at ~0.25 m after 10 s)."""
    rot_levels_deg: list[float] = field(default_factory=lambda: [5.0, 10.0, 20.0, 30.0, 45.0, 60.0, 90.0])
    """Region of attraction: initial rotation errors, deg (exact geodesic angle, random axis; p = goal)."""
    trans_levels_m: list[float] = field(default_factory=lambda: [0.25, 0.5, 0.75, 1.0, 1.5])
    """Region of attraction: initial translation errors, m (exact distance, random clear direction)."""
    joint_levels: list[list[float]] = field(
        default_factory=lambda: [[5.0, 0.25], [10.0, 0.5], [20.0, 0.75], [30.0, 1.0]]
    )
    """Region of attraction: joint initial errors, pairs [rotation deg, translation m]."""
    trials: int = 15
    """Monte Carlo runs per level (16 levels x 15 + the example = 241 runs: one batch of 256)."""
    success_rot_deg: float = 2.0
    """Success: settled rotation error at most this, deg (2x the paper's ~1 deg; PD settles to 0.4-1.1)."""
    success_trans_m: float = 0.2
    """Success: settled translation error at most this, m (PD settles to 5-11 cm; see README)."""
    settle_window: float = 1.0
    """Final error = the largest error over the last settle_window s (settled, not a lucky crossing)."""
    subrays: int | None = 1
    """Sub-rays per ommatidium during evaluation (None: optics.subrays); K = 1 keeps the eval short."""
    example_rot_deg: float = 10.0
    """Convergent example: initial rotation error, deg (the same initial pose for every controller)."""
    example_trans_m: float = 0.25
    """Convergent example: initial translation error, m."""
    gains: Literal["checkpoint", "config"] = "checkpoint"
    """checkpoint: a learned controller keeps the gains it was learned with; config: control.k_p, k_d too."""
    goal_position: list[float] | None = None
    """World-frame goal [x, y, z], m (default: the world's own; a mesh's is its bounding-box centre)."""

    def __post_init__(self):
        require("controllers", self.controllers, len(self.controllers) >= 1, "at least one controller")
        require("duration", self.duration, self.duration > 0, "a duration > 0 s")
        require("trials", self.trials, self.trials >= 1, "an integer >= 1")
        require("success_rot_deg", self.success_rot_deg, self.success_rot_deg > 0, "an angle > 0 deg")
        require("success_trans_m", self.success_trans_m, self.success_trans_m > 0, "a distance > 0 m")
        require(
            "settle_window",
            self.settle_window,
            0 <= self.settle_window < self.duration,
            f"a window in [0, duration = {self.duration}) s",
        )
        require("subrays", self.subrays, self.subrays is None or self.subrays >= 1, "None or an integer >= 1")
        # a level inside the success region would count as a success with no control at all
        require(
            "rot_levels_deg",
            self.rot_levels_deg,
            all(self.success_rot_deg < x <= 180 for x in self.rot_levels_deg),
            f"angles in (success_rot_deg = {self.success_rot_deg}, 180] deg",
        )
        require(
            "trans_levels_m",
            self.trans_levels_m,
            all(x > self.success_trans_m for x in self.trans_levels_m),
            f"distances > success_trans_m = {self.success_trans_m} m",
        )
        require(
            "joint_levels",
            self.joint_levels,
            all(
                len(x) == 2 and self.success_rot_deg < x[0] <= 180 and x[1] > self.success_trans_m
                for x in self.joint_levels
            ),
            "pairs [deg, m] beyond both success thresholds",
        )
        require(
            "rot_levels_deg",
            "all empty",
            bool(self.rot_levels_deg or self.trans_levels_m or self.joint_levels),
            "at least one level among rot_levels_deg, trans_levels_m, joint_levels",
        )
        require("example_rot_deg", self.example_rot_deg, 0 <= self.example_rot_deg <= 180, "[0, 180] deg")
        require("example_trans_m", self.example_trans_m, self.example_trans_m >= 0, "a distance >= 0 m")
        require(
            "goal_position",
            self.goal_position,
            self.goal_position is None or len(self.goal_position) == 3,
            "None or [x, y, z] in m",
        )


def _spd(values: list[float]) -> bool:
    import numpy as np

    m = np.diag(values) if len(values) == 3 else np.asarray(values, dtype=float).reshape(3, 3)
    return bool(np.all(np.isfinite(m)) and np.allclose(m, m.T) and np.all(np.linalg.eigvalsh(m) > 0))


@dataclass
class Config:
    """Every setting of a hebbvision run; sections mirror the package's modules."""

    run: RunConfig = field(default_factory=RunConfig)
    """Seed, device, dtype."""
    dynamics: DynamicsConfig = field(default_factory=DynamicsConfig)
    """The rigid body and its integration."""
    eye: EyeConfig = field(default_factory=EyeConfig)
    """The eye map."""
    optics: OpticsConfig = field(default_factory=OpticsConfig)
    """Acceptance, temporal filter, quantization, noise."""
    world: WorldConfig = field(default_factory=WorldConfig)
    """The 3D world."""
    render: RenderConfig = field(default_factory=RenderConfig)
    """The ray-cast backend."""
    sim: SimConfig = field(default_factory=SimConfig)
    """The batched simulator."""
    control: ControlConfig = field(default_factory=ControlConfig)
    """The control law and gains."""
    bootstrap: BootstrapConfig = field(default_factory=BootstrapConfig)
    """Hebbian bootstrapping and the train program."""
    backprop: BackpropConfig = field(default_factory=BackpropConfig)
    """The backprop comparison (bootstrap.method = backprop)."""
    eval: EvalConfig = field(default_factory=EvalConfig)
    """The eval program: convergent examples and region of attraction."""


def build_parser(prog: str = "hebbvision", description: str = ""):
    """A jsonargparse parser for ``Config``: ``--config FILE.yaml`` then ``--section.key value`` overrides."""
    from jsonargparse import ArgumentParser, set_parsing_settings

    set_parsing_settings(docstring_parse_attribute_docstrings=True)
    parser = ArgumentParser(prog=prog, description=description, allow_abbrev=False)
    parser.add_argument("--config", action="config", help="A YAML config file (see configs/).")
    for name, cls in sections().items():
        parser.add_class_arguments(cls, name, instantiate=False)
    return parser


def sections() -> dict[str, type]:
    """Section name -> its dataclass, in the order of ``Config``'s fields."""
    return {f.name: type(f.default_factory()) for f in dataclasses.fields(Config)}


def config_from_dict(values: dict) -> Config:
    """Nested dict -> Config, running every section's value checks; keys must exist."""
    built = {}
    for name, cls in sections().items():
        given = dict(values.get(name) or {})
        allowed = [g.name for g in dataclasses.fields(cls)]
        unknown = set(given) - set(allowed)
        if unknown:
            raise ConfigError(f"unknown key(s) {sorted(unknown)} in section '{name}'; allowed: {allowed}")
        try:
            built[name] = cls(**given)
        except ConfigError as err:
            raise ConfigError(f"{name}.{err}") from None
    unknown = set(values) - set(built)
    if unknown:
        raise ConfigError(f"unknown section(s) {sorted(unknown)}; allowed: {sorted(built)}")
    return Config(**built)


def config_to_dict(cfg: Config) -> dict:
    return dataclasses.asdict(cfg)


def parse_args(argv: list[str] | None, prog: str, description: str, extra=None) -> tuple[Config, dict]:
    """Parse a program's command line: returns the Config and the program's own extra options.

    ``extra(parser)`` may add program options (e.g. ``--out``); value errors exit with status 2 and
    a message naming the key, as jsonargparse does for unknown keys and wrong types.
    """
    parser = build_parser(prog, description)
    if extra is not None:
        extra(parser)
    ns = parser.parse_args(argv)
    values = ns.as_dict()
    names = sections()
    try:
        cfg = config_from_dict({k: v for k, v in values.items() if k in names})
    except ConfigError as err:
        parser.error(str(err))
    options = {k: v for k, v in values.items() if k not in names and k != "config"}
    return cfg, options


def load_config(path: str | os.PathLike | None = None, overrides: list[str] | tuple[str, ...] = ()) -> Config:
    """Python API: a YAML file plus ``["--dynamics.dt", "0.005", ...]`` overrides -> Config.

    Raises ConfigError (instead of exiting) on an unknown key, wrong type or impossible value.
    """
    parser = build_parser("load_config")
    argv = (["--config", str(path)] if path is not None else []) + list(overrides)
    values = _parse_raising(parser, argv).as_dict()
    return config_from_dict({k: v for k, v in values.items() if k != "config"})


def _parse_raising(parser, argv):
    parser.exit_on_error = False
    try:
        return parser.parse_args(argv)
    except Exception as err:  # jsonargparse raises ArgumentError with the key in its message
        raise ConfigError(f"{err} (every key and its type: hebbvision-train --help)") from None


def config_yaml(cfg: Config) -> str:
    """The resolved config as YAML, sections in ``Config``'s order (run dirs, checkpoints, TensorBoard)."""
    return yaml.safe_dump(config_to_dict(cfg), sort_keys=False)


def save_config(cfg: Config, path: str | os.PathLike) -> Path:
    """Write the resolved config as YAML atomically (temp file + rename); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, config_yaml(cfg))
    return path


def atomic_write_text(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` so that a crash leaves either the old or the new file, never half."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
