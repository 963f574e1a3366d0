"""dcgame.preflight, function by function: field names, closed forms and boundaries (the
mutation run of benchmarks/results/mutation.md found these untested; the CLI-level cases are in
tests/test_hostile.py and tests/test_hostile_regressions.py)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from dcgame import preflight
from dcgame.errors import DcgameError
from dcgame.model import SwitchedLinearModel, paper_model
from dcgame.schedules import FixedSchedule, MarkovSchedule, PeriodicSchedule


def scalar_model(a=(0.9, 0.9), b=(1.0, 2.0), W=0.1, V=1.0) -> SwitchedLinearModel:
    M = len(a)
    return SwitchedLinearModel(
        A=[[[x]] for x in a], B=[[[x]] for x in b], C=[[[1.0]]] * M, W=np.atleast_2d(W), V=np.atleast_2d(V),
        likelihood_cov=[[[1.0]]] * M, Q=[[[1.0]]] * M, x0=[0.0],
    )  # fmt: skip


def test_a_model_given_without_a_study_file_is_checked_with_its_own_field_names() -> None:
    with pytest.raises(DcgameError, match=r"^plant\.modes\[1\]\.A\[0\]\[0\]: the entry 1e\+200 is too large"):
        preflight.check_plant_numerics(scalar_model(a=(0.9, 1e200)))
    with pytest.raises(DcgameError, match=r"^plant\.W\[0\]\[0\]: the entry 1e\+200 is too large"):
        preflight.check_plant_numerics(scalar_model(W=1e200))
    ill = np.diag([1.0, 1e-14])
    two = SwitchedLinearModel(A=[np.eye(2) * 0.5], B=[[[1.0], [0.0]]], C=[np.eye(2)], W=np.eye(2), V=ill,
                              likelihood_cov=[np.eye(2)], Q=[np.eye(2)], x0=[0.0, 0.0])  # fmt: skip
    with pytest.raises(DcgameError, match=r"^plant\.V: condition number 1e\+14"):
        preflight.check_plant_numerics(two)


def test_the_relative_difference_of_two_modes_is_symmetric_and_by_hand() -> None:
    # stacked (A, B, C) = (1, 1, 1) and (1 + d, 1, 1): difference d over the larger norm √(3 + 2d + d²)
    d = 1.5e-9
    for a in ((1.0, 1.0 + d), (1.0 + d, 1.0)):
        ((i, j, rel),) = preflight.indistinguishable_modes(scalar_model(a=a, b=(1.0, 1.0)))
        assert (i, j) == (0, 1)
        assert rel == pytest.approx(d / np.sqrt(3 + 2 * d + d * d), rel=1e-6)
    assert preflight.indistinguishable_modes(scalar_model(a=(1.0, 1.0 + 1e-6), b=(1.0, 1.0))) == []


@pytest.mark.parametrize(
    ("n", "text"),
    [(999, "999 B"), (1000, "1.0 kB"), (1_234_567, "1.2 MB"), (999_949_999, "999.9 MB"), (1e12, "1.0 TB"),
     (1e15, "1.0 PB"), (2.5e18, "2500.0 PB")],
)  # fmt: skip
def test_format_bytes_in_powers_of_1000(n: float, text: str) -> None:
    assert preflight.format_bytes(n) == text


@pytest.mark.parametrize(
    ("s", "text"),
    [(119.4, "119 s"), (120, "2 min"), (7199, "120 min"), (7200, "2.0 h"), (172800, "2.0 days")],
)
def test_format_seconds_at_its_boundaries(s: float, text: str) -> None:
    assert preflight.format_seconds(s) == text


def test_the_estimate_adds_the_figures_once_and_takes_the_largest_part_as_the_batch(monkeypatch) -> None:
    monkeypatch.setattr(preflight, "current_rss", lambda: 0)
    dims = {"n_states": 3, "n_inputs": 1, "n_outputs": 2, "n_modes": 2, "horizon": 600}
    parts = [(10, 5, 1), (40, 2, 3)]  # (trajectories, seeds, switches): the second has more trajectories
    plain = preflight.estimate_run(**dims, parts=parts)
    drawn = preflight.estimate_run(**dims, parts=parts, figures=True)
    assert drawn.base_bytes - plain.base_bytes == preflight.FIGURE_BYTES
    assert plain.base_bytes == preflight.RUNTIME_BYTES
    per_traj = preflight.engine_bytes_per_trajectory(3, 1, 2, 2, 3)
    assert plain.batch_trajectories == 40
    assert plain.batch_bytes == 40 * per_traj + 2 * preflight.engine_bytes_per_seed(3, 2, 600)
    assert plain.details["switch_rows"] == 10 * 1 + 40 * 3
    assert "available_bytes" in plain.details
    assert preflight.estimate_run(**dims, parts=[]).batch_trajectories == 0


def test_the_runtime_is_counted_once_whatever_this_process_holds_already(monkeypatch) -> None:
    """The base of the estimate is the runtime of a dcgame process, or this process's RSS when it
    holds more (a test session): not the RSS plus the runtime, which counted the part already
    loaded twice (a 40 % overestimate of `dcgame reproduce --mc 1000`, docs/hardening.md)."""
    dims = {"n_states": 3, "n_inputs": 1, "n_outputs": 2, "n_modes": 2, "horizon": 600}
    for rss, base in [(0, preflight.RUNTIME_BYTES), (100e6, preflight.RUNTIME_BYTES), (900e6, 900e6)]:
        monkeypatch.setattr(preflight, "current_rss", lambda rss=rss: rss)
        assert preflight.estimate_run(**dims, parts=[(10, 5, 1)]).base_bytes == base
        drawn = preflight.estimate_run(**dims, parts=[(10, 5, 1)], figures=True)
        assert drawn.base_bytes == base + preflight.FIGURE_BYTES


def test_workers_add_a_runtime_and_a_chunk_each(monkeypatch) -> None:
    monkeypatch.setattr(preflight, "available_memory", lambda: None)
    monkeypatch.setattr(preflight, "current_rss", lambda: 100e6)  # the process's own grows meanwhile
    one, _ = preflight.check_reproduce_run(n_seeds=200, chunk_size=50, workers=1)
    three, _ = preflight.check_reproduce_run(n_seeds=200, chunk_size=50, workers=3)
    assert three.base_bytes - one.base_bytes == pytest.approx(2 * (preflight.RUNTIME_BYTES + one.batch_bytes))


def test_a_long_run_note_names_trajectories_and_steps(monkeypatch) -> None:
    monkeypatch.setattr(preflight, "available_memory", lambda: None)
    _, notes = preflight.check_reproduce_run(n_seeds=200_000, chunk_size=50)  # 35 per seed + 49
    (note,) = notes
    assert note.startswith("note: this run is estimated to take ")
    assert note.endswith("(7000049 trajectories x 600 steps)")


def test_switch_counts_in_closed_form_and_by_the_markov_bound() -> None:
    for H, cycle, T in (
        (50, (0, 1), 600),
        (200, (0, 1, 0, 2), 1200),
        (7, (1, 1, 0), 100),
        (300, (0, 1), 300),
    ):
        schedule = PeriodicSchedule(H, cycle)
        by_counting = int(np.count_nonzero(np.diff(schedule.modes(T))))
        assert preflight.schedule_switches(schedule, T) == by_counting
    assert preflight.schedule_switches(FixedSchedule(1), 10**8) == 0
    chain = MarkovSchedule(np.array([[0.99, 0.01], [0.02, 0.98]]), seed=3)
    assert preflight.schedule_switches(chain, 5000) == int(np.count_nonzero(np.diff(chain.modes(5000))))
    # beyond 10^6 steps the chain is not drawn: (T − 1)·max_i(1 − Π_ii)
    assert preflight.schedule_switches(chain, 2 * 10**6) == int(np.ceil((2 * 10**6 - 1) * 0.02))


def test_repeated_warnings_are_counted_once_each() -> None:
    with preflight.capture_warnings("dcgame test") as recorded:
        for _ in range(3):
            warnings.warn_explicit("overflow encountered", RuntimeWarning, "f.py", 7)
        warnings.warn_explicit("other", RuntimeWarning, "f.py", 8)
        entries = preflight.recorded_warnings()
    assert [e["count"] for e in entries] == [3, 1]
    assert recorded is not None


def test_remove_if_empty_accepts_no_folder_and_keeps_a_full_one(tmp_path) -> None:
    preflight.remove_if_empty(None)  # no --out: nothing to do, no error
    (tmp_path / "f").write_text("x")
    preflight.remove_if_empty(tmp_path)
    assert tmp_path.exists()


def test_an_internal_error_line_is_cut_at_200_characters() -> None:
    exact = RuntimeError("x" * (200 - len("RuntimeError: ")))
    assert "x" * 186 + " — please report" in preflight.internal_error_line(exact, None)
    long = preflight.internal_error_line(RuntimeError("y" * 300), None)
    assert (
        long == "internal error: RuntimeError: " + "y" * 183 + "... — please report, no log could be written"
    )


def test_the_paper_plant_passes_every_numerical_check() -> None:
    preflight.check_plant_numerics(paper_model())
    preflight.check_control_weights(paper_model(), [0.25, 16.0], np.eye(1))


def _paper_study(n_seeds: int):
    from dcgame.experiment.api import Study
    from dcgame.studyfile import load_study_file

    data = load_study_file(preflight_examples() / "paper.toml")
    data["parts"][1]["seeds"] = {"start": 1018, "count": n_seeds}
    return Study.from_dict(data).config


def preflight_examples():
    from pathlib import Path

    return Path(__file__).resolve().parents[1] / "examples"


def test_a_long_study_says_how_many_trajectories_and_steps(monkeypatch) -> None:
    monkeypatch.setattr(preflight, "available_memory", lambda: None)
    config = _paper_study(200_000)  # part 2: 5 scenarios x 7 r_s per seed; part 1: 7 x 7; T = 600
    estimate, notes = preflight.check_study_run(config, figures=False)
    assert estimate.trajectories == 35 * 200_000 + 49
    assert notes == [f"note: this run is estimated to take {preflight.format_seconds(estimate.seconds)} "
                     "(7000049 trajectories x 600 steps)"]  # fmt: skip


def test_a_study_too_large_for_memory_names_its_seeds_and_the_other_ways_out(monkeypatch) -> None:
    config = _paper_study(100_000)
    monkeypatch.setattr(preflight, "available_memory", lambda: 2e9)
    # The estimate counts this process's own memory: fixed here, so that the test does not depend
    # on what the tests before it left in memory (the full suite's process holds GBs by now).
    monkeypatch.setattr(preflight, "current_rss", lambda: 200_000_000)
    with pytest.raises(DcgameError) as caught:
        preflight.check_study_run(config, figures=False)
    message = str(caught.value)
    assert message.startswith("parts[1].seeds: the run needs about ")
    assert message.endswith(
        "seeds in part 'part2' (split the seeds over several study files), or fewer scenarios or r_s values"
    )


# Survivors of the second preflight mutation run (benchmarks/results/mutation.md) ---------------------


def test_a_weight_out_of_scale_for_the_plant_is_refused_with_the_ratio_in_closed_form() -> None:
    """Paper plant: ‖B₀ᵀQ₀B₀‖ = 2·(1 + 0.35² + 0.15²) = 2.29 (mode 0 is the larger), so r_s = 1e-12
    gives R/‖BᵀQB‖ = 4.37e-13 < 1e-10 and r_s = 1e15 gives 4.37e14 > 1e14."""
    assert preflight.control_scale(paper_model()) == pytest.approx(2.29, rel=1e-12)
    end = "(‖BᵀQB‖ = 2.29), so the Riccati equation cannot be solved accurately; rescale Q or r_s"
    with pytest.raises(DcgameError) as caught:
        preflight.check_control_weights(paper_model(), [1e-12, 0.25], np.eye(1))
    assert str(caught.value) == (
        "controller.r_s[0]: 1e-12 is too small for this plant: R/‖BᵀQB‖ = 4.37e-13 lies outside "
        f"[1e-10, 1e+14] {end}"
    )
    with pytest.raises(DcgameError) as caught:
        preflight.check_control_weights(paper_model(), [0.25, 1e15], np.eye(1))
    assert str(caught.value) == (
        "controller.r_s[1]: 1e+15 is too large for this plant: R/‖BᵀQB‖ = 4.37e+14 lies outside "
        f"[1e-10, 1e+14] {end}"
    )


def test_an_unstabilisable_mode_is_named_after_the_riccati_equation_at_the_grid_extremes() -> None:
    """x₁ grows by 2 per step and B cannot reach it: no stabilising DARE solution at any weight,
    although the weight is in scale (‖BᵀQB‖ = 1). The extremes are solved in grid order."""
    model = SwitchedLinearModel(
        A=[[[2.0, 0.0], [0.0, 0.5]]], B=[[[0.0], [1.0]]], C=[np.eye(2)], W=0.01 * np.eye(2),
        V=0.1 * np.eye(2), likelihood_cov=[np.eye(2)], Q=[np.eye(2)], x0=[0.0, 0.0], mode_names=("stuck",),
    )  # fmt: skip
    with pytest.raises(DcgameError) as caught:
        preflight.check_control_weights(model, [1.0, 0.5], np.eye(1))
    assert str(caught.value) == (
        "controller.r_s[0]: at r_s = 1 the Riccati equation of mode 0 ('stuck') has no accurate "
        "stabilising solution (relative residual inf); is (A, B) stabilisable and (A, Q) detectable, "
        "and is the weight in scale?"
    )


def _no_meminfo(monkeypatch) -> None:
    import builtins

    real_open = builtins.open

    def fake_open(file, *args, **kwargs):
        if str(file) == "/proc/meminfo":
            raise FileNotFoundError(2, "No such file or directory", file)
        return real_open(file, *args, **kwargs)

    monkeypatch.delenv("DCGAME_MEMORY_LIMIT", raising=False)
    monkeypatch.setattr(builtins, "open", fake_open)


def test_available_memory_falls_back_to_sysconf_without_proc_meminfo(monkeypatch) -> None:
    _no_meminfo(monkeypatch)
    values = {"SC_AVPHYS_PAGES": 1000, "SC_PAGE_SIZE": 4096}

    def sysconf(name: str) -> int:
        if name not in values:  # as os.sysconf does for a name it does not know
            raise ValueError("unrecognized configuration name")
        return values[name]

    monkeypatch.setattr(preflight.os, "sysconf", sysconf)
    assert preflight.available_memory() == 4_096_000
    values.pop("SC_AVPHYS_PAGES")  # e.g. macOS: no such name
    assert preflight.available_memory() is None


def test_reproduce_with_not_even_one_seed_fitting_beside_the_runtime(monkeypatch) -> None:
    monkeypatch.setattr(preflight, "current_rss", lambda: 0)
    monkeypatch.setattr(preflight, "available_memory", lambda: int(preflight.RUNTIME_BYTES // 2))
    with pytest.raises(DcgameError) as caught:
        preflight.check_reproduce_run(n_seeds=10, chunk_size=50, figures=False)
    message = str(caught.value)
    assert message.startswith("--mc: the run needs about ")
    assert message.endswith(
        "more than the 167.5 MB available; not even one seed fits beside the runtime (335.0 MB); "
        "free memory or use a larger machine"
    )


def _two_input_plant(Q: float = 1.0) -> SwitchedLinearModel:
    """A = diag(0.5, 0.8), B = C = I, Q = q·I: ‖BᵀQB‖ = q."""
    return SwitchedLinearModel(
        A=[np.diag([0.5, 0.8])], B=[np.eye(2)], C=[np.eye(2)], W=0.01 * np.eye(2), V=0.1 * np.eye(2),
        likelihood_cov=[np.eye(2)], Q=[Q * np.eye(2)], x0=[0.0, 0.0],
    )  # fmt: skip


def _refusal(model, r_s, R0) -> str:
    with pytest.raises(DcgameError) as caught:
        preflight.check_control_weights(model, r_s, np.asarray(R0, dtype=float))
    return str(caught.value)


def test_weight_checks_use_both_extreme_eigenvalues_of_R0() -> None:
    """R0 = diag(2, 20): R = r_s·R0 has eigenvalues 2·r_s and 20·r_s; ‖BᵀQB‖ = 1. The squaring
    check quotes both, the ratio check the one out of range."""
    plant, R0 = _two_input_plant(), np.diag([2.0, 20.0])
    assert _refusal(plant, [1.0, 1e149], R0) == (
        "controller.r_s[1]: 1e+149 makes R = r_s·R0 span 2e+149..2e+150, beyond what double precision "
        "can square (1e-150 to 1e+150)"
    )
    end = "lies outside [1e-10, 1e+14] (‖BᵀQB‖ = 1), so the Riccati equation cannot be solved accurately"
    assert _refusal(plant, [1e-11, 1.0], R0) == (
        f"controller.r_s[0]: 1e-11 is too small for this plant: R/‖BᵀQB‖ = 2e-11 {end}; rescale Q or r_s"
    )
    assert _refusal(plant, [1.0, 1e13], R0) == (
        f"controller.r_s[1]: 1e+13 is too large for this plant: R/‖BᵀQB‖ = 2e+14 {end}; rescale Q or r_s"
    )


def test_a_plant_without_state_weight_skips_the_ratio_check_and_passes() -> None:
    """Q = 0: ‖BᵀQB‖ = 0, nothing to compare R with; the DARE's solution is P = 0 exactly."""
    preflight.check_control_weights(_two_input_plant(Q=0.0), [1e-12, 1.0, 1e12], np.eye(2))


