"""The backprop comparison: the controller's tensors learned by gradient descent (``common.py`` explains
both recipes): supervised policy regression (``policy.py``) and forward-model regression (``model.py``)."""

from .common import DEFAULT_LR, GradientLearner
from .model import ForwardModelRegression
from .policy import PolicyRegression, PolicySamples, fly_policy_batch, teacher_velocities

__all__ = [
    "DEFAULT_LR",
    "ForwardModelRegression",
    "GradientLearner",
    "PolicyRegression",
    "PolicySamples",
    "fly_policy_batch",
    "teacher_velocities",
]
