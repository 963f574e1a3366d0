"""A hostile user's corpus: single-field edits of examples/paper.toml and examples/motor.toml.

Every case is one semantic edit (a non-finite or extreme entry, a zero or huge covariance or
weight, an absurd horizon, seed count or β, a degenerate schedule, identical modes, an
unstabilisable or undetectable plant) and one of three expectations:

- ``refuse(field)``: exit status 2, exactly one line on stderr, starting with
  ``dcgame run: error: <field>``, no traceback, and the output folder not created. Refusals are
  checked with ``--check`` where the refusal is made by validation (fast), and by a real run
  otherwise.
- ``runs()``: exit status 0 on a shrunken study (short horizon, two seeds, two r_s); every
  table is finite except in rows whose run is flagged diverged (``diverged_at``), or a
  detection flagged failed.
- ``warns(field)``: like ``runs()``, and a one-line warning on stderr naming the field.

Nothing here copies output of the code under test: the expectations are written from what the
value means.
"""

from __future__ import annotations

import copy
import math
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest

from dcgame.cli import main
from dcgame.studyfile import dumps_toml, load_study_file

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
NAN, INF = math.nan, math.inf


@dataclass(frozen=True)
class Case:
    """One hostile edit of an example study file and what must happen."""

    id: str
    base: str  # "paper" or "motor"
    edit: Callable[[dict[str, Any]], None]
    expect: str  # "refuse", "runs" or "warns"
    field: str = ""  # the field the stderr line must start with (refuse, warns)
    check_only: bool = True  # refusals made by validation: `--check` suffices


def _walk(data: Any, path: str) -> tuple[Any, Any]:
    """(container, key) of a dotted path with [i] indices, e.g. plant.modes[0].A[1][2]."""
    tokens = re.findall(r"[^.\[\]]+|\[\d+\]", path)
    target = data
    for token in tokens[:-1]:
        target = target[int(token[1:-1])] if token.startswith("[") else target[token]
    last = tokens[-1]
    return target, (int(last[1:-1]) if last.startswith("[") else last)


def setter(path: str, value: Any) -> Callable[[dict[str, Any]], None]:
    def edit(data: dict[str, Any]) -> None:
        container, key = _walk(data, path)
        container[key] = copy.deepcopy(value)

    return edit


def deleter(path: str) -> Callable[[dict[str, Any]], None]:
    def edit(data: dict[str, Any]) -> None:
        container, key = _walk(data, path)
        del container[key]

    return edit


def both(*edits: Callable[[dict[str, Any]], None]) -> Callable[[dict[str, Any]], None]:
    def edit(data: dict[str, Any]) -> None:
        for e in edits:
            e(data)

    return edit


def refuse(id: str, base: str, edit, field: str, *, check_only: bool = True) -> Case:
    return Case(id, base, edit, "refuse", field, check_only)


def runs(id: str, base: str, edit) -> Case:
    return Case(id, base, edit, "runs")


def warns(id: str, base: str, edit, field: str) -> Case:
    return Case(id, base, edit, "warns", field)


def copy_mode(src: int, dst: int) -> Callable[[dict[str, Any]], None]:
    def edit(data: dict[str, Any]) -> None:
        modes = data["plant"]["modes"]
        for key in ("A", "B", "C"):
            modes[dst][key] = copy.deepcopy(modes[src][key])

    return edit


def scale_mode(key: str, factor: float, modes: range | None = None) -> Callable[[dict[str, Any]], None]:
    def edit(data: dict[str, Any]) -> None:
        for i, mode in enumerate(data["plant"]["modes"]):
            if modes is None or i in modes:
                mode[key] = (np.asarray(mode[key], dtype=float) * factor).tolist()

    return edit


def _matrix_cases() -> list[Case]:
    cases = []
    for base, n_modes in (("paper", 2), ("motor", 3)):
        for i in range(n_modes):
            for key in ("A", "B", "C"):
                where = f"plant.modes[{i}].{key}"
                for label, value in (("nan", NAN), ("inf", INF), ("huge", 1e300), ("tiny", 1e-300)):
                    if base == "motor" and i == 2 and label in ("inf",):
                        continue
                    cases.append(
                        refuse(f"{base}-{where}-{label}", base, setter(f"{where}[0][0]", value), where)
                    )
            where = f"plant.modes[{i}].A"
            cases.append(refuse(f"{base}-mode{i}-A-not-square", base, setter(where, [[1.0, 0.0]] * 3), where))
    return cases


