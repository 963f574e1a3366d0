"""A numerical breakdown in the middle of a run (issue 14): the DARE of the belief LQR without a
stabilising solution at the belief one trajectory reached. The error names the trajectory (as
part, scenario, r_s and seed of the study), the step, the belief and the field held responsible,
in one line, and the output folder keeps only the finished chunks (or is left as it was).

The study breaks by construction: three modes with the same C (so at step 0 every observer sees
the same innovation and the belief stays where it started), A = 1.2, 1.5, 1.2 and B = 1, 1, −2.
At the uniform belief (1/3, 1/3, 1/3), which the scenario 'unsure' starts from (initial weight
1/3), B̄ = (1 + 1 − 2)/3 = 0 exactly in floating point while Ā = 1.3: nothing can stabilise it.
The uniform belief is not on the study-file check's grid of beliefs (multiples of 1/10), so the
study passes validation and breaks only when it runs.
"""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import pytest

from dcgame.cli import main
from dcgame.controller import dare_failure_cause, unstabilisable_eigenvalue
from dcgame.engine import simulate
from dcgame.errors import DcgameError, NumericalBreakdown
from dcgame.experiment.api import Study
from dcgame.experiment.runner import _batch, locate_breakdown
from dcgame.studyfile import dumps_toml

THIRD = 1 / 3


def breaking_study(parts: list[dict] | None = None) -> dict:
    seeds = {"start": 1, "count": 4}
    tables = ["runs", "summary"]
    return {
        "title": "breaks in the middle of the run",
        "horizon": 40,
        "plant": {"W": 0.01, "V": 0.01, "likelihood_cov": 0.1, "Q": 1.0, "x0": [1.0],
                  "modes": [{"name": "a", "A": [[1.2]], "B": [[1.0]], "C": [[1.0]]},
                            {"name": "b", "A": [[1.5]], "B": [[1.0]], "C": [[1.0]]},
                            {"name": "c", "A": [[1.2]], "B": [[-2.0]], "C": [[1.0]]}]},
        "detector": {"initial_weight": 0.6},
        "controller": {"r_s": [1.0, 4.0], "baseline_r_s": 1.0},
        "schedules": [{"name": "calm", "kind": "fixed", "mode": "a"}],
        "scenarios": [{"name": "sure", "schedule": "calm", "beta": 1},
                      {"name": "unsure", "schedule": "calm", "beta": 1,
                       "detector": {"initial_weight": THIRD}}],
        "parts": parts or [
            {"name": "fine", "scenarios": ["sure"], "seeds": seeds, "tables": tables},
            {"name": "broken", "scenarios": ["sure", "unsure"], "seeds": seeds, "tables": tables},
        ],
    }  # fmt: skip


def write(tmp_path: Path, data: dict) -> Path:
    path = tmp_path / "study.toml"
    path.write_text(dumps_toml(data))
    return path


def visible_lines(err: str) -> list[str]:
    """What a terminal shows of stderr: per line the text after the last carriage return (the
    progress bar redraws itself with \\r and clears itself on close)."""
    return [seen for line in err.split("\n") if (seen := line.split("\r")[-1].strip())]


@pytest.fixture(scope="module", autouse=True)
def compiled() -> None:
    """Compile (or load) the kernel once, so that no compile notice reaches the tested stderr."""
    Study.from_dict(breaking_study([{"name": "p", "scenarios": ["sure"], "seeds": [1]}])).run()


EXPECTED = (
    "dcgame run: error: plant.modes: the DARE of the belief LQR has no stabilising solution at step 0, "
    "belief (0.333333, 0.333333, 0.333333): the belief-averaged pair (A_bar, B_bar) = sum_i pi_i "
    "(A_i, B_i) of plant.modes[0] ('a'), plant.modes[1] ('b'), plant.modes[2] ('c') is not stabilisable "
    "there (the eigenvalue 1.3 of A_bar cannot be moved by B_bar); part 'broken' (parts[1]), "
    "scenario 'unsure' (schedule 'fixed', beta 1), r_s = 1 (controller.r_s[0]), seed 1 "
    "(4 trajectories affected)"
)


def test_a_breakdown_in_the_second_part_is_one_line_and_keeps_the_first_parts_chunks(
    tmp_path: Path, capsys
) -> None:
    study, out = write(tmp_path, breaking_study()), tmp_path / "out"
    assert main(["run", str(study), "--check"]) == 0  # valid: it breaks only when it runs
    capsys.readouterr()
    argv = ["run", str(study), "--out", str(out), "--no-figures", "--chunk-size", "2"]
    assert main(argv) == 2
    assert visible_lines(capsys.readouterr().err) == [EXPECTED]
    # the finished part's chunks stay (resumable), the broken part left nothing, no table was written
    files = sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file())
    assert files == [
        "fine_campaign/.campaign.lock", "fine_campaign/campaign.json",
        "fine_campaign/chunks/chunk000000_seeds1-2.delays.parquet",
        "fine_campaign/chunks/chunk000000_seeds1-2.runs.parquet",
        "fine_campaign/chunks/chunk000001_seeds3-4.delays.parquet",
        "fine_campaign/chunks/chunk000001_seeds3-4.runs.parquet",
    ]  # fmt: skip
    kept = {p: p.read_bytes() for p in (out / "fine_campaign" / "chunks").iterdir()}
    # run again: the finished chunks are reused untouched, and the same line comes back
    assert main(argv) == 2
    lines = visible_lines(capsys.readouterr().err)
    assert lines == [f"resuming from {out / 'fine_campaign'}: reused 2 of 2 chunks", EXPECTED]
    assert {p: p.read_bytes() for p in (out / "fine_campaign" / "chunks").iterdir()} == kept