def test_a_bad_base_weight_is_named_as_controller_R() -> None:
    assert _refusal(_two_input_plant(), [1.0], [[1e200, 0.0], [0.0, 1.0]]) == (
        "controller.R[0][0]: the entry 1e+200 is too large: its square overflows double precision "
        "(entries must stay within ±1e+150)"
    )
    assert _refusal(_two_input_plant(), [1.0], np.diag([1.0, 1e13])) == (
        "controller.R: condition number 1e+13 exceeds 1e+12 (eigenvalues from 1 to 1e+13); the LQR gain's "
        "solve with R + BᵀPB would lose all accuracy"
    )


def test_available_memory_reads_memavailable_in_kib_and_refuses_a_bad_override(monkeypatch) -> None:
    import builtins
    import io

    real_open = builtins.open
    meminfo = "MemTotal:       16000000 kB\nMemFree:          500000 kB\nMemAvailable:    1234567 kB\n"

    def fake_open(file, *args, **kwargs):
        return io.StringIO(meminfo) if str(file) == "/proc/meminfo" else real_open(file, *args, **kwargs)

    monkeypatch.delenv("DCGAME_MEMORY_LIMIT", raising=False)
    monkeypatch.setattr(builtins, "open", fake_open)
    assert preflight.available_memory() == 1234567 * 1024
    monkeypatch.setenv("DCGAME_MEMORY_LIMIT", "2e9")
    assert preflight.available_memory() == 2_000_000_000
    monkeypatch.setenv("DCGAME_MEMORY_LIMIT", "lots")
    with pytest.raises(DcgameError, match=r"^DCGAME_MEMORY_LIMIT: expected a number of bytes, got 'lots'$"):
        preflight.available_memory()