def _covariance_cases() -> list[Case]:
    cases = []
    # paper: scalar covariances; motor: diagonals
    for base, W, V, S, Q in (
        ("paper", 0.01, 0.03, 0.12, 2.0),
        ("motor", [1e-4, 1e-2, 1e-4], [1e-4, 1e-4], [4e-4, 4e-4], [10.0, 0.1, 0.01]),
    ):

        def like(template: Any, value: float) -> Any:
            return [value] * len(template) if isinstance(template, list) else value

        for key, template, definite in (("W", W, False), ("V", V, True), ("likelihood_cov", S, True),
                                        ("Q", Q, False)):  # fmt: skip
            field = f"plant.{key}"
            cases.append(refuse(f"{base}-{key}-nan", base, setter(field, like(template, NAN)), field))
            cases.append(refuse(f"{base}-{key}-negative", base, setter(field, like(template, -1.0)), field))
            cases.append(refuse(f"{base}-{key}-huge", base, setter(field, like(template, 1e300)), field))
            cases.append(refuse(f"{base}-{key}-tiny", base, setter(field, like(template, 1e-300)), field))
            if definite:
                cases.append(refuse(f"{base}-{key}-zero", base, setter(field, like(template, 0.0)), field))
        # ill-conditioned positive definite covariances
        p = 2
        cases.append(
            refuse(f"{base}-V-ill-conditioned", base, setter("plant.V", [1.0, 1e-14][:p]), "plant.V")
        )
        where = "plant.likelihood_cov"
        cases.append(refuse(f"{base}-likelihood-ill-conditioned", base, setter(where, [1.0, 1e-14]), where))
        cases.append(refuse(f"{base}-V-not-symmetric", base, setter("plant.V", [[1.0, 0.5], [0.0, 1.0]]),
                            "plant.V"))  # fmt: skip
        # zero process noise and a zero state weight are legitimate
        cases.append(runs(f"{base}-W-zero", base, setter("plant.W", like(W, 0.0))))
        cases.append(runs(f"{base}-V-small", base, setter("plant.V", like(V, 1e-12))))
        cases.append(runs(f"{base}-W-large", base, setter("plant.W", like(W, 1e6))))
        cases.append(refuse(f"{base}-x0-nan", base, setter("plant.x0", [NAN, 0.0, 0.0]), "plant.x0"))
        cases.append(refuse(f"{base}-x0-huge", base, setter("plant.x0", [1e300, 0.0, 0.0]), "plant.x0"))
        cases.append(refuse(f"{base}-x0-wrong-size", base, setter("plant.x0", [1.0, 0.0]), "plant.x0"))
        cases.append(runs(f"{base}-x0-large-diverges", base, setter("plant.x0", [1e12, 0.0, 0.0])))
    return cases


def _weight_cases() -> list[Case]:
    cases = []
    for base, baseline in (("paper", 0.25), ("motor", 0.01)):

        def grid(values: list[float], first: float | None = None) -> Callable[[dict[str, Any]], None]:
            return both(setter("controller.r_s", values),
                        setter("controller.baseline_r_s", values[0] if first is None else first))  # fmt: skip

        cases += [
            refuse(f"{base}-r_s-underflow", base, grid([1e-300, 1.0]), "controller.r_s[0]"),
            refuse(f"{base}-r_s-overflow", base, grid([baseline, 1e300]), "controller.r_s[1]"),
            refuse(f"{base}-r_s-tiny-for-plant", base, grid([1e-25, 1.0]), "controller.r_s[0]"),
            refuse(f"{base}-r_s-huge-for-plant", base, grid([baseline, 1e40]), "controller.r_s[1]"),
            refuse(f"{base}-r_s-zero", base, grid([0.0, 1.0], 1.0), "controller.r_s[0]"),
            refuse(f"{base}-r_s-negative", base, grid([-1.0, 1.0], 1.0), "controller.r_s[0]"),
            refuse(f"{base}-r_s-nan", base, grid([NAN, 1.0], 1.0), "controller.r_s[0]"),
            refuse(f"{base}-r_s-empty", base, setter("controller.r_s", []), "controller.r_s"),
            refuse(f"{base}-r_s-duplicate", base, grid([1.0, 1.0]), "controller.r_s"),
            refuse(
                f"{base}-baseline-outside-grid",
                base,
                setter("controller.baseline_r_s", 3.0),
                "controller.baseline_r_s",
            ),  # fmt: skip
            refuse(
                f"{base}-baseline-nan",
                base,
                setter("controller.baseline_r_s", NAN),
                "controller.baseline_r_s",
            ),
            refuse(f"{base}-R-indefinite", base, setter("controller.R", -1.0), "controller.R"),
            refuse(f"{base}-R-huge", base, setter("controller.R", 1e300), "controller.R"),
            runs(f"{base}-r_s-wide-but-solvable", base, grid([baseline * 1e-3, baseline * 1e3])),
        ]
    return cases


