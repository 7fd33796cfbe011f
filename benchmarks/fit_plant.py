"""Fit the plant's uncertain parameters to EnergyPlus runs by gradient descent.

    python benchmarks/fit_plant.py [--iters 50] [--lr 0.03] [--width 0.2]
        [--fit trace|RUN_energyplus.h5 ...] [--check trace|RUN_energyplus.h5 ...]

Drives the JAX plant (the IDF values with the EnergyPlus PV, thermostats
relaxed to their mean duty cycle, a 0.2 K logistic, so that averages are
differentiable: `PlantParams.switch_width_k`) with the controls and weather
of each EnergyPlus run to fit (default: the shared trace
``traces/rb20_febmar_iwec.npz``, RB 20, IWEC, Feb-Mar 2017; or trajectories
that ``jbc compare-plants`` wrote, ``*_energyplus.h5``), and fits
log-multipliers of the IDF values with ``optax.adam``:

- infiltration, window U, window shading factor, fan-coil UA, mass
  capacity, air-mass coupling (the envelope and terminal units), and
- the borehole node's capacity and conductance.

Loss (each term scaled by a tolerance): hourly-mean zone temperatures
(0.2 K), daily fan-coil heat (0.5 kW), its mean profile by hour of day
(0.5 kW), daily thermal electricity (0.2 kW), daily source temperature
against the one implied by the trace's COP (0.3 K). Each run's terms are
averaged over the runs. It then re-runs every fitted and ``--check`` run
with exact switching, before (``FITTED`` now in the package) and after,
and prints the fidelity table and the multipliers to put in
``jbc/sims/plant/params.py`` (``FITTED``); see BENCHMARKS.md for the
command that produced the shipped values.

Needs ``../shared/energym`` and optax.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax
from scipy.optimize import brentq

from jbc.sims import plant
from jbc.sims.plant import fidelity, heatpump
from jbc.sims.plant import params as P
from jbc.sims.weather import read_epw

ENERGYM = Path(os.environ.get("JBC_SHARED", Path(__file__).resolve().parents[2] / "shared")) / "energym"
NAMES = ("infiltration", "window_u", "f_shade", "fan_coil_ua", "mass_capacity", "air_mass_coupling",
         "ground_c", "ground_h")


def source_temperature_from_cop(q_hp_w, p_hp_w, t_return, running, hp) -> np.ndarray:
    """Source inlet temperature implied by each block's COP and return temperature (NaN when off)."""
    q, p, t_ret = np.asarray(q_hp_w), np.asarray(p_hp_w), np.asarray(t_return)
    out = np.full(q.shape, np.nan)
    for i in np.flatnonzero((p > 100.0) & running):
        ratio = q[i] / p[i]
        g = lambda t_src: float(heatpump.cop(hp, t_ret[i], t_src)) - ratio  # noqa: E731
        try:
            out[i] = brentq(g, -5.0, 30.0)
        except ValueError:
            pass
    return out


def apply(base: P.PlantParams, theta: dict) -> P.PlantParams:
    return P.scale(base, {k: jnp.exp(v) for k, v in theta.items()})


