"""One MPC solve (H = 96): jbc's SQP against CasADi + IPOPT and scipy's SLSQP, and the closed-loop step time.

    python benchmarks/bench_mpc.py [--model PATH] [--repeats 3] [--skip-ipopt] [--skip-slsqp] [--skip-closed-loop]
                                   [--skip-levers] [--support-min S] [--qp-tol T]

The instance: `jbc.experiments.mpc_runs.problem_after_rule_based` at
``"02-10"`` (synthetic Barcelona weather, seed 1; the predictor's state
after 96 blocks of RB 20 on the JAX plant), the paper's problem (grid
exchange plus 100 x the L1 comfort violation of [19, 24] degC, setpoint
ranges and ``sp_tank_i <= sp_hp - 5``). The model: ``--model`` (an
LSS-NL file), else identified here reproducibly (`lssnl_training_set(4000, 1)`,
`fit_lss_nl`; not timed).

Every solver starts from `jbc.solvers.sqp.default_controls` (zones 21,
tanks 40, supply 50 degC; the epigraph and slack variables at their least
feasible values there), the levers' rows of other starts excepted, and
every objective in the table is jbc's `evaluate` at the controls the
solver returned, beside the largest violation of the hard constraints
(ranges and tank rule) by those controls. After the table: for the SQP
rows, the first QP whose iterate is within 5 % of IPOPT's objective.

- jbc SQP (`jbc.solvers.sqp.solve`), curvature BFGS and exact, 12 QPs (the
  paper's budget): median of ``--repeats`` after one call that compiles;
  and to convergence (``max_iter=200, tol_abs=tol_rel=1e-6``), one call.
- The levers for the cold 12-QP objective, each alone, both curvatures,
  median of ``--repeats`` (`starts`): other initial guesses (the
  rule-based plan: zones 0.5 K above the band's floor, tanks 40 degC,
  supply from RB's heating curve of the forecast outdoor temperature; the
  "low" plan: zones at the band's floor, tanks and supply at their
  floors); several starts in one budget (3 QPs from each of the three
  starts, then the remaining 3 from the best by merit, a new `solve`
  there); the initial trust radius 0.5 and 0.25 K; and what reaching 5 %
  costs: radius 0.5 with 24 QPs, and the exact SQP to convergence from
  radius 0.5.
- CasADi + IPOPT, exact Hessian (CasADi's AD), default tolerances,
  ``max_iter`` 3000, one solve. The smooth NLP: controls, the model's
  states as variables (multiple shooting; states rescaled by the largest
  one-block effect of the controls, the scaling of jbc's QPs: the model's
  own N4SID basis has ``|B| ~ 1e7``, ``|C| ~ 1e-8``, and IPOPT reports the
  problem infeasible in it), the output and RBF ridge as one CasADi MX
  `Function` of a block mapped over the 96 blocks, epigraph variables
  ``t_k >= +-(p_other + z_k - p_pv)`` and slacks ``s >= 0``,
  ``s >= lb - y``, ``s >= y - ub``. The graph construction is timed apart.
- scipy ``minimize(method="SLSQP")``, ``maxiter=12``, on the same epigraph
  NLP without states (its QPs are dense): exact derivatives from JAX, jitted
  (``jax.grad`` of the objective, ``jax.jacrev`` of the RBF output in the
  controls per call, the zone temperatures' Jacobian, which is constant as
  the model is linear there, by ``jax.jacfwd`` once per solve, inside its time).
- The closed loop: `jbc.control.mpc.MpcController` (BFGS, 12 QPs, warm
  started) on the JAX plant from ``"02-11"``, 96 recorded blocks after 192
  warm-up blocks (the first 96 rule-based while the controller fills its
  past): the per-step ``solve_time_s``. With ``--support-min S`` the same
  closed loop runs again with the support guard (``MpcConfig(support_min=S)``)
  and the two medians are compared as a ratio measured in one run; with ``--qp-tol T``, again with
  Clarabel's tolerances at ``T``.
"""

from __future__ import annotations

import argparse
import collections
import datetime
import platform
import statistics
import time

import jax
import numpy as np

H = 96
CONVERGED = {"max_iter": 200, "tol_abs": 1e-6, "tol_rel": 1e-6}


def objective(problem, u) -> float:
    return parts(problem, u)[0]


