"""Every figure of every command, drawn at column width on the paper preset, on a plant whose
switches no detector can see (``tests/fixtures/studies/undetectable.toml``) and on
``examples/detectors.toml``: no two texts overlap, none leaves the canvas, a panel without a
detected switch says so, fixed schedules are never drawn as delay or reversal curves, and the axis
labels say what is drawn (issue 28, items 6 and 7). Hand-made tables check the marks of the
undetected points and the de-overlapping of labels exactly."""

from __future__ import annotations

import tomllib
import warnings
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
import pytest  # noqa: E402

import dcgame  # noqa: E402
from dcgame.experiment.api import Study  # noqa: E402
from dcgame.experiment.presets import paper_study  # noqa: E402
from dcgame.plotting import (  # noqa: E402
    FIGURE_WIDTH_IN,
    UNDETECTED_LEVEL,
    figure_detectors,
    figure_part1,
    figure_part2,
)
from dcgame.preflight import DcgameWarning  # noqa: E402
from dcgame.remedies.figure import figure_remedies  # noqa: E402
from figure_text import overlapping_texts, panel_texts, texts_off_canvas  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
UNDETECTABLE = ROOT / "tests" / "fixtures" / "studies" / "undetectable.toml"
DELAY_LABEL = "median delay [steps]\nover detected switches"


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


def _clean(fig) -> None:
    """No overlapping text, none off the canvas, column width (7 in for two columns)."""
    assert overlapping_texts(fig) == []
    assert texts_off_canvas(fig) == []
    assert 6.5 <= fig.get_size_inches()[0] <= 7.5


def _gids(ax) -> set[str]:
    return {line.get_gid() for line in ax.lines if line.get_gid()}


def _message(ax) -> str:
    found = [t.get_text() for t in ax.texts if t.get_gid() == "no-detection"]
    return found[0] if found else ""


def _undetectable(seeds: int, detectors: list[dict] | None = None) -> Study:
    data = tomllib.loads(UNDETECTABLE.read_text())
    data["seeds"]["count"] = seeds
    if detectors:
        data["detectors"] = detectors
    with pytest.warns(DcgameWarning, match="no detector can tell these modes apart"):
        return Study.from_dict(data)


# --------------------------------------------------------------------------------------------
# The studies, run once each (small Monte Carlo).


@pytest.fixture(scope="module")
def paper():
    return Study(paper_study(2)).run()


@pytest.fixture(scope="module")
def blind():
    """The undetectable plant: a fixed, two periodic and a Markov scenario; no [[detectors]]."""
    return _undetectable(3).run()


@pytest.fixture(scope="module")
def blind_detectors():
    return _undetectable(2, [{"name": "bayes", "rule": "tempered_bayes"},
                             {"name": "cusum5", "rule": "cusum", "h": 5.0}]).run()  # fmt: skip


@pytest.fixture(scope="module")
def detectors_example():
    data = tomllib.loads((ROOT / "examples" / "detectors.toml").read_text())
    data["seeds"]["count"] = 2
    return Study.from_dict(data).run()


def test_paper_figures(paper) -> None:
    figures = paper.plot()
    fig1, fig2 = figures["part1"], figures["part2"]
    for fig in (fig1, fig2):
        _clean(fig)
    _, ax_b = fig1.axes
    assert _gids(ax_b) == {f"H200_beta{b}" for b in (1, 4, 6, 8)}  # no fixed schedule, only H = 200
    assert ax_b.get_ylim()[1] >= 1.0 and not _message(ax_b)
    assert ax_b.get_ylabel() == r"aggregated delay $T^{\mathrm{agg}}_{\mathrm{det}}$ [steps]"
    _, ax_b2, ax_c2 = fig2.axes
    assert "fixed_beta1" not in _gids(ax_b2) | _gids(ax_c2)
    assert _gids(ax_c2) == {f"H200_beta{b}" for b in (1, 4, 6, 8)}
    assert [line.get_label() for line in ax_c2.get_legend().get_lines()] == ["noise only"]


def test_paper_trajectory_figure() -> None:
    run = dcgame.trajectory(dcgame.paper_model(), schedule={"kind": "periodic", "H": 50}, r_s=1.0, seed=3,
                            horizon=150)  # fmt: skip
    fig = run.plot()
    _clean(fig)
    assert [ax.get_ylabel() for ax in fig.axes] == ["belief", r"$\|x_k\|$", r"$\|K - K_{true}\|_F$"]