def test_engine_bytes_by_the_inventory_of_the_docstrings() -> None:
    """Paper sizes n = 3, m = 1, p = 2, M = 2, 3 switches. Floats: R 1, β 1, K_true 6, x 3, x̂ 6,
    u 1, belief 2, P 9, the warm start's P_{k−1} 9 and two beliefs 4, J/E_π/E_K 3, delays 3 = 48;
    ints: 2 + 17 + 9 + 3 + 1 = 32; + 400 bytes.
    Per seed: two generators (2000 each) and the (w, v) block of min(T, 4096) steps, twice."""
    assert preflight.engine_bytes_per_trajectory(3, 1, 2, 2, 3) == 8 * (48 + 32) + 400
    assert preflight.engine_bytes_per_seed(3, 2, 600) == 4000 + 2 * 8 * 600 * 5 * 2
    assert preflight.engine_bytes_per_seed(3, 2, 10_000) == 4000 + 2 * 8 * 4096 * 5 * 2


def test_the_time_estimate_grows_with_the_cube_of_the_state_size_beyond_three(monkeypatch) -> None:
    parts = [(100, 10, 2)]
    small = preflight.estimate_run(n_states=2, n_inputs=1, n_outputs=1, n_modes=2, horizon=50, parts=parts)
    three = preflight.estimate_run(n_states=3, n_inputs=1, n_outputs=1, n_modes=2, horizon=50, parts=parts)
    six = preflight.estimate_run(n_states=6, n_inputs=1, n_outputs=1, n_modes=2, horizon=50, parts=parts)
    assert small.seconds == three.seconds == 100 * 50 * preflight.SECONDS_PER_TRAJECTORY_STEP
    assert six.seconds == pytest.approx(8 * three.seconds, rel=1e-15)