def _detector_cases() -> list[Case]:
    cases = []
    for base in ("paper", "motor"):
        cases += [
            refuse(f"{base}-floor-negative", base, setter("detector.floor", -0.1), "detector.floor"),
            refuse(f"{base}-floor-too-big", base, setter("detector.floor", 0.5), "detector.floor"),
            refuse(f"{base}-floor-nan", base, setter("detector.floor", NAN), "detector.floor"),
            runs(f"{base}-floor-zero", base, setter("detector.floor", 0.0)),
            runs(f"{base}-floor-tiny", base, setter("detector.floor", 1e-300)),
            refuse(f"{base}-threshold-zero", base, setter("detector.threshold", 0.0), "detector.threshold"),
            refuse(f"{base}-threshold-one", base, setter("detector.threshold", 1.0), "detector.threshold"),
            refuse(f"{base}-threshold-inf", base, setter("detector.threshold", INF), "detector.threshold"),
            runs(f"{base}-threshold-tiny", base, setter("detector.threshold", 1e-300)),
            refuse(
                f"{base}-initial-weight-zero",
                base,
                setter("detector.initial_weight", 0.0),
                "detector.initial_weight",
            ),  # fmt: skip
            refuse(
                f"{base}-initial-weight-inf",
                base,
                setter("detector.initial_weight", INF),
                "detector.initial_weight",
            ),  # fmt: skip
            runs(f"{base}-initial-weight-huge", base, setter("detector.initial_weight", 1e300)),
            runs(f"{base}-initial-weight-tiny", base, setter("detector.initial_weight", 1e-300)),
        ]
    beta_paths = {"paper": "scenarios[2].beta", "motor": "detector.beta"}
    for base, path in beta_paths.items():
        cases += [
            refuse(f"{base}-beta-zero", base, setter(path, 0.0), f"{path}"),
            refuse(f"{base}-beta-negative", base, setter(path, [-1.0]), f"{path}[0]"),
            refuse(f"{base}-beta-nan", base, setter(path, NAN), f"{path}"),
            refuse(f"{base}-beta-duplicate", base, setter(path, [4.0, 4.0]), f"{path}"),
            runs(f"{base}-beta-huge", base, setter(path, 1e300)),
            runs(f"{base}-beta-tiny", base, setter(path, 1e-300)),
        ]
    cases.append(refuse("motor-transition-rows", "motor",
                        setter("scenarios[3].detector", {"transition": [[0.5, 0.5, 0.5]] * 3}),
                        "scenarios[3].detector.transition"))  # fmt: skip
    return cases


