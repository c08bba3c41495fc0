"""Learning the control tensors: Hebbian bootstrapping (Algorithm 1), the backprop comparison (the same
tensors by gradient descent: policy regression, forward-model regression) and their train program."""

from .backprop import make_learner
from .backprop_model import ForwardModelRegression
from .backprop_policy import PolicyRegression
from .bootstrap import Bootstrapper, HeldOut, Plan, learned_controller, prop9_correlations
from .calibration import Reservoir, calibration_factor
from .hebbian import HebbianAccumulator
from .train import train

__all__ = [
    "Bootstrapper",
    "ForwardModelRegression",
    "HebbianAccumulator",
    "HeldOut",
    "Plan",
    "PolicyRegression",
    "Reservoir",
    "calibration_factor",
    "learned_controller",
    "make_learner",
    "prop9_correlations",
    "train",
]