def parts(problem, u) -> tuple[float, float, float]:
    """jbc's ``(objective, grid, violation)`` at ``u [H, 9]``."""
    from jbc.solvers.mpc_problem import evaluate

    ev = evaluate(problem, jax.numpy.asarray(u))
    return float(ev.objective), float(ev.grid), float(ev.violation)


def initial_point(problem):
    """``(u0 [H, 9], y0 [H, 8], p_grid0 [H], s0 [H, 8])`` at jbc's cold start."""
    from jbc.solvers.mpc_problem import evaluate
    from jbc.solvers.sqp import default_controls

    u0 = default_controls(H)
    ev = evaluate(problem, jax.numpy.asarray(u0))
    lo, hi = problem.config.band
    y0 = np.asarray(ev.y)
    return u0, y0, np.asarray(ev.p_grid), np.maximum(0.0, lo - y0) + np.maximum(0.0, y0 - hi)


# ---------------------------------------------------------------------------------------------- jbc SQP

def run_sqp(problem, repeats):
    from jbc.solvers.sqp import SqpSettings, solve

    rows = {}
    for curv in ("bfgs", "exact"):
        settings = SqpSettings(curvature=curv)
        solve(problem, settings=settings)  # compiles
        times, sol = [], None
        for _ in range(repeats):
            sol = solve(problem, settings=settings)
            times.append(sol.time_s["total"])
        rows[f"jbc SQP, {curv}, 12 QPs"] = {"u": sol.u_c, "iterations": sol.iterations,
                                            "time": statistics.median(times), "times": times,
                                            "status": sol.status.name, "parts": sol.time_s}
    for curv in ("bfgs", "exact"):
        sol = solve(problem, settings=SqpSettings(curvature=curv, **CONVERGED))
        rows[f"jbc SQP, {curv}, to convergence"] = {"u": sol.u_c, "iterations": sol.iterations,
                                                    "time": sol.time_s["total"], "times": [sol.time_s["total"]],
                                                    "status": sol.status.name, "parts": sol.time_s,
                                                    "message": sol.message, "merits": sol.merits}
    return rows


def starts(problem) -> dict:
    """The initial guesses ``{name: u0 [H, 9]}`` the levers compare (`solve` projects each onto the set)."""
    from jbc.constraints import LOWER
    from jbc.control.rule_based import RuleBased
    from jbc.signals import DISTURBANCES
    from jbc.solvers.sqp import default_controls

    floor = problem.config.band[0]
    t_out = problem.disturbances[:, DISTURBANCES.index("t_out")]
    low = np.tile(LOWER, (H, 1))
    low[:, :4] = floor
    rule = np.asarray(RuleBased(zone_setpoint_c=floor + 0.5).controls(t_out))
    return {"default": default_controls(H), "rule-based": rule, "low": low}


def multi_start(problem, settings, u0s, per_start: int):
    """``per_start`` QPs from each of ``u0s``, then the rest of ``settings.max_iter`` from the best by merit."""
    import dataclasses

    from jbc.solvers.sqp import solve

    runs = [solve(problem, u0, settings=dataclasses.replace(settings, max_iter=per_start)) for u0 in u0s]
    best = min(runs, key=lambda s: s.objective)
    rest = settings.max_iter - per_start * len(u0s)
    if rest > 0:
        runs.append(best := solve(problem, best.u_c, settings=dataclasses.replace(settings, max_iter=rest)))
    parts = {k: sum(s.time_s[k] for s in runs) for k in best.time_s}
    return best, sum(s.iterations for s in runs), parts


