"""`RiccatiBackend`: a `QP` with a `StageStructure` through the pure-JAX interior-point method of `jbc.solvers.ocp_qp`.

The same backend protocol as `jbc.solvers.clarabel_backend.ClarabelBackend`: the SQP's banded
QPs (`jbc.solvers.banded_qp`, which carry their stages) solve through either. The QP's sparse
matrices are scattered into the stage arrays of an `OcpQP` (index maps cached per sparsity
pattern), solved by one compiled program per problem size, and the solution is gathered back
into the QP's ``x``, ``z`` and ``s``. A QP without stages is refused as ``SOLVER_ERROR``.

The host-side conversion is here for the protocol's sake; the solver itself is jittable and
vmappable (`jbc.solvers.ocp_qp.solve_ocp_qp`).
"""

from __future__ import annotations

import dataclasses
import functools
import time
from typing import ClassVar

import jax
import numpy as np

from jbc.solvers.ocp_qp import IpmSettings, OcpQP, solve_ocp_qp
from jbc.solvers.qp import QP, QPSolution, StageStructure
from jbc.status import Status

__all__ = ["RiccatiBackend", "to_ocp"]


@dataclasses.dataclass(frozen=True)
class _Maps:
    """Where each stored entry of ``P``, ``A`` (data order) and each entry of ``q``, ``b`` goes in the stage arrays."""

    P: tuple  # per target array name: (entry indices, flat positions, transposed positions or None)
    A: tuple
    q: tuple
    b: tuple


def _variables(st: StageStructure, cols: np.ndarray):
    """``(stage, is_state, local)`` of QP variables: ``w_k`` of stage ``k``, or ``x_{k+1}`` (a state of stage k + 1)."""
    block, within = np.divmod(cols, st.m + st.n)
    state = within >= st.m
    return np.where(state, block + 1, block), state, np.where(state, within - st.m, within)


