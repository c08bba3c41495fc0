"""Learning the control tensors: Hebbian bootstrapping (Algorithm 1) and the backprop comparison (the same
tensors by gradient descent: policy regression, forward-model regression), each a ``Learner`` that the
train program's one loop drives (``hebbvision.programs.train``)."""

from ..config import Config
from ..sim.simulator import Simulator
from .backprop import ForwardModelRegression, GradientLearner, PolicyRegression
from .bootstrap import Bootstrapper, Episodes, Plan, batch_generator
from .calibration import Reservoir, calibration_factor
from .forming import cross_with_directions, finish_tensors, form_tensors, locality_mask, prop9_correlations
from .hebbian import HebbianAccumulator
from .heldout import MOTIONS, HeldOut, known_geometry_cosines, mean_cosine, velocity_cosines
from .learner import Learner, Snapshot
from .masked import MaskedHebbianAccumulator
from .worlds import EpisodeWorlds

__all__ = [
    "MOTIONS",
    "Bootstrapper",
    "EpisodeWorlds",
    "Episodes",
    "ForwardModelRegression",
    "GradientLearner",
    "HebbianAccumulator",
    "HeldOut",
    "Learner",
    "MaskedHebbianAccumulator",
    "Plan",
    "PolicyRegression",
    "Reservoir",
    "Snapshot",
    "batch_generator",
    "calibration_factor",
    "cross_with_directions",
    "finish_tensors",
    "form_tensors",
    "known_geometry_cosines",
    "locality_mask",
    "make_learner",
    "mean_cosine",
    "prop9_correlations",
    "velocity_cosines",
]


def make_learner(cfg: Config, sim: Simulator, rank: int = 0, world_size: int = 1) -> Learner:
    """The learner of ``bootstrap.method`` (and ``backprop.recipe``) on ``sim``, the learning simulator."""
    if cfg.bootstrap.method == "hebbian":
        return Bootstrapper(cfg, sim, rank, world_size)
    recipes = {"policy": PolicyRegression, "model": ForwardModelRegression}
    return recipes[cfg.backprop.recipe](cfg, sim, world_size)