def run_levers(problem, repeats):
    """The rows of the levers for the cold 12-QP objective (module docstring)."""
    from jbc.solvers.sqp import SqpSettings, solve

    plans = starts(problem)
    rows = {}
    for curv in ("bfgs", "exact"):
        cases = {f"start {name}": (lambda u0=u0: solve(problem, u0, settings=SqpSettings(curvature=curv)))
                 for name, u0 in plans.items() if name != "default"}
        cases["3 starts x 3 QPs, then 3 from the best"] = lambda: multi_start(
            problem, SqpSettings(curvature=curv), list(plans.values()), 3)
        for r, n in ((0.5, 12), (0.25, 12), (0.5, 24)):
            cases[f"radius {r}, {n} QPs"] = lambda r=r, n=n: solve(problem, settings=SqpSettings(
                curvature=curv, radius=r, max_iter=n))
        for name, run in cases.items():
            times = []
            for _ in range(repeats):
                out = run()
                sol, iterations, parts = out if isinstance(out, tuple) else (out, out.iterations, out.time_s)
                times.append(parts["total"])
            rows[f"jbc SQP, {curv}, {name}"] = {"u": sol.u_c, "iterations": iterations, "times": times,
                                                "time": statistics.median(times), "status": sol.status.name,
                                                "parts": parts, "merits": sol.merits}
    sol = solve(problem, settings=SqpSettings(curvature="exact", radius=0.5, **CONVERGED))
    rows["jbc SQP, exact, radius 0.5, to convergence"] = {
        "u": sol.u_c, "iterations": sol.iterations, "time": sol.time_s["total"], "times": [sol.time_s["total"]],
        "status": sol.status.name, "parts": sol.time_s, "message": sol.message, "merits": sol.merits}
    return rows


# ---------------------------------------------------------------------------------------------- IPOPT

def casadi_nlp(problem):
    """The smooth NLP in CasADi: ``(nlp dict, bounds dict, x0 of the cold start, state scale)``."""
    import casadi as ca

    from jbc.constraints import HP_INDEX, TANK_INDICES

    m = problem.predictor
    if m.memory_blocks or np.ndim(m.ridge.coef):
        raise ValueError("the CasADi NLP writes the paper's LSS-NL only (no memory, no linear ridge mean); "
                         "run with --skip-ipopt for this model")
    A, B, C, D = (np.asarray(getattr(m.linear, k)) for k in "ABCD")
    mu_u, sg_u = np.asarray(m.u_scaler.mean), np.asarray(m.u_scaler.scale)
    mu_y, sg_y = np.asarray(m.y_scaler.mean), np.asarray(m.y_scaler.scale)
    r = m.ridge
    Xtr, coef, gamma = np.asarray(r.x_train), np.asarray(r.dual_coef)[:, 0], float(r.gamma)
    mu_w, sg_w = np.asarray(r.x_scaler.mean), np.asarray(r.x_scaler.scale)
    unc, p_other, p_pv = (np.asarray(a) for a in (problem.disturbances, problem.p_other, problem.p_pv))
    low, high = problem.config.band
    rho = problem.config.rho
    n = A.shape[0]
    # states in units of the controls' largest one-block effect (jbc.solvers.banded_qp.state_scale)
    scale = np.max(np.abs(B[:, :9] / sg_u[:9]), axis=1)
    A, B, C = A * scale[None, :] / scale[:, None], B / scale[:, None], C * scale[None, :]
    x_init = np.asarray(problem.state) / scale

    # one block's RBF ridge on standardised features w_s [20] (the norm expansion, as jbc's kernel)
    w_s = ca.MX.sym("w_s", Xtr.shape[1])
    d2 = ca.DM(np.sum(Xtr ** 2, axis=1)) - 2.0 * ca.mtimes(ca.DM(Xtr), w_s) + ca.sumsqr(w_s)
    ridge = ca.Function("ridge", [w_s], [ca.dot(ca.DM(coef), ca.exp(-gamma * d2))]).map(H)

    nv = 9 * H + n * (H - 1) + H + 8 * H
    v = ca.MX.sym("v", nv)
    i_x, i_t, i_s = 9 * H, 9 * H + n * (H - 1), 9 * H + n * (H - 1) + H
    U = ca.reshape(v[:i_x], 9, H)  # column k: block k
    Xv = ca.reshape(v[i_x:i_t], n, H - 1)  # x_1 .. x_{H-1} (x_0 is the problem's state)
    T = v[i_t:i_s]
    S = ca.reshape(v[i_s:], 8, H)

    def col(a):
        return ca.repmat(ca.DM(a), 1, H)

    X = ca.horzcat(ca.DM(x_init), Xv)
    Uf = ca.vertcat(U, ca.DM(unc.T))
    Us = (Uf - col(mu_u)) / col(sg_u)
    Y = (ca.mtimes(ca.DM(C), X) + ca.mtimes(ca.DM(D), Us)) * col(sg_y) + col(mu_y)
    Z = ridge((ca.vertcat(Uf, Y) - col(mu_w)) / col(sg_w)).T
    dyn = Xv - (ca.mtimes(ca.DM(A), X[:, :H - 1]) + ca.mtimes(ca.DM(B), Us[:, :H - 1]))
    pg = ca.DM(p_other) + Z - ca.DM(p_pv)
    tanks = U[[int(k) for k in TANK_INDICES], :] - ca.repmat(U[HP_INDEX, :], 4, 1)
    g = ca.vertcat(ca.vec(dyn), T - pg, T + pg, ca.vec(S - (low - Y)), ca.vec(S - (Y - high)), ca.vec(tanks))
    f = ca.sum1(T) + rho * ca.sum1(ca.vec(S))

    lo, hi = (np.asarray(b) for b in problem.config.admissible.bounds())
    margin = problem.config.admissible.tank_hp_margin_k
    nd, inf = n * (H - 1), np.inf
    bounds = {"lbx": np.r_[np.tile(lo, H), -inf * np.ones(nd + H), np.zeros(8 * H)],
              "ubx": np.r_[np.tile(hi, H), inf * np.ones(nd + H + 8 * H)],
              "lbg": np.r_[np.zeros(nd + 18 * H), -inf * np.ones(4 * H)],
              "ubg": np.r_[np.zeros(nd), inf * np.ones(18 * H), -margin * np.ones(4 * H)]}

    u0, _, pg0, s0 = initial_point(problem)
    x, xs = x_init, []
    for k in range(H - 1):
        x = A @ x + B @ ((np.r_[u0[k], unc[k]] - mu_u) / sg_u)
        xs.append(x)
    v0 = np.r_[u0.reshape(-1), np.concatenate(xs), np.abs(pg0), s0.reshape(-1)]
    return {"x": v, "f": f, "g": g}, bounds, v0


