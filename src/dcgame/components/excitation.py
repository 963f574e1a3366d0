"""Input excitation components: what is added to the control input u_k before it is applied.

:class:`NoExcitation` is the identity (the paper's protocol). Dither, belief-triggered probing and
the active input design (:mod:`dcgame.remedies`) are further components of this kind:
``reference_step`` returns the excited input and the probe δ_k it added, the compiled hook adds δ_k
to ``u`` (m, L) in place and writes it to ``delta`` (m, L).
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar

import numpy as np

from .kinds import Excitation

__all__ = ["NoExcitation"]


def no_excitation_workspace(const):
    """No scratch."""
    return (np.empty(1),)


def no_excitation_step(k, belief, loglik, x_hat, xi, u, delta, const, fs, is_, ws):
    """The identity: u_k unchanged, δ_k left at the driver's zero."""
    return


@dataclasses.dataclass(frozen=True, eq=False)
class NoExcitation(Excitation):
    """No excitation: u_k is applied as the control law computed it."""

    name: ClassVar[str] = "none"
    compiled_step = no_excitation_step
    compiled_workspace = no_excitation_workspace

    def reference_step(self, k, setup, state, belief, loglik, x_hat, xi, u):
        return u, np.zeros_like(u), state
