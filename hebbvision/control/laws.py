"""The paper's control laws from known geometry, as ``TensorController``s, and the law registry.

| name            | order  | law                                                        | paper   |
|-----------------|--------|------------------------------------------------------------|---------|
| none            | any    | zero command (natural damping only)                        |         |
| damping-rot     | second | tau = -k_d ||I|| <(Sy) y_dot>                               | Prop. 2 |
| damping-trans   | second | f = -k_d alpha m <(grad y) y_dot>                           | Prop. 3 |
| damping         | second | both (joint damping)                                       | Prop. 4 |
| flow-exact      | first  | omega = <(Sy)(g - y)>, v = <mu (grad y)(g - y)> (oracle mu) | Prop. 5 |
| flow            | first  | omega = <(Sy)(g - y)>, v = alpha <(grad y)(g - y)>          | Prop. 6 |
| pd              | second | eq. 8: tau = ||I|| <(Sy) e>, f = alpha m <(grad y) e>       | Prop. 7 |
| photometric     | either | direct visual servoing (Gauss-Newton/LM), see photometric.py|         |

with ``e = k_p (g - y) - k_d y_dot``. Laws whose tensors are learned (``bootstrapped``, ``backprop``)
come from checkpoints (``hebbvision.load_controller``) and use the same module.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import nn

from ..body.dynamics import BodyParams
from .controller import Gains, TensorController
from .photometric import PhotometricServo
from .tensors import GeometricTensor

__all__ = [
    "ORDER",
    "NoControl",
    "available_laws",
    "law_from_config",
    "make_law",
    "needs_nearness",
    "register_law",
    "rotation_tensor",
    "translation_tensor",
]

_LAWS: dict[str, Callable[..., nn.Module]] = {}
ORDER: dict[str, str] = {}
"""Which dynamics order each law commands ("second", "first" or "any")."""


def register_law(name: str, order: str):
    def decorate(factory):
        _LAWS[name], ORDER[name] = factory, order
        return factory

    return decorate


def available_laws() -> list[str]:
    return sorted(_LAWS)


def make_law(
    name: str,
    eye,
    *,
    k_p: float = 1.0,
    k_d: float = 0.5,
    alpha: float = 0.2,
    inertia_norm: float = 1.0,
    mass: float = 1.0,
    order: str = "second",
    **options,
) -> nn.Module:
    """Build law ``name`` for ``eye`` (float32 tensors on the eye's device).

    ``order`` is the simulator's dynamics order; a law for the other order is refused with a message
    that says which order it needs.
    """
    if name not in _LAWS:
        raise ValueError(f"unknown control law {name!r}; available: {', '.join(available_laws())}")
    need = ORDER[name]
    if need not in ("any", order):
        raise ValueError(
            f"law {name!r} commands a {need}-order system, but dynamics.order = {order!r}; "
            f"set --dynamics.order {need} or choose another law"
        )
    return _LAWS[name](
        eye, k_p=k_p, k_d=k_d, alpha=alpha, inertia_norm=inertia_norm, mass=mass, order=order, **options
    )


def rotation_tensor(eye) -> GeometricTensor:
    """A^{uk}_v = w_v S^k_{vu}: contraction <(Sy) e>."""
    return GeometricTensor(eye.rotation_operator(), eye.solid_angles).float()


def translation_tensor(eye) -> GeometricTensor:
    """B^{uk}_v = w_v grad^k_{vu}: contraction <(grad y) e>."""
    return GeometricTensor(eye.gradient_operator(), eye.solid_angles).float()


class NoControl(nn.Module):
    """Zero commands: the body coasts under natural damping (the paper's baseline)."""

    name = "none"

    def forward(self, y, y_dot, g, mu=None):
        zeros = torch.zeros(y.shape[0], 3, dtype=y.dtype, device=y.device)
        return zeros, zeros.clone()


@register_law("none", "any")
def _none(eye, **_):
    return NoControl()


@register_law("damping-rot", "second")
def _damping_rot(eye, k_d, inertia_norm, **_):
    return TensorController(
        rotation_tensor(eye), None, Gains(0.0, k_d, inertia_norm, 0.0), name="damping-rot"
    )


@register_law("damping-trans", "second")
def _damping_trans(eye, k_d, alpha, mass, **_):
    return TensorController(
        None, translation_tensor(eye), Gains(0.0, k_d, 0.0, alpha * mass), name="damping-trans"
    )


@register_law("damping", "second")
def _damping(eye, k_d, alpha, inertia_norm, mass, **_):
    return TensorController(
        rotation_tensor(eye),
        translation_tensor(eye),
        Gains(0.0, k_d, inertia_norm, alpha * mass),
        name="damping",
    )


@register_law("flow-exact", "first")
def _flow_exact(eye, k_p, **_):
    return TensorController(
        rotation_tensor(eye),
        translation_tensor(eye),
        Gains(k_p, 0.0, 1.0, 1.0),
        order="first",
        nearness_weighted=True,
        name="flow-exact",
    )


@register_law("flow", "first")
def _flow(eye, k_p, alpha, **_):
    return TensorController(
        rotation_tensor(eye), translation_tensor(eye), Gains(k_p, 0.0, 1.0, alpha), order="first", name="flow"
    )


@register_law("pd", "second")
def _pd(eye, k_p, k_d, alpha, inertia_norm, mass, **_):
    return TensorController(
        rotation_tensor(eye), translation_tensor(eye), Gains(k_p, k_d, inertia_norm, alpha * mass), name="pd"
    )


@register_law("photometric", "any")
def _photometric(eye, k_p, k_d, inertia_norm, mass, order, alpha=None, **options):
    del alpha  # the servo reads the true nearness instead
    return PhotometricServo(
        eye, gain=k_p, k_d=k_d, inertia_norm=inertia_norm, mass=mass, order=order, **options
    )


def law_from_config(cfg, eye, name: str | None = None) -> nn.Module:
    """The law ``name`` (default ``cfg.control.law``) with the config's gains and body scales."""
    c, d = cfg.control, cfg.dynamics
    inertia_norm = BodyParams.from_config(d).inertia_norm
    options = {"lm_damping": c.lm_damping} if (name or c.law) == "photometric" else {}
    return make_law(
        name or c.law,
        eye,
        k_p=c.k_p,
        k_d=c.k_d,
        alpha=c.alpha,
        inertia_norm=inertia_norm,
        mass=d.mass,
        order=d.order,
        **options,
    )


def needs_nearness(controller: nn.Module) -> bool:
    """Whether ``controller`` reads the true nearness mu (an oracle): then the renderer must produce it."""
    flag = getattr(controller, "needs_nearness", None)
    if flag is not None:
        return bool(flag)
    return isinstance(controller, PhotometricServo) or bool(getattr(controller, "nearness_weighted", False))