def run_ipopt(problem):
    import casadi as ca

    t = time.perf_counter()
    nlp, bounds, v0 = casadi_nlp(problem)
    solver = ca.nlpsol("ipopt", "ipopt", nlp, {"ipopt.print_level": 0, "print_time": False,
                                               "ipopt.max_iter": 3000, "ipopt.sb": "yes"})
    build = time.perf_counter() - t
    t = time.perf_counter()
    sol = solver(x0=v0, **bounds)
    elapsed = time.perf_counter() - t
    st = solver.stats()
    callbacks = sum(v for k, v in st.items() if k.startswith("t_wall_nlp_"))
    u = np.asarray(sol["x"]).ravel()[:9 * H].reshape(H, 9)
    return {"u": u, "iterations": int(st["iter_count"]), "time": elapsed, "times": [elapsed],
            "status": st["return_status"], "build": build, "callbacks": callbacks, "hess": st["t_wall_nlp_hess_l"],
            "jac": st["t_wall_nlp_jac_g"], "nlp_objective": float(sol["f"])}


# ---------------------------------------------------------------------------------------------- SLSQP

def run_slsqp(problem, maxiter=12):
    import jax.numpy as jnp
    from scipy.optimize import Bounds, minimize

    from jbc.constraints import HP_INDEX, TANK_INDICES

    low, high = problem.config.band
    rho = problem.config.rho
    margin = problem.config.admissible.tank_hp_margin_k
    nu = 9 * H

    def outputs(u_flat):
        u = u_flat.reshape(H, 9)
        return problem.predictor.predict(problem.state, jnp.concatenate([u, problem.disturbances], axis=-1))

    def f(v):
        return jnp.sum(v[nu:nu + H]) + rho * jnp.sum(v[nu + H:])

    def c(v):  # >= 0
        u, t, s = v[:nu].reshape(H, 9), v[nu:nu + H], v[nu + H:].reshape(H, 8)
        y, z = outputs(v[:nu])
        pg = problem.p_other + z[:, 0] - problem.p_pv
        tank = u[:, HP_INDEX:HP_INDEX + 1] - margin - u[:, int(TANK_INDICES[0]):int(TANK_INDICES[-1]) + 1]
        return jnp.concatenate([t - pg, t + pg, (s - (low - y)).ravel(), (s - (y - high)).ravel(), tank.ravel()])

    f_j, df_j, c_j = jax.jit(f), jax.jit(jax.grad(f)), jax.jit(c)
    dz_j = jax.jit(jax.jacrev(lambda u: outputs(u)[1][:, 0]))  # [H, 9H]
    dy_j = jax.jit(jax.jacfwd(lambda u: outputs(u)[0].ravel()))  # [8H, 9H], constant (linear model)

    u0, _, pg0, s0 = initial_point(problem)
    v0 = np.r_[u0.ravel(), np.abs(pg0), s0.ravel()]
    for fn, arg in ((f_j, v0), (df_j, v0), (c_j, v0), (dz_j, v0[:nu]), (dy_j, v0[:nu])):
        jax.block_until_ready(fn(arg))  # compile, untimed

    ns, nt = 8 * H, H
    lo, hi = (np.asarray(b) for b in problem.config.admissible.bounds())
    box = Bounds(np.r_[np.tile(lo, H), -np.inf * np.ones(nt), np.zeros(ns)],
                 np.r_[np.tile(hi, H), np.inf * np.ones(nt + ns)])
    calls = collections.Counter()
    jax_s = [0.0]

    def timed(name, fn, x):
        t = time.perf_counter()
        out = np.asarray(fn(x))
        jax_s[0] += time.perf_counter() - t
        calls[name] += 1
        return out

    t0 = time.perf_counter()
    dy = timed("dy", dy_j, v0[:nu])
    # the constant rows of the constraint Jacobian; the grid rows get -dz and +dz per call
    J0 = np.zeros((2 * nt + 2 * ns + 4 * H, nu + nt + ns))
    J0[:nt, nu:nu + nt] = J0[nt:2 * nt, nu:nu + nt] = np.eye(nt)
    J0[2 * nt:2 * nt + ns, nu + nt:] = J0[2 * nt + ns:2 * nt + 2 * ns, nu + nt:] = np.eye(ns)
    J0[2 * nt:2 * nt + ns, :nu], J0[2 * nt + ns:2 * nt + 2 * ns, :nu] = dy, -dy
    for k in range(H):
        for j, ti in enumerate(TANK_INDICES):
            J0[2 * nt + 2 * ns + 4 * k + j, 9 * k + HP_INDEX] = 1.0
            J0[2 * nt + 2 * ns + 4 * k + j, 9 * k + int(ti)] = -1.0

    def jac(v):
        dz = timed("dz", dz_j, v[:nu])
        J = J0.copy()
        J[:nt, :nu], J[nt:2 * nt, :nu] = -dz, dz
        return J

    res = minimize(lambda v: float(timed("f", f_j, v)), v0, jac=lambda v: timed("df", df_j, v), method="SLSQP",
                   bounds=box, constraints=[{"type": "ineq", "fun": lambda v: timed("c", c_j, v), "jac": jac}],
                   options={"maxiter": maxiter})
    elapsed = time.perf_counter() - t0
    return {"u": res.x[:nu].reshape(H, 9), "iterations": int(res.nit), "time": elapsed, "times": [elapsed],
            "status": f"{res.status}: {res.message}", "jax_s": jax_s[0], "calls": dict(calls),
            "nlp_violation": float(max(0.0, -np.min(np.asarray(c_j(res.x)))))}


