"""`ClarabelBackend`: a `QP` through Clarabel's interior-point solver, reusing its setup across a fixed pattern.

Clarabel takes no warm start; what it can reuse is the setup (the KKT
pattern and its symbolic factorisation): ``solver.update(P=..., q=...,
A=..., b=...)`` overwrites the values of a solver built for the same
sparsity pattern. Clarabel then scales the new values by the equilibration
computed at the first setup instead of recomputing it, so with
``equilibrate_enable=True`` an updated solve differs from a fresh one (at
the solver's tolerance, ~1e-8 in ``x``). The backend therefore updates only
when equilibration is off, where the two agree to the last bit; otherwise it
sets up afresh.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Any, ClassVar

import clarabel
import numpy as np

from jbc.solvers.qp import QP, QPSolution
from jbc.status import Status

__all__ = ["ClarabelBackend"]

#: Clarabel's ``SolverStatus`` names and what they mean here
_STATUS = {
    "Solved": Status.OK,
    "AlmostSolved": Status.ALMOST_SOLVED,
    "PrimalInfeasible": Status.PRIMAL_INFEASIBLE,
    "AlmostPrimalInfeasible": Status.PRIMAL_INFEASIBLE,
    "DualInfeasible": Status.DUAL_INFEASIBLE,
    "AlmostDualInfeasible": Status.DUAL_INFEASIBLE,
    "MaxIterations": Status.MAX_ITERATIONS,
    "MaxTime": Status.MAX_TIME,
    "NumericalError": Status.NUMERICAL_ERROR,
    "InsufficientProgress": Status.NUMERICAL_ERROR,
}
_DIRECT_SOLVE_METHODS = ("qdldl", "faer", "auto")
_CONES = {"zero": clarabel.ZeroConeT, "nonneg": clarabel.NonnegativeConeT}


@dataclasses.dataclass
class _Cache:
    """The last Clarabel solver and its pattern (host-side state of one backend; not thread-safe)."""

    solver: Any = None
    key: tuple | None = None
    n_setups: int = 0
    n_updates: int = 0


@dataclasses.dataclass(frozen=True)
class ClarabelBackend:
    """Clarabel with the settings below (Clarabel's defaults, but quiet and QDLDL).

    Attributes:
        verbose: print Clarabel's iteration log.
        max_iter: interior-point iteration budget.
        time_limit: seconds (``inf``: none).
        tol_gap_abs, tol_gap_rel, tol_feas: Clarabel's convergence tolerances.
        direct_solve_method: ``"qdldl"``, ``"faer"`` or ``"auto"``.
        presolve_enable, equilibrate_enable, iterative_refinement_enable: Clarabel's switches.

    The backend keeps the last solver: a QP with the same `QP.pattern_key`
    is solved through ``solver.update`` when Clarabel allows it and
    ``equilibrate_enable`` is False (module docstring); `n_setups` and
    `n_updates` count both routes. ``solve_time_s`` is Clarabel's own solve
    time (setup excluded).
    """

    name: ClassVar[str] = "clarabel"

    verbose: bool = False
    max_iter: int = 200
    time_limit: float = math.inf
    tol_gap_abs: float = 1e-8
    tol_gap_rel: float = 1e-8
    tol_feas: float = 1e-8
    direct_solve_method: str = "qdldl"
    presolve_enable: bool = True
    equilibrate_enable: bool = True
    iterative_refinement_enable: bool = True
    _cache: _Cache = dataclasses.field(default_factory=_Cache, init=False, repr=False, compare=False)

    def __post_init__(self):
        for f in ("verbose", "presolve_enable", "equilibrate_enable", "iterative_refinement_enable"):
            if not isinstance(getattr(self, f), bool):
                raise ValueError(f"ClarabelBackend.{f}: expected a bool, got {getattr(self, f)!r}")
        if isinstance(self.max_iter, bool) or not isinstance(self.max_iter, (int, np.integer)) or self.max_iter < 1:
            raise ValueError(f"ClarabelBackend.max_iter: expected an int >= 1, got {self.max_iter!r}")
        if not isinstance(self.time_limit, (int, float)) or not self.time_limit > 0:
            raise ValueError(f"ClarabelBackend.time_limit: expected seconds > 0 (inf: none), got {self.time_limit!r}")
        for f in ("tol_gap_abs", "tol_gap_rel", "tol_feas"):
            v = getattr(self, f)
            if not isinstance(v, (int, float)) or not (0 < v < 1):
                raise ValueError(f"ClarabelBackend.{f}: expected a tolerance in (0, 1), got {v!r}")
        if self.direct_solve_method not in _DIRECT_SOLVE_METHODS:
            raise ValueError(f"ClarabelBackend.direct_solve_method: expected one of {_DIRECT_SOLVE_METHODS}, "
                             f"got {self.direct_solve_method!r}")

    @property
    def n_setups(self) -> int:
        """How many Clarabel solvers this backend has built."""
        return self._cache.n_setups

    @property
    def n_updates(self) -> int:
        """How many QPs this backend has solved by updating the last solver's values."""
        return self._cache.n_updates

    def settings(self) -> clarabel.DefaultSettings:
        """A fresh ``clarabel.DefaultSettings`` holding these settings."""
        s = clarabel.DefaultSettings()
        for f in dataclasses.fields(self):
            if f.init:
                setattr(s, f.name, getattr(self, f.name))
        return s

    def solve(self, qp: QP) -> QPSolution:
        """Solve ``qp``; every outcome, an exception inside Clarabel included, comes back as a `QPSolution`."""
        if not isinstance(qp, QP):
            raise TypeError(f"ClarabelBackend.solve: expected a QP, got {type(qp).__name__}")
        cache, t0 = self._cache, time.perf_counter()
        try:
            if self._can_update(qp):
                cache.solver.update(P=qp.P.data, q=qp.q, A=qp.A.data, b=qp.b)
                cache.n_updates += 1
            else:
                cache.solver, cache.key = None, None
                cones = [_CONES[c.kind](c.dim) for c in qp.cones]
                cache.solver = clarabel.DefaultSolver(qp.P, qp.q, qp.A, qp.b, cones, self.settings())
                cache.key = qp.pattern_key
                cache.n_setups += 1
            sol = cache.solver.solve()
        except Exception as e:  # a solver outcome, not a programming error of the caller: returned
            cache.solver, cache.key = None, None
            return QPSolution.failure(qp, Status.SOLVER_ERROR, f"Clarabel raised {type(e).__name__}: {e}",
                                      solve_time_s=time.perf_counter() - t0)
        name = str(sol.status)
        status = _STATUS.get(name, Status.SOLVER_ERROR)
        x, z, s = (np.array(v, dtype=np.float64) for v in (sol.x, sol.z, sol.s))
        return QPSolution(x=x, z=z, s=s, status=status, iterations=int(sol.iterations),
                          objective=qp.objective(x) if status.ok else float("nan"),
                          solve_time_s=float(sol.solve_time), message=f"Clarabel: {name}; {status.message}")

    def _can_update(self, qp: QP) -> bool:
        c = self._cache
        return (c.solver is not None and not self.equilibrate_enable and c.key == qp.pattern_key
                and c.solver.is_data_update_allowed())
