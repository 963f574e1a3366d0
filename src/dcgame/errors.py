"""The package's exception types: bad input, and a numerical breakdown in the middle of a run."""

from __future__ import annotations

from collections.abc import Sequence

__all__ = ["DcgameError", "NumericalBreakdown"]


class DcgameError(ValueError):
    """Bad input to dcgame: the message names the field and what is wrong.

    The CLI turns it into one line on stderr and exit status 2.
    """


class NumericalBreakdown(DcgameError):
    """A numerical failure in the middle of a simulation (e.g. a DARE without a stabilising
    solution at the belief one trajectory reached), located as precisely as the caller knows.

    The engine raises it with the trajectory's index in the batch, the step and the belief;
    the runner adds where that trajectory sits in the study (:meth:`locate`: part, scenario,
    r_s, seed). ``str()`` is one line, starting with the study field held responsible.

    Parameters
    ----------
    field : str
        The study field held responsible, e.g. ``plant.modes[0..2].B`` or ``controller.r_s``.
    problem : str
        What failed, e.g. ``the DARE has no stabilising solution``.
    trajectory : int
        Index of the (first) failing trajectory in its engine batch.
    step : int
        The step k of the failure.
    belief : sequence of float
        π_k of that trajectory at the failure.
    reason : str
        Why, in words (e.g. which eigenvalue B̄ cannot move); may be empty.
    affected : int
        Trajectories of the batch that failed.
    where : sequence of str
        Where the trajectory sits in the study, outermost first (filled by :meth:`locate`).
    """

    def __init__(
        self,
        field: str,
        problem: str,
        trajectory: int,
        step: int,
        belief: Sequence[float],
        reason: str = "",
        affected: int = 1,
        where: Sequence[str] = (),
    ) -> None:
        self.field = field
        self.problem = problem
        self.trajectory = int(trajectory)
        self.step = int(step)
        self.belief = tuple(float(b) for b in belief)
        self.reason = reason
        self.affected = int(affected)
        self.where = tuple(where)
        super().__init__(self.message())

    def __reduce__(self):  # picklable across worker processes and Dask
        return (type(self), (self.field, self.problem, self.trajectory, self.step, self.belief,
                             self.reason, self.affected, self.where))  # fmt: skip

    def message(self) -> str:
        """The one-line message (also ``str(self)``)."""
        belief = "(" + ", ".join(f"{b:.6g}" for b in self.belief) + ")"
        located = ", ".join(self.where) if self.where else f"trajectory {self.trajectory} of the batch"
        reason = f": {self.reason}" if self.reason else ""
        others = f" ({self.affected} trajectories affected)" if self.affected > 1 else ""
        return f"{self.field}: {self.problem} at step {self.step}, belief {belief}{reason}; {located}{others}"

    def __str__(self) -> str:
        return self.message()

    def locate(self, *where: str, field: str | None = None) -> NumericalBreakdown:
        """The same breakdown with ``where`` put in front of what is known (and ``field``
        replaced if given, e.g. by a more precise field path)."""
        return NumericalBreakdown(field or self.field, self.problem, self.trajectory, self.step, self.belief,
                                  self.reason, self.affected, (*where, *self.where))  # fmt: skip
