"""Held-out states: the common yardstick of every learning rule, and the known-geometry comparison.

A held-out state is a pose near the goal of the main world with a random body velocity; what the eye
sees there is flown through the episode runner for one step of the first-order system on an *ideal eye*
(no photoreceptor filter, no quantization, no noise), so ``y_dot`` is the image motion of that velocity
alone. Learned laws are compared with the known-geometry PD law on these identical inputs.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ..config import Config, ideal_eye_config
from ..control import law_from_config
from ..episodes import Start, constant, fly
from ..geometry import DEG, random_poses_around
from ..simulator import Simulator

__all__ = ["HeldOut", "known_geometry_cosines", "mean_cosine"]


@dataclass
class HeldOut:
    """States near the goal of the main world, for comparing laws on identical inputs.

    y (S, n), y_dot (S, n), g (n,), mu (S, n)
    """

    y: torch.Tensor
    y_dot: torch.Tensor
    g: torch.Tensor
    mu: torch.Tensor

    @staticmethod
    def sample(sim: Simulator, count: int, seed: int) -> HeldOut:
        """``count`` states within 10 deg and 0.2 m of ``sim``'s goal (call it while ``sim`` flies in the
        main world), body velocities of 0.5 rad/s and 0.1 m/s rms per axis; g is ``sim``'s goal image."""
        gen = torch.Generator().manual_seed(seed + 7919)
        goal = sim.goal()
        r, p = random_poses_around(
            goal.rotation, goal.position, count, 10 * DEG, 0.2, exact=False, generator=gen
        )
        omega = 0.5 * torch.randn(count, 3, generator=gen)
        v = 0.1 * torch.randn(count, 3, generator=gen)
        with Simulator(ideal_eye_config(sim.cfg), world=sim.world, eye=sim.eye) as ideal:
            flight = fly(ideal, Start(r, p), 1, constant(omega, v), keep=("y", "y_dot", "mu"), nearness=True)
        y, y_dot, mu = (flight.records[k][0] for k in ("y", "y_dot", "mu"))
        return HeldOut(y, y_dot, goal.y, mu)


def mean_cosine(a: torch.Tensor, b: torch.Tensor) -> float:
    """Mean over rows of the cosine of (S, 3) vectors; scale-free (torch's cosine_similarity clamps the
    norm product at 1e-8, which zeroes fly-scale torques of ~1e-13 N m)."""
    a, b = a.double(), b.double()
    a = a / a.norm(dim=-1, keepdim=True).clamp(min=1e-300)
    b = b / b.norm(dim=-1, keepdim=True).clamp(min=1e-300)
    return float((a * b).sum(-1).mean())


def known_geometry_cosines(cfg: Config, eye, heldout: HeldOut, controller) -> tuple[float, float]:
    """Mean cosine of a learned law's (tau, f) to the known-geometry PD law's (flow law, first order) on
    held-out states: the common yardstick of every learning rule."""
    pd = law_from_config(cfg, eye, "pd" if cfg.dynamics.order == "second" else "flow")
    with torch.no_grad():
        a_l, b_l = controller(heldout.y, heldout.y_dot, heldout.g)
        a_g, b_g = pd(heldout.y, heldout.y_dot, heldout.g, heldout.mu)
    return mean_cosine(a_l, a_g), mean_cosine(b_l, b_g)