def _run_size_cases() -> list[Case]:
    cases = []
    for base, seeds in (("paper", "parts[1].seeds"), ("motor", "seeds")):
        cases += [
            refuse(f"{base}-horizon-zero", base, setter("horizon", 0), "horizon"),
            refuse(f"{base}-horizon-negative", base, setter("horizon", -5), "horizon"),
            refuse(f"{base}-horizon-fraction", base, setter("horizon", 10.5), "horizon"),
            refuse(f"{base}-horizon-string", base, setter("horizon", "600"), "horizon"),
            refuse(f"{base}-horizon-absurd", base, setter("horizon", 10**15), "horizon"),
            refuse(f"{base}-horizon-too-long-for-memory", base, setter("horizon", 10**9), "horizon"),
            runs(f"{base}-horizon-one", base, setter("horizon", 1)),
            refuse(f"{base}-seeds-count-zero", base, setter(f"{seeds}.count", 0), f"{seeds}.count"),
            refuse(f"{base}-seeds-count-absurd", base, setter(f"{seeds}.count", 10**11), f"{seeds}.count"),
            refuse(f"{base}-seeds-start-negative", base, setter(f"{seeds}.start", -1), f"{seeds}.start"),
            refuse(f"{base}-seeds-beyond-int64", base, setter(f"{seeds}.start", 2**63 - 1), f"{seeds}"),
            refuse(f"{base}-seeds-list-duplicates", base, setter(seeds, [1, 1]), seeds),
            refuse(f"{base}-seeds-list-empty", base, setter(seeds, []), seeds),
            refuse(
                f"{base}-divergence-bound-zero", base, setter("divergence_bound", 0.0), "divergence_bound"
            ),
            refuse(f"{base}-divergence-bound-nan", base, setter("divergence_bound", NAN), "divergence_bound"),
            runs(f"{base}-divergence-bound-tiny-all-diverge", base, setter("divergence_bound", 1e-300)),
            runs(f"{base}-divergence-bound-huge", base, setter("divergence_bound", 1e300)),
        ]
    return cases


