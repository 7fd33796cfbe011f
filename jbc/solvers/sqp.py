"""A trust-region SQP for the MPC problem of one step (`jbc.solvers.mpc_problem`), with banded or condensed QPs.

Each iteration linearises the predictor's recursion per block at the
current controls (`jbc.solvers.linearize`: `jax.jacfwd` under `jax.vmap`),
builds the banded QP (`jbc.solvers.banded_qp`: states as variables,
``|.|`` exactly by epigraph variables, comfort by L1 slacks) and solves it
with a `jbc.solvers.qp.QPBackend` (Clarabel by default). For a predictor
with a large state (ENC-DEC) ``SqpSettings.qp_form="condensed"`` takes the
whole-horizon Jacobians instead (`jbc.solvers.linearize.horizon_linearize`,
`jbc.solvers.condensed_qp`), in the same loop, or with ``reduced_order`` a
balanced reduction of the recursion's linearisation (`jbc.solvers.reduction`),
whose QP rows are banded again. The step is
judged on the exact L1 merit, which is the problem's objective itself
(`jbc.solvers.mpc_problem.evaluate`: the hard constraints are linear and
every iterate meets them): accepted when the actual reduction is at least
``eta`` times the QP's predicted one, and the trust radius (the controls'
max norm, K) adapts to that ratio.

Curvature (``SqpSettings.curvature``):

- ``"exact"``: the Hessian of the Lagrangian block by block, with the last
  QP's multipliers (the first QP's from the signs of the grid exchange and
  of the comfort violations), each block projected onto the PSD cone;
- ``"bfgs"``: damped (Powell) BFGS per block, a partitioned quasi-Newton
  method (the paper's SLSQP used dense BFGS);
- ``"none"``: a sequential LP in the trust region.

Convergence test: the QP's predicted reduction of the merit is at most
``tol_abs + tol_rel * |merit|``, or the trust radius falls below
``radius_min``. The budget is ``max_iter`` iterations (12 as the paper),
rejected steps included; at its end the best iterate is returned with
`Status.MAX_ITERATIONS`, which is a usable solution.

Every iterate is admissible (the start is projected onto the set, each step's
controls too), so the QP at an iterate always has a feasible point, the
iterate itself. A QP reported primal infeasible within its trust region is
therefore solved again without the trust region (recorded with radius
``inf``) and its step judged as any other; only a certificate for that QP,
whose hard constraints are the problem's own, is reported as
`Status.PRIMAL_INFEASIBLE`.
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np

from jbc.models.protocol import RecurrentPredictor
from jbc.solvers.banded_qp import BandedLayout, state_scale
from jbc.solvers.clarabel_backend import ClarabelBackend
from jbc.solvers.condensed_qp import CondensedLayout, reduced_gradients
from jbc.solvers.linearize import horizon_linearize, linearize, rollout, step_hessians
from jbc.solvers.mpc_problem import MpcProblem, evaluate_outputs
from jbc.solvers.qp import QPBackend
from jbc.solvers.reduction import output_vjp, reduced_adjoint, reduced_linearize
from jbc.status import Status

__all__ = ["CURVATURES", "QP_FORMS", "SqpSettings", "SqpSolution", "default_backend", "default_controls", "solve"]

CURVATURES = ("exact", "bfgs", "none")
QP_FORMS = ("banded", "condensed")
#: The controls of a cold start (`default_controls`): zones 21, tanks 40, supply 50 degC.
_COLD_START = np.array([21.0] * 4 + [40.0] * 4 + [50.0])


@dataclass(frozen=True)
class SqpSettings:
    """How the SQP iterates.

    Attributes:
      max_iter: iterations at most (>= 1), rejected steps included (12, as the paper); each solves one QP,
        two where the first is infeasible within its trust region (module docstring).
      curvature: ``"exact"``, ``"bfgs"`` or ``"none"`` (module docstring).
      radius: initial trust radius, K (max norm on the controls).
      radius_max, radius_min: its limits, K; below ``radius_min`` the SQP stops (converged).
      eta: the least ratio of actual to predicted merit reduction that accepts a step, in (0, 1).
      tol_abs, tol_rel: the convergence test on the predicted reduction.
      bfgs_init: the initial per-block BFGS matrix, ``bfgs_init * I``.
      qp_form: ``"banded"`` (the predictor's states are QP variables, per-block Jacobians;
        `jbc.solvers.banded_qp`) or ``"condensed"`` (controls only, whole-horizon Jacobians;
        `jbc.solvers.condensed_qp`: for predictors with a large state, e.g. ENC-DEC; curvature
        ``"bfgs"`` or ``"none"``, on the controls of each block).
      jacobian_lags: condensed form only: keep the Jacobian of each block's outputs in the controls
        of the last ``jacobian_lags`` blocks before it and itself, an approximation that makes the
        QP banded (``None``: the whole Jacobian).
      reduced_order: condensed form only, instead of ``jacobian_lags``: write the outputs through a
        balanced reduction of the predictor's linearised recursion with this many states
        (`jbc.solvers.reduction`; ``None``: the whole Jacobian). Both approximations carry a
        correction of the approximated part with the last QP's multipliers (`jbc.solvers.condensed_qp`).
      backend: the QP solver (default: a new `default_backend(qp_form)`; pass one to reuse its set-up
        between calls).
    """

    max_iter: int = 12
    curvature: str = "bfgs"
    radius: float = 2.0
    radius_max: float = 10.0
    radius_min: float = 1e-3
    eta: float = 0.1
    tol_abs: float = 1e-3
    tol_rel: float = 1e-3
    bfgs_init: float = 0.1
    qp_form: str = "banded"
    jacobian_lags: int | None = None
    reduced_order: int | None = None
    backend: QPBackend | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        if isinstance(self.max_iter, bool) or not isinstance(self.max_iter, (int, np.integer)) or self.max_iter < 1:
            raise ValueError(f"SqpSettings.max_iter: expected an int >= 1, got {self.max_iter!r}")
        if self.curvature not in CURVATURES:
            raise ValueError(f"SqpSettings.curvature: expected one of {CURVATURES}, got {self.curvature!r}")
        if self.qp_form not in QP_FORMS:
            raise ValueError(f"SqpSettings.qp_form: expected one of {QP_FORMS}, got {self.qp_form!r}")
        # the condensed form's two ways to sparsify its Jacobians: (field, least value, what it does)
        for name, low, verb in (("jacobian_lags", 0, "truncates"), ("reduced_order", 1, "reduces")):
            v = getattr(self, name)
            if v is None:
                continue
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < low:
                raise ValueError(f"SqpSettings.{name}: expected None or an int >= {low}, got {v!r}")
            if self.qp_form != "condensed":
                raise ValueError(f"SqpSettings.{name}: only the condensed form {verb} its Jacobians "
                                 "(qp_form='condensed')")
        if self.reduced_order is not None and self.jacobian_lags is not None:
            raise ValueError("SqpSettings.reduced_order: give it or jacobian_lags, not both (two ways to "
                             "sparsify the condensed QP)")
        if self.qp_form == "condensed" and self.curvature == "exact":
            raise ValueError("SqpSettings.curvature: 'exact' needs qp_form='banded' (its per-block Hessians are in "
                             "the states too); the condensed form takes 'bfgs' or 'none'")
        for name in ("radius", "radius_max", "radius_min", "bfgs_init"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"SqpSettings.{name}: expected a finite float > 0, got {v!r}")
        if not self.radius_min <= self.radius <= self.radius_max:
            raise ValueError(f"SqpSettings.radius: expected radius_min <= radius <= radius_max, got "
                             f"{self.radius_min} <= {self.radius} <= {self.radius_max}")
        if not (isinstance(self.eta, (int, float)) and 0.0 < self.eta < 1.0):
            raise ValueError(f"SqpSettings.eta: expected a float in (0, 1), got {self.eta!r}")
        for name in ("tol_abs", "tol_rel"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"SqpSettings.{name}: expected a finite float >= 0, got {v!r}")
        if self.backend is not None and not isinstance(self.backend, QPBackend):
            raise ValueError(f"SqpSettings.backend: expected a jbc.solvers.QPBackend, got "
                             f"{type(self.backend).__name__}")


@dataclass(frozen=True)
class SqpSolution:
    """What `solve` returns.

    Attributes:
      u_c: the controls ``[H, 9]`` (degC), admissible.
      status: `Status.OK` (converged), `Status.MAX_ITERATIONS` (budget spent; usable), or the QP
        backend's failure on the first QP (then ``u_c`` is the initial guess projected onto the set;
        `Status.PRIMAL_INFEASIBLE` only when the QP without the trust region is infeasible too).
      message: what ended the iterations.
      iterations: SQP iterations (QPs solved, less the re-solves without the trust region).
      objective: the merit ``grid + rho * violation + support_rho * support_deficit`` at ``u_c``
        (kW and K summed over blocks).
      grid: ``sum |p_grid|``. violation: comfort violation in the band the optimiser saw (backed off).
      comfort_violation: against the comfort band itself (K summed over blocks and zones).
      support_deficit: ``sum_k max(0, support_min - r_k)`` (0 without the support guard).
      constraint_violation: the largest violation of the setpoint ranges and the tank rule (K; 0).
      y, z, p_grid: predictions ``[H, 8]`` degC, ``[H, 1]`` kW, ``[H]`` kW under ``u_c``.
      time_s: wall time by part: ``model``, ``derivatives``, ``qp_build``, ``qp_solve``, ``total``.
      merits: the merit after each QP (the accepted iterate's).
      radii: the trust radius each QP was solved with (K; ``inf``: a re-solve without the trust region).
      ratios: actual over predicted merit reduction of each judged step (accepted when >= ``eta``).
      qp_iterations: the QP backend's iterations per QP.
    """

    u_c: np.ndarray
    status: Status
    message: str
    iterations: int
    objective: float
    grid: float
    violation: float
    comfort_violation: float
    constraint_violation: float
    y: np.ndarray
    z: np.ndarray
    p_grid: np.ndarray
    time_s: dict
    support_deficit: float = 0.0
    merits: tuple = ()
    radii: tuple = ()
    ratios: tuple = ()
    qp_iterations: tuple = ()


def default_backend(qp_form: str = "banded") -> ClarabelBackend:
    """Clarabel as the SQP uses it: no equilibration (its QPs are scaled, `jbc.solvers.banded_qp.state_scale`),
    so that ``solver.update`` reuses the set-up and gives the fresh set-up's result to the last bit, and no
    iterative refinement (half the time per QP on these QPs, the same iterates to the solver's tolerance).

    The condensed QPs (``qp_form="condensed"``) factor with faer: their KKT systems hold a dense block
    (the whole-horizon Jacobians), where faer's supernodal factorisation was about 3x faster than QDLDL
    (on the banded QPs it was not faster).
    """
    if qp_form not in QP_FORMS:
        raise ValueError(f"default_backend: qp_form: expected one of {QP_FORMS}, got {qp_form!r}")
    return ClarabelBackend(equilibrate_enable=False, iterative_refinement_enable=False,
                           direct_solve_method="faer" if qp_form == "condensed" else "qdldl")


def default_controls(horizon: int) -> np.ndarray:
    """A cold start ``[H, 9]``: zones 21, tanks 40, supply 50 degC (admissible for tank margins up to 10 K;
    `solve` projects it onto the problem's set)."""
    return np.tile(_COLD_START, (int(horizon), 1))


@jax.jit
def _evaluate(problem, u_c):
    ro = rollout(problem, u_c)
    return ro, evaluate_outputs(problem, ro.y, ro.z, ro.r)


_linearize = jax.jit(linearize)
_horizon_linearize = jax.jit(horizon_linearize)


@jax.jit
def _curvature(problem, x, u_c, w_f, w_y, w_z, w_r):
    """Per-block Lagrangian Hessians projected onto the PSD cone ``[H, n + 9, n + 9]``."""
    hess = step_hessians(problem, x, u_c, w_f, w_y, w_z, w_r)
    hess = 0.5 * (hess + jnp.swapaxes(hess, -1, -2))
    lam, vec = jnp.linalg.eigh(hess)
    return jnp.einsum("kij,kj,klj->kil", vec, jnp.maximum(lam, 0.0), vec)


def _lagrangian_gradients(lin, w_f, w_y, w_z, w_r):
    """Per-block gradients ``[H, n + 9]`` in ``(x_k, u_k)`` of ``w_f . f + w_y . y + w_z . z + w_r . r``,
    from the Jacobians (NumPy in, NumPy out; traceable, for the jitted SQP)."""
    xp = np if isinstance(lin.fx, np.ndarray) else jnp
    gx = (xp.einsum("ki,kij->kj", w_f, lin.fx) + xp.einsum("ki,kij->kj", w_y, lin.yx)
          + xp.einsum("ki,kij->kj", w_z, lin.zx) + xp.einsum("ki,kij->kj", w_r, lin.rx))
    gu = (xp.einsum("ki,kij->kj", w_f, lin.fu) + xp.einsum("ki,kij->kj", w_y, lin.yu)
          + xp.einsum("ki,kij->kj", w_z, lin.zu) + xp.einsum("ki,kij->kj", w_r, lin.ru))
    return xp.concatenate([gx, gu], axis=-1)


def _bfgs_update(B, s, y):
    """Damped (Powell) BFGS per block: ``B [H, m, m]`` for steps ``s [H, m]`` and gradient changes ``y [H, m]``.

    Blocks with a negligible step keep their matrix. NumPy in, NumPy out; traceable (the jitted SQP).
    """
    xp = np if isinstance(B, np.ndarray) else jnp
    Bs = xp.einsum("kij,kj->ki", B, s)
    sBs = xp.sum(s * Bs, axis=-1)
    sy = xp.sum(s * y, axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        damped = sy >= 0.2 * sBs
        theta = xp.where(damped, 1.0, 0.8 * sBs / xp.where(damped, 1.0, sBs - sy))
        r = theta[:, None] * y + (1.0 - theta[:, None]) * Bs
        sr = xp.sum(s * r, axis=-1)
        ok = (sBs > 1e-12 * xp.maximum(1.0, xp.max(sBs))) & (sr > 0)
        upd = (xp.einsum("ki,kj->kij", r, r) / xp.where(ok, sr, 1.0)[:, None, None]
               - xp.einsum("ki,kj->kij", Bs, Bs) / xp.where(ok, sBs, 1.0)[:, None, None])
    return B + xp.where(ok[:, None, None], upd, 0.0)


def next_radius(radius, ratio, step, settings: SqpSettings):
    """The trust radius after a step of max-norm ``step`` whose actual over predicted reduction is ``ratio``:
    halved below ``max(step, radius_min)`` under 0.25, doubled (up to ``radius_max``) over 0.75 when the step
    reached the radius. Traceable (the jitted SQP's, `jbc.solvers.sqp_jit`) and plain floats alike."""
    shrunk = 0.5 * jnp.minimum(radius, jnp.maximum(step, settings.radius_min))
    grown = jnp.minimum(2.0 * radius, settings.radius_max)
    return jnp.where(ratio < 0.25, shrunk, jnp.where((ratio > 0.75) & (step >= 0.99 * radius), grown, radius))


@functools.lru_cache(maxsize=16)
def _layout(horizon: int, n: int, margin, n_r: int = 0) -> BandedLayout:
    return BandedLayout(horizon, n, tank_margin=margin, n_r=n_r)


@functools.lru_cache(maxsize=16)
def _condensed_layout(horizon: int, margin, n_r: int = 0, lags: int | None = None,
                      order: int | None = None) -> CondensedLayout:
    return CondensedLayout(horizon, tank_margin=margin, n_r=n_r, lags=lags, order=order)


@functools.partial(jax.jit, static_argnums=(2,))
def _reduced_linearize(problem, u_c, order):
    return reduced_linearize(problem, u_c, order)[0]


_output_vjp = jax.jit(output_vjp)
_reduced_adjoint = jax.jit(reduced_adjoint)


def _initial_weights(problem: MpcProblem, ev, n: int, xp=np):
    """Multiplier estimates before any QP: ``d|e|/de = sign(e)`` and the penalties' sides for comfort and support
    (``xp``: NumPy, or `jax.numpy` for the jitted SQP)."""
    cfg = problem.config
    low, high = cfg.band
    y, p_grid, r = (xp.asarray(v) for v in (ev.y, ev.p_grid, ev.r))
    w_y = cfg.rho * ((y > high).astype(y.dtype) - (y < low).astype(y.dtype))
    w_z = xp.sign(p_grid)[:, None]
    w_r = -cfg.support_rho * (r < cfg.support_min).astype(y.dtype)
    return xp.zeros((y.shape[0], n), y.dtype), w_y, w_z, w_r


def _bfgs_start(bfgs_init: float, scale, H: int):
    """The first per-block BFGS matrices ``[H, n + 9, n + 9]``: ``bfgs_init * I`` in the QP's scaled variables
    (NumPy in, NumPy out; traceable, for the jitted SQP)."""
    xp = np if isinstance(scale, np.ndarray) else jnp
    d = bfgs_init / xp.concatenate([scale, xp.ones(9, scale.dtype)]) ** 2
    return xp.broadcast_to(xp.diag(d), (H, d.shape[0], d.shape[0]))


def _check_problem(problem: MpcProblem) -> None:
    if not isinstance(problem, MpcProblem):
        raise ValueError(f"solve: problem: expected an MpcProblem, got {type(problem).__name__}")
    if not isinstance(problem.predictor, RecurrentPredictor):
        raise ValueError(f"solve: problem.predictor: the SQP needs a recurrent predictor (a step(state, u) method, "
                         f"jbc.models.protocol.RecurrentPredictor); {type(problem.predictor).__name__} has none")
    dtype = jnp.result_type(problem.disturbances)
    if dtype != jnp.float64:
        raise ValueError(f"solve: problem.disturbances: the SQP needs float64, got {dtype} (enable it with "
                         "jax.config.update('jax_enable_x64', True) in your entry point)")


def solve(problem: MpcProblem, u0=None, *, settings: SqpSettings = SqpSettings()) -> SqpSolution:
    """Solve one MPC problem from the initial controls ``u0 [H, 9]`` (default `default_controls`).

    ``u0`` is projected onto the admissible set first (a non-finite entry takes
    `jbc.constraints.SAFE_ACTION`'s value), and every returned ``u_c`` is in the
    set. Never raises for a solver outcome: a failed QP is reported in ``status``.

    Raises:
      ValueError: a bad problem (not float64, a predictor without ``step``) or ``u0`` of the wrong shape.
    """
    _check_problem(problem)
    tic = time.perf_counter()
    H, cfg = problem.horizon, problem.config
    u0 = default_controls(H) if u0 is None else np.asarray(u0, dtype=np.float64)
    if u0.shape != (H, 9):
        raise ValueError(f"solve: u0: expected shape [{H}, 9] (the horizon's controls), got {list(u0.shape)}")
    times = dict.fromkeys(("model", "derivatives", "qp_build", "qp_solve"), 0.0)

    def timed(part, fn, *args):
        t = time.perf_counter()
        out = jax.block_until_ready(fn(*args))
        times[part] += time.perf_counter() - t
        return out

    u = np.asarray(cfg.admissible.project(jnp.asarray(u0))[0])  # non-finite entries: the safe action's
    ro, ev = timed("model", _evaluate, problem, jnp.asarray(u))
    merit = float(ev.objective)
    backend = settings.backend if settings.backend is not None else default_backend(settings.qp_form)
    form = (_CondensedForm if settings.qp_form == "condensed" else _BandedForm)(problem, settings, timed, u, ro, ev)
    radius = settings.radius
    status, message = Status.MAX_ITERATIONS, f"{settings.max_iter} QPs without meeting the convergence test"
    merits, radii, ratios, qp_iters, iterations = [], [], [], [], 0

    def solve_qp(radius):  # the QP at the current iterate u
        t = time.perf_counter()
        qp = form.qp(u, radius)
        times["qp_build"] += time.perf_counter() - t
        t = time.perf_counter()
        sol = backend.solve(qp)
        times["qp_solve"] += time.perf_counter() - t
        qp_iters.append(int(sol.iterations))
        radii.append(radius)
        return sol

    for _ in range(settings.max_iter):
        sol = solve_qp(radius)
        iterations += 1
        infeasible_in_box = sol.status == Status.PRIMAL_INFEASIBLE
        if infeasible_in_box:
            # u is admissible and inside its own trust region, so the QP has a feasible point: the certificate
            # is the box's or the solver's tolerance, not the problem's. The QP without the box has the
            # problem's hard constraints and decides
            sol = solve_qp(math.inf)
        if sol.status not in (Status.OK, Status.ALMOST_SOLVED):
            status, message = sol.status, f"QP {iterations} failed: {sol.message}"
            if infeasible_in_box:
                message += " (within its trust region and without the trust region too)"
            if iterations > 1:  # the iterate so far is admissible and no worse than the start: keep it
                status = Status.NUMERICAL_ERROR
            merits.append(merit)
            break
        predicted = merit - form.model_value(sol.x, u)
        if predicted <= settings.tol_abs + settings.tol_rel * abs(merit):
            status, message = Status.OK, f"converged: predicted merit reduction {predicted:.3g} after {iterations} QPs"
            merits.append(merit)
            break
        u_new = np.asarray(cfg.admissible.project(jnp.asarray(form.layout.controls(sol.x)))[0])
        ro_new, ev_new = timed("model", _evaluate, problem, jnp.asarray(u_new))
        ratio = (merit - float(ev_new.objective)) / predicted
        ratios.append(ratio)
        step = float(np.max(np.abs(u_new - u)))
        if ratio >= settings.eta:
            form.accept(sol.z, u, u_new, ro_new)
            u, ev, merit = u_new, ev_new, float(ev_new.objective)
        else:
            form.reject(sol.z, u)
        merits.append(merit)
        radius = float(next_radius(radius, ratio, step, settings))
        if radius < settings.radius_min:
            status = Status.OK
            message = f"converged: trust radius {radius:.3g} K below radius_min after {iterations} QPs"
            break
    times["total"] = time.perf_counter() - tic
    return _solution(problem, u, ev, status, message, iterations, times, merits, radii, ratios, qp_iters)


class _BandedForm:
    """The banded QP (`jbc.solvers.banded_qp`): per-block Jacobians, curvature in each block's ``(x_k, u_k)``."""

    def __init__(self, problem, settings, timed, u, ro, ev):
        self.problem, self.settings, self.timed = problem, settings, timed
        H, cfg = problem.horizon, problem.config
        n = int(ro.x.shape[-1])
        self.n = n
        self.layout = _layout(H, n, cfg.admissible.tank_hp_margin_k, int(ro.r.shape[-1]))
        lin = timed("derivatives", _linearize, problem, ro.x, jnp.asarray(u))
        if settings.curvature == "exact":
            B = timed("derivatives", _curvature, problem, ro.x, jnp.asarray(u),
                      *map(jnp.asarray, _initial_weights(problem, ev, n)))
        self.lin = jax.tree_util.tree_map(np.asarray, lin)
        self.scale = state_scale(self.lin)  # the QP's state scaling, fixed for the problem
        if settings.curvature == "bfgs":  # bfgs_init * I in the QP's scaled variables
            B = _bfgs_start(settings.bfgs_init, self.scale, H)
        elif settings.curvature == "none":
            B = np.zeros((H, n + 9, n + 9))
        self.x_bar, self.B = np.asarray(ro.x), np.array(B)

    def qp(self, u, radius):
        cfg = self.problem.config
        return self.layout.build(self.lin, self.x_bar, u, self.B, p_other=np.asarray(self.problem.p_other),
                                 p_pv=np.asarray(self.problem.p_pv), rho=cfg.rho, band=cfg.band, radius=radius,
                                 scale=self.scale, support=(cfg.support_min, cfg.support_rho))

    def model_value(self, x, u) -> float:
        cfg = self.problem.config
        return self.layout.model_value(x, self.x_bar, u, self.B, cfg.rho, self.scale, cfg.support_rho)

    def reject(self, z, u) -> None:
        """Nothing changes for a rejected step (the next QP differs in its trust radius only)."""

    def accept(self, z, u_old, u, ro) -> None:
        """Relinearise at the accepted ``u`` (rollout ``ro``) and update the curvature with the QP's duals ``z``."""
        problem, settings, timed, n = self.problem, self.settings, self.timed, self.n
        w = self.layout.weights(z, self.scale)
        v_old, lin_old = np.concatenate([self.x_bar, u_old], axis=-1), self.lin
        self.x_bar = np.asarray(ro.x)
        self.lin = jax.tree_util.tree_map(np.asarray, timed("derivatives", _linearize, problem, ro.x, jnp.asarray(u)))
        if settings.curvature == "exact":
            self.B = np.asarray(timed("derivatives", _curvature, problem, ro.x, jnp.asarray(u), *map(jnp.asarray, w)))
        elif settings.curvature == "bfgs":  # x_0 is data: its part of block 0 never moves
            step_v = (np.concatenate([self.x_bar, u], axis=-1) - v_old)
            step_v[0, :n] = 0.0
            dgrad = _lagrangian_gradients(self.lin, *w) - _lagrangian_gradients(lin_old, *w)
            dgrad[0, :n] = 0.0
            self.B = _bfgs_update(self.B, step_v, dgrad)


class _CondensedForm:
    """The condensed QP (`jbc.solvers.condensed_qp`): whole-horizon Jacobians (or a reduced recursion),
    damped BFGS on each block's controls with the reduced gradients of the Lagrangian, and, where
    ``jacobian_lags`` or ``reduced_order`` approximates the Jacobians, the correction of the approximated
    part with the last QP's multipliers."""

    def __init__(self, problem, settings, timed, u, ro, ev):
        self.problem, self.settings, self.timed = problem, settings, timed
        H, cfg = problem.horizon, problem.config
        order = settings.reduced_order
        if order is not None:  # at most the state size: the reduction keeps no more (reduction.reduced_linearize)
            order = min(order, int(ro.x.shape[-1]))
        self.order = order
        self.layout = _condensed_layout(H, cfg.admissible.tank_hp_margin_k, int(ro.r.shape[-1]),
                                        settings.jacobian_lags, order)
        self.hl = self._linearize(u)
        self.correction = self._correction(u, _initial_weights(problem, ev, 0)[1:])
        bfgs = settings.curvature == "bfgs"
        self.B = np.broadcast_to((settings.bfgs_init if bfgs else 0.0) * np.eye(9), (H, 9, 9)).copy()

    def _linearize(self, u):
        if self.order is not None:
            return jax.tree_util.tree_map(np.asarray, self.timed("derivatives", _reduced_linearize, self.problem,
                                                                 jnp.asarray(u), self.order))
        return jax.tree_util.tree_map(np.asarray, self.timed("derivatives", _horizon_linearize, self.problem,
                                                             jnp.asarray(u)))

    def _gradient(self, u, w) -> np.ndarray:
        """``J(u)' w [H, 9]``, exact, for the weights ``w = (w_y, w_z, w_r)``."""
        if self.order is None:
            return reduced_gradients(self.hl, *w)
        return np.asarray(self.timed("derivatives", _output_vjp, self.problem, jnp.asarray(u),
                                     jnp.asarray(np.concatenate(w, axis=1))))

    def _correction(self, u, w, gradient=None):
        """``(J - J̃)' w`` at ``u`` (``gradient``: ``J(u)' w`` where already known)."""
        if self.order is None:
            return self.layout.correction(self.hl, *w)
        w_all = jnp.asarray(np.concatenate(w, axis=1))
        gradient = self._gradient(u, w) if gradient is None else gradient
        return gradient - np.asarray(self.timed("derivatives", _reduced_adjoint, self.hl, w_all))

    def qp(self, u, radius):
        cfg = self.problem.config
        return self.layout.build(self.hl, u, self.B, p_other=np.asarray(self.problem.p_other),
                                 p_pv=np.asarray(self.problem.p_pv), rho=cfg.rho, band=cfg.band, radius=radius,
                                 support=(cfg.support_min, cfg.support_rho), correction=self.correction)

    def model_value(self, x, u) -> float:
        cfg = self.problem.config
        return self.layout.model_value(x, u, self.B, cfg.rho, cfg.support_rho, self.correction)

    def reject(self, z, u) -> None:
        """The correction at the same point with the rejected QP's multipliers (as the radius shrinks, those of
        the merit's linearisation at ``u`` itself)."""
        self.correction = self._correction(u, self.layout.weights(z))

    def accept(self, z, u_old, u, ro) -> None:
        w = self.layout.weights(z)
        if self.settings.curvature == "bfgs" and self.order is not None:
            g_old = self._gradient(u_old, w)
        elif self.settings.curvature == "bfgs":
            g_old = reduced_gradients(self.hl, *w)
        self.hl = self._linearize(u)
        g_new = self._gradient(u, w) if self.settings.curvature == "bfgs" else None
        self.correction = self._correction(u, w, g_new)
        if self.settings.curvature == "bfgs":
            self.B = _bfgs_update(self.B, u - u_old, g_new - g_old)


def _solution(problem, u, ev, status, message, iterations, times, merits, radii, ratios, qp_iters) -> SqpSolution:
    hard = problem.config.admissible.violation(u)
    return SqpSolution(u_c=u, status=status, message=message, iterations=iterations,
                       objective=float(ev.objective), grid=float(ev.grid), violation=float(ev.violation),
                       comfort_violation=float(ev.comfort_violation), constraint_violation=hard,
                       support_deficit=float(ev.support_deficit),
                       y=np.asarray(ev.y), z=np.asarray(ev.z), p_grid=np.asarray(ev.p_grid), time_s=dict(times),
                       merits=tuple(merits), radii=tuple(radii), ratios=tuple(ratios), qp_iterations=tuple(qp_iters))

