"""Certificates for every controller of an evaluation, and the gain-matched controllers they define.

``linearize`` certifies each controller as given (``certificate.py``) and the known-geometry PD law (flow
law, first order) as the reference its blocks are compared with. ``match`` scales every controller that
can be scaled (a ``with_output_gains`` method: the tensor controller, the photometric servo) to the same
linearized stiffness and damping; ``entries`` are what summary.json records of it all.
"""

from __future__ import annotations

from ..config import Config
from ..control import law_from_config
from .certificate import Certificate, Probe, block_cosines, certify, gain_matrix, matching_scales, scaled
from .controllers import Evaluated

__all__ = ["entries", "linearize", "match"]


def linearize(cfg: Config, controllers: list[Evaluated], probe: Probe, eye) -> tuple[dict, Certificate]:
    """-> (label -> Certificate of the controller as given, the reference PD law's Certificate)."""
    reference_law = law_from_config(cfg, eye, "pd" if cfg.dynamics.order == "second" else "flow")
    reference = certify(gain_matrix(reference_law.to(cfg.run.device), probe, cfg), cfg)
    return {e.label: certify(gain_matrix(e.module, probe, cfg), cfg) for e in controllers}, reference


def match(controllers: list[Evaluated], certificates: dict, cfg: Config, k_p: float, k_d: float):
    """-> (label -> the controller scaled to stiffness k_p and damping k_d, label -> its scales or None
    when it cannot be scaled: no control)."""
    modules, scales = {}, {}
    for e in controllers:
        if not hasattr(e.module, "with_output_gains"):
            modules[e.label], scales[e.label] = e.module, None
            continue
        sc = matching_scales(certificates[e.label], k_p, k_d)
        modules[e.label] = e.module.with_output_gains(sc["p_a"], sc["d_a"], sc["p_b"], sc["d_b"])
        scales[e.label] = sc
    return modules, scales


def entries(controllers: list[Evaluated], certificates: dict, reference: Certificate, scales, cfg: Config):
    """label -> summary.json entries: the certificate of the law as flown (matched if it was), the one
    as given, the matching scales, and for learned laws the cosine of each block to the PD law's."""
    out = {}
    for e in controllers:
        given = certificates[e.label]
        sc = (scales or {}).get(e.label)
        flown = scaled(given, sc, cfg) if sc is not None else given
        entry = {"certificate": flown.as_dict()}
        if sc is not None:
            entry["gain_matching"] = sc
            entry["certificate_as_given"] = given.as_dict()
        if e.checkpoint is not None:
            entry["block_cosines_to_pd"] = block_cosines(given, reference)
        out[e.label] = entry
    return out