def test_a_markov_schedule_is_counted_up_to_a_million_steps_and_bounded_beyond() -> None:
    """At T = 10⁶ the chain is still drawn and counted (about 13 300 switches at its stationary
    rate 2·0.01·0.02/0.03); one step more and the bound ⌈(T − 1)·(1 − Π₁₁)⌉ is used (20 001:
    1 − 0.98 is 0.020000000000000018 in double precision)."""
    chain = MarkovSchedule(np.array([[0.99, 0.01], [0.02, 0.98]]), seed=3)
    counted = int(np.count_nonzero(np.diff(chain.modes(10**6))))
    assert 12_000 < counted < 15_000
    assert preflight.schedule_switches(chain, 10**6) == counted
    assert preflight.schedule_switches(chain, 10**6 + 1) == int(np.ceil(10**6 * (1 - 0.98))) == 20_001


def test_a_study_estimate_counts_the_figures(monkeypatch) -> None:
    monkeypatch.setattr(preflight, "available_memory", lambda: None)
    monkeypatch.setattr(preflight, "current_rss", lambda: 0)
    config = _paper_study(10)
    plain, _ = preflight.check_study_run(config, figures=False)
    drawn, _ = preflight.check_study_run(config, figures=True)
    assert plain.base_bytes == preflight.RUNTIME_BYTES
    assert drawn.base_bytes == preflight.RUNTIME_BYTES + preflight.FIGURE_BYTES


