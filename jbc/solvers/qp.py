"""The QP every backend solves, its solution, and the backend protocol (host-side, numpy/scipy, float64).

Problem (Clarabel's form, cones of two kinds)::

    minimize    0.5 x' P x + q' x
    subject to  A x + s = b,   s in K = K_1 x ... x K_p

with ``K_i`` the zero cone (rows ``A_i x = b_i``) or the nonnegative
orthant (rows ``A_i x <= b_i``), in row order. Duals ``z [m]`` follow
Clarabel's sign convention: ``P x + q + A' z = 0``, ``z >= 0`` on nonneg
rows.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Protocol, runtime_checkable

import numpy as np
import scipy.sparse as sp

from jbc.status import Status

__all__ = ["CONE_KINDS", "Cone", "QP", "QPBackend", "QPSolution", "StageStructure"]

#: the cone kinds a `Cone` may name: ``"zero"`` (rows ``A x = b``), ``"nonneg"`` (rows ``A x <= b``)
CONE_KINDS = ("zero", "nonneg")


@dataclasses.dataclass(frozen=True)
class Cone:
    """``dim`` consecutive constraint rows of one kind: ``"zero"`` (``A x = b``) or ``"nonneg"`` (``A x <= b``)."""

    kind: str
    dim: int

    def __post_init__(self):
        if self.kind not in CONE_KINDS:
            raise ValueError(f"Cone.kind: expected one of {CONE_KINDS}, got {self.kind!r}")
        if isinstance(self.dim, bool) or not isinstance(self.dim, (int, np.integer)) or self.dim < 1:
            raise ValueError(f"Cone.dim: expected an int >= 1, got {self.dim!r}")
        object.__setattr__(self, "dim", int(self.dim))


def _vector(name: str, value) -> np.ndarray:
    try:
        v = np.array(value, dtype=np.float64)  # a copy: the QP owns its data
    except (TypeError, ValueError) as e:
        raise ValueError(f"QP.{name}: expected a float vector, got {type(value).__name__} ({e})") from None
    v.setflags(write=False)
    return v


def _check_csc(name: str, M) -> None:
    if not sp.issparse(M) or M.format != "csc":
        got = f"scipy.sparse {M.format}" if sp.issparse(M) else type(M).__name__
        raise ValueError(f"QP.{name}: expected a scipy.sparse CSC matrix (scipy.sparse.csc_array(...)), got {got}")
    if len(M.shape) != 2:
        raise ValueError(f"QP.{name}: expected a 2-d matrix, got shape {list(M.shape)}")
    if M.dtype != np.float64:
        raise ValueError(f"QP.{name}: expected real (float64) values, got dtype {M.dtype}")
    if not M.has_canonical_format:
        raise ValueError(f"QP.{name}: expected sorted row indices without duplicates (call .sum_duplicates())")
    if not np.isfinite(M.data).all():
        raise ValueError(f"QP.{name}: expected finite values, got {int(np.sum(~np.isfinite(M.data)))} non-finite")


@dataclasses.dataclass(frozen=True, eq=False)
class StageStructure:
    """How a QP's variables and rows fall into the stages of an optimal-control problem (`jbc.solvers.ocp_qp`).

    Variables: ``H`` consecutive blocks of ``m + n``, block ``k`` holding the stage variables ``w_k [m]``
    and then the next state ``x_{k+1} [n]`` (the initial state is data). Rows: first the ``H n``
    dynamics rows ``x_{k+1} - A_k x_k - B_k w_k = b_k`` of stage ``k`` at rows ``k n .. (k + 1) n``
    (``"zero"`` cone), then the ``H p`` inequality rows, row ``i`` of them in stage ``row_stage[i]`` at
    position ``row_local[i]`` of its ``p`` (``"nonneg"`` cone). Built once per layout
    (`jbc.solvers.banded_qp.BandedLayout`); a backend that exploits the stages reads it from `QP.stages`.
    """

    H: int
    n: int
    m: int
    p: int
    row_stage: np.ndarray
    row_local: np.ndarray

    def __post_init__(self):
        rows = self.H * self.p
        for name in ("row_stage", "row_local"):
            v = np.asarray(getattr(self, name))
            object.__setattr__(self, name, v)
            if v.shape != (rows,) or v.dtype.kind not in "iu":
                raise ValueError(f"StageStructure.{name}: expected {rows} ints (H p), got {v.dtype} {list(v.shape)}")
        if len(set(zip(self.row_stage.tolist(), self.row_local.tolist()))) != rows:
            raise ValueError("StageStructure: expected each (row_stage, row_local) pair once")


@dataclasses.dataclass(frozen=True, eq=False)
class QP:
    """``minimize 0.5 x'Px + q'x`` s.t. the rows of ``A x + s = b`` in ``cones`` (float64, host-side).

    Attributes:
        P: ``[n, n]`` scipy CSC, the upper triangle (diagonal included) of a PSD matrix (not checked: PSD).
        q: ``[n]``.
        A: ``[m, n]`` scipy CSC.
        b: ``[m]``, finite.
        cones: the row blocks in order; their ``dim`` sum to ``m``.
        stages: where the QP is an optimal-control problem, its `StageStructure` (``None``: not known).

    Explicit zeros in ``P`` and ``A`` are kept: they belong to the sparsity
    pattern (`pattern_key`), so a problem whose values change keeps its
    pattern when it stores its zeros. Treat the matrices as immutable.
    """

    P: sp.csc_array | sp.csc_matrix
    q: np.ndarray
    A: sp.csc_array | sp.csc_matrix
    b: np.ndarray
    cones: tuple[Cone, ...]
    stages: StageStructure | None = None

    def __post_init__(self):
        object.__setattr__(self, "q", _vector("q", self.q))
        object.__setattr__(self, "b", _vector("b", self.b))
        object.__setattr__(self, "cones", tuple(self.cones) if isinstance(self.cones, (list, tuple)) else self.cones)
        for name in ("P", "A"):
            M = getattr(self, name)
            if sp.issparse(M) and M.dtype != np.float64 and M.dtype.kind in "biuf":
                object.__setattr__(self, name, M.astype(np.float64))
        self.validate()

    @property
    def n(self) -> int:
        """Number of variables."""
        return int(self.P.shape[1])

    @property
    def m(self) -> int:
        """Number of constraint rows."""
        return int(self.A.shape[0])

    def validate(self) -> None:
        """Raise ``ValueError`` naming the field unless shapes, values, formats and cones are consistent."""
        P, A = self.P, self.A
        _check_csc("P", P)
        n = P.shape[0]
        if P.shape != (n, n):
            raise ValueError(f"QP.P: expected a square [n, n] matrix, got shape {list(P.shape)}")
        cols = np.repeat(np.arange(n), np.diff(P.indptr))
        if np.any(P.indices > cols):
            raise ValueError("QP.P: expected the upper triangle only (row <= column), got entries below the "
                             "diagonal (pass scipy.sparse.triu(P, format='csc'))")
        if self.q.shape != (n,):
            raise ValueError(f"QP.q: expected shape [{n}] (n from P), got {list(self.q.shape)}")
        if not np.isfinite(self.q).all():
            raise ValueError(f"QP.q: expected finite values, got {self.q}")
        _check_csc("A", A)
        m = A.shape[0]
        if A.shape[1] != n:
            raise ValueError(f"QP.A: expected shape [m, {n}] (n from P), got {list(A.shape)}")
        if self.b.shape != (m,):
            raise ValueError(f"QP.b: expected shape [{m}] (m from A), got {list(self.b.shape)}")
        if not np.isfinite(self.b).all():
            raise ValueError(f"QP.b: expected finite values, got {self.b}")
        if not isinstance(self.cones, tuple) or not all(isinstance(c, Cone) for c in self.cones):
            raise ValueError(f"QP.cones: expected a tuple of Cone, got {self.cones!r}")
        total = sum(c.dim for c in self.cones)
        if total != m:
            raise ValueError(f"QP.cones: expected dims summing to m = {m} (rows of A), got {total}")
        st = self.stages
        if st is not None:
            if not isinstance(st, StageStructure):
                raise ValueError(f"QP.stages: expected a StageStructure or None, got {type(st).__name__}")
            cones = (Cone("zero", st.H * st.n), Cone("nonneg", st.H * st.p))
            if n != st.H * (st.m + st.n) or self.cones != cones:
                raise ValueError(f"QP.stages: {st.H} stages of {st.m} + {st.n} variables and {st.n} + {st.p} rows "
                                 f"need n = {st.H * (st.m + st.n)} and cones {cones}, got n = {n}, {self.cones}")

    def objective(self, x) -> float:
        """``0.5 x'Px + q'x`` at ``x [n]`` (``P`` holds the upper triangle)."""
        x = np.asarray(x, dtype=np.float64)
        return float(x @ (self.P @ x) - 0.5 * np.sum(self.P.diagonal() * x * x) + self.q @ x)

    @functools.cached_property
    def pattern_key(self) -> tuple:
        """Hashable: equal for two QPs with the same shapes, cones and sparsity patterns of ``P`` and ``A``."""
        idx = lambda a: np.asarray(a, dtype=np.int64).tobytes()  # noqa: E731
        return (self.n, self.m, self.cones, idx(self.P.indptr), idx(self.P.indices),
                idx(self.A.indptr), idx(self.A.indices))

    def zero_rows(self) -> np.ndarray:
        """``[m]`` bool: True on ``"zero"`` rows (``A x = b``), False on ``"nonneg"`` rows (``A x <= b``)."""
        return np.concatenate([np.full(c.dim, c.kind == "zero") for c in self.cones] or [np.zeros(0, bool)])


@dataclasses.dataclass(frozen=True, eq=False)
class QPSolution:
    """What a backend returns, always (failures are data).

    Attributes:
        x: ``[n]`` primal solution (NaN when the backend produced none).
        z: ``[m]`` duals, ``P x + q + A' z = 0``, ``z >= 0`` on nonneg rows.
        s: ``[m]`` slacks, ``A x + s = b``, ``s = 0`` on zero rows, ``s >= 0`` on nonneg rows.
        status: the outcome; ``status.ok`` says whether ``x`` is usable.
        iterations: the backend's iteration count.
        objective: ``0.5 x'Px + q'x`` (NaN unless ``status.ok``).
        solve_time_s: seconds, as the backend reports it (see the backend).
        message: the backend's own status text, then ``status.message``.

    For infeasible statuses ``x, z, s`` are the backend's last iterates
    (Clarabel: the certificate), not a solution.
    """

    x: np.ndarray
    z: np.ndarray
    s: np.ndarray
    status: Status
    iterations: int
    objective: float
    solve_time_s: float
    message: str

    @classmethod
    def failure(cls, qp: QP, status: Status, text: str, *, iterations: int = 0,
                solve_time_s: float = float("nan")) -> QPSolution:
        """A solution of NaN arrays of ``qp``'s sizes with ``status`` and the message ``text; status.message``."""
        nan = lambda k: np.full(k, np.nan)  # noqa: E731
        return cls(x=nan(qp.n), z=nan(qp.m), s=nan(qp.m), status=status, iterations=iterations,
                   objective=float("nan"), solve_time_s=solve_time_s, message=f"{text}; {status.message}")


@runtime_checkable
class QPBackend(Protocol):
    """A QP solver: ``solve`` returns a `QPSolution` and never raises for a solver outcome.

    Infeasible, unbounded, iteration or time limits, numerical trouble and
    exceptions inside the solver all come back as a `Status` (an exception
    as ``Status.SOLVER_ERROR`` with its text in the message). Only misuse
    (an argument that is not a `QP`) raises.
    """

    name: str

    def solve(self, qp: QP) -> QPSolution:
        """Solve ``qp``."""
        ...
