"""The SQP's QP subproblem in condensed form: no states, the outputs written through whole-horizon Jacobians.

For predictors whose state is large (ENC-DEC's LSTM state, ``2 x 512`` in the
paper's size), the banded form (`jbc.solvers.banded_qp`) would carry ``H n``
state variables with a dense ``n x n`` Jacobian per block. Here the outputs
come from the whole-horizon Jacobians instead
(`jbc.solvers.linearize.HorizonLinearization`: ``y = ȳ + Gy (u - ū)`` and
likewise ``z``, ``r``), which are lower block triangular (block ``k``
depends on the controls of blocks ``0 .. k``).

The outputs stay QP variables, tied to the controls by equality rows: the
Jacobians then appear once, and the comfort, epigraph and support rows stay
sparse. Substituting them into every inequality row instead makes Clarabel's
KKT system dense in all rows (measured 18 s per QP against about 1 s here on
an ENC-DEC instance, ``reference/ecosystem-notes.md`` has the same finding).

Variables, block by block: ``[u_k (9), t_k (1), s_k (8), σ_k (n_r), y_k (8), z_k (1), r_k (n_r)]``. Rows:

- ``y_k - sum_j Gy_kj u_j = ȳ_k - sum_j Gy_kj ū_j`` and likewise ``z_k``, ``r_k`` (zero cone),
- ``± (p_other + z_k - p_pv) - t_k <= 0`` (the exact ``|.|``),
- ``lb - y_k - s_k <= 0``, ``y_k - ub - s_k <= 0``, ``-s_k <= 0``,
- ``r_min - r_k - σ_k <= 0``, ``-σ_k <= 0`` (guarded only),
- the tank rule and the box ``max(low, ū - Δ) <= u_k <= min(high, ū + Δ)``,

with the objective ``sum t + rho sum s + rho_r sum σ + 1/2 sum_k d_k' B_k d_k``,
``d_k = u_k - ū_k`` and ``B_k`` a ``9 x 9`` curvature per block (quasi-Newton on
the controls). The pattern is built once per ``(H, lags)``.

``lags`` keeps only the Jacobian blocks within ``lags`` blocks of the
diagonal (block ``k``'s outputs in the controls of blocks ``k - lags .. k``):
an approximate Jacobian, whose QP rows are banded. The SQP judges every step
on the exact merit, so the approximation changes its steps, not what it
accepts. On an ENC-DEC instance the entries beyond 32 blocks (8 h) were below
2e-3 of the largest, and a QP with ``lags=32`` solved 2.2x faster.

``order`` writes the output rows through a reduced linear recursion instead
(`jbc.solvers.reduction.ReducedLinearization`, balanced truncation):
``order`` more variables ``ξ_k`` per block, rows ``ξ_0 = 0``,
``ξ_{k+1} - A_k ξ_k - B_k u_k = -B_k ū_k`` and
``o_k - Cr_k ξ_k - D_k u_k = ō_k - D_k ū_k``, so every row couples a block with the
one before, as in the banded form, with ``order`` states instead of the
predictor's ``n``.

With either approximation `build` takes a ``correction`` ``(G - G̃)' w [H, 9]``
(the dropped part of the Jacobian times the output multipliers ``w`` of the
last QP; `CondensedLayout.correction` for lags) added to the controls' linear
term, as in adjoint-based SQP with inexact Jacobians: where the multipliers
settle, the QP's stationarity is the whole Jacobian's. It is no guarantee on
this nonsmooth merit: an active comfort row is a kink that a misplaced
Jacobian row moves, and the trust region can stall short of the exact
solution (`tests/test_sqp.py` measures it on a small model). On ENC-DEC
instances it changed 12- and 30-QP objectives by -1 to +1 %, mostly down.
"""

from __future__ import annotations

import numpy as np

from jbc.constraints import HP_INDEX, TANK_INDICES
from jbc.solvers.banded_qp import _pattern, control_rhs, control_values, objective, row_groups
from jbc.solvers.qp import QP, Cone

