"""hebbvision: purely visual pose stabilization with bootstrappable, bio-plausible control laws.

A batched torch simulator of a fully actuated rigid body on SE(3) that sees 3D worlds through the
*Drosophila* compound eye, the control laws of Han, Censi, Straw & Murray as one tensor controller,
and Hebbian bootstrapping of its control tensors.
"""

from .config import Config, ConfigError, load_config, save_config
from .dynamics import BodyParams, BodyState, NonFiniteStateError, RigidBody

__version__ = "0.1.0"

__all__ = [
    "BodyParams",
    "BodyState",
    "Config",
    "ConfigError",
    "NonFiniteStateError",
    "RigidBody",
    "__version__",
    "load_config",
    "save_config",
]
