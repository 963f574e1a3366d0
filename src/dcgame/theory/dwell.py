"""Theorem 1's evidence bound summed over the dwell intervals of engine trajectories.

Theorem 1 bounds one step of a local noise-free trajectory at a fixed belief. On a real
trajectory (noise, certainty-equivalent control u = −K(π_k)x̂_k, a moving belief) the same chain
of inequalities still applies step by step, because the noise cancels in the innovation gap:
for the mode pair (a, b) = (mode before, mode after) a switch,

    r^(a)_t − r^(b)_t = C_bA_b(x̂^(b)_{t-1} − x̂^(a)_{t-1}) + (C_bA_b − C_aA_a)x̂^(a)_{t-1}
                        + (C_bB_b − C_aB_a)u_{t-1}                                 (eq. r_tau_bound)

and |ℓ^{ab}_t| ≤ r̄_tκ_Σ‖r^(a)_t − r^(b)_t‖ (eqs. belief_speed_bound, proof_dr_bound) with
ℓ^{ab}_t = log𝓛_t(a) − log𝓛_t(b), r̄_t = max_{i∈{a,b}}‖r^(i)_t‖_{Σ^{-1}}, κ_Σ = ‖Σ^{-1/2}‖ (A1).
Two bounds per step t of the interval:

- **state bound**: with (A2) read on the trajectory, ‖x_{t-1} − x̂^(i)_{t-1}‖ ≤ ē_{t-1} for
  *every* observer i of the bank (the control mixes all of them), and (A3) K̄ = ‖K(π_{t-1})‖,

      ‖r^(a)_t − r^(b)_t‖ ≤ (‖C_bA_b − C_aA_a‖ + K̄‖C_bB_b − C_aB_a‖)‖x_{t-1}‖ + Γ_eē_{t-1},
      Γ_e = 2‖C_bA_b‖ + ‖C_bA_b − C_aA_a‖ + K̄‖C_bB_b − C_aB_a‖.

- **margin bound**: the paper's mechanism, one step further back: x_{t-1} = A_θx_{t-2} +
  B_θu_{t-2} + w_{t-2} with θ = θ_{t-2}, so ‖x_{t-1}‖ ≤ c_Pρ_θ‖x_{t-2}‖ + ‖B_θ‖K̄ē_{t-2} + ‖w_{t-2}‖
  with c_P, ρ_θ of Theorem 1 at the belief π_{t-2} (true Lyapunov margin of mode θ); undefined
  (NaN) on steps where that margin is not positive.

ē is either the realised max_i‖x_t − x̂^(i)_t‖ (then the bounds hold surely) or a confidence
radius from :func:`~dcgame.theory.resilience.a2_radius` (then they hold on the event that (A2)
holds on every step of every interval and every observer, whose probability the union bound
gives; the table reports the realised coverage beside it).

Log-odds bookkeeping (Proposition 1 on the pair): z_t = log π_t(a) − log π_t(b) obeys
z_t = z_{t-1} + β_tℓ^{ab}_t + f_t with f_t ≠ 0 only where the probability floor acts. Over an
interval starting at the switch k_s, z_{k_s+d} = z_in + Σ_{t=k_s}^{k_s+d}(β_tℓ^{ab}_t + f_t), with
z_in the log-odds of the belief *entering* step k_s (the first measurement y_{k_s} already comes
from the new mode; the paper's z_{k_s} with its index shifted by one). Detection (π_t(b) ≥ thr)
needs z_t ≤ −log(thr/(1 − thr)), i.e. the evidence −Σβℓ − Σf must reach z_in + log(thr/(1 − thr)).
Since −βℓ ≤ β·bound, the bound implies a **minimum delay**: the first d with
Σ_{t≤k_s+d}β_t·bound_t − Σf ≥ that amount (for M > 2 necessary, not sufficient).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from ..detector import DetectorConfig
from ..engine import SimulationResult, TrajectoryBatch
from ..errors import DcgameError
from ..model import SwitchedLinearModel
from ..observers import gain_at, kalman_gain_sequence, observer_step
from .resilience import lemma1_terms, spectral_norm

__all__ = ["reconstruct_bank", "dwell_steps", "dwell_table", "dwell_summary", "dwell_e_bar", "dwell_study"]


def reconstruct_bank(
    model: SwitchedLinearModel,
    batch: TrajectoryBatch,
    traces: dict[str, np.ndarray],
    observer_gains: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Re-run the observer bank on a traced batch: x̂^(i)_k (N, T, M, n) and r^(i)_k (N, T, M, p).

    The engine records the belief-weighted estimate only; the bank is deterministic given
    y_k = C_{θ_k}x_k + v_k and u_{k-1} (both in the traces and the batch), so it is rebuilt
    exactly with the engine's own observer step (x̂^(i)_{-1} = 0, u_{-1} = 0).
    """
    if observer_gains is None:
        observer_gains = kalman_gain_sequence(model, batch.horizon, converged_rtol=1e-15)
    x, u, modes = traces["state"], traces["input"], traces["mode"]
    N, T, n = x.shape
    M = model.n_modes
    v = batch.v[batch.noise_index]
    x_hat = np.zeros((N, M, n))
    u_prev = np.zeros((N, model.n_inputs))
    est = np.empty((N, T, M, n))
    innov = np.empty((N, T, M, model.n_outputs))
    for k in range(T):
        y = (model.C[modes[:, k]] @ x[:, k, :, None])[..., 0] + v[:, k]
        x_hat, r = observer_step(x_hat, u_prev, y, model.A, model.B, model.C, gain_at(observer_gains, k))
        est[:, k], innov[:, k] = x_hat, r
        u_prev = u[:, k]
    return est, innov