def test_undetectable_plant_figure_says_no_switch_was_detected(blind) -> None:
    (fig,) = blind.plot().values()
    _clean(fig)
    ax_a, ax_b, ax_c = fig.axes
    summary = blind.parts["study"].table("summary", "extended")
    switching = summary[summary["switches"] > 0]
    missed = int(np.rint((switching["switches"] * switching["missed_share"]).sum()))
    assert missed > 0 and (switching["detected_share"] == 0).all()
    message = _message(ax_b)
    assert message.startswith("no switch detected") and f"{missed} missed" in message
    assert not _gids(ax_b) and ax_b.get_yticks().size == 0  # no empty 0–0.05 delay axis
    # the reversal panel: the switching scenarios only, never the fixed schedule
    assert "fixed_beta1" not in _gids(ax_c)
    assert _gids(ax_c) == set(switching["scenario"])


def test_undetectable_plant_detector_figure(blind_detectors) -> None:
    (fig,) = blind_detectors.plot().values()
    _clean(fig)
    _, ax_b, ax_c = fig.axes
    for ax in (ax_b, ax_c):
        assert _message(ax).startswith("no switch detected"), ax
        assert ax.get_ylabel() == DELAY_LABEL
        # nothing drawn as a delay: no line with a finite point, no ✗ over the message
        assert all(not np.isfinite(np.asarray(line.get_ydata(), dtype=float)).any() for line in ax.lines)
    assert "fixed_beta1" not in _gids(ax_b)


def test_undetectable_plant_trajectory_figure(blind) -> None:
    run = dcgame.trajectory(blind.study, schedule="H100_beta1", seed=1)
    _clean(run.plot())


def test_detectors_example_figure(detectors_example) -> None:
    (fig,) = detectors_example.plot().values()
    _clean(fig)
    _, ax_b, ax_c = fig.axes
    assert _gids(ax_b) == {"H100_beta1"}  # the fixed schedule has no delay curve
    assert ax_b.get_ylabel() == DELAY_LABEL == ax_c.get_ylabel()
    assert ax_c.get_xlabel() == "false alarms per 1,000 steps"
    detectors = detectors_example.parts["study"].table("detectors")
    # one label per operating point: every detector named once, coinciding ones together
    named = [name for text in panel_texts(ax_c) for name in text.split(" (")[0].split(", ")]
    assert sorted(named) == sorted(detectors["detector"])


@pytest.mark.parametrize("path", [UNDETECTABLE, ROOT / "examples" / "detectors.toml"],
                         ids=["blind", "example"])  # fmt: skip
def test_single_seed_part_with_detectors(path: Path) -> None:
    # a figure = "costs" part with [[detectors]]: one curve per "scenario · detector", long labels
    data = tomllib.loads(path.read_text())
    default = [{"name": "bayes", "rule": "tempered_bayes"}, {"name": "cusum5", "rule": "cusum", "h": 5.0}]
    data["detectors"] = (data.get("detectors") or default)[:3]
    data.pop("seeds", None)
    data["parts"] = [{"name": "single", "seeds": {"start": 1, "count": 1}, "tables": ["costs", "delays"],
                      "figure": "costs"}]  # fmt: skip
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DcgameWarning)
        result = Study.from_dict(data).run()
    fig = result.plot()["single"]
    _clean(fig)
    ax_b = fig.axes[1]
    assert not any(gid.startswith("fixed") for gid in _gids(ax_b))
    if path == UNDETECTABLE:
        assert _message(ax_b).startswith("no switch detected\n(") and not _gids(ax_b)
    else:
        assert not _message(ax_b) and len(_gids(ax_b)) == 3


# --------------------------------------------------------------------------------------------
# The remedies figure.

REMEDIES = """
[[remedies]]
name = "none"
remedy = "none"

[[remedies]]
name = "dither"
remedy = "dither"
grid = {sigma = [0.0, 0.3]}

[[remedies]]
name = "active"
remedy = "active_design"
params = {weight = 0.1}
grid = {delta_max = [0.0, 0.5]}
"""


@pytest.fixture(scope="module")
def remedies_outcomes(tmp_path_factory):
    from dcgame.commands.remedies import remedies
    from test_cli_remedies import PLANT

    folder = tmp_path_factory.mktemp("remedies")
    out = {}
    for name, text in (("paper", PLANT), ("blind", UNDETECTABLE.read_text())):
        path = folder / f"{name}.toml"
        path.write_text(text + REMEDIES)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DcgameWarning)  # the blind plant's modes are identical
            out[name] = remedies(folder / name, study=str(path), n_seeds=2, progress=False, figures=True)
    return out


