"""Input excitation components: what is added to the control input u_k before it is applied.

:class:`NoExcitation` is the identity (the paper's protocol). Dither and probing inputs (issue
"remedies") are further components of this kind: ``reference_step`` returns the excited input,
the compiled hook adds to ``u`` (m, L) in place.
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


def no_excitation_step(k, u, const, fs, is_, ws):
    """The identity: u_k unchanged."""
    return


@dataclasses.dataclass(frozen=True, eq=False)
class NoExcitation(Excitation):
    """No excitation: u_k is applied as the control law computed it."""

    name: ClassVar[str] = "none"
    compiled_step = no_excitation_step
    compiled_workspace = no_excitation_workspace

    def reference_step(self, k, setup, state, u):
        return u, state
