"""Where Theorem 1 applies on the paper plant, and the ē > 0 counterexample to the printed bound.

Oracles written here: the DARE by scipy.linalg.solve_discrete_are on the belief-averaged model,
Lemma 1's m_i and the true Lyapunov margin with plain numpy, and a one-step closed-loop
trajectory with estimate feedback written out by hand.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from dcgame.errors import DcgameError
from dcgame.model import paper_model
from dcgame.theory.applicability import applicability_region, applicability_verdict, positive_intervals
from dcgame.theory.resilience import belief_grid, evidence_bound, theorem1_terms


def _margins(model, pi0: float, r_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(Lemma 1's m_i, true margin) for both modes at belief (π_0, 1 − π_0), independently."""
    w = np.array([pi0, 1 - pi0])
    A_bar = np.einsum("i,ijk->jk", w, model.A)
    B_bar = np.einsum("i,ijk->jk", w, model.B)
    Q = np.einsum("i,ijk->jk", w, model.Q)
    R = np.array([[r_s]])
    P = scipy.linalg.solve_discrete_are(A_bar, B_bar, Q, R)
    K = np.linalg.solve(R + B_bar.T @ P @ B_bar, B_bar.T @ P @ A_bar)
    norm = lambda X: np.linalg.norm(X, 2)  # noqa: E731
    alpha = np.linalg.eigvalsh(Q + K.T @ R @ K)[0]
    Acl_bar = A_bar - B_bar @ K
    lemma, true = np.empty(2), np.empty(2)
    for i, eta in ((0, 1 - pi0), (1, pi0)):
        eps = eta * norm(model.A[1] - model.A[0]) + eta * norm(K) * norm(model.B[1] - model.B[0])
        lemma[i] = alpha - 2 * norm(P) * norm(Acl_bar) * eps - norm(P) * eps**2
        Acl = model.A[i] - model.B[i] @ K
        true[i] = -np.linalg.eigvalsh(Acl.T @ P @ Acl - P)[-1]
    return lemma, true


@pytest.fixture(scope="module")
def paper():
    return paper_model()


def test_positive_intervals_refine_boundaries_beyond_the_grid():
    f = lambda p: (p - 0.123456789) * (0.7 - p)  # noqa: E731  positive on (0.1234…, 0.7)
    ((lo, hi),) = positive_intervals(f, np.linspace(0, 1, 11))
    assert lo == pytest.approx(0.123456789, abs=1e-8) and hi == pytest.approx(0.7, abs=1e-8)
    # Positive only at the left end, narrower than the grid spacing: found with its width.
    ((lo, hi),) = positive_intervals(lambda p: 1e-4 - p, np.linspace(0, 1, 5))
    assert lo == 0.0 and hi == pytest.approx(1e-4, abs=1e-10)
    assert positive_intervals(lambda p: -1 - p, np.linspace(0, 1, 5)) == []
    from dcgame.theory.applicability import format_intervals

    assert format_intervals([(0.99951, 1.0)]) == "[0.9995, 1]"  # a sliver never reads "[1, 1]"
    assert format_intervals([(0.0, 2.3e-4), (0.5, 1.0)]) == "[0, 0.00023] ∪ [0.5, 1]"
    assert format_intervals([]) == "empty"
    two = positive_intervals(lambda p: np.cos(4 * np.pi * p), np.linspace(0, 1, 41))
    np.testing.assert_allclose(np.ravel(two), [0, 0.125, 0.375, 0.625, 0.875, 1], atol=1e-8)