def _remedy_panels(fig):
    return [ax for ax in fig.axes if ax.get_visible() and ax.get_title().startswith("r_s = ")]


def test_remedies_figure_labels(remedies_outcomes) -> None:
    outcome = remedies_outcomes["paper"]
    assert "figure_remedies.png" in outcome.files
    fig = figure_remedies(outcome.summary)
    _clean(fig)
    panels = _remedy_panels(fig)
    probe = [ax for ax in fig.axes if ax.get_visible() and ax.get_title() == "probing energy"]
    assert len(panels) == 2 and len(probe) == 1
    assert probe[0].get_ylabel() == r"median $\Sigma_k\|\delta_k\|^2$" and probe[0].get_xlabel() == "r_s"
    assert panels[0].get_ylabel() == "state cost [% of baseline]"
    assert all(ax.get_xlabel() == "aggregated delay [steps]" for ax in panels)
    assert "H40_beta1" in fig.get_suptitle()  # the switching schedule, not the fixed one


def test_remedies_figure_of_the_undetectable_plant(remedies_outcomes) -> None:
    outcome = remedies_outcomes["blind"]
    fig = figure_remedies(outcome.summary)
    _clean(fig)
    panels = _remedy_panels(fig)
    assert panels and all(_message(ax).startswith("no switch detected") for ax in panels)
    assert "fixed" not in fig.get_suptitle()
    fixed = figure_remedies(outcome.summary, schedule="fixed_beta1")
    _clean(fixed)
    assert all(_message(ax) == "no switch\n(fixed schedule)" for ax in _remedy_panels(fixed))


# --------------------------------------------------------------------------------------------
# Hand-made tables with a known answer.


def _summary_rows(detector: str, scenario: str, delays, shares, switches=60) -> list[dict]:
    rows = []
    for r_s, delay, (detected, preheld) in zip((0.25, 4.0, 16.0), delays, shares):
        n = switches if scenario != "fixed" else 0
        rows.append({
            "scenario": scenario, "detector": detector, "r_s": r_s, "n_seeds": 20,
            "cost_q25": 95.0, "cost_median": 100.0 + r_s, "cost_q75": 105.0 + r_s,
            "switches": n, "runs_without_switch": 20 if n == 0 else 0,
            "detected_share": detected if n else np.nan, "preheld_share": preheld if n else np.nan,
            "missed_share": 1.0 - detected - preheld if n else np.nan,
            "switch_delay_median": delay if n else np.nan,
        })  # fmt: skip
    return rows


def _tables():
    rows = []
    for detector, delays, shares in (
        ("bayes", (16.0, 15.0, 14.0), ((1.0, 0.0),) * 3),
        ("cusum5", (10.0, 9.0, 9.0), ((1.0, 0.0),) * 3),
        ("sr", (10.0, 9.0, 9.0), ((1.0, 0.0),) * 3),
        ("cusum_lazy", (0.0, 0.0, np.nan), ((0.49, 0.02), (0.40, 0.10), (0.0, 0.3))),
        ("imm", (0.5, 0.5, 0.5), ((0.003, 0.0),) * 3),
    ):
        rows += _summary_rows(detector, "H100", delays, shares)
        rows += _summary_rows(detector, "fixed", delays, shares)
    summary = pd.DataFrame(rows)
    detectors = pd.DataFrame({
        "detector": ["bayes", "cusum5", "sr", "cusum_lazy", "imm"],
        "rule": ["tempered_bayes", "cusum", "shiryaev_roberts", "cusum", "imm"],
        "switches": [180] * 5,
        "detected_share": [1.0, 1.0, 1.0, 0.297, 0.003], "preheld_share": [0.0, 0.0, 0.0, 0.14, 0.0],
        "missed_share": [0.0, 0.0, 0.0, 0.563, 0.997],
        "switch_delay_median": [15.0, 9.0, 9.0, 0.0, 0.5], "false_alarms_per_1000": [0.0, 0.0, 0.0, 0.0, 0.0],
    })  # fmt: skip
    return summary, detectors


def _hollow(ax) -> list[tuple[float, float]]:
    return sorted((float(x), float(y)) for line in ax.lines if line.get_markerfacecolor() in ("white", "w")
                  for x, y in zip(line.get_xdata(), line.get_ydata()))  # fmt: skip


