"""Cost accounting from traces, against plain per-step loops; divergence is flagged, not averaged."""

from __future__ import annotations

import numpy as np

from dcgame.remedies.costs import control_energy, lq_cost, probe_energy, state_cost, trace_costs


def random_traces(rng, N=4, T=9, n=3, m=2, M=2):
    return {
        "state": rng.standard_normal((N, T, n)),
        "input": rng.standard_normal((N, T, m)),
        "mode": rng.integers(0, M, (N, T)),
    }


def test_costs_match_plain_loops():
    rng = np.random.default_rng(0)
    tr = random_traces(rng)
    Q = np.stack([np.diag([1.0, 2.0, 3.0]), 2 * np.eye(3)])
    R = np.array([0.25, 1.0, 4.0, 16.0])[:, None, None] * np.array([[1.0, 0.2], [0.2, 2.0]])
    probe = rng.standard_normal(tr["input"].shape)
    for n in range(4):
        x, u, th = tr["state"][n], tr["input"][n], tr["mode"][n]
        sc = sum(float(xk @ xk) for xk in x)
        ce = sum(float(uk @ uk) for uk in u)
        lq = sum(float(x[k] @ Q[th[k]] @ x[k] + u[k] @ R[n] @ u[k]) for k in range(len(x)))
        assert np.isclose(state_cost(tr["state"])[n], sc, rtol=1e-13)
        assert np.isclose(control_energy(tr["input"])[n], ce, rtol=1e-13)
        assert np.isclose(probe_energy(probe)[n], sum(float(d @ d) for d in probe[n]), rtol=1e-13)
        assert np.isclose(lq_cost(tr["state"], tr["input"], tr["mode"], Q, R)[n], lq, rtol=1e-13)
    # A shared R gives the same as the same R per trajectory.
    assert np.allclose(
        lq_cost(tr["state"], tr["input"], tr["mode"], Q, R[1]),
        lq_cost(tr["state"], tr["input"], tr["mode"], Q, np.broadcast_to(R[1], (4, 2, 2))),
        rtol=1e-15,
    )


def test_divergence_is_flagged_not_averaged():
    rng = np.random.default_rng(1)
    tr = random_traces(rng)
    tr["state"][2, 5:] = np.nan  # frozen after divergence: garbage
    Q = np.stack([np.eye(3)] * 2)
    costs = trace_costs(tr, Q, np.eye(2))
    assert costs.diverged.tolist() == [False, False, True, False]
    for field in ("state_cost", "control_energy", "probe_energy", "lq_cost"):
        values = getattr(costs, field)
        assert np.isnan(values[2]) and np.all(np.isfinite(values[[0, 1, 3]]))
    assert np.array_equal(costs.probe_energy[[0, 1, 3]], [0.0, 0.0, 0.0])
    # diverged_at from the engine flags a trajectory even where its traces are finite.
    flagged = trace_costs(tr, Q, np.eye(2), diverged_at=np.array([-1, 3, -1, -1]))
    assert flagged.diverged.tolist() == [False, True, True, False]
    assert np.isfinite(flagged.state_cost[0]) and np.isnan(flagged.state_cost[1])
    assert flagged.state_cost[0] == costs.state_cost[0]