def test_a_study_whose_single_seed_does_not_fit_names_the_horizon(monkeypatch) -> None:
    config = _paper_study(10)
    monkeypatch.setattr(preflight, "current_rss", lambda: 0)
    monkeypatch.setattr(preflight, "available_memory", lambda: int(preflight.RUNTIME_BYTES))
    with pytest.raises(DcgameError) as caught:
        preflight.check_study_run(config, figures=False)
    message = str(caught.value)
    assert message.startswith("horizon: the run needs about ")
    assert message.endswith("; shorten the horizon (or use fewer scenarios and r_s values)")


def test_an_internal_error_without_a_message_shows_its_type_only() -> None:
    assert preflight.internal_error_line(RuntimeError(), None) == (
        "internal error: RuntimeError — please report, no log could be written"
    )


def test_a_study_without_parts_names_its_top_level_seeds(monkeypatch) -> None:
    from dcgame.experiment.api import Study
    from dcgame.studyfile import load_study_file

    data = load_study_file(preflight_examples() / "motor.toml")  # one implicit part, [seeds] at the top
    assert "parts" not in data
    data["seeds"] = {"start": 1, "count": 100_000}
    monkeypatch.setattr(preflight, "available_memory", lambda: 2e9)
    monkeypatch.setattr(preflight, "current_rss", lambda: 200_000_000)
    with pytest.raises(DcgameError) as caught:
        preflight.check_study_run(Study.from_dict(data).config, figures=False)
    message = str(caught.value)
    assert message.startswith("seeds: the run needs about ")
    assert message.endswith(
        "seeds in part 'study' (split the seeds over several study files), or fewer scenarios or r_s values"
    )