@pytest.mark.parametrize(
    ("r_s", "m0_low", "m1_high"),
    [(0.25, 0.9328302, 2.319042e-4), (1.0, 0.9254858, 3.286927e-4), (16.0, 0.9016629, 3.41989e-4)],
)
def test_lemma1_margins_never_hold_together_on_the_paper_plant(paper, r_s, m0_low, m1_high):
    t = applicability_region(paper, [r_s], margin="lemma1").iloc[0]
    assert t["applies"] == "empty" and t["width"] == 0 and np.isnan(t["pi0_low"])
    assert t["m0_low"] == pytest.approx(m0_low, rel=1e-6) and t["m0_high"] == 1.0
    assert t["m1_low"] == 0.0 and t["m1_high"] == pytest.approx(m1_high, rel=1e-5)
    # The boundaries are zeros of the independent Lemma 1 margin, with the right sign on each side.
    for i, edge, inside in ((0, t["m0_low"], +1), (1, t["m1_high"], -1)):
        at = _margins(paper, edge, r_s)[0][i]
        assert abs(at) < 1e-6  # α = 2 on this plant: the scale of the margin
        step = 1e-6 if i == 1 else 1e-5
        assert _margins(paper, edge + inside * step, r_s)[0][i] > 0
        assert _margins(paper, edge - inside * step, r_s)[0][i] < 0


@pytest.mark.parametrize(("r_s", "high"), [(0.25, 0.08631044), (1.0, 0.1121776), (16.0, 0.05645501)])
def test_true_margins_give_theorem1_only_near_the_blind_belief(paper, r_s, high):
    t = applicability_region(paper, [r_s], margin="true").iloc[0]
    assert t["pi0_low"] == 0.0 and t["pi0_high"] == pytest.approx(high, rel=1e-6)
    assert t["m0_region"] == "[0, 1]"  # the nominal mode keeps a true margin at every belief
    edge = t["pi0_high"]
    lemma, true = _margins(paper, edge, r_s)
    assert abs(true[1]) < 1e-7 and true[0] > 0
    assert _margins(paper, edge - 1e-5, r_s)[1][1] > 0 > _margins(paper, edge + 1e-5, r_s)[1][1]
    # And theorem1_terms agrees on either side of the boundary.
    terms = theorem1_terms(paper, belief_grid([high - 1e-5, high + 1e-5]), r_s, margin="true")
    assert terms.status.tolist() == ["ok", "m_1 <= 0 (true margin)"]


def test_verdicts_follow_the_numbers(paper):
    r_s = [0.25, 0.5, 1, 2, 4, 8, 16]
    lemma = applicability_verdict(applicability_region(paper, r_s, margin="lemma1"), "the paper plant")
    assert lemma == (
        "Theorem 1 does not apply anywhere on the paper plant with Lemma 1's margins "
        "(m_0 > 0 needs pi_0 >= 0.902–0.933; m_1 > 0 needs pi_0 <= 0.000232–0.000423; never both)"
    )
    true = applicability_verdict(applicability_region(paper, r_s, margin="true"), "the paper plant")
    assert true == (
        "Theorem 1 applies on the paper plant with the true Lyapunov margins only for "
        "pi_0 <= 0.0565–0.113 (over every r_s; m_0 > 0 for every pi_0; m_1 > 0 needs pi_0 <= 0.0565–0.113)"
    )
    with pytest.raises(DcgameError, match="margin: expected"):
        applicability_region(paper, [1.0], margin="exact")


# The counterexample of issue 34: π_0 = 0, r_s = 0.1, x_{k-1} = 0, true margins, errors in the unit
# ball (e^(0)_{k-1}, e^(1)_{k-1}, e^(0)_k, e^(1)_k; found by maximising |ℓ|/bound, rounded).
ERRORS = np.array(
    [
        [-0.9465, -0.0292, 0.3215],
        [0.5868, -0.6443, -0.4905],
        [-0.0957, 0.9954, -0.0],
        [-0.7615, 0.5162, 0.392],
    ]
)