# ---------------------------------------------------------------------------------------------- closed loop

def run_closed_loop_steps(model, weather, support_min: float = 0.0, qp_tol: float | None = None):
    import dataclasses

    from jbc.control import run_closed_loop
    from jbc.control.mpc import MpcController
    from jbc.sims.plant import JaxPlant
    from jbc.solvers import MpcConfig
    from jbc.solvers.sqp import SqpSettings, default_backend
    from jbc.status import Status

    t = time.perf_counter()
    backend = default_backend()
    if qp_tol is not None:
        backend = dataclasses.replace(backend, tol_gap_abs=qp_tol, tol_gap_rel=qp_tol, tol_feas=qp_tol)
    controller = MpcController(model, config=MpcConfig(support_min=support_min),
                               settings=SqpSettings(backend=backend))
    res = run_closed_loop(controller, JaxPlant(), weather, start="02-11", n_blocks=96, warmup_blocks=192)
    wall = time.perf_counter() - t
    tr = res.trajectory
    st = np.asarray(tr["solve_time_s"])

    def count(channel):
        return dict(collections.Counter(Status(int(s)).name for s in np.asarray(tr[channel])))

    return {"median": float(np.median(st)), "p95": float(np.percentile(st, 95)), "max": float(np.max(st)),
            "iterations": float(np.median(np.asarray(tr["iterations"]))), "status": count("status"),
            "solver_status": count("solver_status"), "wall": wall}


