"""Fit the plant's uncertain parameters to the EnergyPlus trace by gradient descent.

    python benchmarks/fit_plant.py [--iters 50] [--lr 0.03] [--width 0.2]

Drives the JAX plant (the IDF values with the EnergyPlus PV, thermostats
relaxed to their mean duty cycle, a 0.2 K logistic, so that averages are
differentiable: `PlantParams.switch_width_k`) with the trace's
controls and weather (`traces/rb20_febmar_iwec.npz`, IWEC, Feb-Mar 2017),
and fits log-multipliers of the IDF values with ``optax.adam``:

- infiltration, window U, window shading factor, fan-coil UA, mass
  capacity, air-mass coupling (the envelope and terminal units), and
- the borehole node's capacity and conductance.

Loss (each term scaled by a tolerance): hourly-mean zone temperatures
(0.2 K), daily fan-coil heat (0.5 kW), its mean profile by hour of day
(0.5 kW), daily thermal electricity (0.2 kW), daily source temperature
against the one implied by the trace's COP (0.3 K). It then re-runs with
exact switching and prints the fidelity table and the multipliers to put in
``jbc/sims/plant/params.py`` (``FITTED``). The shipped values came from
``--iters 50 --lr 0.03 --width 0.2`` (about 3 minutes on 2 cores).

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
from jbc.sims.plant import fidelity, heatpump, params as P
from jbc.sims.weather import read_epw

ENERGYM = Path(os.environ.get("JBC_SHARED", Path(__file__).resolve().parents[2] / "shared")) / "energym"
NAMES = ("infiltration", "window_u", "f_shade", "fan_coil_ua", "mass_capacity", "air_mass_coupling",
         "ground_c", "ground_h")


def source_temperature_from_cop(tr: fidelity.Trace, hp) -> np.ndarray:
    """Source inlet temperature implied by each block's COP and return temperature (NaN when off)."""
    c = tr.channels
    q, p, t_ret = c["Pw_HP_heat"], c["HVAC_Pw_HP"], c["Bd_T_HP_return"]
    out = np.full(q.shape, np.nan)
    for i in np.flatnonzero((p > 100.0) & (c["Bd_Fl_HP"] > 0.5)):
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


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iters", type=int, default=50)
    ap.add_argument("--lr", type=float, default=0.03)
    ap.add_argument("--width", type=float, default=0.2, help="thermostat relaxation width, K")
    args = ap.parse_args(argv)
    jax.config.update("jax_enable_x64", True)

    tr = fidelity.load_trace(ENERGYM / "traces" / "rb20_febmar_iwec.npz")
    weather = read_epw(ENERGYM / "ESP_Barcelona.081810_IWEC.epw", year=tr.year)
    base = P._base().replace(pv=plant.energyplus_params().pv, switch_width_k=args.width)
    c = tr.channels
    k = tr.u_c.shape[0]

    # Drivers once: solar through windows is linear in f_shade, so split it out.
    w = weather.between("2017-01-31 00:00", "2017-04-01 00:00")  # one warm-up day + the trace
    d_full = plant.make_drivers(base, w)
    e0 = dataclasses.replace(base.envelope, f_shade=jnp.zeros_like(base.envelope.f_shade))
    d_opaque = plant.make_drivers(base.replace(envelope=e0), w)
    q_win = d_full.q_solar_w - d_opaque.q_solar_w
    main_d = d_full.isel(480, 480 + 5 * k)
    warm_d = jax.tree_util.tree_map(lambda x: jnp.concatenate([x] * 7), d_full.isel(480, 960))
    q_win_main, q_win_warm = q_win[480:480 + 5 * k], jnp.concatenate([q_win[480:960]] * 7)

    t_hour = c["Z01_T_mean"].reshape(-1, 4).mean(1)
    t_zone_h = np.stack([c[f"Z0{j}_T_mean"].reshape(-1, 4).mean(1) for j in range(1, 9)], 1)
    q_fc_day = daily(c["Pw_fancoil_heat"] / 1e3)
    q_fc_prof = (c["Pw_fancoil_heat"] / 1e3).reshape(-1, 96).mean(0)
    p_th_day = daily(c["P_th"] / 1e3)
    t_src = source_temperature_from_cop(tr, base.heat_pump)
    ok = np.isfinite(t_src)
    src_day = np.array([np.nanmean(t_src[i:i + 96]) if ok[i:i + 96].any() else np.nan for i in range(0, k, 96)])
    src_mask = np.isfinite(src_day)
    src_day = np.where(src_mask, src_day, 0.0)
    del t_hour
    # Everything the loss reads is an argument (closing over large arrays makes XLA fold them).
    data = dict(base=base, warm_d=warm_d, main_d=main_d, q_win_warm=q_win_warm, q_win_main=q_win_main,
                u_warm=np.repeat(tr.u_c[:1], 96 * 7, axis=0), u_main=tr.u_c, t_zone_h=t_zone_h,
                q_fc_day=q_fc_day, q_fc_prof=q_fc_prof, p_th_day=p_th_day, src_day=src_day,
                src_mask=src_mask.astype(float))

    def loss(theta, D):
        p = apply(D["base"], theta)
        f = jnp.exp(theta["f_shade"])
        dw = dataclasses.replace(D["warm_d"], q_solar_w=D["warm_d"].q_solar_w + (f - 1.0) * D["q_win_warm"])
        dm = dataclasses.replace(D["main_d"], q_solar_w=D["main_d"].q_solar_w + (f - 1.0) * D["q_win_main"])
        s, _ = plant.simulate(p, plant.initial_state(p), D["u_warm"], dw)
        _, traj = plant.simulate(p, s, D["u_main"], dm)
        tz = jnp.stack([traj[f"t_zone_mean_{j}"] for j in range(1, 9)], 1).reshape(-1, 4, 8).mean(1)
        qfc = sum(traj[f"q_fc_{j}"] for j in range(1, 9))
        mask = D["src_mask"]
        terms = dict(
            zones=jnp.mean((tz - D["t_zone_h"]) ** 2) / 0.2**2,
            fan_coil_day=jnp.mean((daily(qfc) - D["q_fc_day"]) ** 2) / 0.5**2,
            fan_coil_profile=jnp.mean((qfc.reshape(-1, 96).mean(0) - D["q_fc_prof"]) ** 2) / 0.5**2,
            p_th_day=jnp.mean((daily(traj["p_th"]) - D["p_th_day"]) ** 2) / 0.2**2,
            source=jnp.sum(mask * (daily(traj["t_source"]) - D["src_day"]) ** 2) / jnp.sum(mask) / 0.3**2,
        )
        return sum(terms.values()), terms

    theta = {n: jnp.asarray(0.0) for n in NAMES}
    opt = optax.adam(args.lr)
    state = opt.init(theta)
    vg = jax.jit(jax.value_and_grad(loss, has_aux=True))
    t0 = time.time()
    for it in range(args.iters):
        (val, terms), g = vg(theta, data)
        upd, state = opt.update(g, state)
        theta = optax.apply_updates(theta, upd)
        if it % 5 == 0 or it == args.iters - 1:
            print(f"iter {it:3d}  loss {float(val):8.3f}  " + "  ".join(f"{k} {float(v):.3f}" for k, v in terms.items())
                  + f"  ({time.time() - t0:.0f} s)", flush=True)

    mult = {n: float(np.exp(theta[n])) for n in NAMES}
    print("\nmultipliers:", {n: round(v, 4) for n, v in mult.items()})
    fitted = apply(base.replace(switch_width_k=0.0), {n: jnp.log(v) for n, v in mult.items()})
    traj = fidelity.run_like_trace(fitted, tr, weather, simulate_fn=jax.jit(plant.simulate))
    m = fidelity.fidelity_metrics(traj, tr)
    print("fidelity (exact switching):")
    print("  zone MAE K:", np.round(m["zone_mae_k"], 3))
    print(f"  p_th {m['p_th_kw']:.3f} kW vs E+ {m['p_th_ep_kw']:.3f} ({100 * m['p_th_rel']:+.1f} %)")
    print(f"  grid {m['grid_kw']:.3f} kW vs E+ {m['grid_ep_kw']:.3f} ({100 * m['grid_rel']:+.1f} %)")
    print(f"  HP supply MAE {m['supply_mae_k']:.2f} K")
    return mult, m


if __name__ == "__main__":
    main()