def test_mostly_undetected_points_are_marked_never_fast() -> None:
    summary, detectors = _tables()
    fig = figure_detectors(summary, detectors)
    _clean(fig)
    _, ax_b, ax_c = fig.axes
    # (b): cusum_lazy at r_s = 0.25 (51% undetected) and 4 (60%), imm everywhere (99.7%): hollow;
    # cusum_lazy at 16 has no delay: a ✗ on the top edge, not a point at 0
    assert _hollow(ax_b) == sorted([(0.25, 0.0), (4.0, 0.0), (0.25, 0.5), (4.0, 0.5), (16.0, 0.5)])
    crosses = [line for line in ax_b.lines if line.get_marker() == "x"]
    assert len(crosses) == 1 and list(crosses[0].get_xdata()) == [16.0]
    assert list(crosses[0].get_ydata()) == [pytest.approx(0.96)]
    labels = panel_texts(ax_b)
    assert sorted(labels) == sorted(["51% undetected", "60% undetected"] + ["100% undetected"] * 3)
    # (c): imm (99.7% missed, 0.5 steps) and cusum_lazy hollow, labelled; cusum5 and sr share a point
    assert _hollow(ax_c) == [(0.0, 0.0), (0.0, 0.5)]
    assert sorted(panel_texts(ax_c)) == ["bayes", "cusum5, sr", "cusum_lazy (70% undetected)",
                                         "imm (100% undetected)"]  # fmt: skip
    assert ax_b.get_ylabel() == DELAY_LABEL and ax_b.get_ylim()[1] >= 16.0
    assert "fixed" not in _gids(ax_b)
    legend = [t.get_text() for t in fig.legends[0].get_texts()]
    assert f"> {100 * UNDETECTED_LEVEL:.0f}% undetected" in legend and "none detected (top edge)" in legend


def test_colliding_labels_are_moved_apart() -> None:
    # four detectors at nearly the same operating point: their labels would print over each other
    summary, detectors = _tables()
    detectors = detectors.assign(switch_delay_median=[9.0, 9.05, 9.1, 9.15, 9.2],
                                 false_alarms_per_1000=[0.0, 0.001, 0.002, 0.003, 0.004])  # fmt: skip
    fig = figure_detectors(summary, detectors)
    assert len(panel_texts(fig.axes[2])) == 5
    _clean(fig)


def test_the_overlap_check_sees_overprinted_labels(monkeypatch) -> None:
    # the same figure without the de-overlapping: the check must see "100%✗ 99%✗"-like clashes
    import dcgame.plotting

    monkeypatch.setattr(dcgame.plotting, "_declutter", lambda fig, annotations: None)
    summary, detectors = _tables()
    fig = figure_detectors(summary, detectors)
    clashes = {frozenset(pair) for pair in overlapping_texts(fig)}
    assert frozenset({"51% undetected", "100% undetected"}) in clashes


def test_figure_part2_de_overlaps_failure_counts_and_skips_fixed_schedules() -> None:
    rows = []
    for name in ("fixed_beta1", "H200_beta1", "H200_beta4", "H200_beta6"):
        for r_s in (0.25, 1.0, 4.0, 16.0):
            fixed = name.startswith("fixed")
            rows.append({
                "scenario": name, "r_s": r_s, "n_seeds": 10, "cost_q25": 98.0, "cost_median": 100.0,
                "cost_q75": 102.0, "delay_q25": np.nan if fixed else 9.0,
                "delay_median": np.nan if fixed else 10.0, "delay_q75": np.nan if fixed else 11.0,
                "delay_failures": 0 if fixed else 3,
                "switches": 0 if fixed else 30, "detected_share": np.nan if fixed else 0.9,
                "preheld_share": np.nan if fixed else 0.0, "missed_share": np.nan if fixed else 0.1,
            })  # fmt: skip
    fig = figure_part2(pd.DataFrame(rows))
    ax_b = fig.axes[1]
    assert sorted(panel_texts(ax_b)) == ["3✗"] * 12  # three curves on one another: labels stacked
    assert "fixed_beta1" not in _gids(ax_b)
    _clean(fig)


def test_figure_part1_without_a_detected_switch_says_so() -> None:
    costs = pd.DataFrame({
        "scenario": ["fixed_beta1"] * 2 + ["H200_beta1"] * 2, "r_s": [0.25, 4.0] * 2,
        "relative_cost_pct": [100.0, 99.0, 100.0, 98.0], "aggregate_delay": [np.nan] * 4,
    })  # fmt: skip
    delays = pd.DataFrame({"scenario": ["H200_beta1"] * 4, "r_s": [0.25, 0.25, 4.0, 4.0],
                           "delay": [np.nan] * 4, "failed": [True, False, True, True],
                           "outcome": ["missed", "pre-held", "missed", "missed"]})  # fmt: skip
    fig = figure_part1(costs, delays)
    _clean(fig)
    ax_b = fig.axes[1]
    assert _message(ax_b) == "no switch detected\n(3 missed, 1 pre-held)"
    assert not _gids(ax_b)
    assert FIGURE_WIDTH_IN == 7.0