def test_reproduce_advises_fewer_seeds_and_the_default_chunk_when_the_tables_do_not_fit(monkeypatch) -> None:
    """20 000 seeds in chunks of 1000: tables 448 MB, one chunk 131 MB. With the runtime plus half
    the tables available, fewer seeds fit only with chunks of the default 50 seeds."""
    monkeypatch.setattr(preflight, "current_rss", lambda: 0)
    monkeypatch.setattr(preflight, "available_memory", lambda: None)
    estimate, _ = preflight.check_reproduce_run(n_seeds=20_000, chunk_size=1000, figures=False)
    available = estimate.base_bytes + 0.5 * estimate.kept_bytes
    monkeypatch.setattr(preflight, "available_memory", lambda: available)
    with pytest.raises(DcgameError) as caught:
        preflight.check_reproduce_run(n_seeds=20_000, chunk_size=1000, figures=False)
    per_seed_kept = estimate.kept_bytes / 20_000  # Part I's 49 rows are part of the tables too
    message = str(caught.value)
    assert message.endswith(" or fewer with --chunk-size 50")
    fit = int(message.rsplit("use --mc ", 1)[1].split()[0])
    assert 0.85 * 0.9 * (available - estimate.base_bytes) / per_seed_kept < fit < 0.9 * 0.5 * 20_000