__all__ = ["CondensedLayout", "reduced_gradients"]

N_U, N_Y = 9, 8


class CondensedLayout:
    """Index maps and the fixed sparsity pattern of the condensed QP for horizon ``H``.

    Attributes:
      H: horizon. n_r: support slacks per block (1 where guarded, else 0). n_vars, n_rows: QP size.
      lags: the Jacobian blocks kept below the diagonal (``None``: all; module docstring).
      order: the reduced recursion's states (``None``: none; module docstring); exclusive with ``lags``.
    """

    def __init__(self, H: int, *, tank_margin: float | None, n_r: int = 0, lags: int | None = None,
                 order: int | None = None):
        if lags is not None and order is not None:
            raise ValueError("CondensedLayout: lags and order are two ways to sparsify the output rows: give one")
        self.H, self.tank_margin, self.n_r, self.lags, self.order = int(H), tank_margin, int(n_r), lags, order
        H, n_r = self.H, self.n_r
        n_xi = 0 if order is None else int(order)
        nb = N_U + 1 + N_Y + n_r + N_Y + 1 + n_r + n_xi
        o = np.arange(H)[:, None] * nb
        self.iu = o + np.arange(N_U)                           # [H, 9]
        self.it = o[:, 0] + N_U                                 # [H]
        self.is_ = o + N_U + 1 + np.arange(N_Y)                # [H, 8]
        self.ir = o + N_U + 1 + N_Y + np.arange(n_r)           # [H, n_r]: support slack
        base = N_U + 1 + N_Y + n_r
        self.iy = o + base + np.arange(N_Y)                    # [H, 8]
        self.iz = o[:, 0] + base + N_Y                          # [H]
        self.ivr = o + base + N_Y + 1 + np.arange(n_r)         # [H, n_r]: the support itself
        self.ixi = o + base + N_Y + 1 + n_r + np.arange(n_xi)  # [H, order]: the reduced state ξ_k
        self.n_vars = H * nb
        n_tank = 0 if tank_margin is None else len(TANK_INDICES)
        sizes = {"state": n_xi * H, "out": (N_Y + 1 + n_r) * H, "epi": 2 * H, "comf": 2 * N_Y * H, "supp": n_r * H,
                 "snn": (N_Y + n_r) * H, "tank": n_tank * H, "box": 2 * N_U * H}
        self.rows, r = row_groups(sizes)
        self.n_rows = r
        n_eq = sizes["state"] + sizes["out"]
        self.cones = (Cone("zero", n_eq), Cone("nonneg", r - n_eq))
        # the (k, j) pairs with j <= k (within ``lags`` of k): block k's outputs in block j's controls
        self._K, self._J = np.tril_indices(H)
        if lags is not None:
            keep = self._K - self._J <= lags
            self._K, self._J = self._K[keep], self._J[keep]
        self._build_pattern()

    def _row(self, name: str, shape) -> np.ndarray:
        lo, hi = self.rows[name]
        return lo + np.arange(hi - lo).reshape(shape)

    def _build_pattern(self) -> None:
        H, K, J, n_r = self.H, self._K, self._J, self.n_r
        rows, cols = [], []

        def add(r, c):
            r, c = np.broadcast_arrays(r, c)
            rows.append(r.ravel())
            cols.append(c.ravel())

        out = self._row("out", (H, N_Y + 1 + n_r))
        if self.order is None:
            add(out, np.concatenate([self.iy, self.iz[:, None], self.ivr], axis=1))  # + (y_k, z_k, r_k)
            add(out[K][:, :, None], self.iu[J][:, None, :])                           # - G[k, :, j] u_j
        else:
            state = self._row("state", (H, self.order))
            add(state, self.ixi)                                                      # + ξ_k
            add(state[1:, :, None], self.ixi[:-1, None, :])                           # - A_{k-1} ξ_{k-1}
            add(state[1:, :, None], self.iu[:-1, None, :])                            # - B_{k-1} u_{k-1}
            add(out, np.concatenate([self.iy, self.iz[:, None], self.ivr], axis=1))  # + (y_k, z_k, r_k)
            add(out[:, :, None], self.ixi[:, None, :])                                # - Cr_k ξ_k
            add(out[:, :, None], self.iu[:, None, :])                                 # - D_k u_k
        epi = self._row("epi", (H, 2))
        add(epi, self.iz[:, None])                                  # ± z_k
        add(epi, self.it[:, None])                                  # - t_k
        comf = self._row("comf", (H, 2, N_Y))
        add(comf, self.iy[:, None, :])                              # ∓ y_k
        add(comf, self.is_[:, None, :])                             # - s_k
        supp = self._row("supp", (H, n_r))
        add(supp, self.ivr)                                         # - r_k
        add(supp, self.ir)                                          # - σ_k
        add(self._row("snn", (H, N_Y + n_r)), np.concatenate([self.is_, self.ir], axis=1))
        if self.tank_margin is not None:
            tank = self._row("tank", (H, len(TANK_INDICES)))
            add(tank, self.iu[:, TANK_INDICES])
            add(tank, self.iu[:, [HP_INDEX]])
        box = self._row("box", (H, 2, N_U))
        add(box, self.iu[:, None, :])
        self._A_csc, self._A_perm = _pattern(np.concatenate(rows), np.concatenate(cols), (self.n_rows, self.n_vars))
        a, b = np.triu_indices(N_U)
        self._P_take = (np.arange(H)[:, None] * N_U * N_U + a * N_U + b).ravel()
        self._P_csc, self._P_perm = _pattern(self.iu[:, a].ravel(), self.iu[:, b].ravel(), (self.n_vars, self.n_vars))

    def build(self, hl, u_bar, curvature, *, p_other, p_pv, rho, band, radius, support=(0.0, 0.0),
              correction=None) -> QP:
        """The QP at ``ū [H, 9]`` for ``hl`` (NumPy arrays): a `jbc.solvers.linearize.HorizonLinearization`,
        or with ``order`` a `jbc.solvers.reduction.ReducedLinearization`.

        Args:
          curvature: ``B [H, 9, 9]`` (symmetric PSD) in ``u_k``.
          p_other, p_pv, rho, band, radius, support: as `jbc.solvers.banded_qp.BandedLayout.build`.
          correction: ``[H, 9]`` added to the controls' linear term (`correction`; ``None``: none).
        """
        H, K, J, n_r = self.H, self._K, self._J, self.n_r
        ones = np.ones
        if self.order is None:
            G = np.concatenate([hl.gy, hl.gz, hl.gr], axis=1)          # [H, 8 + 1 + n_r, H, 9]
            v = np.concatenate([hl.y, hl.z, hl.r], axis=1)             # [H, 8 + 1 + n_r]
            Gp = G[K, :, J]                                            # [pairs, 8 + 1 + n_r, 9]
            vals = [ones((N_Y + 1 + n_r) * H), -Gp.ravel()]
            Gu = np.zeros_like(v)
            np.add.at(Gu, K, np.einsum("pim,pm->pi", Gp, u_bar[J]))
            b_state = np.zeros(0)
        else:
            v = hl.o
            vals = [ones(self.order * H), -hl.a[:-1].ravel(), -hl.b[:-1].ravel(),
                    ones((N_Y + 1 + n_r) * H), -hl.c.ravel(), -hl.d.ravel()]
            Gu = np.einsum("kpm,km->kp", hl.d, u_bar)
            b_state = np.concatenate([np.zeros((1, self.order)), -np.einsum("kam,km->ka", hl.b[:-1], u_bar[:-1])])
        vals += [np.tile([1.0, -1.0], H), -ones(2 * H)]
        vals += [np.tile(np.repeat([-1.0, 1.0], N_Y), H), -ones(2 * N_Y * H)]
        vals += [-ones(n_r * H), -ones(n_r * H), -ones((N_Y + n_r) * H)] + control_values(self)
        A = self._A_csc.copy()
        A.data = np.concatenate(vals)[self._A_perm]
        b_out = v - Gu                                                 # the outputs at ū less their part in ū
        c = p_other - p_pv
        low, high = band
        r_min, rho_r = support
        b = [b_state.ravel(), b_out.ravel(), np.stack([-c, c], axis=1).ravel(),
             np.stack([np.full((H, N_Y), -low), np.full((H, N_Y), high)], axis=1).ravel(),
             np.full(n_r * H, -r_min), np.zeros((N_Y + n_r) * H)] + control_rhs(self, u_bar, radius)
        v_bar = np.zeros(self.n_vars)
        v_bar[self.iu] = u_bar
        P, q = objective(self, curvature, rho, rho_r, v_bar)
        if correction is not None:
            q[self.iu] += correction
        return QP(P, q, A, np.concatenate(b), self.cones)

    def correction(self, hl, w_y, w_z, w_r) -> np.ndarray | None:
        """``[H, 9]``: the gradient in the controls of ``w_y . y + w_z . z + w_r . r`` through the Jacobian blocks
        that ``lags`` drops (module docstring); ``None`` where none is dropped. (With ``order`` the SQP
        forms it as `jbc.solvers.reduction.output_vjp` less `jbc.solvers.reduction.reduced_adjoint`.)"""
        if self.order is not None or self.lags is None or self.lags >= self.H - 1:
            return None
        k, j = np.arange(self.H)[:, None], np.arange(self.H)[None, :]
        dropped = (k - j > self.lags).astype(float)                   # [H, H]: block k's outputs, block j's controls
        w = np.concatenate([w_y, w_z, w_r], axis=1)                    # [H, 8 + 1 + n_r]
        G = np.concatenate([hl.gy, hl.gz, hl.gr], axis=1)              # [H, 8 + 1 + n_r, H, 9]
        return np.einsum("ki,kijm,kj->jm", w, G, dropped)

    def controls(self, x: np.ndarray) -> np.ndarray:
        """The controls ``[H, 9]`` of a QP solution vector."""
        return x[self.iu]

    def model_value(self, x: np.ndarray, u_bar, curvature, rho, rho_r: float = 0.0, correction=None) -> float:
        """``sum t + rho sum s + rho_r sum σ + 1/2 sum_k d_k' B_k d_k (+ correction . d)`` at solution ``x`` (the
        merit's model)."""
        d = x[self.iu] - u_bar
        quad = 0.5 * float(np.einsum("ki,kij,kj->", d, curvature, d))
        lin = 0.0 if correction is None else float(np.sum(correction * d))
        return float(np.sum(x[self.it]) + rho * np.sum(x[self.is_]) + rho_r * np.sum(x[self.ir]) + quad + lin)

    def weights(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Lagrangian weights ``(w_y [H, 8], w_z [H, 1], w_r [H, n_r])`` from the QP's duals ``z``: the
        multipliers of the output rows, in the orientation of `jbc.solvers.banded_qp.BandedLayout.weights`."""
        mu = z[slice(*self.rows["out"])].reshape(self.H, N_Y + 1 + self.n_r)
        return -mu[:, :N_Y], -mu[:, N_Y:N_Y + 1], -mu[:, N_Y + 1:]


def reduced_gradients(hl, w_y, w_z, w_r) -> np.ndarray:
    """``[H, 9]``: the gradient in the controls of ``w_y . y + w_z . z + w_r . r`` over the horizon."""
    return (np.einsum("ki,kijm->jm", w_y, hl.gy) + np.einsum("ki,kijm->jm", w_z, hl.gz)
            + np.einsum("ki,kijm->jm", w_r, hl.gr))