def _pair_norms(model: SwitchedLinearModel, a: int, b: int) -> tuple[float, float, float]:
    CA, CB = model.C @ model.A, model.C @ model.B
    return (
        float(spectral_norm(CA[b])),
        float(spectral_norm(CA[b] - CA[a])),
        float(spectral_norm(CB[b] - CB[a])),
    )


def dwell_steps(
    model: SwitchedLinearModel,
    batch: TrajectoryBatch,
    result: SimulationResult,
    *,
    detector: DetectorConfig,
    e_bar: float | None = None,
    observer_gains: np.ndarray | None = None,
) -> pd.DataFrame:
    """One row per (trajectory, switch, step of the dwell interval): evidence and both bounds.

    Parameters
    ----------
    model : SwitchedLinearModel
    batch : TrajectoryBatch
        The batch that ``result`` simulated.
    result : SimulationResult
        From ``simulate(model, batch, detector=detector, traces=True)``.
    detector : DetectorConfig
        The detector of the run (its threshold and floor); no transition prior.
    e_bar : float, optional
        A confidence radius for (A2); default the realised max_i‖x_t − x̂^(i)_t‖ per step.
    observer_gains : array, optional
        The observer gains of the run (default the engine's).

    Returns
    -------
    DataFrame
        traj, switch, k_s, mode_from, mode_to, step (d = t − k_s), t, beta, ell (ℓ^{ab}_t),
        floor_step (f_t), z (after step t), bound_state, bound_margin, e_bar, e_real
        (max_i‖x_{t-1} − x̂^(i)_{t-1}‖), a2_ok (e_real ≤ e_bar), holds_state, holds_margin.
    """
    if result.traces is None:
        raise DcgameError("result: expected traces (simulate(..., traces=True))")
    if detector.transition is not None:
        raise DcgameError(
            "detector.transition: the dwell decomposition needs the paper's detector (no prior)"
        )
    if e_bar is not None and not (np.isfinite(e_bar) and e_bar >= 0):
        raise DcgameError(f"e_bar: expected a finite value >= 0, got {e_bar}")
    tr = result.traces
    est, innov = reconstruct_bank(model, batch, tr, observer_gains)
    x, modes, belief, loglik = tr["state"], tr["mode"], tr["belief"], tr["loglik"]
    N, T, n = x.shape
    beta_t = tr["beta"] if "beta" in tr else np.broadcast_to(batch.beta[:, None], (N, T))
    w = batch.w[batch.noise_index]
    sigma = model.likelihood_cov
    gain_norm = spectral_norm(tr["gain"])  # (N, T)
    err_real = np.linalg.norm(x[:, :, None, :] - est, axis=-1).max(axis=-1)  # (N, T), every observer
    e_used = err_real if e_bar is None else np.full((N, T), float(e_bar))
    B_norm = spectral_norm(model.B)  # (M,)
    # Theorem 1's c_P and ρ_θ at every (trajectory, step) belief, true Lyapunov margin of θ_k.
    lem = lemma1_terms(model, belief.reshape(N * T, -1), np.repeat(batch.R, T, axis=0))
    m_true = lem.true_margin.reshape(N, T, -1)[np.arange(N)[:, None], np.arange(T)[None, :], modes]
    lam_max, lam_min = lem.norm_P.reshape(N, T), lem.lambda_min_P.reshape(N, T)
    with np.errstate(invalid="ignore"):
        contraction = np.where(m_true > 0, np.sqrt(lam_max / lam_min) * np.sqrt(1 - m_true / lam_max), np.nan)
    log_b = np.log(belief)
    rows = []
    for j in range(N):
        for s in range(int(result.n_switches[j])):
            k_s, a, b = (
                int(result.switch_times[j, s]),
                int(result.switch_from[j, s]),
                int(result.switch_to[j, s]),
            )
            end = int(result.switch_times[j, s + 1]) if s + 1 < result.n_switches[j] else T
            if result.diverged_at[j] >= 0 and result.diverged_at[j] <= end:
                continue
            same_sigma = np.allclose(
                sigma[a], sigma[b], rtol=0.0, atol=1e-14 * max(1.0, float(np.abs(sigma).max()))
            )
            kappa = 1.0 / np.sqrt(np.linalg.eigvalsh(sigma[a])[0]) if same_sigma else np.nan
            n_CAb, n_dCA, n_dCB = _pair_norms(model, a, b)
            t = np.arange(k_s, end)
            S_inv = np.linalg.inv(sigma[a])
            r_norm = np.sqrt(
                np.einsum("tip,pq,tiq->ti", innov[j, t][:, [a, b]], S_inv, innov[j, t][:, [a, b]])
            )
            r_bar = r_norm.max(axis=1)
            K_prev = gain_norm[j, t - 1]
            lead = n_dCA + K_prev * n_dCB
            gamma_e = 2 * n_CAb + lead  # Γ_e = 2‖C_bA_b‖ + ‖ΔCA‖ + K̄‖ΔCB‖
            x_prev = np.linalg.norm(x[j, t - 1], axis=1)
            bound_state = r_bar * kappa * (lead * x_prev + gamma_e * e_used[j, t - 1])
            t2 = np.maximum(t - 2, 0)
            theta2 = modes[j, t2]
            x_prev_bound = (
                contraction[j, t2] * np.linalg.norm(x[j, t2], axis=1)
                + B_norm[theta2] * gain_norm[j, t2] * e_used[j, t2]
                + np.linalg.norm(w[j, t2], axis=1)
            )
            bound_margin = r_bar * kappa * (lead * x_prev_bound + gamma_e * e_used[j, t - 1])
            bound_margin[t < 2] = np.nan
            ell = loglik[j, t, a] - loglik[j, t, b]
            z = log_b[j, t, a] - log_b[j, t, b]
            z_before = log_b[j, t - 1, a] - log_b[j, t - 1, b]
            floor_step = z - z_before - beta_t[j, t] * ell
            rows.append(
                pd.DataFrame(
                    {
                        "traj": j,
                        "switch": s,
                        "k_s": k_s,
                        "mode_from": a,
                        "mode_to": b,
                        "step": t - k_s,
                        "t": t,
                        "beta": beta_t[j, t],
                        "ell": ell,
                        "floor_step": floor_step,
                        "z": z,
                        "z_in": z_before[0],
                        "bound_state": bound_state,
                        "bound_margin": bound_margin,
                        "e_bar": e_used[j, t - 1],
                        "e_real": err_real[j, t - 1],
                        "delay": result.delays[j, s],
                    }
                )
            )
    if not rows:
        return pd.DataFrame()
    steps = pd.concat(rows, ignore_index=True)
    tol = 1 + 1e-9
    steps["a2_ok"] = steps["e_real"] <= steps["e_bar"] * tol
    steps["holds_state"] = np.abs(steps["ell"]) <= steps["bound_state"] * tol + 1e-12
    steps["holds_margin"] = pd.array(
        np.where(
            steps["bound_margin"].isna(), None, np.abs(steps["ell"]) <= steps["bound_margin"] * tol + 1e-12
        ),
        dtype="boolean",
    )
    return steps