def _cheap_control_plant() -> SwitchedLinearModel:
    """Two inputs acting along one direction (B of rank 1) on a state that Q hardly weights:
    at a tiny r_s, R + BᵀPB is r_s·I plus a rank-one matrix, so its condition number is about
    2·P₀₀/r_s; at a moderate r_s it is well conditioned. Only the small end of a grid fails."""
    A = np.array([[[0.5, 0.0], [1.0, 0.5]], [[0.6, 0.0], [1.0, 0.4]]])
    B = np.array([[[1.0, 1.0], [0.0, 0.0]]] * 2)
    C = np.array([[[0.0, 1.0]]] * 2)
    return SwitchedLinearModel(
        A=A, B=B, C=C, W=0.01 * np.eye(2), V=0.01 * np.eye(1),
        likelihood_cov=np.array([0.01 * np.eye(1)] * 2), Q=np.array([np.diag([1e-6, 1.0])] * 2),
        x0=np.zeros(2), mode_names=("nominal", "attacked"),
    )  # fmt: skip


@pytest.mark.parametrize("grid, j", [([1e-14, 0.5, 1.0], 0), ([1.0, 0.5, 1e-14], 2), ([0.5, 1e-14, 1.0], 1)])
def test_the_dare_checks_at_the_grids_smallest_r_s_name_its_index_wherever_it_stands(grid, j):
    """Step 3 of check_control_weights solves at both extremes of the grid, wherever they stand
    in it, and names the index of the failing one (the ratio check passes: 1e-14/‖BᵀQB‖ = 5e-9)."""
    model = _cheap_control_plant()
    assert preflight.control_scale(model) == pytest.approx(2e-6)
    with pytest.raises(DcgameError) as info:
        preflight.check_control_weights(model, grid, np.eye(2))
    assert str(info.value) == (
        f"controller.r_s[{j}]: condition number 2e+14 exceeds 1e+12 (eigenvalues from 9.99e-15 to 2); "
        "at r_s = 1e-14, mode 0 ('nominal'): the LQR gain's solve would lose all accuracy"
    )


def test_the_same_plant_passes_with_a_moderate_grid():
    preflight.check_control_weights(_cheap_control_plant(), [1.0, 1e-3, 0.5], np.eye(2))


def _dare_spy(monkeypatch, wrong=None) -> list[tuple[float, int]]:
    """Replace ``dcgame.linalg.solve_dare`` (imported by check_control_weights at call time) with
    a spy that records (R, index of the mode whose A it was given) and returns the real solution,
    or ``wrong(R, mode, P)`` when ``wrong`` is given."""
    import dcgame.linalg

    real, model, calls = dcgame.linalg.solve_dare, paper_model(), []

    def spy(A, B, Q, R, *args, **kwargs):
        mode = next(i for i in range(model.n_modes) if np.array_equal(A, model.A[i]))
        calls.append((float(np.asarray(R).item()), mode))
        P = real(A, B, Q, R, *args, **kwargs)
        return P if wrong is None else wrong(float(np.asarray(R).item()), mode, P)

    monkeypatch.setattr(dcgame.linalg, "solve_dare", spy)
    return calls


