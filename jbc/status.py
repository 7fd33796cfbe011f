"""Outcomes of a solver or controller step: one `Status` enumeration, recorded as data.

Solvers (`jbc.solvers`) and controllers (`jbc.control`) report what
happened as a `Status` value with a message, returned (never raised inside
a closed loop) and recorded per step as an int code. The codes are stable:
files written with them read back with the same meaning.
"""

from __future__ import annotations

import enum

import numpy as np

__all__ = ["USABLE", "Status"]


class Status(enum.IntEnum):
    """Outcome of one controller or solver step; each member carries its message.

    ``Status(code).message`` explains a recorded code (the codes are data:
    arrays inside ``jit``, ints in trajectories). ``OK``, ``FALLBACK`` and
    ``ERROR`` are what a controller step records; the others are a
    solver's outcomes (`jbc.solvers`).
    """

    def __new__(cls, value: int, message: str):
        obj = int.__new__(cls, value)
        obj._value_ = value
        obj.message = message
        return obj

    OK = 0, "solved: the solver met its convergence test, and the controller applied its own action"
    FALLBACK = 1, "the controller's solver failed or did not converge; it applied a safe action"
    ERROR = 2, "the controller raised or returned an unusable action; the runner applied the safe action"
    MAX_ITERATIONS = 3, "the iteration budget ran out before the convergence test passed; the last iterate is returned"
    ALMOST_SOLVED = 4, "solved to the solver's reduced tolerances only"
    PRIMAL_INFEASIBLE = 5, "the problem is infeasible (the solver found a certificate)"
    DUAL_INFEASIBLE = 6, "the problem is unbounded below (dual infeasible: the solver found a certificate)"
    MAX_TIME = 7, "the time limit ran out before the solver converged"
    NUMERICAL_ERROR = 8, "the solver stopped on a numerical error or made insufficient progress"
    SOLVER_ERROR = 9, "the solver raised or was given data it cannot use; no solution"

    @property
    def ok(self) -> bool:
        """Whether a solution is usable as it stands (`OK`, `ALMOST_SOLVED`, `MAX_ITERATIONS`)."""
        return self in USABLE

    @classmethod
    def describe(cls, codes) -> dict[str, int]:
        """How often each status occurs in ``codes`` (an array of recorded codes): ``{name: count}``."""
        c = np.asarray(codes).astype(int).ravel()
        return {s.name: int(np.sum(c == s)) for s in cls}


#: The outcomes whose solution is usable as it stands (`Status.ok`), for tests on recorded codes.
USABLE = (Status.OK, Status.ALMOST_SOLVED, Status.MAX_ITERATIONS)
