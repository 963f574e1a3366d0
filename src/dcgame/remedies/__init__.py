"""Remedies for resilience-induced blindness, as pure batched functions (issue 11).

Each remedy is a frozen parameter dataclass (a registered :class:`~dcgame.components.base.Component`,
so study files can name it) plus pure per-step functions over a batch, inputs (N, …) → outputs
(N, …), ready to be wrapped by the pluggable step:

- :mod:`.trust_region`: the exact trust-region subproblem (any m; closed form for m = 1).
- :mod:`.active`: one-step active input design (dual effect), :class:`ActiveDesign`.
- :mod:`.mjls`: Markov-jump LQR (coupled Riccati equations), :class:`MarkovJumpLQR`.
- :mod:`.robust`: one gain that stabilises every mode, :class:`RobustGain`.
- :mod:`.probing`: dither from its own CRN stream and belief-triggered probing,
  :class:`Dither`, :class:`BeliefProbing`.
- :mod:`.costs`: state cost, control and probing energy, LQ cost from traces.

See docs/remedies.md.
"""

from __future__ import annotations

from .active import ActiveDesign, active_input_design, apply_probe, divergence_objective, divergence_quadratic
from .costs import (
    COST_FIELDS,
    FALSE_ALARM_FIELD,
    CostMetrics,
    TraceCosts,
    control_energy,
    cost_summary,
    lq_cost,
    probe_energy,
    state_cost,
    trace_costs,
)
from .mjls import (
    MarkovJumpLQR,
    belief_weighted_input,
    coupled_lyapunov,
    coupled_riccati,
    coupled_riccati_residual,
    map_mode,
    mean_square_radius,
    mjls_gains,
    mode_estimate,
    mode_input,
)
from .probing import (
    DITHER_KEY,
    BeliefProbing,
    Dither,
    DitherStream,
    dither_for_seeds,
    dither_generator,
    dither_noise,
    entropy_trigger,
    evidence_trigger,
    evidence_window_init,
    evidence_window_step,
    excite,
)
from .robust import (
    RobustGain,
    check_stabilises,
    closed_loop_radii,
    robust_gain,
    robust_gains,
    worst_case_cost,
)
from .trust_region import maximise_on_ball, maximise_on_interval, solve_trust_region

__all__ = [
    "ActiveDesign",
    "active_input_design",
    "apply_probe",
    "divergence_objective",
    "divergence_quadratic",
    "COST_FIELDS",
    "FALSE_ALARM_FIELD",
    "CostMetrics",
    "cost_summary",
    "TraceCosts",
    "control_energy",
    "lq_cost",
    "probe_energy",
    "state_cost",
    "trace_costs",
    "MarkovJumpLQR",
    "belief_weighted_input",
    "coupled_lyapunov",
    "coupled_riccati",
    "coupled_riccati_residual",
    "map_mode",
    "mean_square_radius",
    "mjls_gains",
    "mode_estimate",
    "mode_input",
    "DITHER_KEY",
    "BeliefProbing",
    "Dither",
    "DitherStream",
    "dither_for_seeds",
    "dither_generator",
    "dither_noise",
    "entropy_trigger",
    "evidence_trigger",
    "evidence_window_init",
    "evidence_window_step",
    "excite",
    "RobustGain",
    "check_stabilises",
    "closed_loop_radii",
    "robust_gain",
    "robust_gains",
    "worst_case_cost",
    "maximise_on_ball",
    "maximise_on_interval",
    "solve_trust_region",
]