# ---------------------------------------------------------------------------------------------- main

def bench_model(path: str | None):
    """``(model, description)``: the LSS-NL file at ``path``, else one identified reproducibly
    (`lssnl_training_set(4000, 1)`, `fit_lss_nl`); the MPC benchmarks' ``--model``."""
    if path:
        from jbc.models import load_lss_nl

        return load_lss_nl(path)[0], path
    from jbc.experiments.datasets import lssnl_training_set
    from jbc.models import fit_lss_nl

    traj, _ = lssnl_training_set(4000, 1, progress=False)
    return fit_lss_nl(traj)[0], "identified here: lssnl_training_set(4000, 1), fit_lss_nl"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", help="an LSS-NL model file (default: identify one, lssnl_training_set(4000, 1))")
    ap.add_argument("--repeats", type=int, default=3, help="timed calls of each 12-QP SQP (median)")
    ap.add_argument("--skip-ipopt", action="store_true")
    ap.add_argument("--skip-slsqp", action="store_true")
    ap.add_argument("--skip-closed-loop", action="store_true")
    ap.add_argument("--skip-levers", action="store_true", help="skip the rows of the levers for the 12-QP objective")
    ap.add_argument("--support-min", type=float, default=0.0,
                    help="also time the closed loop with this support guard (MpcConfig.support_min)")
    ap.add_argument("--qp-tol", type=float,
                    help="also time the closed loop with Clarabel's three tolerances at this value (default 1e-8)")
    args = ap.parse_args(argv)
    jax.config.update("jax_enable_x64", True)

    from jbc.experiments.mpc_runs import problem_after_rule_based
    from jbc.sims.weather import synthetic_weather

    t = time.perf_counter()
    model, model_text = bench_model(args.model)
    weather = synthetic_weather("barcelona", seed=1, years=1)
    problem = problem_after_rule_based(model, weather, start="02-10")
    setup = time.perf_counter() - t
    u0 = initial_point(problem)[0]

    rows = run_sqp(problem, args.repeats)
    if not args.skip_levers:
        rows.update(run_levers(problem, args.repeats))
    if not args.skip_ipopt and (model.memory_blocks or np.ndim(model.ridge.coef)):
        print("IPOPT skipped: the CasADi NLP writes the paper's LSS-NL only (no memory, no linear ridge mean)")
    elif not args.skip_ipopt:
        rows["CasADi + IPOPT, exact Hessian"] = run_ipopt(problem)
    if not args.skip_slsqp:
        rows["scipy SLSQP, 12 iterations"] = run_slsqp(problem)
    loop = None if args.skip_closed_loop else run_closed_loop_steps(model, weather)
    guarded = run_closed_loop_steps(model, weather, args.support_min) if loop and args.support_min > 0 else None
    loose = run_closed_loop_steps(model, weather, qp_tol=args.qp_tol) if loop and args.qp_tol else None

    import casadi
    import scipy

    ip = rows.get("CasADi + IPOPT, exact Hessian")
    for r in rows.values():
        r["objective"], r["grid"], r["violation"] = parts(problem, r["u"])
        r["hard"] = problem.config.admissible.violation(r["u"])
    print(f"{datetime.date.today()}, {platform.machine()}, {platform.processor() or '?'}, Python "
          f"{platform.python_version()}, jax {jax.__version__}, casadi {casadi.__version__}, "
          f"scipy {scipy.__version__}, "
          f"float64; model: {model_text}; instance problem_after_rule_based(start='02-10'), H = {H}; cold start "
          f"default_controls (objective {objective(problem, u0):.2f}); setup {setup:.0f} s (untimed)")
    print(f"jbc SQP 12-QP times: median of {args.repeats} after a compiling call; the rest: one call each\n")
    print("| solver | iterations | objective | objective / IPOPT's | time (s) | speed-up (IPOPT's time / time) "
          "| max hard-constraint violation (K) |")
    print("|---|---|---|---|---|---|---|")
    for name, r in rows.items():
        ratio = f"{r['objective'] / ip['objective']:.3f}" if ip else "-"
        speed = f"{ip['time'] / r['time']:.1f}x" if ip else "-"
        print(f"| {name} | {r['iterations']} | {r['objective']:.2f} | {ratio} | {r['time']:.2f} | {speed} "
              f"| {r['hard']:.1e} |")
    print()
    for name, r in rows.items():
        extra = ""
        if "parts" in r:
            extra = ", ".join(f"{k} {v:.2f}" for k, v in r["parts"].items() if k != "total")
            extra = f"last call's parts (s): {extra}; all times {[round(x, 2) for x in r['times']]}"
            if "message" in r:
                extra += f"; {r['message']}"
        elif "build" in r:
            extra = (f"CasADi graph and solver construction {r['build']:.2f} s (not in the time); of the solve, "
                     f"{r['callbacks']:.1f} s in CasADi's function and derivative evaluations (Hessian "
                     f"{r['hess']:.1f} s, constraint Jacobian {r['jac']:.1f} s), {r['time'] - r['callbacks']:.1f} s "
                     f"in IPOPT itself; IPOPT's own objective {r['nlp_objective']:.4f}")
        elif "jax_s" in r:
            extra = (f"{r['jax_s']:.1f} s in the JAX callbacks {r['calls']}, {r['time'] - r['jax_s']:.1f} s in SLSQP "
                     f"itself; largest violation of the NLP's constraints at its point {r['nlp_violation']:.3g}")
        print(f"- {name}: grid {r['grid']:.2f} kW-blocks + 100 x comfort violation {r['violation']:.4f} K-blocks; "
              f"status {r['status']}; {extra}")
    if ip:
        print("\n|u - u_IPOPT| (K), mean / largest, per solver: "
              + ", ".join(f"{name}: {np.mean(np.abs(r['u'] - ip['u'])):.2f} / {np.max(np.abs(r['u'] - ip['u'])):.2f}"
                          for name, r in rows.items() if r is not ip))
        # is IPOPT's point a stationary point for the SQP too? (a warm start there)
        from jbc.solvers.sqp import SqpSettings, solve

        lo, hi = (np.asarray(b) for b in problem.config.admissible.bounds())
        warm = solve(problem, np.clip(ip["u"], lo, hi), settings=SqpSettings(curvature="exact", **CONVERGED))
        hits = {name: next((i + 1 for i, m in enumerate(r["merits"]) if m <= 1.05 * ip["objective"]), None)
                for name, r in rows.items() if "merits" in r}
        print("the first QP whose iterate is within 5 % of IPOPT's objective: "
              + ", ".join(f"{name}: {hit}" for name, hit in hits.items() if hit) + "; none in the other SQP rows")
        print(f"jbc SQP (exact, to convergence) warm-started at IPOPT's solution: objective {warm.objective:.4f} after "
              f"{warm.iterations} QPs, largest move {np.max(np.abs(warm.u_c - ip['u'])):.3f} K ({warm.message})")
    if loop:
        print(f"\nclosed loop (MpcController: BFGS, 12 QPs, warm start; JAX plant, 02-11, 96 recorded blocks after 192 "
              f"warm-up): solve_time_s median {loop['median']:.3f} s, 95th percentile {loop['p95']:.3f} s, max "
              f"{loop['max']:.3f} s; median SQP iterations {loop['iterations']:.0f}; status {loop['status']}, solver "
              f"status {loop['solver_status']}; wall {loop['wall']:.0f} s for all 288 blocks")
    if guarded:
        print(f"the same with support_min {args.support_min:g}: solve_time_s median {guarded['median']:.3f} s "
              f"({guarded['median'] / loop['median']:.2f}x unguarded), 95th percentile {guarded['p95']:.3f} s; "
              f"median SQP iterations {guarded['iterations']:.0f}; solver status {guarded['solver_status']}")
    if loose:
        print(f"the same with Clarabel's tolerances at {args.qp_tol:g}: solve_time_s median {loose['median']:.3f} s "
              f"({loose['median'] / loop['median']:.2f}x), 95th percentile {loose['p95']:.3f} s; median SQP "
              f"iterations {loose['iterations']:.0f}; solver status {loose['solver_status']}")


if __name__ == "__main__":
    main()