def _remedy_rows(r_values=(0.25, 4.0)) -> pd.DataFrame:
    rows = []
    for remedy, params, delay, detected in (("none", "", 20.0, 1.0), ("dither", "sigma=0.3", 4.0, 0.25),
                                            ("active", "delta_max=0.5", np.nan, 0.1)):  # fmt: skip
        for r_s in r_values:
            rows.append({
                "remedy": remedy, "params": params, "schedule": "H100_beta1", "r_s": r_s, "n_seeds": 10,
                "state_cost_median": 100.0 + r_s, "state_cost_ci_low": 99.0 + r_s,
                "state_cost_ci_high": 101.0 + r_s,
                "probe_energy_median": 0.0 if remedy == "none" else 2.0 + r_s,
                "delay_median": delay, "delay_ci_low": delay - 1, "delay_ci_high": delay + 1,
                "switches": 20, "detected_share": detected, "preheld_share": 0.0,
                "missed_share": 1 - detected,
            })  # fmt: skip
    return pd.DataFrame(rows)


def test_remedies_figure_marks_a_fast_but_blind_remedy() -> None:
    # dither "detects" in 4 steps but only a quarter of the switches: a ✗ over its point, not a win;
    # active has no delay at all: on the right edge with a ✗
    fig = figure_remedies(_remedy_rows())
    _clean(fig)
    for ax in _remedy_panels(fig):
        crosses = [line for line in ax.lines if line.get_marker() == "x"]
        assert sorted(float(line.get_xdata()[0]) for line in crosses) == [1.0, 4.0]  # axes fraction 1
        on_edge = [line for line in crosses if line.get_xdata()[0] == 1.0]
        assert on_edge[0].get_transform() == ax.get_yaxis_transform()
    legend = [t.get_text() for t in fig.legends[0].get_texts()]
    assert f"✗ > {100 * UNDETECTED_LEVEL:.0f}% of switches undetected (right edge: no delay)" in legend


def test_dcgame_run_writes_figures_of_the_undetectable_plant(tmp_path: Path, capsys) -> None:
    from dcgame.cli import main

    study = tmp_path / "blind.toml"
    study.write_text(UNDETECTABLE.read_text().replace("count = 8", "count = 2"))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DcgameWarning)
        assert main(["run", str(study), "--out", str(tmp_path / "out")]) == 0
    capsys.readouterr()
    assert {p.name for p in (tmp_path / "out").glob("figure_*")} == {"figure_study.png", "figure_study.pdf"}


def test_remedies_probing_panel_is_labelled_as_such_wherever_it_falls() -> None:
    # four r_s: the probing panel opens the second row, where the cost label used to land on it
    fig = figure_remedies(_remedy_rows((0.25, 1.0, 4.0, 16.0)))
    _clean(fig)
    (probe,) = [ax for ax in fig.axes if ax.get_visible() and ax.get_title() == "probing energy"]
    assert probe.get_ylabel() == r"median $\Sigma_k\|\delta_k\|^2$" and probe.get_xlabel() == "r_s"
    assert [float(t) for t in probe.get_xticks()] == [0.25, 1.0, 4.0, 16.0]
    panels = _remedy_panels(fig)
    assert [ax.get_ylabel() for ax in panels] == ["state cost [% of baseline]", "", "", ""]


def test_a_study_of_fixed_schedules_only_has_no_delay_curve() -> None:
    rows = [{"scenario": name, "r_s": r_s, "n_seeds": 4, "cost_q25": 99.0, "cost_median": 100.0,
             "cost_q75": 101.0, "delay_q25": np.nan, "delay_median": np.nan, "delay_q75": np.nan,
             "delay_failures": 0, "switches": 0, "detected_share": np.nan, "preheld_share": np.nan,
             "missed_share": np.nan}
            for name in ("fixed_a", "fixed_b") for r_s in (0.25, 4.0)]  # fmt: skip
    fig = figure_part2(pd.DataFrame(rows))
    _clean(fig)
    assert _message(fig.axes[1]) == "no switch\n(fixed schedules only)" and not _gids(fig.axes[1])