def _one_step(model, K, pi, theta, errors):
    """|ℓ_{k+1}| and r̄_{k+1} on the trajectory x_{k-1} = 0 with estimate feedback, by hand."""
    A, B, C = model.A, model.B, model.C
    x_hat_prev = errors[:2]  # x̂^(i)_{k-1} = x_{k-1} + e^(i)_{k-1}, x_{k-1} = 0
    u_prev = -K @ (pi @ x_hat_prev)
    x_k = A[theta] @ np.zeros(3) + B[theta] @ u_prev  # not 0: the input used the estimates
    x_hat = x_k + errors[2:]
    u = -K @ (pi @ x_hat)
    y = C[theta] @ (A[theta] @ x_k + B[theta] @ u)
    r = [y - C[i] @ (A[i] @ x_hat[i] + B[i] @ u) for i in range(2)]
    S = model.likelihood_cov
    loglik = [-0.5 * (r[i] @ np.linalg.solve(S[i], r[i]) + np.linalg.slogdet(S[i])[1]) for i in range(2)]
    r_bar = max(np.sqrt(r[i] @ np.linalg.solve(S[0], r[i])) for i in range(2))
    return abs(loglik[0] - loglik[1]), r_bar, np.linalg.norm(x_k)


def test_printed_bound_fails_with_estimate_errors_and_the_chain_holds(paper):
    assert np.all(np.linalg.norm(ERRORS, axis=1) <= 1 + 1e-4)
    errors = ERRORS / np.maximum(np.linalg.norm(ERRORS, axis=1, keepdims=True), 1.0)
    terms = theorem1_terms(paper, belief_grid([0.0]), 0.1, margin="true")
    assert terms.status[0] == "ok"
    K, pi = terms.lemma1.K[0], terms.lemma1.belief[0]
    ell, r_bar, x_k = _one_step(paper, K, pi, 0, errors)
    assert ell == pytest.approx(538.16, abs=0.01)
    assert x_k > 1.0  # x_{k-1} = 0 yet x_k is not: what step P1 leaves out
    # The printed ω with ‖x_{k-1}‖ = 0 and ē = 1: r̄κ_ΣΓ_e, computed here from the norms.
    norm = lambda X: np.linalg.norm(X, 2)  # noqa: E731
    CA, CB = paper.C @ paper.A, paper.C @ paper.B
    K_bar = norm(K)
    lead = norm(CA[1] - CA[0]) + K_bar * norm(CB[1] - CB[0])
    gamma = 2 * norm(CA[1]) + lead
    kappa = 1 / np.sqrt(np.linalg.eigvalsh(paper.likelihood_cov[0])[0])
    printed = r_bar * kappa * gamma
    assert printed == pytest.approx(522.64, abs=0.01)
    assert ell > printed  # the printed bound fails on a consistent trajectory
    # evidence_bound refuses without the active mode, and with it returns the chain, which holds.
    with pytest.raises(DcgameError, match="true_mode"):
        evidence_bound(terms, np.array([r_bar]), np.array([0.0]), 1.0)
    bound = evidence_bound(terms, np.array([r_bar]), np.array([0.0]), 1.0, true_mode=0)[0]
    chain = r_bar * kappa * (lead * norm(paper.B[0]) * K_bar + gamma)
    assert bound == pytest.approx(chain, rel=1e-12)
    assert bound == pytest.approx(3088.03, abs=0.01)
    assert ell <= bound
    # With exact estimates (ē = 0) the printed form is unchanged.
    assert evidence_bound(terms, np.array([r_bar]), np.array([0.0]), 0.0)[0] == 0.0


def test_the_chain_holds_on_random_consistent_steps_where_the_printed_form_fails(paper):
    rng = np.random.default_rng(7)
    terms = theorem1_terms(paper, belief_grid([0.0]), 0.1, margin="true")
    K, pi = terms.lemma1.K[0], terms.lemma1.belief[0]
    failures = 0
    for _ in range(400):
        e = rng.standard_normal((4, 3))
        e /= np.linalg.norm(e, axis=1, keepdims=True)
        e *= rng.random((4, 1)) ** (1 / 3)
        e[1] = np.sign(rng.standard_normal()) * K[0] / np.linalg.norm(K)  # the worst e_{k-1}
        ell, r_bar, _ = _one_step(paper, K, pi, 0, e)
        bound = evidence_bound(terms, np.array([r_bar]), np.array([0.0]), 1.0, true_mode=0)[0]
        assert ell <= bound * (1 + 1e-12)
        printed = r_bar * terms.kappa_sigma * terms.Gamma_e[0]
        failures += ell > printed
    assert failures > 0  # the printed form does fail on some of these steps
