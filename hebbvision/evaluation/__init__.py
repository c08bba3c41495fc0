"""Evaluating controllers: closed-loop runs, the Monte Carlo region of attraction, the eval program.

``closed_loop`` (rollout.py) is the building block: a batch of bodies from rest at given poses servoing
to the goal, with per-step errors; ``success`` and ``settling_time`` judge it. ``evaluate`` (program.py)
is ``hebbvision-eval``: every controller on the same initial conditions, summary.json, figures, TensorBoard.
"""

from .controllers import EvalSetupError, Evaluated, build_controllers, checkpoint_identity
from .program import eval_sim_config, evaluate
from .roa import KINDS, Level, initial_poses, level_stats, levels_from_config, wilson_interval
from .rollout import (
    MAX_OMEGA,
    MAX_V,
    Trajectory,
    closed_loop,
    final_errors,
    needs_nearness,
    settling_time,
    success,
)

__all__ = [
    "KINDS",
    "MAX_OMEGA",
    "MAX_V",
    "EvalSetupError",
    "Evaluated",
    "Level",
    "Trajectory",
    "build_controllers",
    "checkpoint_identity",
    "closed_loop",
    "eval_sim_config",
    "evaluate",
    "final_errors",
    "initial_poses",
    "level_stats",
    "levels_from_config",
    "needs_nearness",
    "settling_time",
    "success",
    "wilson_interval",
]
