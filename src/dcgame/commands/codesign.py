"""``dcgame codesign``: the (β, r_s) game on the paper's own objectives J_D and J_C in closed loop:
modular vs co-designed, Stackelberg and Nash designs, adaptive β, the price of modularity.

Glue only: the study is :mod:`dcgame.theory.codesign`. Everything is computed before anything
is written, so bad input writes nothing.

With ``--study FILE`` the plant, the r_s grid, the switching schedule (``--schedule NAME``, default
the study's first switching scenario without a transition prior), its seeds, the horizon and the
detector come from the study file; the schedule must visit every mode of the plant.

Files written to ``--out`` (default ``results/codesign``), manifest last: ``codesign_runs.csv``
(one row per detector, seed, r_s), ``codesign_cells.csv`` (seed statistics per cell),
``codesign_designs.csv`` (the designs and the price of modularity), ``codesign_ranking.csv``
(detectors ranked per r_s), ``codesign_best_responses.csv`` (with each best response's bootstrap share),
``codesign_nash_shares.csv`` (per (β, r_s): share of resamples in which it is a Nash point and
r*(β)), ``codesign.png/.pdf``,
``manifest.json``.
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

import pandas as pd

from ..errors import DcgameError
from ..studies.paper import PAPER_R_S, PART2_SEED_START
from ..theory.codesign import DEFAULT_BETAS, CodesignConfig, run_codesign
from . import add_plugin_option
from .margin import load_study, parse_floats

__all__ = ["add_parser", "run", "config_from_args"]

MANIFEST_FILE = "manifest.json"
DEFAULT_OUT = "results/codesign"


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "codesign",
        help="detector-controller co-design over (beta, r_s) on J_D and J_C: price of modularity, Nash",
        description="Paired Monte Carlo over a (beta, r_s) grid under switching, in closed loop: best "
        "responses on the paper's objectives (J_D of the detector, J_C with u'Ru of the controller), the "
        "modular design, the co-designed optimum of the realised state cost, Stackelberg and Nash designs "
        "and adaptive-beta detectors; intervals re-choose every design in each bootstrap resample.",
    )
    parser.add_argument("--out", default=DEFAULT_OUT, help=f"output folder (default: {DEFAULT_OUT})")
    parser.add_argument(
        "--study", default=None, help="study file (TOML): plant, r_s grid, schedule, seeds, horizon, detector"
    )
    add_plugin_option(parser)
    parser.add_argument("--schedule", default=None, help="with --study: the switching scenario to use")
    parser.add_argument("--mc", type=int, default=None, help="number of Monte Carlo seeds (default 20)")
    parser.add_argument("--seed-start", type=int, default=None, help="first seed (default 1018)")
    parser.add_argument("--betas", default=None, help="comma-separated beta grid (default 1,2,4,6,8)")
    parser.add_argument(
        "--r-s", default=None, help="comma-separated r_s grid (default the study's / paper's)"
    )
    parser.add_argument("--H", type=int, default=200, help="switching period without --study (default 200)")
    parser.add_argument("--horizon", type=int, default=None, help="T (default 600, or the study's)")
    parser.add_argument("--statistic", choices=("mean", "median"), default="mean", help="cell statistic")
    parser.add_argument(
        "--beta-objective", type=float, default=1.0, help="beta of the detector's objective J_D (default 1)"
    )
    parser.add_argument(
        "--r-objective",
        type=float,
        default=None,
        help="R = r I of the controller's J_C (default: baseline r_s)",
    )
    parser.add_argument(
        "--quick", action="store_true", help="small grid: beta 1,4,8; r_s 0.25,1,4,16; 4 seeds"
    )
    parser.add_argument("--no-figures", action="store_true", help="tables and manifest only")
    return parser


def _switching_schedule(inputs, name: str | None):
    if name is None:
        if not inputs.scenarios:
            raise DcgameError("--study: the study has no switching scenario without a transition prior")
        return inputs.scenarios[0][0], inputs.scenarios[0][1]
    for scenario, schedule, _ in inputs.scenarios:
        if scenario == name:
            return scenario, schedule
    names = ", ".join(s for s, _, _ in inputs.scenarios)
    raise DcgameError(f"--schedule: no switching scenario {name!r} in the study (have: {names})")


def config_from_args(args: argparse.Namespace) -> CodesignConfig:
    """The study configuration of the command line (raises DcgameError on bad values)."""
    if args.mc is not None and args.mc < 2:
        raise DcgameError(f"--mc: expected at least 2 seeds, got {args.mc}")
    if args.schedule is not None and args.study is None:
        raise DcgameError("--schedule: needs --study (the schedules are the study's)")
    inputs = load_study(args.study)
    betas = (
        parse_floats(args.betas, "--betas")
        if args.betas
        else ((1.0, 4.0, 8.0) if args.quick else DEFAULT_BETAS)
    )
    if args.r_s:
        r_s = parse_floats(args.r_s, "--r-s")
    elif args.study is not None:
        r_s = tuple(inputs.r_s)
    else:
        r_s = (0.25, 1.0, 4.0, 16.0) if args.quick else PAPER_R_S
    if args.study is not None and args.mc is None and args.seed_start is None and not args.quick:
        seeds = tuple(inputs.seeds)  # the study's own seeds
    else:
        n_seeds = args.mc if args.mc is not None else (4 if args.quick else 20)
        start = (
            args.seed_start
            if args.seed_start is not None
            else (inputs.seeds[0] if args.study is not None else PART2_SEED_START)
        )
        seeds = tuple(range(start, start + n_seeds))
    if inputs.baseline_r_s in r_s:
        baseline = inputs.baseline_r_s
    elif args.r_objective is None:
        raise DcgameError(
            f"--r-objective: the baseline r_s = {inputs.baseline_r_s:g} (the default weight of the "
            f"controller's objective J_C) is not in the r_s grid {', '.join(f'{r:g}' for r in r_s)}; "
            "give the objective weight explicitly"
        )
    else:
        baseline = min(r_s)  # only normalises the relative costs of codesign_runs.csv
    schedule = None
    horizon = args.horizon if args.horizon is not None else inputs.horizon
    if args.study is not None:
        _, schedule = _switching_schedule(inputs, args.schedule)
    return CodesignConfig(
        model=inputs.model,
        betas=betas,
        r_s=r_s,
        seeds=seeds,
        horizon=horizon,
        H=args.H,
        baseline_r_s=baseline,
        detector=inputs.detector,
        statistic=args.statistic,
        n_boot=500 if args.quick else 2000,
        schedule=schedule,
        beta_objective=args.beta_objective,
        r_objective=args.r_objective,
    )


def run(args: argparse.Namespace) -> int:
    from ..io import package_versions, prepare_output_dir, write_csv, write_json

    started = time.perf_counter()
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise DcgameError(f"--out: {str(out)!r} is a file, expected a folder")
    config = config_from_args(args)
    precheck: list[str] = []
    if args.study is not None:  # what the detector can see on this plant, before any simulation
        from ..experiment.precheck import sweep_precheck, undetectable_lines

        table, notes = sweep_precheck(config.sweep())
        precheck = [*notes, *undetectable_lines(table, config.model.mode_names)]
        for line in precheck:
            print(f"dcgame codesign: {line}", file=sys.stderr)
    result = run_codesign(config)

    folder = prepare_output_dir(out)
    (folder / MANIFEST_FILE).unlink(missing_ok=True)
    files = []
    for name, table in (
        ("runs", result.runs),
        ("cells", result.cells),
        ("designs", result.designs),
        ("ranking", result.ranking),
        ("best_responses", result.best_responses),
        ("nash_shares", result.nash_shares),
    ):
        write_csv(table, folder / f"codesign_{name}.csv")
        files.append(f"codesign_{name}.csv")
    plant = "paper plant" if args.study is None else Path(args.study).name
    schedule = config.switching_schedule()
    if not args.no_figures:
        from ..plotting_theory import codesign_figure

        title = f"({schedule.kind}, T = {config.horizon}, {len(config.seeds)} seeds)"
        files += [
            p.name
            for p in codesign_figure(
                result.cells, result.designs, folder / "codesign", plant=plant, title=title
            )
        ]
    manifest = {
        "command": "codesign",
        "options": {k: v for k, v in vars(args).items() if not k.startswith("_")},
        "plant": plant,
        "model": config.model.to_dict(),
        "betas": config.betas,
        "r_s": config.r_s,
        "seeds": config.seeds,
        "horizon": config.horizon,
        "schedule": {
            "kind": schedule.kind,
            "modes_visited": sorted(set(schedule.modes(config.horizon).tolist())),
        },
        "objectives": {"beta_objective": config.beta_objective, "R_objective": config.R_objective},
        "baseline_r_s": config.baseline_r_s,
        "identification_share": config.identification_share,
        "notes": result.notes,
        "precheck": precheck,
        "files": files,
        "versions": package_versions(),
        "platform": platform.platform(),
        "elapsed_s": time.perf_counter() - started,
        "finished_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    write_json(manifest, folder / MANIFEST_FILE)
    files.append(MANIFEST_FILE)

    d = result.designs.set_index("design")
    cols = [
        "detector",
        "r_s",
        "J_stat",
        "ratio_to_codesigned",
        "ratio_ci_low",
        "ratio_ci_high",
        "J_C_mean",
        "J_D_mean",
        "delay_median",
    ]
    r_obj = config.R_objective[0, 0]
    with pd.option_context("display.width", 160, "display.max_columns", 20, "display.precision", 4):
        print(
            f"Co-design on {plant}, {len(config.seeds)} paired seeds, T = {config.horizon}, {schedule.kind} "
            f"switching; best responses on J_C (R = {r_obj:g} I) and J_D (beta = {config.beta_objective:g}); "
            f"designs compared on the {config.statistic} realised cost J_total:"
        )
        print(d[cols].to_string())
    shares = result.nash_shares[result.nash_shares["nash_share"] > 0].sort_values(
        "nash_share", ascending=False
    )
    print(
        f"\nNash candidates over {config.n_boot} bootstrap resamples (share of resamples in which each "
        f"(beta, r_s) is a pure Nash point; identified above {100 * config.identification_share:.0f} %):"
    )
    print(shares.to_string(index=False) if len(shares) else "  none in any resample")
    for note in result.notes:
        print(f"note: {note}")
    for line in precheck:
        print(f"pre-check: {line}")
    pom = d.loc["modular"]
    print(
        f"\nprice of modularity: {pom['ratio_to_codesigned']:.4f} ({config.level:.0%} paired bootstrap CI "
        f"{pom['ratio_ci_low']:.4f} .. {pom['ratio_ci_high']:.4f}, designs re-chosen in each resample)"
    )
    print(f"wrote {len(files)} files to {folder}/")
    return 0
