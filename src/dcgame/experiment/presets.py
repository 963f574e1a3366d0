"""The paper's numerical study (Section IV) as a packaged preset, and its two parts as sweeps.

Every setting of the reproduction protocol (``docs/protocol.md``) is a value here, not a constant
buried in code: :func:`paper_study_data` is the study file of the paper (the structure of
``examples/paper.toml``) with the Monte Carlo seeds as parameters, and :func:`paper_study` parses
it into the one specification. ``dcgame reproduce`` runs that preset and prints its reversal
report. :func:`part1_sweep` and :func:`part2_sweep` are the two parts as runnable sweeps, for
code that wants one part only.
"""

from __future__ import annotations

from typing import Any

from ..detector import DetectorConfig
from ..model import SwitchedLinearModel, paper_model
from ..schedules import FixedSchedule, PeriodicSchedule
from .spec import Scenario, StudyConfig, Sweep
from .tables import PaperTables, part1_tables, part2_tables

__all__ = [
    "PAPER_R_S",
    "PAPER_BASELINE_R_S",
    "PAPER_HORIZON",
    "PART1_SEED",
    "PART2_SEED_START",
    "part1_scenarios",
    "part2_scenarios",
    "part1_sweep",
    "part2_sweep",
    "paper_study_data",
    "paper_study",
    "reproduce_tables",
]

PAPER_R_S = (0.25, 0.5, 1.0, 2.0, 4.0, 8.0, 16.0)
PAPER_BASELINE_R_S = 0.25
PAPER_HORIZON = 600
PART1_SEED = 1
PART2_SEED_START = 1018
PART2_SCENARIOS = ("fixed_beta1", "H200_beta1", "H200_beta4", "H200_beta6", "H200_beta8")


def paper_study_data(n_seeds: int = 20, *, seed_start: int = PART2_SEED_START) -> dict[str, Any]:
    """The paper's study file as a dict (Section IV; the plant of :func:`dcgame.model.paper_model`).

    Part I: seed 1, fixed mode with β = 1, periodic H = 200 with β ∈ {1, 4, 6, 8}, periodic
    H ∈ {260, 300} with β = 1. Part II: seeds ``seed_start .. seed_start + n_seeds − 1``, fixed
    β = 1 and H = 200 with β ∈ {1, 4, 6, 8}.
    """
    model = paper_model()
    return {
        "title": "Detection-control games under hidden modes: the paper's study (Section IV)",
        "horizon": PAPER_HORIZON,
        "divergence_bound": 1e8,
        "plant": {
            "W": model.W.tolist(),
            "V": model.V.tolist(),
            "x0": model.x0.tolist(),
            "modes": [
                {
                    "name": name,
                    "A": model.A[i].tolist(),
                    "B": model.B[i].tolist(),
                    "C": model.C[i].tolist(),
                    "Q": model.Q[i].tolist(),
                    "likelihood_cov": model.likelihood_cov[i].tolist(),
                }
                for i, name in enumerate(("nominal", "compromised"))
            ],  # fmt: skip
        },
        "observer": {"kind": "kalman"},
        "detector": {"floor": 1e-12, "threshold": 0.99, "initial_weight": 0.6},
        "controller": {"r_s": list(PAPER_R_S), "baseline_r_s": PAPER_BASELINE_R_S},
        "schedules": [
            {"name": "fixed", "kind": "fixed", "mode": "nominal"},
            *({"name": f"H{H}", "kind": "periodic", "H": H} for H in (200, 260, 300)),
        ],
        "scenarios": [
            {"schedule": "fixed", "beta": 1},
            {"schedule": "H200", "beta": [1, 4, 6, 8]},
            {"schedule": "H260", "beta": 1},
            {"schedule": "H300", "beta": 1},
        ],
        "parts": [
            {"name": "part1", "seeds": [PART1_SEED], "tables": ["costs", "delays"], "figure": "costs"},
            {
                "name": "part2",
                "scenarios": list(PART2_SCENARIOS),
                "seeds": {"start": seed_start, "count": n_seeds},
                "tables": ["runs", "summary"],
                "figure": "summary",
            },
        ],  # fmt: skip
        "outputs": {"columns": "paper", "figures": True},
    }


