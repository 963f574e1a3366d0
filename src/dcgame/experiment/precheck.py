"""The detectability pre-check of a study, before any simulation.

It runs for every study (``dcgame run``, ``remedies``, ``codesign --study``, the explorer): for
every listed detector of ``[[detectors]]`` or, without that table, for the detector rules the
scenarios run (:func:`precheck_entries`: the default tempered-Bayes rule with the study's
settings, or each scenario's own rule), every switch j → i that the study's schedules make and every r_s,
:func:`dcgame.changedetection.detectability` gives the expected evidence drift right after the
switch (plant in mode i, controller still on the believed mode j's gain, the observer bank
running): the exact stationary drift where that loop is stable, else the growth rate and the
mean evidence accumulated from the state at the switch. Rows with switch ``j->j`` are the
false-alarm side (a wrong alternative's evidence while the true and believed modes agree).

A switch is **practically undetectable** for a detector when the mean evidence accumulated over
its dwell time stays below the evidence the detector needs: h for CUSUM, Shiryaev–Roberts
(h = log A) and the window GLR, and for the tempered-Bayes family the evidence from the floored
posterior to the threshold, (log((1 − ε)/ε) + log(c/(1 − c)))/β
(:func:`dcgame.changedetection.bayes_evidence_needed`, two-mode formula). The dwell of a switch is
the median number of steps the schedules stay in the new mode after it. A rule without an
evidence level (the IMM, the χ² and bias-GLR tests on innovations, whose h bounds another
statistic, a plug-in) is reported as "not pre-checked" in a note, never skipped
silently; the oracle needs no evidence.
"""

from __future__ import annotations

from collections import defaultdict
from typing import Any

import numpy as np
import pandas as pd

from ..errors import DcgameError
from .spec import TEMPERED_FAMILY, DetectorEntry, StudyConfig

__all__ = ["PRECHECK_COLUMNS", "schedule_dwells", "evidence_needed", "precheck_entries", "precheck_table",
           "sweep_precheck", "undetectable_lines"]  # fmt: skip

PRECHECK_COLUMNS = ["detector", "rule", "h", "switch", "alternative", "r_s", "dwell", "stable",
                    "spectral_radius", "drift", "llr_sd", "evidence_at_dwell", "expected_cusum_delay",
                    "mean_evidence_time", "undetectable"]  # fmt: skip


def schedule_dwells(config: StudyConfig) -> dict[tuple[int, int], int]:
    """``{(j, i): dwell}`` over the switches of every scenario's schedule (a Markov schedule by its
    own realisation), dwell the median steps in mode i after a switch j → i; plus ``(j, j)`` for
    every mode j the schedules visit, with the longest stay in j (the false-alarm side)."""
    dwells: dict[tuple[int, int], list[int]] = defaultdict(list)
    stays: dict[int, int] = defaultdict(int)
    for scenario in config.scenarios:
        modes = np.asarray(scenario.schedule.modes(config.horizon), dtype=np.int64)
        edges = np.flatnonzero(modes[1:] != modes[:-1]) + 1
        bounds = np.r_[0, edges, modes.size]
        for start, stop in zip(bounds[:-1], bounds[1:], strict=True):
            stays[int(modes[start])] = max(stays[int(modes[start])], int(stop - start))
            if start > 0:
                dwells[int(modes[start - 1]), int(modes[start])].append(int(stop - start))
    out = {pair: int(np.median(values)) for pair, values in dwells.items()}
    out.update({(j, j): stay for j, stay in stays.items()})
    return out


def evidence_needed(entry: DetectorEntry, config: StudyConfig) -> float | None:
    """The log-likelihood-ratio evidence ``entry`` needs to act on a switch (see the module
    docstring), or ``None`` when it needs none (the oracle) or has no such level."""
    from ..changedetection import bayes_evidence_needed

    settings = config.detector
    rule = entry.component(settings)
    if entry.rule in TEMPERED_FAMILY:
        floor = settings.floor if rule is None else rule.floor
        betas = [s.beta for s in config.scenarios]
        beta = entry.beta if entry.beta is not None else min(betas)
        if not 0.0 < floor < 0.5:
            return None
        return float(bayes_evidence_needed(floor, settings.threshold, beta))
    h = getattr(rule, "h", None)
    if h is None or not getattr(type(rule), "llr_threshold", True):  # h on another statistic
        return None
    return float(h)