def daily(x, per_day=96):
    return x[: x.shape[0] // per_day * per_day].reshape(-1, per_day).mean(axis=1)


@dataclasses.dataclass
class Run:
    """One EnergyPlus run to fit or check: its controls, period, weather and reference signals."""

    name: str
    u_c: np.ndarray          # [K, 9]
    start_s: float           # UTC POSIX start of the first block
    ref: object              # 15-minute Trajectory in jbc channels (t_zone_*, p_th, p_el, p_pv, t_supply)
    t_zone_h: np.ndarray     # [K/4, 8] hourly-mean zone temperatures, degC
    q_fc_kw: np.ndarray      # [K] fan-coil heat, kW
    p_th_kw: np.ndarray      # [K]
    q_hp_w: np.ndarray
    p_hp_w: np.ndarray
    t_return: np.ndarray
    running: np.ndarray      # [K] bool, heat pump running with flow


def run_from_trace(path) -> Run:
    tr = fidelity.load_trace(path)
    c = tr.channels
    ref = fidelity.trace_trajectory(tr)
    t_zone_h = np.stack([c[f"Z0{j}_T_mean"].reshape(-1, 4).mean(1) for j in range(1, 9)], 1)
    return Run(Path(path).stem, tr.u_c, float(ref.start_s - plant.CONTROL_STEP_S), ref, t_zone_h,
               c["Pw_fancoil_heat"] / 1e3, c["P_th"] / 1e3, c["Pw_HP_heat"], c["HVAC_Pw_HP"], c["Bd_T_HP_return"],
               c["Bd_Fl_HP"] > 0.5)


def run_from_trajectory(path) -> Run:
    from jbc.signals import Trajectory

    tr = Trajectory.from_hdf5(path)
    v = lambda n: np.asarray(tr[n])  # noqa: E731
    k = tr.n_steps // 4 * 4
    t_zone_h = np.stack([v(f"t_zone_mean_{j}")[:k].reshape(-1, 4).mean(1) for j in range(1, 9)], 1)
    name = f"{Path(path).parent.name}/{Path(path).stem.removesuffix('_energyplus')}"
    return Run(name, np.asarray(tr.array(plant.PLANT_CHANNELS[:9])), float(tr.start_s - tr.step_s), tr,
               t_zone_h, sum(v(f"q_fc_{j}") for j in range(1, 9)), v("p_th"), v("q_hp") * 1e3, v("p_hp") * 1e3,
               v("t_return"), v("hp_enabled_frac") > 0.5)


def load_run(spec: str) -> Run:
    if spec == "trace":
        return run_from_trace(ENERGYM / "traces" / "rb20_febmar_iwec.npz")
    return run_from_trajectory(spec)


def run_data(run: Run, base: P.PlantParams, weather) -> dict:
    """Everything one run's loss reads, as arrays (closing over them would make XLA fold them)."""
    k = run.u_c.shape[0]
    # one warm-up day before the run; solar through windows is linear in f_shade, so split it out
    w = weather.between(run.start_s - 86400.0, run.start_s + k * plant.CONTROL_STEP_S)
    d_full = plant.make_drivers(base, w)
    e0 = dataclasses.replace(base.envelope, f_shade=jnp.zeros_like(base.envelope.f_shade))
    q_win = d_full.q_solar_w - plant.make_drivers(base.replace(envelope=e0), w).q_solar_w
    main_d = d_full.isel(480, 480 + 5 * k)
    warm_d = d_full.isel(480, 960).tile(7)
    t_src = source_temperature_from_cop(run.q_hp_w, run.p_hp_w, run.t_return, run.running, base.heat_pump)
    ok = np.isfinite(t_src)
    src_day = np.array([np.nanmean(t_src[i:i + 96]) if ok[i:i + 96].any() else np.nan for i in range(0, k, 96)])
    src_mask = np.isfinite(src_day)
    return dict(warm_d=warm_d, main_d=main_d, q_win_warm=jnp.concatenate([q_win[480:960]] * 7),
                q_win_main=q_win[480:480 + 5 * k], u_warm=np.repeat(run.u_c[:1], 96 * 7, axis=0), u_main=run.u_c,
                t_zone_h=run.t_zone_h, q_fc_day=daily(run.q_fc_kw), q_fc_prof=run.q_fc_kw.reshape(-1, 96).mean(0),
                p_th_day=daily(run.p_th_kw), src_day=np.where(src_mask, src_day, 0.0),
                src_mask=src_mask.astype(float))


def run_loss(theta, base, D):
    p = apply(base, theta)
    f = jnp.exp(theta["f_shade"])
    dw = dataclasses.replace(D["warm_d"], q_solar_w=D["warm_d"].q_solar_w + (f - 1.0) * D["q_win_warm"])
    dm = dataclasses.replace(D["main_d"], q_solar_w=D["main_d"].q_solar_w + (f - 1.0) * D["q_win_main"])
    s, _ = plant.simulate(p, plant.initial_state(p), D["u_warm"], dw)
    _, traj = plant.simulate(p, s, D["u_main"], dm)
    tz = jnp.stack([traj[f"t_zone_mean_{j}"] for j in range(1, 9)], 1)
    tz = tz[: tz.shape[0] // 4 * 4].reshape(-1, 4, 8).mean(1)
    qfc = sum(traj[f"q_fc_{j}"] for j in range(1, 9))
    mask = D["src_mask"]
    return dict(
        zones=jnp.mean((tz - D["t_zone_h"]) ** 2) / 0.2**2,
        fan_coil_day=jnp.mean((daily(qfc) - D["q_fc_day"]) ** 2) / 0.5**2,
        fan_coil_profile=jnp.mean((qfc.reshape(-1, 96).mean(0) - D["q_fc_prof"]) ** 2) / 0.5**2,
        p_th_day=jnp.mean((daily(traj["p_th"]) - D["p_th_day"]) ** 2) / 0.2**2,
        source=jnp.sum(mask * (daily(traj["t_source"]) - D["src_day"]) ** 2) / jnp.maximum(jnp.sum(mask), 1.0)
        / 0.3**2,
    )


def fidelity_rows(params, runs, weather) -> dict:
    sim = jax.jit(plant.simulate)
    return {r.name: fidelity.plant_errors(fidelity.run_open_loop(params, r.u_c, weather, r.start_s, simulate_fn=sim),
                                          r.ref) for r in runs}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iters", type=int, default=50)
    ap.add_argument("--lr", type=float, default=0.03)
    ap.add_argument("--width", type=float, default=0.2, help="thermostat relaxation width, K")
    ap.add_argument("--fit", nargs="+", default=["trace"], help="runs to fit: 'trace' or *_energyplus.h5 files")
    ap.add_argument("--check", nargs="*", default=[], help="held-out runs, scored but not fitted")
    ap.add_argument("--from-idf", dest="warm_start", action="store_false",
                    help="start from the IDF values (default: refine the package's FITTED values)")
    ap.add_argument("--epw", type=Path, default=ENERGYM / "ESP_Barcelona.081810_IWEC.epw",
                    help="the weather of every run (default: IWEC)")
    args = ap.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    from jbc.eval.plant_comparison import format_comparison_table

    weather = read_epw(args.epw)
    base = P._base().replace(pv=plant.energyplus_params().pv, switch_width_k=args.width)
    fit_runs = [load_run(s) for s in args.fit]
    check_runs = [load_run(s) for s in args.check]
    if len({r.name for r in fit_runs + check_runs}) < len(fit_runs + check_runs):
        raise ValueError("two runs share a name (folder/stem): rename one")
    data = [run_data(r, base, weather) for r in fit_runs]

    def loss(theta, base, data):
        per_run = [run_loss(theta, base, D) for D in data]
        terms = {k: sum(t[k] for t in per_run) / len(per_run) for k in per_run[0]}
        return sum(terms.values()), terms

    theta = {n: jnp.log(jnp.asarray(P.FITTED[n])) if args.warm_start else jnp.asarray(0.0) for n in NAMES}
    opt = optax.adam(args.lr)
    state = opt.init(theta)
    vg = jax.jit(jax.value_and_grad(loss, has_aux=True))
    t0 = time.time()
    for it in range(args.iters):
        (val, terms), g = vg(theta, base, data)
        upd, state = opt.update(g, state)
        theta = optax.apply_updates(theta, upd)
        if it % 5 == 0 or it == args.iters - 1:
            print(f"iter {it:3d}  loss {float(val):8.3f}  " + "  ".join(f"{k} {float(v):.3f}" for k, v in terms.items())
                  + f"  ({time.time() - t0:.0f} s)", flush=True)

    mult = {n: float(np.exp(theta[n])) for n in NAMES}
    print("\nmultipliers:", {n: round(v, 4) for n, v in mult.items()})
    exact = base.replace(switch_width_k=0.0)
    before = fidelity_rows(P.scale(exact, P.FITTED), fit_runs + check_runs, weather)
    after = fidelity_rows(apply(exact, {n: jnp.log(v) for n, v in mult.items()}), fit_runs + check_runs, weather)
    label = lambda n: n + (" (fitted)" if n in {r.name for r in fit_runs} else " (held out)")  # noqa: E731
    print(format_comparison_table({label(n): m for n, m in before.items()},
                                  title="\nBefore (FITTED in the package), exact switching"))
    print(format_comparison_table({label(n): m for n, m in after.items()},
                                  title="\nAfter this fit, exact switching"))
    return mult, before, after


if __name__ == "__main__":
    main()