def _schedule_cases() -> list[Case]:
    return [
        refuse("paper-H-zero", "paper", setter("schedules[1].H", 0), "schedules[1].H"),
        refuse("paper-H-negative", "paper", setter("schedules[1].H", -200), "schedules[1].H"),
        refuse("paper-H-nan", "paper", setter("schedules[1].H", NAN), "schedules[1].H"),
        runs("paper-H-one-switches-every-step", "paper", setter("schedules[1].H", 1)),
        runs("paper-H-beyond-horizon", "paper", setter("schedules[1].H", 10**6)),
        refuse("paper-fixed-mode-unknown", "paper", setter("schedules[0].mode", "nope"), "schedules[0].mode"),
        refuse("paper-fixed-mode-out-of-range", "paper", setter("schedules[0].mode", 7), "schedules[0].mode"),
        refuse("motor-cycle-empty", "motor", setter("schedules[1].cycle", []), "schedules[1].cycle"),
        refuse(
            "motor-cycle-unknown-mode",
            "motor",
            setter("schedules[1].cycle", ["nominal", "x"]),
            "schedules[1].cycle[1]",
        ),  # fmt: skip
        runs("motor-cycle-single-mode", "motor", setter("schedules[1].cycle", ["nominal"])),
        refuse(
            "motor-markov-rows",
            "motor",
            setter("schedules[2].transition", [[0.9, 0.0, 0.0]] * 3),
            "schedules[2].transition",
        ),  # fmt: skip
        refuse(
            "motor-markov-negative",
            "motor",
            setter("schedules[2].transition", [[1.5, -0.5, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]),
            "schedules[2].transition",
        ),  # fmt: skip
        refuse("motor-markov-seed-negative", "motor", setter("schedules[2].seed", -1), "schedules[2].seed"),
        runs(
            "motor-markov-absorbing",
            "motor",
            setter("schedules[2].transition", [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]),
        ),
        refuse(
            "paper-switch-times-decreasing",
            "paper",
            setter(
                "schedules[0]",
                {"name": "fixed", "kind": "switch_times", "times": [300, 100], "modes": [1, 0]},
            ),
            "schedules[0].times",
        ),  # fmt: skip
        refuse(
            "paper-switch-times-beyond-horizon",
            "paper",
            setter("schedules[0]", {"name": "fixed", "kind": "switch_times", "times": [10**6], "modes": [1]}),
            "schedules[0].times[0]",
        ),  # fmt: skip
    ]


def _plant_cases() -> list[Case]:
    unstable_uncontrollable = [[[1.5, 0.0, 0.0], [0.0, 0.5, 0.0], [0.0, 0.0, 0.5]]]
    return [
        warns("paper-identical-modes", "paper", copy_mode(0, 1), "plant.modes[0] and plant.modes[1]"),
        warns("motor-identical-modes", "motor", copy_mode(0, 2), "plant.modes[0] and plant.modes[2]"),
        refuse("paper-unstabilisable-B-zero", "paper", scale_mode("B", 0.0), "plant"),
        refuse("motor-unstabilisable-B-zero", "motor", scale_mode("B", 0.0), "plant"),
        refuse(
            "paper-unstabilisable-mode",
            "paper",
            both(
                setter("plant.modes[1].A", unstable_uncontrollable[0]),
                setter("plant.modes[1].B", [[0.0], [1.0], [1.0]]),
            ),
            "plant",
        ),  # fmt: skip
        refuse("paper-undetectable-C-zero", "paper", scale_mode("C", 0.0, range(1, 2)), "plant.modes[1]"),
        refuse("motor-undetectable-C-zero", "motor", scale_mode("C", 0.0, range(0, 1)), "plant.modes[0]"),
        runs("paper-Q-zero", "paper", setter("plant.Q", 0.0)),
        refuse(
            "paper-duplicate-mode-names", "paper", setter("plant.modes[1].name", "nominal"), "plant.modes"
        ),
        refuse("paper-one-mode", "paper", lambda d: d["plant"]["modes"].pop(), "plant.modes"),
        refuse("paper-unknown-key", "paper", setter("horizn", 600), "horizn"),
        refuse("paper-observer-kind", "paper", setter("observer.kind", "oracle"), "observer.kind"),
        refuse("paper-P0-indefinite", "paper", setter("observer.P0", [1.0, -1.0, 1.0]), "observer.P0"),
        refuse("paper-P0-huge", "paper", setter("observer.P0", 1e300), "observer.P0"),
        runs("paper-P0-large", "paper", setter("observer.P0", 1e6)),
        refuse("paper-outputs-columns", "paper", setter("outputs.columns", "all"), "outputs.columns"),
        refuse("paper-plant-missing", "paper", deleter("plant"), "plant"),
    ]


def _name_cases() -> list[Case]:
    """Names end where the name pattern ends: a trailing newline (which ``$`` matched) is refused,
    so no file name or CSV field gets one (issue 33)."""
    cases = []
    for path, value in [("parts[0].name", "part1\n"), ("plant.modes[0].name", "nominal\n"),
                        ("schedules[0].name", "fixed\n"), ("scenarios[0].name", "fixed_beta1\n"),
                        ("parts[1].name", "part2\r\n")]:  # fmt: skip
        slug = path.replace("[", "").replace("]", "").replace(".", "-")
        cases.append(refuse(f"paper-{slug}-{value[-1]!r}", "paper", setter(path, value), path))
    return cases


CASES = _matrix_cases() + _covariance_cases() + _weight_cases() + _detector_cases() + _run_size_cases()
CASES += _schedule_cases() + _plant_cases() + _name_cases()


def test_the_corpus_is_large_and_ids_are_unique() -> None:
    assert len(CASES) >= 100
    assert len({c.id for c in CASES}) == len(CASES)


def shrink(data: dict[str, Any]) -> None:
    """A quick version of the study: horizon ≤ 80 (a later edit may change it), two seeds, two r_s."""
    data["horizon"] = min(int(data.get("horizon", 600)), 80)
    controller = data.setdefault("controller", {})
    r_s = controller.get("r_s", [1.0])
    controller["r_s"] = [r_s[0], r_s[-1]] if len(r_s) > 1 else r_s
    controller["baseline_r_s"] = controller["r_s"][0]
    if "parts" in data:
        data["parts"][1]["seeds"] = {"start": 1018, "count": 2}
    else:
        data["seeds"] = {"start": 1, "count": 2}
    data.setdefault("outputs", {})["figures"] = False


def write_case(case: Case, tmp_path: Path, *, small: bool) -> Path:
    data = load_study_file(EXAMPLES / f"{case.base}.toml")
    if small:
        shrink(data)
    case.edit(data)
    path = tmp_path / "study.toml"
    path.write_text(dumps_toml(data))
    return path


def assert_finite_or_flagged(folder: Path) -> None:
    """Every table is finite, except in rows of a diverged run (flagged) or a failed detection."""
    tables = {p.name: pd.read_csv(p) for p in sorted(folder.glob("*.csv"))}
    assert tables, "no tables written"
    for name, frame in tables.items():
        flagged = np.zeros(len(frame), dtype=bool)
        if "diverged_at" in frame:
            flagged |= frame["diverged_at"].notna().to_numpy()
        if "failed" in frame:
            flagged |= frame["failed"].astype(bool).to_numpy()
        numeric = frame.select_dtypes("number").copy()
        if "relative_cost_pct" in frame and "diverged_at" in frame:
            # 𝒥(r_s) divides by the baseline run of the same seed and scenario: undefined (NaN)
            # when that run diverged, which its own row flags.
            keys = ["seed", "scenario"] if "seed" in frame else ["scenario"]
            base_r = frame["r_s"].min()
            base_flag = frame[frame["r_s"] == base_r].set_index(keys)["diverged_at"].notna()
            lost = base_flag.reindex(
                pd.MultiIndex.from_frame(frame[keys]) if len(keys) > 1 else frame[keys[0]]
            )
            numeric.loc[lost.to_numpy(dtype=bool), "relative_cost_pct"] = 0.0
        if name.endswith("summary.csv"):
            # Quartiles are over the finite seeds; a cell may be NaN only where some seed diverged
            # or failed (counted beside it), never silently.
            counted = np.zeros(len(frame), dtype=bool)
            for column in ("n_diverged", "n_failed"):
                if column in frame:
                    counted |= frame[column].fillna(0).to_numpy() > 0
            flagged |= counted
            # Reversal shares compare a scenario with the fixed one away from the baseline r_s:
            # not applicable (NaN) for the fixed scenario itself and at the baseline.
            na = (
                frame["scenario"].str.startswith("fixed").to_numpy()
                | (frame["r_s"] == frame["r_s"].min()).to_numpy()
            )
            for column in [c for c in numeric.columns if c.startswith("reversal")]:
                numeric.loc[na, column] = 0.0
            # Switch-pooled detection columns (docs/detectors.md): shares are empty without a
            # switch, switch delays without a detected switch, ARL0 with a switch (and inf when
            # no run raised a false alarm) — never silently elsewhere.
            if "switches" in frame:
                none = frame["switches"].to_numpy(dtype=float) == 0
                for column in ("detected_share", "preheld_share", "missed_share"):
                    numeric.loc[none, column] = 0.0
                undetected = none | (frame["detected_share"].fillna(0).to_numpy(dtype=float) == 0)
                for column in ("switch_delay_q25", "switch_delay_median", "switch_delay_q75"):
                    numeric.loc[undetected, column] = 0.0
                arl0 = frame["arl0"].to_numpy(dtype=float)
                numeric.loc[~none | np.isposinf(arl0), "arl0"] = 0.0
                # the pair reference needs two counted seeds; a lost baseline can leave one
                few = frame["n_seeds"].to_numpy(dtype=float) - frame.get("n_baseline_diverged", 0) < 2
                numeric.loc[np.asarray(few), "reversal_share_noise"] = 0.0
        bad = ~np.isfinite(numeric.to_numpy(dtype=float, na_value=np.nan)) & ~flagged[:, None]
        allowed_nan = {"aggregate_delay", "delay", "diverged_at", "H", "cost_ci_low", "cost_ci_high",
                       "delay_ci_low", "delay_ci_high"}  # fmt: skip
        for j, column in enumerate(numeric.columns):
            if column in allowed_nan or column.startswith("delay"):
                continue  # NaN delays mean "no switch detected" and are flagged by failed/n_failed
            rows = np.flatnonzero(bad[:, j])
            assert rows.size == 0, f"{name}: column {column} not finite in unflagged rows {rows[:5]}"


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_hostile_case(case: Case, tmp_path: Path, capsys) -> None:
    out = tmp_path / "out"
    if case.expect == "refuse":
        study = write_case(case, tmp_path, small=not case.check_only)
        argv = ["run", str(study), "--out", str(out), "--no-figures"]
        status = main(argv + (["--check"] if case.check_only else []))
        captured = capsys.readouterr()
        lines = captured.err.strip().splitlines()
        assert status == 2, captured.err
        assert len(lines) == 1, captured.err
        assert lines[0].startswith(f"dcgame run: error: {case.field}"), lines[0]
        assert "Traceback" not in captured.err
        assert not out.exists()
        return
    study = write_case(case, tmp_path, small=True)
    status = main(["run", str(study), "--out", str(out), "--no-figures"])
    captured = capsys.readouterr()
    assert status == 0, captured.err
    assert "Traceback" not in captured.err and "RuntimeWarning" not in captured.err
    # the detectability pre-check's warnings (every run has one, issue 28) are not field warnings
    warnings_ = [line for line in captured.err.splitlines()
                 if ": warning: " in line and "practically undetectable" not in line]  # fmt: skip
    if case.expect == "warns":
        assert len(warnings_) == 1 and warnings_[0].startswith(f"dcgame run: warning: {case.field}"), (
            captured.err
        )
    else:
        assert not warnings_, captured.err
    assert_finite_or_flagged(out)


# --------------------------------------------------------------------------- beyond single-field edits
# (issue 33) a study file's structure, the output folder and the explorer's queries; the
# storage faults themselves (kills, ENOSPC, EROFS, …) are in tests/test_storage_faults.py.

DEEP = [
    ("array-1000", "title = " + "[" * 1000 + "]" * 1000 + "\n", "nested too deeply to read"),
    ("tables-1000", "[" + ".".join(["t"] * 1000) + "]\nx = 1\n", "nested more than 64 levels deep"),
    ("inline-70", "x = " + "{a = " * 70 + "1" + "}" * 70 + "\n", "nested more than 64 levels deep"),
]


@pytest.mark.parametrize(("text", "message"), [d[1:] for d in DEEP], ids=[d[0] for d in DEEP])
def test_hostile_nesting(text: str, message: str, tmp_path: Path, capsys) -> None:
    study = tmp_path / "deep.toml"
    study.write_text(text)
    out = tmp_path / "out"
    assert main(["run", str(study), "--out", str(out), "--check"]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    assert err.startswith(f"dcgame run: error: {study}: ") and message in err, err
    assert not out.exists()


def _folder_home(tmp: Path) -> Path:
    (tmp / "home").mkdir()
    (tmp / "home" / ".bashrc").write_text("# mine\n")
    return tmp / "home"


def _folder_dangling(tmp: Path) -> Path:
    (tmp / "link").symlink_to(tmp / "nowhere")
    return tmp / "link"


def _folder_other_run(tmp: Path) -> Path:
    (tmp / "other").mkdir()
    (tmp / "other" / "manifest.json").write_text('{"command": ["dcgame", "run", "x.toml"], "files": []}')
    (tmp / "other" / "x_summary.csv").write_text("a\n1\n")
    return tmp / "other"


FOLDERS = [
    ("home-folder", _folder_home, "is not empty and holds no run of this study"),
    ("dangling-symlink", _folder_dangling, "is a symbolic link to"),
    ("another-finished-run", _folder_other_run, "holds a different finished run"),
    ("name-too-long", lambda tmp: tmp / ("n" * 300), "File name too long"),
]


@pytest.mark.parametrize(("make", "message"), [f[1:] for f in FOLDERS], ids=[f[0] for f in FOLDERS])
def test_hostile_output_folder(make, message: str, tmp_path: Path, capsys) -> None:
    data = load_study_file(EXAMPLES / "motor.toml")
    shrink(data)
    study = tmp_path / "study.toml"
    study.write_text(dumps_toml(data))
    out = make(tmp_path)
    before = sorted(str(p) for p in tmp_path.rglob("*"))
    assert main(["run", str(study), "--out", str(out), "--no-figures"]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    assert err.startswith("dcgame run: error: --out: ") and message in err, err
    assert sorted(str(p) for p in tmp_path.rglob("*")) == before  # nothing written, nothing removed


QUERIES = [
    ("threshold-above", "threshold=2", "threshold: expected a number in (0, 1), got 2"),
    ("threshold-zero", "threshold=0", "threshold: expected a number in (0, 1), got 0"),
    ("r_s-trailing-commas", "r_s=0.25,,,", "r_s: empty value in '0.25,,,'"),
    ("r_s-leading-comma", "r_s=,0.25,1", "r_s: empty value in ',0.25,1'"),
]


@pytest.mark.parametrize(("query", "message"), [q[1:] for q in QUERIES], ids=[q[0] for q in QUERIES])
def test_hostile_explorer_query(query: str, message: str) -> None:
    from urllib.parse import parse_qs

    from dcgame.errors import DcgameError
    from dcgame.explore import compute

    with pytest.raises(DcgameError) as err:
        compute.parse_params(parse_qs(query, keep_blank_values=True), _explorer_base())
    assert str(err.value).startswith(message), str(err.value)


_BASE: list[Any] = []


def _explorer_base() -> Any:
    from dcgame.explore import compute

    if not _BASE:
        _BASE.append(compute.paper_base())
    return _BASE[0]