def precheck_entries(config: StudyConfig) -> list[DetectorEntry]:
    """The detectors a study runs, as ``[[detectors]]`` entries: the listed ones, or without that
    table one entry per distinct rule of the scenarios — ``default`` (tempered Bayes with the
    study's settings) for scenarios without a rule of their own, else the rule's name."""
    from .spec import to_plain

    if config.detectors:
        return list(config.detectors)
    entries: dict[str, DetectorEntry] = {}
    for scenario in config.scenarios:
        rule = scenario.rule
        if rule is None:
            entries.setdefault("default", DetectorEntry("default", "tempered_bayes"))
            continue
        name = type(rule).name
        plain = to_plain(rule) if hasattr(rule, "__dataclass_fields__") else {}
        params = {k: v for k, v in plain.items() if k != "name"}
        entries.setdefault(name, DetectorEntry(name, name, params))
    return list(entries.values())


def precheck_table(config: StudyConfig) -> tuple[pd.DataFrame, list[str]]:
    """The pre-check of every detector the study runs (:func:`precheck_entries`; columns
    :data:`PRECHECK_COLUMNS`) and notes on what could not be checked: a rule without an evidence
    level ("not pre-checked"), a switch whose pre-switch loop is unstable."""
    from ..changedetection import detectability

    dwells = schedule_dwells(config)
    gains = config.observer.gains(config.model, config.horizon)
    rows: list[dict[str, Any]] = []
    notes: list[str] = []
    for entry in precheck_entries(config):
        try:
            h = evidence_needed(entry, config)
        except DcgameError:
            h = None
        if h is None:
            why = "needs no evidence" if entry.rule == "oracle" else "no evidence model for this rule"
            notes.append(f"precheck: detector {entry.name!r} ({entry.rule}) not pre-checked ({why})")
            continue
        for (j, i), dwell in sorted(dwells.items()):
            try:
                reports = detectability(config.model, config.r_s, switches=[(j, i)], h=h, dwell=dwell,
                                        observer_gains=gains)  # fmt: skip
            except DcgameError as exc:
                note = f"precheck: switch {j}->{i} not checked ({exc})"
                if note not in notes:
                    notes.append(note)
                continue
            for report in reports:
                row = report.row()
                rows.append({"detector": entry.name, "rule": entry.rule, "h": h, "dwell": dwell, **row})
    return pd.DataFrame(rows, columns=PRECHECK_COLUMNS), notes


def sweep_precheck(sweep: Any) -> tuple[pd.DataFrame, list[str]]:
    """:func:`precheck_table` of one :class:`~dcgame.experiment.spec.Sweep` (an explorer view, a
    co-design grid): its plant, r_s grid, scenarios, detector settings and observer gains."""
    from types import SimpleNamespace

    gains = sweep.observer_gains

    class _Observer:
        @staticmethod
        def gains(model: Any, horizon: int) -> Any:
            return gains

    config = SimpleNamespace(model=sweep.model, r_s=tuple(sweep.r_s), scenarios=tuple(sweep.scenarios),
                             horizon=sweep.horizon, detector=sweep.detector, detectors=(),
                             observer=_Observer())  # fmt: skip
    return precheck_table(config)  # type: ignore[arg-type]


def undetectable_lines(table: pd.DataFrame, mode_names: tuple[str, ...] | list[str]) -> list[str]:
    """One warning line per (detector, switch) flagged practically undetectable, naming the r_s."""
    lines = []
    flagged = table[table["undetectable"].astype(bool)]
    for (detector, switch), group in flagged.groupby(["detector", "switch"], sort=False):
        a, b = (int(x) for x in switch.split("->"))
        worst = group.loc[group["evidence_at_dwell"].idxmin()]
        r_s = ", ".join(f"{r:g}" for r in group["r_s"])
        lines.append(
            f"warning: detector {detector!r}: switch {mode_names[a]}->{mode_names[b]} is practically "
            f"undetectable at r_s = {r_s} (mean evidence over {int(worst['dwell'])} steps "
            f"{worst['evidence_at_dwell']:.3g} < {worst['h']:.3g} needed)"
        )
    return lines
