"""The paper's theory made checkable: Lemma 1, Theorem 1, Proposition 1, best responses, co-design.

Modules (import them directly; this package imports nothing heavy on its own):

- :mod:`dcgame.theory.resilience`: Lemma 1 and Theorem 1 terms, certified margins, (A2) radii.
- :mod:`dcgame.theory.applicability`: the belief region where Theorem 1's hypotheses hold.
- :mod:`dcgame.theory.loop`: the output-feedback loop (plant, observer bank, belief LQR), its
  evidence moments and the output-feedback map (shared with the detectability pre-check).
- :mod:`dcgame.theory.rollout`: local trajectories that check Theorem 1 step by step.
- :mod:`dcgame.theory.dwell`: the evidence bound summed over a dwell interval of engine trajectories.
- :mod:`dcgame.theory.bestresponse`: Proposition 1 on traces, detector and controller best responses.
- :mod:`dcgame.theory.codesign`: the (β, r_s) co-design study and the price of modularity.
"""
