"""Gradients of closed-loop KPIs with respect to a heating curve, through the plant and the controller.

A rule-based controller sets the heat-pump supply temperature from the
outdoor temperature with a heating curve,
``sp_hp = clip(offset_c + slope * t_out, 40, 55)``. How do the period's
mean grid exchange ``P = mean |p_el - p_pv|`` (kW) and comfort violation
``C`` (K, paper section 5) change with ``offset_c`` and ``slope``? Plant
and controller are pure JAX, so the whole closed loop is one ``lax.scan``
(`jbc.control.runner.rollout`) and ``jax.grad`` goes through it: through
the controller's curve, every 3-minute plant step (fan coils, heat pump,
loop, tanks, zones) and the KPIs. The example

1. computes both gradients at the default curve (offset 55 degC, slope
   -0.75, as in the EnergyPlus traces);
2. checks them against central finite differences with tiny steps, and
   against the KPIs' trend: the least-squares line through ``--scan-points``
   runs across a change of the curve a designer would make (+-0.25 K of
   supply temperature), with its standard error and the runs' scatter
   about it;
3. runs a few ``optax.adam`` steps on the curve that lower the weighted
   objective ``J = P + rho C``;
4. computes the gradients for 32 plant variants at once with ``jax.vmap``
   over a stacked batch of `jbc.sims.plant.JaxPlant` (a ``JaxPlant`` is a
   pytree): infiltration, window conductance and thermal mass each scaled
   by a random factor, as for an uncertain envelope.

Why ``switch_width_k > 0``. With exact thermostats (``--switch-width 0``)
each fan coil is on or off, and a room keeps its temperature by *when* its
thermostat switches: a hotter supply heats faster and the thermostat
switches off sooner. A switching time moves in jumps of one 3-minute plant
step, so the KPIs are sawtooths of the curve's parameters: between two
jumps C falls with the slope the gradient reports (correctly: central
differences with 1e-6 K steps agree with it to round-off), and each jump
gives the fall back. The exact plant's gradient is the slope of one tooth,
not the KPI's trend. The second run quoted below shows it, over one day:
dC/d offset_c is -0.957 /K by the gradient and by the small steps, while
the line through 41 runs across +-0.25 K falls by -0.046 +- 0.018 /K and
the runs scatter 0.016 K about it (the gradient's slope would move C by
+-0.24 K over that span). `jbc.sims.plant.PlantParams.switch_width_k`
(> 0, in K) replaces each thermostat by its mean duty cycle, a logistic of
the room temperature: the compensation becomes a smooth feedback and C a
smooth function of the curve, whose trend is its gradient (trend / gradient
1.00 and 0.99 in the first run quoted, scatter 1e-3 K). The tank and
immersion-heater switches stay exact (the plant's choice: relaxed, their
tangent dynamics are unstable), so P keeps jumps where a tank switch moves
by one 3-minute step (scatter 0.02 kW over one day, so its trend there is
known to 50-80 % only; longer periods average the jumps out): P's gradient
is its derivative between those jumps, which the small steps reproduce.

What depends on the plant parameters. `jbc.sims.plant.JaxPlant.reset`
turns the weather into per-step drivers (solar gains through the windows,
internal gains, PV, hot-water draws); they depend on window areas and
shading, floor areas and the PV system, not on infiltration, window
conductance or mass capacity. So all variants share one episode (its
starting state is the nominal plant's after one block; every variant then
runs the same closed-loop warm-up days before the recorded period).

Cost: the first gradient and the first ``vmap`` call compile one program
each (the run prints their times; about half a minute each on 2 CPU
cores); every other value and gradient reuses the first program.

Run from the repository root::

    python examples/differentiable_closed_loop.py              # a month: 30 days from 1 February
    python examples/differentiable_closed_loop.py --days 7 --variants 8 --rho 2

``python examples/differentiable_closed_loop.py --days 1 --warmup-days 1 --steps 2 --variants 4
--scan-points 5`` printed (float64; the relaxed plant)::

    grid exchange P (kW)       =   5.0509   d/d offset_c +0.07825 /K   d/d slope +0.38248 /(K/K)
    comfort violation C (K)    =   1.5274   d/d offset_c -0.07397 /K   d/d slope -0.54924 /(K/K)
    grid exchange P (kW)       offset_c     +0.07825    +0.07825    +0.13755   0.07398       1.76  2.27e-02
    grid exchange P (kW)       slope        +0.38248    +0.38248    +0.52235   0.42954       1.37  1.32e-02
    comfort violation C (K)    offset_c     -0.07397    -0.07397    -0.07384   0.00395       1.00  1.21e-03
    comfort violation C (K)    slope        -0.54924    -0.54924    -0.54600   0.02582       0.99  7.91e-04
    step 2: J 12.1643  (P 5.1353 kW, C 1.4058 K)  offset 55.998 degC, slope -0.6502
    P (kW)           +5.0509   +5.1843    0.5834   +4.5624   +6.1157
    dC/d offset_c    -0.0740   -0.0745    0.0077   -0.0858   -0.0654

``python examples/differentiable_closed_loop.py --switch-width 0 --days 1 --warmup-days 1 --steps 0
--variants 0 --scan-points 41`` printed (float64; exact thermostats)::

    comfort violation C (K)    =   2.2855   d/d offset_c -0.95668 /K   d/d slope -6.74374 /(K/K)
    comfort violation C (K)    offset_c     -0.95668    -0.95668    -0.04616   0.01752       0.05  1.62e-02
    comfort violation C (K)    slope        -6.74374    -6.74374    -0.40552   0.19521       0.06  1.80e-02
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jbc import calendar, signals
from jbc.control.rule_based import HeatingCurve, RuleBased
from jbc.control.runner import rollout
from jbc.eval.kpi import control_kpis_from_arrays
from jbc.sims.interface import CONTROL_STEP_S
from jbc.sims.plant import PLANT_CHANNELS, JaxPlant, default_params
from jbc.sims.weather import synthetic_weather

BLOCKS_PER_DAY = 96
T_ZONE = np.array([PLANT_CHANNELS.index(c) for c in signals.OUTPUTS])
P_EL, P_PV, P_TH = (PLANT_CHANNELS.index(c) for c in ("p_el", "p_pv", "p_th"))
KPI_NAMES = ("grid exchange P (kW)", "comfort violation C (K)")
PARAM_NAMES = ("offset_c", "slope")
# Constants are NumPy float64 (made at import, before main turns float64 on in JAX).
#: Weights that pick one KPI out of ``weights @ [P, C]``.
GRID, COMFORT = np.array([1.0, 0.0]), np.array([0.0, 1.0])
#: Units of the optimised parameters: Adam moves each by about ``lr`` of its unit per step.
UNITS = np.array([1.0, 0.1])  # K for the offset, 0.1 K/K for the slope (0.1 K/K moves sp_hp ~1 K at 10 degC)
#: Bounds of the optimised curve: `HeatingCurve`'s slope range [-5, 0]; the offset is free (the curve's
#: clip keeps sp_hp within [40, 55] degC), the bounds only keep it finite.
LOWER, UPPER = np.array([0.0, -5.0]), np.array([100.0, 0.0])
#: Small central-difference steps (offset K, slope K/K): both move sp_hp by about 1e-6 K at 10 degC outdoors,
#: far below the spacing of the tank switches' jumps (~1e-3 K over 3 days, closer over longer periods) and far
#: above float64 round-off. Steps of 1e-3 K and more can straddle a jump (the FD then reads jump / (2 h)).
SMALL_STEPS = (1e-6, 1e-7)
#: Half-widths of the scan that moves sp_hp by about +-0.25 K: the change a controller designer would make.
QUARTER_STEPS = (0.25, 0.025)


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--start", default="02-01", help="first recorded day, MM-DD local time (default 02-01)")
    p.add_argument("--days", type=float, default=30.0, help="recorded days (default 30: a month)")
    p.add_argument("--warmup-days", type=float, default=2.0,
                   help="closed-loop days before --start, not in the KPIs (default 2)")
    p.add_argument("--zone-setpoint", type=float, default=19.0,
                   help="thermostat setpoint of every apartment, degC (default 19: RB 19, which violates comfort "
                        "at times, so C has a gradient)")
    p.add_argument("--switch-width", type=float, default=0.2,
                   help="PlantParams.switch_width_k, K (default 0.2; > 0 for a differentiable plant)")
    p.add_argument("--rho", type=float, default=5.0,
                   help="weight of the comfort violation in J = P + rho C, kW/K (default 5: with comfort weighted "
                        "lightly, the jumps of P where a tank switch moves can outweigh an Adam step's gain)")
    p.add_argument("--steps", type=int, default=3, help="optax.adam steps (default 3)")
    p.add_argument("--lr", type=float, default=0.5,
                   help="Adam learning rate in the parameters' units (1 K, 0.1 K/K; default 0.5)")
    p.add_argument("--variants", type=int, default=32, help="plant variants under jax.vmap (default 32; 0: skip)")
    p.add_argument("--spread", type=float, default=0.2,
                   help="log-normal spread of the variants' envelope multipliers (default 0.2)")
    p.add_argument("--seed", type=int, default=0, help="seed of the weather and of the variants (default 0)")
    p.add_argument("--scan-points", type=int, default=9,
                   help="KPI evaluations per parameter across +-0.25 K of sp_hp for the trend (default 9, >= 3)")
    args = p.parse_args(argv)
    if args.scan_points < 3:
        p.error(f"--scan-points: expected at least 3 (a line and its scatter), got {args.scan_points}")
    return args


def line_fit(t, k):
    """Least-squares slopes of ``k [N, m]`` on ``t [N]``: ``(slope [m], standard error [m], rms residual [m])``."""
    t, k = np.asarray(t, float), np.asarray(k, float)
    dt = t - t.mean()
    slope = dt @ (k - k.mean(0)) / (dt @ dt)
    resid = k - k.mean(0) - np.outer(dt, slope)
    ss = np.sum(resid ** 2, axis=0)
    return slope, np.sqrt(ss / (len(t) - 2) / (dt @ dt)), np.sqrt(ss / len(t))


def make_objective(n_blocks: int, n_warm: int, zone_setpoint_c: float):
    """``objective(theta, weights, plant, episode) -> (weights @ kpis, kpis)`` over ``n_warm + n_blocks`` blocks.

    ``theta = [offset_c, slope]`` (degC, K/K) is the heating curve; ``kpis =
    [P, C]`` of the last ``n_blocks`` blocks. Pure JAX: ``grad``, ``jit``
    and ``vmap`` apply.
    """

    def objective(theta, weights, plant, episode):
        controller = RuleBased(zone_setpoint_c=zone_setpoint_c,
                               curve=HeatingCurve(offset_c=theta[0], slope=theta[1]))
        _, values, _ = rollout(controller, plant, episode, n_warm + n_blocks)  # [blocks, len(PLANT_CHANNELS)]
        v = values[n_warm:]
        k = control_kpis_from_arrays(v[:, T_ZONE], v[:, P_EL], v[:, P_PV], v[:, P_TH])
        kpis = jnp.stack([k.grid_exchange_kw, k.comfort_violation_k])
        return weights @ kpis, kpis

    return objective


def envelope_variants(params, key, n: int, spread: float) -> JaxPlant:
    """``n`` plants, stacked on a leading axis: infiltration, window conductance and mass capacity of ``params``
    each times a log-normal factor ``exp(spread N(0, 1))``. Returns the batch and the factors ``[n, 3]``."""
    factors = jnp.exp(spread * jax.random.normal(key, (n, 3), dtype=params.envelope.c_mass_j_per_k.dtype))

    def one(f):
        e = params.envelope
        e = e.replace(h_inf_w_per_k=e.h_inf_w_per_k * f[0], h_win_w_per_k=e.h_win_w_per_k * f[1],
                      c_mass_j_per_k=e.c_mass_j_per_k * f[2])
        return JaxPlant(params.replace(envelope=e))

    return jax.vmap(one)(factors), factors


def _timed(f, *args):
    tic = time.perf_counter()
    out = jax.block_until_ready(f(*args))
    return out, time.perf_counter() - tic


def main(argv=None) -> dict:
    """Run the example; returns what it printed (gradients, finite differences, the Adam run, the variants)."""
    jax.config.update("jax_enable_x64", True)
    args = parse_args(argv)
    n_blocks, n_warm = round(args.days * BLOCKS_PER_DAY), round(args.warmup_days * BLOCKS_PER_DAY)

    weather = synthetic_weather("barcelona", seed=args.seed)
    off = weather.utc_offset_h
    t_start = calendar.parse_local_time(args.start, year=calendar.year_of(float(weather.start_s), off),
                                        utc_offset_h=off, field="--start")
    params = default_params().replace(switch_width_k=args.switch_width)
    plant = JaxPlant(params)
    episode = plant.reset(weather, t_start - n_warm * CONTROL_STEP_S, n_warm + n_blocks)
    objective = make_objective(n_blocks, n_warm, args.zone_setpoint)
    value_and_grad = jax.jit(jax.value_and_grad(objective, has_aux=True))  # one program for every use below
    theta0 = jnp.array([55.0, -0.75])
    print(f"RB {args.zone_setpoint:g} on the {plant.name} (switch_width_k {args.switch_width:g} K), "
          f"{calendar.days_text(args.days)} from {args.start} after {calendar.days_text(args.warmup_days)} of "
          f"warm-up, synthetic Barcelona; curve sp_hp = clip(offset + slope t_out, 40, 55)")

    # 1. Both gradients at the default curve: d(weights @ kpis)/d theta with weights picking one KPI.
    ((_, kpis0), g_grid), t_first = _timed(value_and_grad, theta0, GRID, plant, episode)
    ((_, _), g_comfort), t_grad = _timed(value_and_grad, theta0, COMFORT, plant, episode)
    jac = np.stack([np.asarray(g_grid), np.asarray(g_comfort)])  # [KPI, parameter]
    print(f"\n1. gradients at offset 55 degC, slope -0.75 (first call {t_first:.1f} s with compilation, "
          f"then {t_grad:.2f} s per value and gradient)")
    for i, name in enumerate(KPI_NAMES):
        print(f"   {name:26s} = {float(kpis0[i]):8.4f}   d/d offset_c {jac[i, 0]:+.5f} /K   "
              f"d/d slope {jac[i, 1]:+.5f} /(K/K)")

    # 2. Central differences in one smooth piece, and the KPIs' trend over a change a designer would make.
    def kpis_at(theta):  # the KPIs come back as aux of the one compiled program
        return np.asarray(value_and_grad(jnp.asarray(theta), GRID, plant, episode)[0][1])

    fd_small, trend, trend_se, scatter = (np.zeros((2, 2)) for _ in range(4))  # [KPI, parameter], like jac
    for j, (h, half) in enumerate(zip(SMALL_STEPS, QUARTER_STEPS)):
        e = np.eye(2)[j]
        fd_small[:, j] = (kpis_at(theta0 + h * e) - kpis_at(theta0 - h * e)) / (2 * h)
        t = np.linspace(-half, half, args.scan_points)
        trend[:, j], trend_se[:, j], scatter[:, j] = line_fit(t, [kpis_at(theta0 + ti * e) for ti in t])
    rel_small = np.abs(fd_small - jac) / np.maximum(np.abs(jac), 1e-12)
    print(f"\n2. the gradient against central finite differences (FD, steps {SMALL_STEPS[0]:g} K and "
          f"{SMALL_STEPS[1]:g} K/K) and against the KPIs' trend: the least-squares line through "
          f"{args.scan_points} runs across offset_c +-{QUARTER_STEPS[0]:g} K and slope +-{QUARTER_STEPS[1]:g} K/K "
          f"(each moves sp_hp by about +-0.25 K at 10 degC outdoors)")
    print(f"   {'':26s} {'parameter':9s} {'gradient':>11s} {'FD small':>11s} {'trend':>11s} {'+-':>9s} "
          f"{'trend/grad':>10s} {'scatter':>9s}")
    for i, name in enumerate(KPI_NAMES):
        for j, pname in enumerate(PARAM_NAMES):
            print(f"   {name:26s} {pname:9s} {jac[i, j]:+11.5f} {fd_small[i, j]:+11.5f} {trend[i, j]:+11.5f} "
                  f"{trend_se[i, j]:9.5f} {trend[i, j] / jac[i, j]:10.2f} {scatter[i, j]:9.2e}")
    print(f"   FD small against the gradient: largest relative difference {rel_small.max():.1e} (round-off); "
          f"+-: the trend's standard error; scatter: the runs' rms distance from the line (KPI units)")

    # 3. Adam on the curve, in units where one step moves each parameter by about lr.
    weights = jnp.array([1.0, args.rho])
    print(f"\n3. optax.adam on J = P + {args.rho:g} C (lr {args.lr:g} in units of 1 K and 0.1 K/K)")
    opt = optax.adam(args.lr)
    x = theta0 / UNITS
    opt_state = opt.init(x)
    history = []
    for step in range(args.steps + 1):
        theta = x * UNITS
        (J, kpis), g = value_and_grad(theta, weights, plant, episode)
        history.append(dict(step=step, objective=float(J), grid_kw=float(kpis[0]), comfort_k=float(kpis[1]),
                            offset_c=float(theta[0]), slope=float(theta[1])))
        print(f"   step {step}: J {float(J):.4f}  (P {float(kpis[0]):.4f} kW, C {float(kpis[1]):.4f} K)  "
              f"offset {float(theta[0]):.3f} degC, slope {float(theta[1]):+.4f}")
        if step == args.steps:
            break
        updates, opt_state = opt.update(g * UNITS, opt_state, x)
        x = optax.projections.projection_box(optax.apply_updates(x, updates), LOWER / UNITS, UPPER / UNITS)
    j0, j1 = history[0]["objective"], history[-1]["objective"]
    print(f"   J {j0:.4f} -> {j1:.4f} ({100 * (j1 / j0 - 1):+.2f} %) in {args.steps} steps (more steps can rise a "
          f"little: P jumps where a tank switch moves, section 2; shorter periods jump more)")

    # 4. The gradients for a batch of plant variants: one vmapped program.
    variants = None
    if args.variants > 0:
        plants, factors = envelope_variants(params, jax.random.key(args.seed), args.variants, args.spread)
        batched = jax.jit(jax.vmap(jax.value_and_grad(objective, has_aux=True), in_axes=(None, None, 0, None)))
        ((_, kpis_b), g_grid_b), t_batch_first = _timed(batched, theta0, GRID, plants, episode)
        ((_, _), g_comfort_b), t_batch = _timed(batched, theta0, COMFORT, plants, episode)
        print(f"\n4. {args.variants} plant variants under jax.vmap (infiltration, window U, mass capacity x "
              f"exp({args.spread:g} N(0,1)); factors {float(factors.min()):.2f}-{float(factors.max()):.2f}): "
              f"{t_batch_first:.1f} s first call, then {t_batch:.1f} s per batch "
              f"({t_batch / args.variants:.2f} s per variant against {t_grad:.2f} s for one plant alone)")
        rows = (("P (kW)", kpis_b[:, 0]), ("C (K)", kpis_b[:, 1]),
                ("dP/d offset_c", g_grid_b[:, 0]), ("dP/d slope", g_grid_b[:, 1]),
                ("dC/d offset_c", g_comfort_b[:, 0]), ("dC/d slope", g_comfort_b[:, 1]))
        print(f"   {'':14s} {'nominal':>9s} {'mean':>9s} {'std':>9s} {'min':>9s} {'max':>9s}")
        nominal = (kpis0[0], kpis0[1], jac[0, 0], jac[0, 1], jac[1, 0], jac[1, 1])
        for (name, v), v0 in zip(rows, nominal):
            v = np.asarray(v)
            print(f"   {name:14s} {float(v0):+9.4f} {v.mean():+9.4f} {v.std():9.4f} {v.min():+9.4f} {v.max():+9.4f}")
        # vmap is a transformation, not an approximation: variant 0 alone gives its batch row.
        first_variant = jax.tree_util.tree_map(lambda leaf: leaf[0], plants)
        (_, kpis_1), g_1 = value_and_grad(theta0, GRID, first_variant, episode)
        vmap_diff = float(max(np.max(np.abs(np.asarray(g_1) - np.asarray(g_grid_b[0]))),
                              np.max(np.abs(np.asarray(kpis_1) - np.asarray(kpis_b[0])))))
        print(f"   variant 0 alone (the unbatched program): KPIs and dP/d theta differ from its batch row by "
              f"{vmap_diff:.1e}")
        variants = dict(kpis=np.asarray(kpis_b), grad_grid=np.asarray(g_grid_b), grad_comfort=np.asarray(g_comfort_b),
                        factors=np.asarray(factors), first_s=t_batch_first, batch_s=t_batch, vmap_vs_single=vmap_diff)

    return dict(kpis=np.asarray(kpis0), jacobian=jac, fd_small=fd_small, rel_err_small=rel_small, trend=trend,
                trend_se=trend_se, scatter=scatter, history=history, variants=variants, first_call_s=t_first,
                grad_s=t_grad)


if __name__ == "__main__":
    main()