def _rows(st: StageStructure, rows: np.ndarray):
    """``(stage, is_dynamics, local)`` of QP rows."""
    dyn = rows < st.H * st.n
    i = np.where(dyn, 0, rows - st.H * st.n)
    stage = np.where(dyn, rows // st.n, st.row_stage[i])
    return stage, dyn, np.where(dyn, rows % st.n, st.row_local[i])


def _flat(shape, *index):
    return np.ravel_multi_index(index, shape)


def _maps(st: StageStructure, P_pattern, A_pattern) -> _Maps:
    """The index maps of one sparsity pattern (``(indptr, indices)`` bytes of ``P`` and ``A``)."""
    (P_indptr, P_indices), (A_indptr, A_indices) = P_pattern, A_pattern
    H, n, m, p = st.H, st.n, st.m, st.p
    P_indptr, P_indices, A_indptr, A_indices = (np.frombuffer(a, np.int64) for a in
                                               (P_indptr, P_indices, A_indptr, A_indices))
    # P: upper-triangle entries (i <= j)
    pj = np.repeat(np.arange(len(P_indptr) - 1), np.diff(P_indptr))
    pi = P_indices
    ks_i, xs_i, li = _variables(st, pi)
    ks_j, xs_j, lj = _variables(st, pj)
    entry = np.arange(len(pi))
    P = {}
    both_x, both_w = xs_i & xs_j, ~xs_i & ~xs_j
    cross = xs_i != xs_j
    ok = (ks_i == ks_j)
    if not np.all(ok):
        raise ValueError("RiccatiBackend: P couples two stages (expected per-stage blocks in (x_k, w_k))")
    term = both_x & (ks_i == H)
    qx = both_x & ~term
    P["Q"] = (entry[qx], _flat((H, n, n), ks_i[qx], li[qx], lj[qx]), _flat((H, n, n), ks_i[qx], lj[qx], li[qx]))
    P["QH"] = (entry[term], _flat((n, n), li[term], lj[term]), _flat((n, n), lj[term], li[term]))
    P["R"] = (entry[both_w], _flat((H, m, m), ks_i[both_w], li[both_w], lj[both_w]),
              _flat((H, m, m), ks_i[both_w], lj[both_w], li[both_w]))
    # S [k, w, x]: the entry's w index and x index, whichever of i, j each is
    w_l = np.where(xs_i, lj, li)[cross]
    x_l = np.where(xs_i, li, lj)[cross]
    if np.any(ks_i[cross] == H):
        raise ValueError("RiccatiBackend: P couples the terminal state with stage variables")
    P["S"] = (entry[cross], _flat((H, m, n), ks_i[cross], w_l, x_l), None)
    # A: rows by stage, columns w_k (D, or -B) or x_k (C, or -A); the dynamics' own x_{k+1} is the identity
    aj = np.repeat(np.arange(len(A_indptr) - 1), np.diff(A_indptr))
    ai = A_indices
    rk, rdyn, rl = _rows(st, ai)
    ck, cstate, cl = _variables(st, aj)
    entry = np.arange(len(ai))
    own = rdyn & cstate & (ck == rk + 1)
    prev = cstate & (ck == rk) & ~own
    wk = ~cstate & (ck == rk)
    if not np.all(own | prev | wk):
        raise ValueError("RiccatiBackend: A has entries outside the stage structure (a row couples other stages)")
    A = {
        "own": (entry[own], rk[own] * n + rl[own], cl[own]),
        "A": (entry[prev & rdyn], _flat((H, n, n), rk[prev & rdyn], rl[prev & rdyn], cl[prev & rdyn]), None),
        "C": (entry[prev & ~rdyn], _flat((H, p, n), rk[prev & ~rdyn], rl[prev & ~rdyn], cl[prev & ~rdyn]), None),
        "B": (entry[wk & rdyn], _flat((H, n, m), rk[wk & rdyn], rl[wk & rdyn], cl[wk & rdyn]), None),
        "D": (entry[wk & ~rdyn], _flat((H, p, m), rk[wk & ~rdyn], rl[wk & ~rdyn], cl[wk & ~rdyn]), None),
    }
    # q and b by position
    ks, xs, loc = _variables(st, np.arange(H * (m + n)))
    w_, x_, t_ = ~xs, xs & (ks < H), xs & (ks == H)
    q = {"r": (w_, _flat((H, m), ks[w_], loc[w_])), "q": (x_, _flat((H, n), ks[x_], loc[x_])), "qH": (t_, loc[t_])}
    rk, rdyn, rl = _rows(st, np.arange(H * (n + p)))
    b = {"b": (rdyn, _flat((H, n), rk[rdyn], rl[rdyn])), "d": (~rdyn, _flat((H, p), rk[~rdyn], rl[~rdyn]))}
    return _Maps(tuple(P.items()), tuple(A.items()), tuple(q.items()), tuple(b.items()))


class _Key:
    """A hashable handle on a `StageStructure`: its sizes and row maps."""

    def __init__(self, st: StageStructure):
        self.st = st
        self.key = (st.H, st.n, st.m, st.p, st.row_stage.tobytes(), st.row_local.tobytes())

    def __hash__(self):
        return hash(self.key)

    def __eq__(self, other):
        return isinstance(other, _Key) and self.key == other.key


def _maps_of(qp: QP) -> _Maps:
    """`_maps` of ``qp``'s pattern, cached (the SQP's QPs of one step share theirs)."""
    key = _Key(qp.stages)
    idx = lambda a: np.asarray(a, np.int64).tobytes()  # noqa: E731
    return _maps_cached(key, (idx(qp.P.indptr), idx(qp.P.indices)), (idx(qp.A.indptr), idx(qp.A.indices)))


@functools.lru_cache(maxsize=8)
def _maps_cached(key: _Key, P_pattern, A_pattern) -> _Maps:
    return _maps(key.st, P_pattern, A_pattern)


def to_ocp(qp: QP) -> OcpQP:
    """The `OcpQP` (NumPy arrays) of a QP with a `StageStructure` (the initial state folded into the rows: ``x0 = 0``).

    Raises:
      ValueError: ``qp`` has no stages, or entries that the stages cannot hold.
    """
    st = qp.stages
    if st is None:
        raise ValueError("to_ocp: qp.stages: expected a StageStructure (a QP built by a BandedLayout), got None")
    H, n, m, p = st.H, st.n, st.m, st.p
    mp = _maps_of(qp)
    arr = OcpQP.shapes(H, n, m, p)
    out = {k: np.zeros(int(np.prod(v))) for k, v in arr.items()}
    for name, (entry, pos, tpos) in mp.P:
        v = qp.P.data[entry]
        np.add.at(out[name], pos, v)
        if tpos is not None:  # the lower triangle of a diagonal block, off its diagonal
            off = pos != tpos
            np.add.at(out[name], tpos[off], v[off])
    data = qp.A.data
    own_entry, own_row, own_col = dict(mp.A)["own"]
    eye = np.zeros((H * n, n))
    eye[own_row, own_col] = data[own_entry]
    if not np.allclose(eye, np.tile(np.eye(n), (H, 1)), rtol=0, atol=1e-12):
        raise ValueError("to_ocp: qp.A: expected the identity on each dynamics row's next state")
    for name, (entry, pos, _) in mp.A:
        if name == "own":
            continue
        sign = -1.0 if name in ("A", "B") else 1.0  # rows x_{k+1} - A x_k - B w_k = b_k
        out[name][pos] = sign * data[entry]
    for name, (mask, pos) in mp.q:
        out[name][pos] = qp.q[mask]
    for name, (mask, pos) in mp.b:
        out[name][pos] = qp.b[mask]
    return OcpQP(**{k: out[k].reshape(arr[k]) for k in arr})


@functools.lru_cache(maxsize=8)
def _compiled(settings: IpmSettings):
    return jax.jit(functools.partial(solve_ocp_qp, settings=settings))


@dataclasses.dataclass(frozen=True)
class RiccatiBackend:
    """The pure-JAX interior-point method (`jbc.solvers.ocp_qp`) behind the QP backend protocol.

    Attributes:
        settings: the method's `IpmSettings` (Clarabel's tolerances by default).

    ``solve_time_s`` is the compiled solve's wall time (conversion excluded); the first QP of each
    size also compiles.
    """

    name: ClassVar[str] = "riccati"

    settings: IpmSettings = IpmSettings()

    def __post_init__(self):
        if not isinstance(self.settings, IpmSettings):
            raise ValueError(f"RiccatiBackend.settings: expected an IpmSettings, got {type(self.settings).__name__}")

    def solve(self, qp: QP) -> QPSolution:
        """Solve ``qp``; a QP without stages, or one its stages cannot hold, comes back as ``SOLVER_ERROR``."""
        if not isinstance(qp, QP):
            raise TypeError(f"RiccatiBackend.solve: expected a QP, got {type(qp).__name__}")
        try:
            ocp = to_ocp(qp)
        except ValueError as e:
            return QPSolution.failure(qp, Status.SOLVER_ERROR, f"RiccatiBackend: {e}")
        t0 = time.perf_counter()
        sol = jax.block_until_ready(_compiled(self.settings)(ocp))
        elapsed = time.perf_counter() - t0
        st = qp.stages
        nb = st.m + st.n
        x = np.empty(qp.n)
        x.reshape(st.H, nb)[:, :st.m] = np.asarray(sol.w)
        x.reshape(st.H, nb)[:, st.m:] = np.asarray(sol.x)[1:]
        z = np.empty(qp.m)
        s = np.zeros(qp.m)
        z[:st.H * st.n] = np.asarray(sol.nu).ravel()
        lam, slack = np.asarray(sol.lam), np.asarray(sol.s)
        z[st.H * st.n:] = lam[st.row_stage, st.row_local]
        s[st.H * st.n:] = slack[st.row_stage, st.row_local]
        status = Status(int(sol.status))
        return QPSolution(x=x, z=z, s=s, status=status, iterations=int(sol.iterations),
                          objective=qp.objective(x) if status.ok else float("nan"), solve_time_s=elapsed,
                          message=f"RiccatiBackend: {status.name}; {status.message}")
