"""``dcgame codesign``: modular vs co-designed (β, r_s), Stackelberg and Nash designs, adaptive β.

Glue only: the study is :mod:`dcgame.theory.codesign`. Everything is computed before anything
is written, so bad input writes nothing.

Files written to ``--out``: ``codesign_runs.csv`` (one row per detector, seed, r_s),
``codesign_cells.csv`` (seed statistics per cell), ``codesign_designs.csv`` (the designs and the
price of modularity), ``codesign_ranking.csv`` (detectors ranked per r_s),
``codesign_best_responses.csv``, and ``codesign.png/.pdf``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import pandas as pd

from ..errors import DcgameError
from ..studies.paper import PAPER_R_S, PART2_SEED_START
from ..theory.codesign import DEFAULT_BETAS, CodesignConfig, run_codesign
from .margin import load_model, parse_floats

__all__ = ["add_parser", "run", "config_from_args"]


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "codesign",
        help="detector-controller co-design over (beta, r_s): price of modularity, Stackelberg, adaptive",
        description="Paired Monte Carlo over a (beta, r_s) grid under periodic switching: the modular "
        "design, the co-designed optimum, Stackelberg and Nash designs, and adaptive-beta detectors.",
    )
    parser.add_argument("--out", required=True, help="output folder")
    parser.add_argument(
        "--study", default=None, help="study file (TOML) whose plant to use; default the paper's"
    )
    parser.add_argument("--mc", type=int, default=20, help="number of Monte Carlo seeds (default 20)")
    parser.add_argument("--seed-start", type=int, default=PART2_SEED_START, help="first seed (default 1018)")
    parser.add_argument("--betas", default=None, help="comma-separated beta grid (default 1,2,4,6,8)")
    parser.add_argument("--r-s", default=None, help="comma-separated r_s grid (default the paper's)")
    parser.add_argument("--H", type=int, default=200, help="switching period (default 200)")
    parser.add_argument("--horizon", type=int, default=600, help="T (default 600)")
    parser.add_argument("--statistic", choices=("mean", "median"), default="mean", help="cell statistic")
    parser.add_argument(
        "--quick", action="store_true", help="small grid: beta 1,4,8; r_s 0.25,1,4,16; 4 seeds"
    )
    parser.add_argument("--no-figures", action="store_true", help="tables only")
    return parser


def config_from_args(args: argparse.Namespace) -> CodesignConfig:
    """The study configuration of the command line (raises DcgameError on bad values)."""
    if args.mc < 2:
        raise DcgameError(f"--mc: expected at least 2 seeds, got {args.mc}")
    betas = (
        parse_floats(args.betas, "--betas")
        if args.betas
        else ((1.0, 4.0, 8.0) if args.quick else DEFAULT_BETAS)
    )
    r_s = (
        parse_floats(args.r_s, "--r-s") if args.r_s else ((0.25, 1.0, 4.0, 16.0) if args.quick else PAPER_R_S)
    )
    n_seeds = 4 if args.quick and args.mc == 20 else args.mc
    baseline = 0.25 if 0.25 in r_s else min(r_s)
    return CodesignConfig(
        model=load_model(args.study),
        betas=betas,
        r_s=r_s,
        seeds=tuple(range(args.seed_start, args.seed_start + n_seeds)),
        horizon=args.horizon,
        H=args.H,
        baseline_r_s=baseline,
        statistic=args.statistic,
        n_boot=500 if args.quick else 2000,
    )


def run(args: argparse.Namespace) -> int:
    from ..io import prepare_output_dir, write_csv

    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise DcgameError(f"--out: {str(out)!r} is a file, expected a folder")
    config = config_from_args(args)
    result = run_codesign(config)

    folder = prepare_output_dir(out)
    for name, table in (
        ("runs", result.runs),
        ("cells", result.cells),
        ("designs", result.designs),
        ("ranking", result.ranking),
        ("best_responses", result.best_responses),
    ):
        write_csv(table, folder / f"codesign_{name}.csv")
    if not args.no_figures:
        from ..plotting_theory import codesign_figure

        codesign_figure(result.cells, result.designs, folder / "codesign")

    d = result.designs.set_index("design")
    cols = [
        "detector",
        "r_s",
        "J_stat",
        "ratio_to_codesigned",
        "ratio_ci_low",
        "ratio_ci_high",
        "delay_median",
    ]
    with pd.option_context("display.width", 160, "display.max_columns", 20, "display.precision", 4):
        print(
            f"Co-design on {len(config.seeds)} paired seeds, T = {config.horizon}, H = {config.H} "
            f"({config.statistic} realised cost J_total under switching):"
        )
        print(result.designs.set_index("design")[cols].to_string())
    pom = d.loc["modular"]
    print(
        f"\nprice of modularity: {pom['ratio_to_codesigned']:.4f} "
        f"({config.level:.0%} paired bootstrap CI {pom['ratio_ci_low']:.4f} .. {pom['ratio_ci_high']:.4f})"
    )
    print(f"wrote {folder}")
    return 0
