"""Standard change detectors beside the tempered Bayes rule, and detection metrics that tell the truth.

Pure, batched numpy functions (batch axis first); the rules are also detector components of the
engine's step (numpy reference and compiled form), so ``simulate(model, batch,
detector=CusumDetector(h=5.0))`` runs them in closed loop:

- :mod:`.statistics` — CUSUM, Shiryaev–Roberts / Bayesian Shiryaev, window-limited GLR, the
  sliding-window LR, and on normalised innovations the windowed χ² test and the GLR for a bias of
  unknown magnitude, one step at a time over a batch of log-likelihoods; a decision as a floored
  one-hot belief.
- :mod:`.components` — the registered ``detector`` components (``cusum``, ``shiryaev_roberts``,
  ``window_glr``, ``chi2_window``, ``bias_glr``, ``oracle``): parameters, field-naming checks,
  numpy reference;
- :mod:`.compiled` — their compiled lane forms.
- :mod:`.imm` — the interacting multiple model filter with mixing; :mod:`.imm_components` — it as
  the ``imm`` observer and ``imm`` detector of the closed loop.
- :mod:`.runmetrics` — the ``detection`` metric component: the paper's metrics plus false alarms
  counted in the step (no traces needed).
- :mod:`.metrics` — per-switch delay, detected, pre-held and missed switches, false alarms, ARL₀,
  switch-pooled summaries, operating curves.
- :mod:`.replay` — detectors replayed on recorded log-likelihood traces.
- :mod:`.precheck` — the detectability pre-check (expected evidence drift, no simulation).
- :mod:`.classical` — Siegmund's and Wald's approximations for CUSUM.

See docs/detectors.md.
"""

from __future__ import annotations

from .classical import first_alarm_times, siegmund_arl, wald_delay
from .components import (
    BiasGLRDetector,
    ChangeDetector,
    Chi2WindowDetector,
    CusumDetector,
    OracleDetector,
    ShiryaevRobertsDetector,
    WindowGLRDetector,
)
from .imm import IMMState, imm_combine, imm_filter, imm_init, imm_mix, imm_probabilities, imm_step
from .imm_components import IMMBank, IMMDetector, imm_transition
from .metrics import (
    ARL0,
    DetectionSummary,
    RunRecords,
    SwitchRecords,
    arl0,
    belief_holds,
    decision_holds,
    detection_records,
    operating_curve,
    summarise,
)
from .precheck import (
    DriftReport,
    UndetectableSwitchWarning,
    bayes_evidence_needed,
    detectability,
    warn_undetectable,
)
from .replay import replay_holds, replay_rule, replay_tempered_bayes
from .runmetrics import FALSE_ALARM_FIELDS, DetectionMetrics
from .statistics import (
    bias_glr_init,
    bias_glr_step,
    chi2_window_init,
    chi2_window_step,
    cusum_init,
    cusum_step,
    decision_belief,
    normalised_innovations,
    run_rule,
    shiryaev_init,
    shiryaev_step,
    window_glr_init,
    window_glr_step,
)

__all__ = [
    "ARL0",
    "BiasGLRDetector",
    "Chi2WindowDetector",
    "bias_glr_init",
    "bias_glr_step",
    "chi2_window_init",
    "chi2_window_step",
    "normalised_innovations",
    "ChangeDetector",
    "CusumDetector",
    "DetectionMetrics",
    "DetectionSummary",
    "FALSE_ALARM_FIELDS",
    "DriftReport",
    "IMMBank",
    "IMMDetector",
    "IMMState",
    "OracleDetector",
    "RunRecords",
    "ShiryaevRobertsDetector",
    "SwitchRecords",
    "UndetectableSwitchWarning",
    "WindowGLRDetector",
    "arl0",
    "bayes_evidence_needed",
    "belief_holds",
    "cusum_init",
    "cusum_step",
    "decision_belief",
    "decision_holds",
    "detectability",
    "detection_records",
    "first_alarm_times",
    "imm_combine",
    "imm_filter",
    "imm_init",
    "imm_mix",
    "imm_probabilities",
    "imm_step",
    "imm_transition",
    "operating_curve",
    "replay_holds",
    "replay_rule",
    "replay_tempered_bayes",
    "run_rule",
    "shiryaev_init",
    "shiryaev_step",
    "siegmund_arl",
    "summarise",
    "wald_delay",
    "warn_undetectable",
    "window_glr_init",
    "window_glr_step",
]