def dwell_table(steps: pd.DataFrame, *, threshold: float, labels: pd.DataFrame | None = None) -> pd.DataFrame:
    """One row per (trajectory, switch): inherited log-odds, evidence, floor, bounds and delays.

    Columns: traj, switch, k_s, mode_from, mode_to, dwell, z_in, needed (z_in + log(thr/(1−thr))),
    delay (the engine's, NaN if undetected), evidence_to_detection (−Σβℓ up to the detection
    step, or over the dwell if undetected), floor_to_detection (−Σf likewise), abs_evidence (Σβ|ℓ|
    over the dwell), bound_state, bound_margin (Σβ·bound over the dwell; NaN if the margin bound
    is undefined on a step), delay_bound_state, delay_bound_margin (the bound-implied minimum
    delay, NaN if the bound never reaches ``needed`` in the dwell), margin_defined (share of the
    dwell's steps with a positive margin), max_ratio_state, holds_state, a2_coverage.
    """
    if steps.empty:
        return pd.DataFrame()
    odds = np.log(threshold / (1 - threshold))
    out = []
    for (traj, switch), g in steps.groupby(["traj", "switch"], sort=True):
        delay = g["delay"].iloc[0]
        upto = g if np.isnan(delay) else g[g["step"] <= delay]
        needed = g["z_in"].iloc[0] + odds
        floor_cum = np.cumsum(-g["floor_step"].to_numpy())

        bm = g["bound_margin"].to_numpy()
        out.append(
            {
                "traj": traj,
                "switch": switch,
                "k_s": g["k_s"].iloc[0],
                "mode_from": g["mode_from"].iloc[0],
                "mode_to": g["mode_to"].iloc[0],
                "dwell": len(g),
                "z_in": g["z_in"].iloc[0],
                "needed": needed,
                "delay": delay,
                "evidence_to_detection": float(-(upto["beta"] * upto["ell"]).sum()),
                "floor_to_detection": float(-upto["floor_step"].sum()),
                "abs_evidence": float((g["beta"] * g["ell"].abs()).sum()),
                "bound_state": float((g["beta"] * g["bound_state"]).sum()),
                "bound_margin": float((g["beta"] * g["bound_margin"]).sum()),
                "delay_bound_state": _min_delay(
                    g["beta"].to_numpy() * g["bound_state"].to_numpy(), floor_cum, needed
                ),
                "delay_bound_margin": _min_delay(g["beta"].to_numpy() * bm, floor_cum, needed),
                "margin_defined": float(np.mean(~np.isnan(bm))),
                "max_ratio_state": float((g["ell"].abs() / g["bound_state"]).max()),
                "holds_state": bool(g["holds_state"].all()),
                "a2_coverage": float(g["a2_ok"].mean()),
            }
        )
    table = pd.DataFrame(out)
    if labels is not None:
        extra = labels.reset_index(drop=True).iloc[table["traj"].to_numpy()].reset_index(drop=True)
        table = pd.concat([extra, table], axis=1)
    return table