def paper_study(
    n_seeds: int = 20, *, seed_start: int = PART2_SEED_START, gain_table: tuple[int, int] | None = None
) -> StudyConfig:
    """The paper's study as a validated specification (see :func:`paper_study_data`).

    ``gain_table`` (intervals, degree) runs it with the interpolated gain table instead of the
    exact DARE (an approximation whose error is measured and reported).
    """
    import dataclasses

    from ..checks import check_integer
    from .toml import parse_study

    # Named as the arguments, not as the keys of the study file they fill (parts[1].seeds.count).
    check_integer("n_seeds", n_seeds, minimum=1, what="a positive integer")
    check_integer("seed_start", seed_start, minimum=0, what="a non-negative integer")
    config = parse_study(paper_study_data(n_seeds, seed_start=seed_start))
    if gain_table is not None:
        config = dataclasses.replace(config, gain_table=(int(gain_table[0]), int(gain_table[1])))
        config.sweep(config.parts[-1])  # validates the table against the plant once, here
    return config


def _scenario(H: int | None, beta: float) -> Scenario:
    beta_text = f"{beta:g}"
    if H is None:
        return Scenario(f"fixed_beta{beta_text}", FixedSchedule(0), beta)
    return Scenario(f"H{H}_beta{beta_text}", PeriodicSchedule(H), beta)


def part1_scenarios() -> tuple[Scenario, ...]:
    """fixed β=1; periodic H=200 with β ∈ {1, 4, 6, 8}; periodic H ∈ {260, 300} with β = 1."""
    return (
        _scenario(None, 1.0),
        *(_scenario(200, b) for b in (1.0, 4.0, 6.0, 8.0)),
        _scenario(260, 1.0),
        _scenario(300, 1.0),
    )


def part2_scenarios() -> tuple[Scenario, ...]:
    """fixed β=1 and periodic H=200 with β ∈ {1, 4, 6, 8}."""
    return (_scenario(None, 1.0), *(_scenario(200, b) for b in (1.0, 4.0, 6.0, 8.0)))


def part1_sweep(
    model: SwitchedLinearModel | None = None,
    *,
    seed: int = PART1_SEED,
    detector: DetectorConfig | None = None,
    gain_table: tuple[int, int] | None = None,
) -> Sweep:
    """Part I: the representative realisation (seed 1); ``gain_table`` as in :class:`Sweep`."""
    return Sweep(model or paper_model(), part1_scenarios(), PAPER_R_S, (seed,), PAPER_HORIZON,
                 PAPER_BASELINE_R_S, detector or DetectorConfig(), gain_table=gain_table)  # fmt: skip


def part2_sweep(
    n_seeds: int = 20,
    *,
    seed_start: int = PART2_SEED_START,
    model: SwitchedLinearModel | None = None,
    detector: DetectorConfig | None = None,
    gain_table: tuple[int, int] | None = None,
) -> Sweep:
    """Part II: paired Monte Carlo over seeds seed_start, seed_start+1, …"""
    seeds = tuple(range(seed_start, seed_start + n_seeds))
    return Sweep(model or paper_model(), part2_scenarios(), PAPER_R_S, seeds, PAPER_HORIZON,
                 PAPER_BASELINE_R_S, detector or DetectorConfig(), gain_table=gain_table)  # fmt: skip


def reproduce_tables(n_seeds: int = 20, *, seed_start: int = PART2_SEED_START) -> PaperTables:
    """Run Parts I and II of the paper and return their tables."""
    from .runner import run_sweep

    part1 = run_sweep(part1_sweep())
    part2 = run_sweep(part2_sweep(n_seeds, seed_start=seed_start))
    return PaperTables(*part1_tables(part1), *part2_tables(part2, PAPER_HORIZON), part2.runs, part2.delays)
