"""Learning the control tensors: Hebbian bootstrapping (Algorithm 1) and its train program."""

from .bootstrap import Bootstrapper, HeldOut, Plan, learned_controller, prop9_correlations
from .calibration import Reservoir, calibration_factor
from .hebbian import HebbianAccumulator
from .train import train

__all__ = [
    "Bootstrapper",
    "HebbianAccumulator",
    "HeldOut",
    "Plan",
    "Reservoir",
    "calibration_factor",
    "learned_controller",
    "prop9_correlations",
    "train",
]