def _min_delay(bound: np.ndarray, floor_cum: np.ndarray, needed: float) -> float:
    """First d with Σ_{t≤d} bound_t + floor_cum_d ≥ needed (steps after a NaN bound never count)."""
    reach = np.cumsum(np.nan_to_num(bound, nan=0.0)) + floor_cum >= needed
    if np.any(np.isnan(bound)):
        reach[int(np.argmax(np.isnan(bound))) :] = False
    return float(np.argmax(reach)) if reach.any() else np.nan


def dwell_summary(table: pd.DataFrame, by: list[str]) -> pd.DataFrame:
    """Medians over trajectories and switches per group (e.g. ``["r_s"]``)."""
    cols = [
        "z_in",
        "needed",
        "delay",
        "evidence_to_detection",
        "floor_to_detection",
        "abs_evidence",
        "bound_state",
        "bound_margin",
        "delay_bound_state",
        "delay_bound_margin",
        "margin_defined",
        "max_ratio_state",
        "a2_coverage",
    ]
    grouped = table.groupby(by, sort=True)
    summary = grouped[cols].median()
    summary["n_switches"] = grouped.size()
    summary["failed"] = grouped["delay"].apply(lambda d: int(d.isna().sum()))
    summary["holds_state_all"] = grouped["holds_state"].all()
    if "a2_trajectory_held" in table:
        rated = table[table["a2_trajectory_held"].notna()].drop_duplicates([*by, "traj"])
        held = rated.groupby(by, sort=True)
        summary["a2_trajectories"] = held.size()
        summary["a2_trajectories_held"] = held["a2_trajectory_held"].sum()
    return summary.reset_index()


def dwell_e_bar(
    model: SwitchedLinearModel,
    r_s: float,
    pairs: list[tuple[int, int]],
    *,
    steps: int,
    confidence: float,
    configurations: str = "all",
) -> float:
    """A confidence radius ē for (A2) on the dwell intervals of switches ``pairs`` (a → b).

    The stationary error covariances of every observer (:func:`observer_error_covariances`) with
    the new mode b active, at the two beliefs the interval moves between: all mass on a (before
    detection) and all on b (after); the largest radius of :func:`a2_radius` over them, with the
    union bound over the M observers and ``steps`` steps.

    ``configurations="all"`` needs both: if a loop has no stationary covariance (it diverges,
    e.g. the pre-detection loop 1 → 0 of the paper plant) there is no such ē and NaN is
    returned. ``"post-detection"`` uses the belief on b only — a radius that does not cover the
    steps before detection, to be labelled as such.
    """
    from .resilience import a2_radius, observer_error_covariances

    if configurations not in ("all", "post-detection"):
        raise DcgameError(f"configurations: expected 'all' or 'post-detection', got {configurations!r}")
    radii = []
    eye = np.eye(model.n_modes)
    for a, b in sorted(set(pairs)):
        beliefs = eye[[a, b]] if configurations == "all" else eye[[b]]
        cov = observer_error_covariances(model, beliefs, np.full(len(beliefs), r_s), b)
        radii.append(a2_radius(cov, steps=steps, confidence=confidence)[0])
    values = np.concatenate(radii) if radii else np.array([np.nan])
    return float(np.max(values)) if np.all(np.isfinite(values)) else np.nan


