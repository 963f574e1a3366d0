"""Remedies for resilience-induced blindness, as pure batched functions (issue 11).

- :mod:`.trust_region`: the exact trust-region subproblem solver (any m; closed form for m = 1).
- :mod:`.active`: one-step active input design (dual effect), :class:`ActiveDesign`.
"""

from __future__ import annotations

from .active import ActiveDesign, active_input_design, divergence_objective, divergence_quadratic
from .trust_region import maximise_on_ball, maximise_on_interval, solve_trust_region

__all__ = [
    "ActiveDesign",
    "active_input_design",
    "divergence_objective",
    "divergence_quadratic",
    "maximise_on_ball",
    "maximise_on_interval",
    "solve_trust_region",
]
