"""One trajectory in one call, for notebooks: ``dcgame.trajectory(model_or_study, schedule=…, …)``.

    >>> import dcgame                                                        # doctest: +SKIP
    >>> run = dcgame.trajectory(dcgame.paper_model(), schedule={"kind": "periodic", "H": 200},
    ...                         r_s=1.0, beta=4.0, seed=1)
    >>> run.frame.head()          # one row per step k (tidy pandas)
    >>> run.plot()                # belief vs true mode, state norm, gain

The traces are a tidy :class:`pandas.DataFrame` (one row per step k, one column per quantity),
not an ``xarray.Dataset``: a single trajectory has one index (k), so pandas holds it without a
new dependency. The simulation is :func:`dcgame.engine.simulate` on a batch of one, with the
same common random numbers as a study (seed ``s`` draws w then v from ``default_rng(s)``), so a
trajectory equals the corresponding row of a study's tables.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ..controller import true_mode_gains
from ..detector import DetectorConfig
from ..engine import StreamingBatch, simulate
from ..errors import DcgameError
from ..model import SwitchedLinearModel
from ..schedules import FixedSchedule, Schedule
from .spec import StudyConfig

__all__ = ["Trajectory", "trajectory"]


@dataclass
class Trajectory:
    """The traces of one simulated trajectory.

    Attributes
    ----------
    frame : DataFrame
        One row per step k = 0..T-1: ``k``, ``mode`` (θ_k), ``mode_name``, ``belief_true``
        (π_{k,θ_k}), ``pi_<mode name>`` (π_{k,i} per mode), ``state_norm`` (‖x_k‖),
        ``input_norm`` (‖u_k‖), ``gain_norm`` (‖K(π_k)‖_F), ``gain_error``
        (‖K(π_k) − K_true(θ_k)‖_F) and ``beta`` (β).
    mode_names : tuple of str
    summary : dict
        J_total, the detection delays per switch, E_π, E_K, ``diverged_at``.
    """

    frame: pd.DataFrame
    mode_names: tuple[str, ...]
    summary: dict[str, Any] = field(default_factory=dict)

    def __repr__(self) -> str:
        """One line: T, the modes, J_total, the switches and their delays ("missed": not detected)."""
        s = self.summary
        switches = s.get("switch_times", [])
        delays = ", ".join("missed" if d != d else f"{d:g}" for d in s.get("delays", []))
        detection = f"switches at {switches}, delays [{delays}]" if switches else "no switch"
        diverged = f", diverged at k={s['diverged_at']}" if s.get("diverged_at") is not None else ""
        return (f"Trajectory(T={len(self.frame)}, modes {', '.join(self.mode_names)}; "
                f"J_total={s.get('J_total', float('nan')):.6g}, {detection}{diverged})")  # fmt: skip

    def plot(self) -> Any:
        """Belief vs true mode, ‖x_k‖ and the gain error, as one matplotlib Figure."""
        from ..plotting import figure_trajectory

        return figure_trajectory(self.frame, self.mode_names)


def _resolve(
    source: Any,
) -> tuple[SwitchedLinearModel, StudyConfig | None]:
    from .api import Study
    from .toml import load_study_file, parse_study

    if isinstance(source, SwitchedLinearModel):
        return source, None
    if isinstance(source, Study):
        return source.model, source.config
    if isinstance(source, StudyConfig):
        return source.model, source
    if isinstance(source, str | Path):
        config = parse_study(load_study_file(source), base=Path(source).resolve().parent)
        return config.model, config
    raise DcgameError(
        f"model_or_study: expected a model, a Study or a study file, got {type(source).__name__}"
    )


def _schedule(value: Any, model: SwitchedLinearModel, config: StudyConfig | None, horizon: int) -> Any:
    """A Schedule, a scenario (by name, from the study), a mode (name or index) or a study-file table."""
    from .toml import _parse_schedule, _type_name, mode_argument, python_value

    if isinstance(value, Schedule):
        return value, None
    if isinstance(value, str) and config is not None and any(s.name == value for s in config.scenarios):
        return config.scenario(value).schedule, config.scenario(value)
    if isinstance(value, str | int | np.integer) and not isinstance(value, bool):
        return FixedSchedule(mode_argument("schedule", value, model.mode_names)), None
    if isinstance(value, Mapping):
        schedule, _ = _parse_schedule("schedule", {k: python_value(v) for k, v in value.items()},
                                      model.mode_names, horizon)  # fmt: skip
        return schedule, None
    raise DcgameError(
        f"schedule: expected a Schedule, a scenario or mode name, or a table, got {_type_name(value)}"
    )


def trajectory(
    model_or_study: Any,
    *,
    schedule: Any,
    r_s: float | None = None,
    beta: float | None = None,
    seed: int = 1,
    horizon: int | None = None,
    detector: DetectorConfig | None = None,
) -> Trajectory:
    """Simulate one trajectory and return its traces (see :class:`Trajectory`).

    Parameters
    ----------
    model_or_study : SwitchedLinearModel, Study, StudyConfig or path of a study file
        A study supplies the horizon, R₀, the observer, the detector and the divergence bound.
    schedule : Schedule, str, int or mapping
        θ_k: a schedule object; a scenario name of the study (its schedule, β and detector); a mode
        name or index (fixed mode); or a study-file table such as ``{"kind": "periodic", "H": 200}``.
    r_s : float, optional
        R = r_s·R₀; default the study's baseline r_s, else 1.
    beta : float, optional
        β of the tempered update; default the scenario's, else 1.
    seed : int
        Noise seed (common random numbers).
    horizon : int, optional
        T; default the study's, else 600 (the paper's).
    detector : DetectorConfig, optional
        Default the scenario's or the study's, else the paper's.
    """
    from .toml import horizon_argument, positive_argument, seed_argument

    model, config = _resolve(model_or_study)
    # Each argument is checked as the study file's field is, with the same message.
    T = horizon_argument("horizon", horizon) if horizon is not None else (
        config.horizon if config is not None else 600
    )
    seed = seed_argument("seed", seed)
    r_s = positive_argument("r_s", r_s) if r_s is not None else None
    beta = positive_argument("beta", beta) if beta is not None else None
    if detector is not None and not isinstance(detector, DetectorConfig):
        raise DcgameError(f"detector: expected a DetectorConfig, got {type(detector).__name__}")
    theta, scenario = _schedule(schedule, model, config, T)
    if theta.max_mode() >= model.n_modes:
        raise DcgameError(f"schedule: visits mode {theta.max_mode()}, the model has {model.n_modes} modes")
    if r_s is None:
        r_s = config.baseline_r_s if config is not None else 1.0
    if beta is None:
        beta = scenario.beta if scenario is not None else 1.0
    if detector is None:
        detector = (scenario.detector if scenario is not None else None) or (
            config.detector if config is not None else DetectorConfig()
        )
    R0 = config.R0 if config is not None else np.eye(model.n_inputs)
    R = (float(r_s) * R0)[None]
    batch = StreamingBatch(schedules=(theta,), schedule_index=np.zeros(1, dtype=np.int64), seeds=(int(seed),),
                           noise_index=np.zeros(1, dtype=np.int64), R=R, beta=np.array([float(beta)]),
                           horizon=T)  # fmt: skip
    result = simulate(
        model, batch, detector=detector, traces=True,
        observer_gains=config.observer.gains(model, T) if config is not None else None,
        divergence_bound=config.divergence_bound if config is not None else 1e8,
    )  # fmt: skip
    tr = {k: v[0] for k, v in result.traces.items()}
    modes = tr["mode"]
    K_true = true_mode_gains(model, R)[0]  # (M, m, n)
    frame = pd.DataFrame({
        "k": np.arange(T),
        "mode": modes,
        "mode_name": np.asarray(model.mode_names, dtype=object)[modes],
        "belief_true": tr["belief"][np.arange(T), modes],
        **{f"pi_{name}": tr["belief"][:, i] for i, name in enumerate(model.mode_names)},
        "state_norm": np.linalg.norm(tr["state"], axis=1),
        "input_norm": np.linalg.norm(tr["input"], axis=1),
        "gain_norm": np.linalg.norm(tr["gain"], axis=(1, 2)),
        "gain_error": np.linalg.norm(tr["gain"] - K_true[modes], axis=(1, 2)),
        "beta": tr["beta"] if "beta" in tr else np.full(T, float(beta)),
    })  # fmt: skip
    n = int(result.n_switches[0])
    summary = {
        "J_total": float(result.J_total[0]),
        "switch_times": result.switch_times[0, :n].tolist(),
        "delays": result.delays[0, :n].tolist(),
        "E_pi": float(result.E_pi[0]),
        "E_K": float(result.E_K[0]),
        "diverged_at": int(result.diverged_at[0]) if result.diverged_at[0] >= 0 else None,
    }
    return Trajectory(frame, tuple(model.mode_names), summary)