def test_the_dare_is_solved_at_exactly_the_smallest_and_largest_r_s_of_an_unsorted_grid(monkeypatch) -> None:
    """Step 3 of check_control_weights: the grid [1, 0.25, 16, 4] (largest not first, smallest not
    first) is solved at R = 0.25·R₀ and 16·R₀ for every mode, and nowhere else (kills
    check_control_weights 78: argmax replaced by index 0, which solves at r_s = 1 instead of 16)."""
    calls = _dare_spy(monkeypatch)
    preflight.check_control_weights(paper_model(), [1.0, 0.25, 16.0, 4.0], np.eye(1))
    assert calls == [(0.25, 0), (0.25, 1), (16.0, 0), (16.0, 1)]


def test_a_dare_failing_only_at_the_largest_r_s_names_its_index(monkeypatch) -> None:
    def fail_at_16(R, mode, P):
        if R == 16.0:
            raise DcgameError("DARE: doubling overflowed")
        return P

    _dare_spy(monkeypatch, fail_at_16)
    with pytest.raises(DcgameError) as caught:
        preflight.check_control_weights(paper_model(), [1.0, 0.25, 16.0, 4.0], np.eye(1))
    assert str(caught.value) == (
        "controller.r_s[2]: at r_s = 16 the Riccati equation of mode 0 ('nominal') has no accurate "
        "stabilising solution (relative residual inf); is (A, B) stabilisable and (A, Q) detectable, "
        "and is the weight in scale?"
    )


def _residual_by_hand(A, B, Q, R, P) -> float:
    """‖Q + AᵀPA − AᵀPB(R + BᵀPB)⁻¹BᵀPA − P‖_F / max(1, ‖P‖_F), written out for one system."""
    gain = np.linalg.inv(R + B.T @ P @ B) @ (B.T @ P @ A)
    res = Q + A.T @ P @ A - A.T @ P @ B @ gain - P
    return float(np.linalg.norm(res) / max(1.0, np.linalg.norm(P)))


def test_a_finite_but_wrong_riccati_solution_is_refused_with_its_residual(monkeypatch) -> None:
    """A solver that returns twice the true P for mode 1 (finite, but not a solution): refused at
    the first extreme solved, r_s[1] = 0.25, with the residual of 2P (kills check_control_weights
    121: ``or`` → ``and`` between "P finite" and "residual small" lets a finite wrong P through)."""
    import scipy.linalg

    _dare_spy(monkeypatch, lambda R, mode, P: 2.0 * P if mode == 1 else P)
    model = paper_model()
    A, B, Q, R = model.A[1], model.B[1], model.Q[1], 0.25 * np.eye(1)
    residual = _residual_by_hand(A, B, Q, R, 2.0 * scipy.linalg.solve_discrete_are(A, B, Q, R))
    assert residual > 100 * preflight.MAX_DARE_RESIDUAL
    with pytest.raises(DcgameError) as caught:
        preflight.check_control_weights(model, [1.0, 0.25, 16.0, 4.0], np.eye(1))
    assert str(caught.value) == (
        f"controller.r_s[1]: at r_s = 0.25 the Riccati equation of mode 1 ('compromised') has no accurate "
        f"stabilising solution (relative residual {residual:.3g}); is (A, B) stabilisable and (A, Q) "
        "detectable, and is the weight in scale?"
    )


def test_a_riccati_solution_of_nans_is_refused(monkeypatch) -> None:
    _dare_spy(monkeypatch, lambda R, mode, P: np.full_like(P, np.nan) if R == 16.0 and mode == 1 else P)
    with pytest.raises(DcgameError) as caught:
        preflight.check_control_weights(paper_model(), [1.0, 0.25, 16.0, 4.0], np.eye(1))
    assert str(caught.value) == (
        "controller.r_s[2]: at r_s = 16 the Riccati equation of mode 1 ('compromised') has no accurate "
        "stabilising solution (relative residual nan); is (A, B) stabilisable and (A, Q) detectable, "
        "and is the weight in scale?"
    )
