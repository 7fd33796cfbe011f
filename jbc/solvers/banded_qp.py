"""The SQP's QP subproblem in banded form: the predictor's states are QP variables.

Variables, block by block ``k = 0 .. H-1``: ``[u_k (9), t_k (1), s_k (8), σ_k (n_r), x_{k+1} (n)]``
(controls, the epigraph of ``|grid_k|``, comfort slacks, the support slack where the
problem guards the support, ``n_r = 1``, the next state).
Rows, for the recursion linearised at ``(x̄_k, ū_k)`` (`jbc.solvers.linearize.Linearization`):

- ``x_{k+1} - fx_k x_k - fu_k u_k = f̄_k - fx_k x̄_k - fu_k ū_k`` (zero cone; ``x_0`` is data),
- ``± (p_other + z_k - p_pv) - t_k <= 0`` with ``z_k`` linearised (the exact ``|.|``),
- ``lb - y_k - s_k <= 0``, ``y_k - ub - s_k <= 0``, ``-s_k <= 0`` with ``y_k`` linearised,
- ``r_min - r_k - σ_k <= 0``, ``-σ_k <= 0`` with the support ``r_k`` linearised (guarded only),
- the tank rule ``sp_tank_i - sp_hp <= -margin`` and the box
  ``max(low, ū - Δ) <= u_k <= min(high, ū + Δ)`` (ranges and trust region),

and the objective ``sum t + rho sum s + rho_r sum σ + 1/2 sum_k d_k' B_k d_k`` with
``d_k = (x_k, u_k) - (x̄_k, ū_k)`` and ``B_k`` the curvature of block ``k``.
Every row couples one block with the one before, so the KKT system stays
banded. The sparsity pattern is built once per ``(H, n)`` (`BandedLayout`);
each iteration only fills values.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import scipy.sparse as sp

from jbc.constraints import HP_INDEX, LOWER, TANK_INDICES, UPPER
from jbc.solvers.qp import QP, Cone, StageStructure

__all__ = ["BandedLayout", "stage_rows", "state_scale"]

N_U, N_Y = 9, 8


class BandedLayout:
    """Index maps and the fixed sparsity pattern of the banded QP for horizon ``H`` and state size ``n``.

    Attributes:
      H, n: horizon and flattened state size.
      n_r: support slacks per block (1 where the problem guards the support, else 0).
      n_vars, n_rows: QP size.
    """

    def __init__(self, H: int, n: int, *, tank_margin: float | None, n_r: int = 0):
        self.H, self.n, self.tank_margin, self.n_r = int(H), int(n), tank_margin, int(n_r)
        H, n, n_r = self.H, self.n, self.n_r
        nb = N_U + 1 + N_Y + n_r + n
        self.block = nb
        o = np.arange(H)[:, None] * nb
        self.iu = o + np.arange(N_U)                       # [H, 9]
        self.it = o[:, 0] + N_U                             # [H]
        self.is_ = o + N_U + 1 + np.arange(N_Y)            # [H, 8]
        self.ir = o + N_U + 1 + N_Y + np.arange(n_r)       # [H, n_r]: the support slack
        self.ixn = o + N_U + 1 + N_Y + n_r + np.arange(n)  # [H, n]: x_{k+1}
        self.n_vars = H * nb
        per_stage = stage_rows(n_r, tank_margin is not None)
        # row offsets by group: the dynamics, then each inequality group for all blocks
        sizes = {"dyn": H * n, **{name: H * (sl.stop - sl.start) for name, sl in per_stage.items()}}
        self.rows, r = row_groups(sizes)
        self.n_rows = r
        self.cones = (Cone("zero", sizes["dyn"]), Cone("nonneg", r - sizes["dyn"]))
        self.stages = self._stage_structure(per_stage)
        self._build_pattern()

    def _stage_structure(self, per_stage: dict) -> StageStructure:
        """The stages (`StageStructure`): each block's ``w_k = (u_k, t_k, s_k, σ_k)`` and ``x_{k+1}``; every
        inequality group is stage-major, so row ``i`` of a group of ``g`` rows per stage is in stage ``i // g``
        at the group's place ``per_stage`` in the stage's rows."""
        stage, local = [], []
        for sl in per_stage.values():
            g = sl.stop - sl.start
            if g:
                i = np.arange(self.H * g)
                stage.append(i // g)
                local.append(sl.start + i % g)
        p = max(sl.stop for sl in per_stage.values())
        return StageStructure(self.H, self.n, self.block - self.n, p, np.concatenate(stage), np.concatenate(local))

    # --- pattern -----------------------------------------------------------------------------------
    def _row(self, name: str, shape) -> np.ndarray:
        lo, hi = self.rows[name]
        return lo + np.arange(hi - lo).reshape(shape)

    def _build_pattern(self) -> None:
        H, n = self.H, self.n
        rows, cols = [], []

        def add(r, c):
            r, c = np.broadcast_arrays(r, c)
            rows.append(r.ravel())
            cols.append(c.ravel())

        dyn = self._row("dyn", (H, n))
        add(dyn, self.ixn)                                           # + x_{k+1}
        add(dyn[1:, :, None], self.ixn[:-1, None, :])                # - fx_k x_k (k >= 1)
        add(dyn[:, :, None], self.iu[:, None, :])                    # - fu_k u_k
        epi = self._row("epi", (H, 2))
        add(epi[1:, :, None], self.ixn[:-1, None, :])                # ± zx_k x_k
        add(epi[:, :, None], self.iu[:, None, :])                    # ± zu_k u_k
        add(epi, self.it[:, None])                                   # - t_k
        comf = self._row("comf", (H, 2, N_Y))
        add(comf[1:, :, :, None], self.ixn[:-1, None, None, :])      # ∓ yx_k x_k
        add(comf[:, :, :, None], self.iu[:, None, None, :])          # ∓ yu_k u_k
        add(comf, self.is_[:, None, :])                              # - s_k
        supp = self._row("supp", (H, self.n_r))
        add(supp[1:, :, None], self.ixn[:-1, None, :])               # - rx_k x_k
        add(supp[:, :, None], self.iu[:, None, :])                   # - ru_k u_k
        add(supp, self.ir)                                           # - σ_k
        add(self._row("snn", (H, N_Y + self.n_r)), np.concatenate([self.is_, self.ir], axis=1))  # - s_k, - σ_k
        if self.tank_margin is not None:
            tank = self._row("tank", (H, len(TANK_INDICES)))
            add(tank, self.iu[:, TANK_INDICES])                      # + sp_tank
            add(tank, self.iu[:, [HP_INDEX]])                        # - sp_hp
        box = self._row("box", (H, 2, N_U))
        add(box, self.iu[:, None, :])                                # ± u_k
        r, c = np.concatenate(rows), np.concatenate(cols)
        self._A_csc, self._A_perm = _pattern(r, c, (self.n_rows, self.n_vars))
        # P: per block the upper triangle of (x_k, u_k) (u_0 alone for k = 0)
        pr, pc = [], []
        self._P_take = []  # per block: which (a, b) entries of B_k, flattened index into [n + 9, n + 9]
        for k in range(H):
            idx = np.concatenate([self.ixn[k - 1], self.iu[k]]) if k else self.iu[0]
            local = np.arange(n + N_U) if k else np.arange(n, n + N_U)
            a, b = np.triu_indices(len(idx))
            pr.append(idx[a])
            pc.append(idx[b])
            self._P_take.append(k * (n + N_U) ** 2 + local[a] * (n + N_U) + local[b])
        self._P_take = np.concatenate(self._P_take)
        self._P_csc, self._P_perm = _pattern(np.concatenate(pr), np.concatenate(pc), (self.n_vars, self.n_vars))

    # --- values ------------------------------------------------------------------------------------
    def build(self, lin, x_bar, u_bar, curvature, *, p_other, p_pv, rho, band, radius, scale,
              support=(0.0, 0.0)) -> QP:
        """The QP at ``(x̄ [H, n], ū [H, 9])`` for `Linearization` ``lin`` (NumPy arrays).

        Args:
          curvature: ``B [H, n + 9, n + 9]`` (symmetric PSD) in ``(x_k, u_k)``.
          p_other, p_pv: ``[H]`` kW. rho: penalty. band: ``(low, high)`` degC.
          support: ``(r_min, rho_r)``, the support's least value and penalty (read where ``n_r = 1``).
          radius: trust-region radius ``Δ`` (K, in the controls' max norm).
          scale: ``D [n] > 0``: the QP's state variables are ``x / D`` (`state_scale`), so that
            a realisation with badly scaled states (N4SID's) still gives a well-conditioned QP.
        """
        H, n = self.H, self.n
        lin, x_bar, curvature = _scaled(lin, x_bar, curvature, scale)
        f, fx, fu = lin.f, lin.fx, lin.fu
        zx, zu, yx, yu = lin.zx[:, 0], lin.zu[:, 0], lin.yx, lin.yu
        ones = np.ones
        vals = [ones(H * n), -fx[1:].ravel(), -fu.ravel()]
        vals += [np.stack([zx[1:], -zx[1:]], axis=1).ravel(), np.stack([zu, -zu], axis=1).ravel(), -ones(2 * H)]
        vals += [np.stack([-yx[1:], yx[1:]], axis=1).ravel(), np.stack([-yu, yu], axis=1).ravel(),
                 -ones(2 * N_Y * H)]
        vals += [-lin.rx[1:].ravel(), -lin.ru.ravel(), -ones(self.n_r * H), -ones((N_Y + self.n_r) * H)]
        vals += control_values(self)
        A = self._A_csc.copy()
        A.data = np.concatenate(vals)[self._A_perm]
        # right-hand sides: linearisation offsets; block 0's state is data (its x-terms drop out)
        x_prev = np.concatenate([np.zeros((1, n)), x_bar[1:]])  # x̄_k where x_k is a variable, 0 for k = 0
        fx_x = np.einsum("kij,kj->ki", fx, x_prev)
        b_dyn = f - fx_x - np.einsum("kij,kj->ki", fu, u_bar)
        c = p_other - p_pv + lin.z[:, 0] - np.einsum("kj,kj->k", zx, x_prev) - np.einsum("kj,kj->k", zu, u_bar)
        d = lin.y - np.einsum("kij,kj->ki", yx, x_prev) - np.einsum("kij,kj->ki", yu, u_bar)
        low, high = band
        b_comf = np.stack([d - low, high - d], axis=1)
        r_min, rho_r = support
        e = lin.r - np.einsum("kij,kj->ki", lin.rx, x_prev) - np.einsum("kij,kj->ki", lin.ru, u_bar)
        b = [b_dyn.ravel(), np.stack([-c, c], axis=1).ravel(), b_comf.ravel(), (e - r_min).ravel(),
             np.zeros((N_Y + self.n_r) * H)] + control_rhs(self, u_bar, radius)
        v_bar = np.zeros(self.n_vars)
        v_bar[self.iu] = u_bar
        v_bar[self.ixn[:-1]] = x_bar[1:]
        P, q = objective(self, curvature, rho, rho_r, v_bar)
        return QP(P, q, A, np.concatenate(b), self.cones, self.stages)

    def controls(self, x: np.ndarray) -> np.ndarray:
        """The controls ``[H, 9]`` of a QP solution vector."""
        return x[self.iu]

    def model_value(self, x: np.ndarray, x_bar, u_bar, curvature, rho, scale, rho_r: float = 0.0) -> float:
        """``sum t + rho sum s + rho_r sum σ + 1/2 sum_k d_k' B_k d_k`` at solution ``x`` (the merit's model)."""
        _, x_bar, curvature = _scaled(None, x_bar, curvature, scale)
        d = np.concatenate([np.concatenate([np.zeros((1, self.n)), x[self.ixn[:-1]] - x_bar[1:]]),
                            x[self.iu] - u_bar], axis=1)
        dd = d.copy()
        dd[0, :self.n] = 0.0
        quad = 0.5 * float(np.einsum("ki,kij,kj->", dd, curvature, dd))
        return float(np.sum(x[self.it]) + rho * np.sum(x[self.is_]) + rho_r * np.sum(x[self.ir]) + quad)

    def states(self, x: np.ndarray, scale) -> np.ndarray:
        """The states ``x_1 .. x_{H-1}`` ``[H - 1, n]`` of a QP solution, unscaled."""
        return x[self.ixn[:-1]] * scale

    def weights(self, z: np.ndarray, scale) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Lagrangian weights ``(w_f [H, n], w_y [H, 8], w_z [H, 1], w_r [H, n_r])`` from the QP's duals ``z``.

        The rows are the linearised constraints in the orientation ``c(v) <= 0`` (or ``= 0``);
        the Lagrangian's Hessian in block ``k`` is that of ``w_f . f + w_y . y + w_z . z + w_r . r``
        (the dynamics rows are scaled by ``1 / D``, so their multipliers by ``D``).
        """
        H, n = self.H, self.n
        mu = z[slice(*self.rows["dyn"])].reshape(H, n) / scale
        epi = z[slice(*self.rows["epi"])].reshape(H, 2)
        comf = z[slice(*self.rows["comf"])].reshape(H, 2, N_Y)
        supp = z[slice(*self.rows["supp"])].reshape(H, self.n_r)
        return -mu, comf[:, 1] - comf[:, 0], (epi[:, 0] - epi[:, 1])[:, None], -supp


def stage_rows(n_r: int, tank: bool) -> dict[str, slice]:
    """``{group: slice}``: where each inequality group sits among one block's rows, in the QP's order
    (epigraph 2, comfort 2 x 8, support ``n_r``, slack signs 8 + ``n_r``, tank rule 4 or none, box 2 x 9)."""
    per = {"epi": 2, "comf": 2 * N_Y, "supp": n_r, "snn": N_Y + n_r, "tank": len(TANK_INDICES) if tank else 0,
           "box": 2 * N_U}
    return {name: slice(lo, hi) for name, (lo, hi) in row_groups(per)[0].items()}


def row_groups(sizes: dict) -> tuple[dict, int]:
    """``({group: (first row, end)}, rows)`` of consecutive row groups of the given sizes."""
    rows, r = {}, 0
    for name, size in sizes.items():
        rows[name] = (r, r + size)
        r += size
    return rows, r


def control_values(layout) -> list:
    """The ``A`` values of the rows on the controls alone (tank rule, box), in pattern order (both QP forms)."""
    H = layout.H
    vals = []
    if layout.tank_margin is not None:
        vals += [np.ones(H * len(TANK_INDICES)), -np.ones(H * len(TANK_INDICES))]
    return vals + [np.tile(np.repeat([1.0, -1.0], N_U), H)]


def control_rhs(layout, u_bar, radius) -> list:
    """Their right-hand sides: the tank margin, and the box ``max(low, ū - Δ) <= u <= min(high, ū + Δ)``."""
    lo = np.maximum(LOWER, u_bar - radius)
    hi = np.minimum(UPPER, u_bar + radius)
    b = []
    if layout.tank_margin is not None:
        b.append(np.full(layout.H * len(TANK_INDICES), -layout.tank_margin))
    return b + [np.stack([hi, -lo], axis=1).ravel()]


def objective(layout, curvature, rho, rho_r, v_bar) -> tuple[sp.csc_matrix, np.ndarray]:
    """``(P, q)`` of ``sum t + rho sum s + rho_r sum σ + 1/2 (v - v̄)' B (v - v̄)`` (both QP forms)."""
    P = layout._P_csc.copy()
    P.data = np.asarray(curvature).ravel()[layout._P_take][layout._P_perm]
    q = np.zeros(layout.n_vars)
    q[layout.it] = 1.0
    q[layout.is_] = rho
    q[layout.ir] = rho_r
    q -= _sym(P) @ v_bar
    return P, q


def state_scale(lin) -> np.ndarray:
    """``D [n]``: per state, the largest effect of the controls in one block, ``max_k ||fu_k[i, :]||_inf``.

    Floored at ``1e-9`` of the largest; a state the controls never move (a clock, as the oracle's block
    index) keeps scale 1: floored, its scaled values (``x / D``) would be so large that the QP's
    tolerances let its rows drift.
    """
    xp = np if isinstance(lin.fu, np.ndarray) else jnp  # NumPy in, NumPy out; traceable for the jitted SQP
    d = xp.max(xp.abs(lin.fu), axis=(0, 2))
    top = xp.max(d) if d.size else 1.0
    return xp.where(d > 0, xp.maximum(d, 1e-9 * top), 1.0)


def _scaled(lin, x_bar, curvature, scale):
    """The linearisation, states and curvature in the scaled states ``x / D``."""
    D = np.asarray(scale)
    if lin is not None:
        lin = lin.replace(f=lin.f / D, fx=lin.fx / D[:, None] * D[None, :], fu=lin.fu / D[:, None],
                          yx=lin.yx * D, zx=lin.zx * D, rx=lin.rx * D)
    Dv = np.concatenate([D, np.ones(N_U)])
    return lin, x_bar / D, np.asarray(curvature) * Dv[:, None] * Dv[None, :]


def _pattern(rows: np.ndarray, cols: np.ndarray, shape) -> tuple[sp.csc_matrix, np.ndarray]:
    """A CSC matrix of the pattern and the permutation from entry order to its ``data`` order."""
    m = sp.coo_matrix((np.arange(1, len(rows) + 1, dtype=np.float64), (rows, cols)), shape=shape).tocsc()
    if m.nnz != len(rows):
        raise AssertionError("banded QP pattern: duplicate entries")  # a layout bug, never user input
    m.sort_indices()
    return m, m.data.astype(np.int64) - 1


def _sym(P_upper: sp.csc_matrix) -> sp.csc_matrix:
    """The symmetric matrix of an upper triangle."""
    return P_upper + sp.triu(P_upper, k=1).T