def dwell_study(
    model: SwitchedLinearModel,
    batch: TrajectoryBatch,
    labels: pd.DataFrame,
    *,
    detector: DetectorConfig,
    confidence: float | None = None,
    result: SimulationResult | None = None,
    configurations: str = "all",
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Simulate ``batch`` with traces (unless ``result`` is given) and tabulate every dwell interval.

    With ``confidence`` the bounds use the (A2) radius of :func:`dwell_e_bar` (``configurations``)
    for each trajectory's R (the union bound over its whole horizon); otherwise the realised
    errors. The per-switch table then carries the realised coverage of that radius over the
    whole trajectory: ``a2_trajectory_held`` (max_t max_i‖x_t − x̂^(i)_t‖ ≤ ē on every step of
    the horizon, the event the confidence is about) and ``a2_trajectory_exceeded`` (how many
    steps exceed it). Trajectories without a radius are left out.
    Returns (per-switch table with ``labels`` joined, per-step table).
    """
    from ..engine import simulate

    if result is None:
        result = simulate(model, batch, detector=detector, traces=True)
    if confidence is None:
        steps = dwell_steps(model, batch, result, detector=detector)
    else:
        parts = []
        for j in range(batch.size):
            n_sw = int(result.n_switches[j])
            pairs = [(int(result.switch_from[j, s]), int(result.switch_to[j, s])) for s in range(n_sw)]
            r_s = float(batch.R[j, 0, 0])
            e_bar = dwell_e_bar(
                model, r_s, pairs, steps=batch.horizon, confidence=confidence, configurations=configurations
            )
            if not np.isfinite(e_bar):
                continue
            sub = _select(batch, result, j)
            part = dwell_steps(model, sub[0], sub[1], detector=detector, e_bar=e_bar)
            if not part.empty:
                part["traj"] = j
                part["a2_configurations"] = configurations
                parts.append(part)
        steps = pd.concat(parts, ignore_index=True) if parts else pd.DataFrame()
    table = dwell_table(steps, threshold=detector.threshold, labels=labels)
    if confidence is not None and not table.empty:
        est, _ = reconstruct_bank(model, batch, result.traces)
        err = np.linalg.norm(result.traces["state"][:, :, None, :] - est, axis=-1).max(axis=-1)  # (N, T)
        e_of = steps.groupby("traj")["e_bar"].first()
        exceeded = {j: int(np.sum(err[j] > e * (1 + 1e-9))) for j, e in e_of.items()}
        table["a2_trajectory_exceeded"] = table["traj"].map(exceeded)
        table["a2_trajectory_held"] = table["a2_trajectory_exceeded"] == 0
        table["a2_configurations"] = configurations
    return table, steps


def _select(
    batch: TrajectoryBatch, result: SimulationResult, j: int
) -> tuple[TrajectoryBatch, SimulationResult]:
    """Trajectory j of a batch and its result, as a batch of one."""
    import dataclasses

    one = slice(j, j + 1)
    sub_batch = dataclasses.replace(
        batch,
        schedule_index=batch.schedule_index[one],
        noise_index=batch.noise_index[one],
        R=batch.R[one],
        beta=batch.beta[one],
    )
    fields = {
        f.name: getattr(result, f.name)[one]
        for f in dataclasses.fields(result)
        if f.name not in ("traces", "dare_stats", "extra")
    }
    traces = {k: v[one] for k, v in result.traces.items()} if result.traces is not None else None
    # Per-trajectory component outputs (leading axis N) are sliced; anything else is kept as it is.
    n = len(result.J_total)
    extra = {
        k: v[one] if isinstance(v, np.ndarray) and v.ndim and v.shape[0] == n else v
        for k, v in (getattr(result, "extra", None) or {}).items()
    }
    return sub_batch, SimulationResult(**fields, traces=traces, extra=extra)
