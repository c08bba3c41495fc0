"""Held-out states: the common yardstick of every learning rule, and the known-geometry comparison.

A held-out state is a pose near the goal of the main world with a random body velocity; what the eye
sees there is flown through the episode runner for one step of the first-order system on an *ideal eye*
(no photoreceptor filter, no quantization, no noise), so ``y_dot`` is the image motion of that velocity
alone. Learned laws are compared with the known-geometry PD law on these identical inputs, and their
velocity estimates with the true velocities on pure-rotation and pure-translation sets of the same poses
(which isolate the torque and the force tensor).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ..body.geometry import DEG, random_poses_around
from ..config import Config, ideal_eye_config
from ..control import law_from_config
from ..sim.episodes import Start, constant, fly
from ..sim.simulator import Simulator

__all__ = ["MOTIONS", "HeldOut", "known_geometry_cosines", "mean_cosine", "velocity_cosines"]


MOTIONS = ("both", "rotation", "translation")
"""Held-out sets: the same poses with both velocities, with the angular velocity only, the linear only."""


@dataclass
class HeldOut:
    """States near the goal of the main world, for comparing laws on identical inputs.

    y (S, n), y_dot (S, n), g (n,), mu (S, n); omega, v (S, 3) the body velocities that made y_dot
    """

    y: torch.Tensor
    y_dot: torch.Tensor
    g: torch.Tensor
    mu: torch.Tensor
    omega: torch.Tensor
    v: torch.Tensor

    @staticmethod
    def sample(sim: Simulator, count: int, seed: int) -> HeldOut:
        """``count`` states within 10 deg and 0.2 m of ``sim``'s goal (call it while ``sim`` flies in the
        main world), body velocities of 0.5 rad/s and 0.1 m/s rms per axis; g is ``sim``'s goal image."""
        return HeldOut.sample_sets(sim, count, seed, ("both",))["both"]

    @staticmethod
    def sample_sets(sim: Simulator, count: int, seed: int, motions=MOTIONS) -> dict[str, HeldOut]:
        """The held-out sets of ``motions`` (see MOTIONS) on the same ``count`` poses, in one flight."""
        gen = torch.Generator().manual_seed(seed + 7919)
        goal = sim.goal()
        r, p = random_poses_around(
            goal.rotation, goal.position, count, 10 * DEG, 0.2, exact=False, generator=gen
        )
        omega = 0.5 * torch.randn(count, 3, generator=gen)
        v = 0.1 * torch.randn(count, 3, generator=gen)
        keep = {"both": (1.0, 1.0), "rotation": (1.0, 0.0), "translation": (0.0, 1.0)}
        w = torch.cat([keep[m][0] * omega for m in motions])
        u = torch.cat([keep[m][1] * v for m in motions])
        k = len(motions)
        start = Start(r.repeat(k, 1, 1), p.repeat(k, 1))
        with Simulator(ideal_eye_config(sim.cfg), world=sim.world, eye=sim.eye) as ideal:
            flight = fly(ideal, start, 1, constant(w, u), keep=("y", "y_dot", "mu"), nearness=True)
        y, y_dot, mu = (flight.records[key][0].split(count) for key in ("y", "y_dot", "mu"))
        return {
            m: HeldOut(
                y[i], y_dot[i], goal.y, mu[i], w[i * count : (i + 1) * count], u[i * count : (i + 1) * count]
            )
            for i, m in enumerate(motions)
        }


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


def velocity_cosines(controller, rotation: HeldOut, translation: HeldOut) -> tuple[float, float]:
    """The controller's bilinear velocity estimates (``velocity_estimates``: learned tensors calibrated
    to rad/s and m/s; the known-geometry <(Sy) y_dot>, <(grad y) y_dot>) against the true velocities:
    mean cosine of omega_hat to omega on pure-rotation states, of v_hat to v on pure-translation ones."""
    with torch.no_grad():
        w_hat, _ = controller.velocity_estimates(rotation.y, rotation.y_dot)
        _, v_hat = controller.velocity_estimates(translation.y, translation.y_dot)
    return mean_cosine(w_hat, rotation.omega.to(w_hat)), mean_cosine(v_hat, translation.v.to(v_hat))