def test_a_breakdown_before_any_chunk_finished_leaves_no_folder(tmp_path: Path, capsys) -> None:
    seeds = {"start": 1, "count": 4}
    data = breaking_study([{"name": "broken", "scenarios": ["sure", "unsure"], "seeds": seeds}])
    out = tmp_path / "new" / "out"
    assert main(["run", str(write(tmp_path, data)), "--out", str(out), "--no-figures"]) == 2
    (line,) = visible_lines(capsys.readouterr().err)
    assert line.startswith("dcgame run: error: plant.modes: the DARE of the belief LQR has no stabilising")
    assert "part 'broken' (parts[0]), scenario 'unsure'" in line
    assert not out.exists()
    # an existing folder is left as it was: its own files stay, the campaign's are gone
    out.mkdir(parents=True)
    (out / "notes.txt").write_text("mine")
    assert main(["run", str(write(tmp_path, data)), "--out", str(out), "--no-figures"]) == 2
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]


# Under "error": the numpy reference driver solves the DARE of the unstabilisable belief-averaged
# pair with numpy, whose overflow used to print a raw RuntimeWarning (overflow in the norm of the
# doubling's iterate) before the breakdown was reported (issue 14: no raw warnings).
@pytest.mark.filterwarnings("error")
@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_the_engine_names_the_trajectory_step_and_belief(backend: str) -> None:
    config = Study.from_dict(breaking_study()).config
    sweep = config.sweep("broken")
    unsure = [s for s in sweep.scenarios if s.name == "unsure"]
    batch, _ = _batch(sweep.with_seeds((1, 2)), unsure)
    batch = batch.materialise(sweep.model) if backend == "numpy" else batch
    with pytest.raises(NumericalBreakdown) as caught:
        simulate(sweep.model, batch, detector=unsure[0].detector, observer_gains=sweep.observer_gains,
                 backend=backend, kernel="scalar")  # fmt: skip
    exc = caught.value
    assert (exc.trajectory, exc.step, exc.affected, exc.field) == (0, 0, 4, "plant.modes")
    assert exc.belief == (THIRD, THIRD, THIRD)  # exactly: the belief never moved
    assert "eigenvalue 1.3 of A_bar" in exc.reason


def test_locate_maps_the_batch_index_to_seed_scenario_and_r_s() -> None:
    sweep = Study.from_dict(breaking_study()).config.sweep("broken")
    _, labels = _batch(sweep, sweep.scenarios)  # rows seed-major, then scenario, then r_s
    exc = NumericalBreakdown("controller.r_s", "it broke", 5, 12, (0.2, 0.3, 0.5), "why", 1)
    located = locate_breakdown(exc, labels, sweep)
    # row 5 = seed index 1 (seed 2), scenario index 0 ('sure'), r_s index 1 (4.0)
    assert labels.iloc[5][["seed", "scenario", "r_s"]].tolist() == [2, "sure", 4.0]
    assert str(located) == (
        "controller.r_s[1]: it broke at step 12, belief (0.2, 0.3, 0.5): why; scenario 'sure' "
        "(schedule 'fixed', beta 1), r_s = 4 (controller.r_s[1]), seed 2"
    )
    again = pickle.loads(pickle.dumps(located))  # worker processes and Dask send it back
    assert str(again) == str(located) and isinstance(again, DcgameError)


def test_the_cause_names_the_weight_when_the_averaged_pair_is_stabilisable() -> None:
    model = Study.from_dict(breaking_study()).model
    field, reason = dare_failure_cause(model, np.array([0.2, 0.3, 0.5]), np.array([[1e200]]))
    assert field == "controller.r_s" and "1e+200" in reason
    # PBH by hand: Ā = 1.3 at the uniform belief, B̄ = 0 there and nonzero elsewhere
    assert unstabilisable_eigenvalue(np.array([[1.3]]), np.array([[0.0]])) == pytest.approx(1.3)
    assert unstabilisable_eigenvalue(np.array([[1.3]]), np.array([[1e-3]])) is None
    assert unstabilisable_eigenvalue(np.array([[0.9]]), np.array([[0.0]])) is None  # stable: fine
