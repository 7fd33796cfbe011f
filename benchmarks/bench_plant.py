"""Plant speed: a simulated year under RB 20, against NumPy, and 64 scenarios under vmap.

    python benchmarks/bench_plant.py [--repeats 5] [--numpy-days 28] [--scenario-days 28]

1. One year (synthetic Barcelona, seed 0) under RB 20 at 3-minute steps
   with `jbc.sims.plant.simulate` in one `lax.scan`: compile time apart,
   then the median wall time of ``--repeats`` runs, in float64 and float32.
2. The same step as a NumPy loop (`NumpyPlant`: the same equations,
   vectorised over zones and tanks, constants prepared once, no Python
   per-zone loops): checked against the JAX run, then timed over
   ``--numpy-days`` and compared per step.
3. 64 scenarios (parameter variations of infiltration and fan-coil UA,
   +-20 %) over ``--scenario-days``: one ``vmap`` call against the 64 runs one
   after another (the same compiled single-scenario program), checked to
   agree first.

Prints a Markdown block for BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import datetime
import platform
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np

CP = 4186.0
RHO = 988.0


class NumpyPlant:
    """`jbc.sims.plant.core._step` in NumPy with exact switching (a production-quality baseline).

    Constants are extracted once; per step, every array operation covers all
    zones (``[8]``), all tanks (``[4]``) or the envelope (``[17, 33]`` matvec).
    """

    def __init__(self, params, op):
        g = lambda x: np.asarray(x, dtype=np.float64)  # noqa: E731
        fc, lp, hp, tp, gr, e = (params.fan_coils, params.loop, params.heat_pump, params.tanks, params.ground,
                                 params.envelope)
        self.W = g(op.W)
        self.ua, self.fan_w = g(fc.ua_w_per_k), g(fc.fan_w)
        self.band_on, self.band_off = float(fc.band_on_k), float(fc.band_off_k)
        self.c_loop, self.m_cp = float(lp.c_j_per_k), float(lp.flow_kg_s) * CP
        self.pump_w, self.pump_heat = float(lp.pump_w), float(lp.pump_heat)
        self.hp_lost, self.imb_gain = float(lp.hp_heat_lost), float(lp.imbalance_gain_w)
        self.q_ref, self.p_ref, self.t_ref = float(hp.q_ref_w), float(hp.p_ref_w), float(hp.t_ref_k)
        self.cap, self.pow = g(hp.cap_coef), g(hp.pow_coef)
        self.bore_w = float(hp.borehole_pump_w)
        self.c_g, self.h_g, self.t_u = float(gr.c_j_per_k), float(gr.h_w_per_k), float(gr.t_undisturbed_c)
        self.M = float(tp.node_mass_kg)
        self.ua_node, self.t_amb, self.g_cond = g(tp.ua_node_w_per_k), float(tp.t_ambient_c), float(tp.g_cond_w_per_k)
        self.heater_w, self.heater_eff = float(tp.heater_w), float(tp.heater_eff)
        self.heater_sp, self.heater_db = float(tp.heater_sp_c), float(tp.heater_deadband_k)
        self.coil_db, self.call_on, self.call_off = float(tp.coil_deadband_k), float(tp.call_on_k), float(tp.call_off_k)
        self.draw_target, self.dhw_pump_w = float(tp.draw_target_c), float(tp.dhw_pump_w)
        self.lam_dt = float(tp.coil_flow_kg_s) / self.M * 180.0
        self.e = np.exp(-self.lam_dt)
        self.h_inf, self.s2m = g(e.h_inf_w_per_k), float(e.solar_to_mass)

    def run(self, state, u_blocks, d):
        """Blocks of 5 steps; returns the final state and ``[K, 10]``: zones at block ends, p_th, p_el (kW)."""
        dt = 180.0
        mcp = self.M * CP
        t_air, t_mass = state["t_air"].copy(), state["t_mass"].copy()
        fc, t_loop, tt = state["fc_on"].copy(), float(state["t_loop"]), state["t_tank"].copy()
        call, coil_req, heater, t_g = (state["tank_call"].copy(), state["coil_on"].copy(),
                                       state["heater_on"].copy(), float(state["t_ground"]))
        out = np.empty((len(u_blocks), 10))
        xin = np.empty(33)
        n = 0
        for k, u in enumerate(u_blocks):
            sp_zone = np.repeat(u[0:4], 2)
            sp_tank, sp_hp = u[4:8], u[8]
            p_th_sum = p_el_sum = 0.0
            for _ in range(5):
                # 1. controllers
                fc = np.where(fc > 0.5, t_air <= sp_zone - self.band_off, t_air < sp_zone - self.band_on) * 1.0
                s = tt[:, 2]
                call = np.where(call > 0.5, s <= sp_tank - self.call_off, s < sp_tank - self.call_on) * 1.0
                b = tt[:, 3]
                coil_req = np.where(b < sp_tank - self.coil_db, 1.0, np.where(b >= sp_tank, 0.0, coil_req))
                top = tt[:, 0]
                heater = np.where(top < self.heater_sp - self.heater_db, 1.0,
                                  np.where(top >= self.heater_sp, 0.0, heater))
                enabled = 1.0 if (fc.max() > 0.5 or call.max() > 0.5) else 0.0
                coil = coil_req * enabled
                # 2. heat pump and loop
                w = (t_loop + 273.15) / self.t_ref
                x = (t_g + 273.15) / self.t_ref
                q_cap = max(self.q_ref * (self.cap[0] + self.cap[1] * w + self.cap[2] * x), 0.0)
                p_full = max(self.p_ref * (self.pow[0] + self.pow[1] * w + self.pow[2] * x), 1.0)
                g_fc = fc * (t_loop > t_air) * self.ua
                k_fc = g_fc * t_air
                mcp_dt = mcp / dt
                g_c = coil * mcp_dt * (2.0 * (1.0 - self.e) - self.lam_dt * self.e)
                k_c = coil * mcp_dt * ((1.0 - self.e - self.lam_dt * self.e) * tt[:, 2] + (1.0 - self.e) * tt[:, 3])
                G = g_fc.sum() + g_c.sum()
                K = k_fc.sum() + k_c.sum()
                dT = q_cap / self.m_cp
                cdt = self.c_loop / dt
                p_pump = enabled * self.pump_w
                q_pump = p_pump * self.pump_heat
                q_eff = (1.0 - self.hp_lost) * q_cap
                need = (cdt + G) * sp_hp - cdt * t_loop - q_pump - K
                q_gain = min(max(need, 0.0), enabled * self.imb_gain)  # the loop's imbalance gain, up to the need
                den = max(q_eff - G * dT, 1.0)
                f = min(max((need - q_gain) / den, 0.0), enabled)
                t_loop = (cdt * t_loop + f * (q_eff - G * dT) + q_pump + q_gain + K) / (cdt + G)
                t_s = t_loop + f * dT
                q_fc = g_fc * t_s - k_fc
                q_hp, p_hp = f * q_cap, f * p_full
                # 3. zones
                p_fan = fc * self.fan_w
                q_inf = d["inf_extra"][n] * self.h_inf * (d["t_out"][n] - t_air)
                qs = d["q_solar_w"][n]
                xin[0:8], xin[8:16] = t_air, t_mass
                xin[16:24] = d["q_int_w"][n] - d["q_int_rad_w"][n] + q_fc + p_fan + q_inf + (1.0 - self.s2m) * qs
                xin[24:32] = d["q_int_rad_w"][n] + self.s2m * qs
                xin[32] = d["t_out"][n]
                y = self.W @ xin
                t_air, t_mass = y[0:8], y[8:16]
                # 4. tanks
                d2 = (t_s - tt[:, 2]) * (1.0 - self.e)
                d3 = (t_s - tt[:, 3]) * (1.0 - self.e) - self.lam_dt * self.e * (t_s - tt[:, 2])
                tt[:, 2] += coil * d2
                tt[:, 3] += coil * d3
                t_mains = d["t_mains_c"][n]
                t_top = tt[:, 0].copy()
                hot = np.clip((self.draw_target - t_mains) / np.maximum(t_top - t_mains, 1e-3), 0.0, 1.0)
                m_draw = RHO * d["dhw_m3_s"][n] * hot
                frac = (m_draw * dt / self.M)[:, None]
                below = np.concatenate([tt[:, 1:], np.full((4, 1), t_mains)], axis=1)
                tt += frac * (below - tt)
                flux = -self.ua_node * (tt - self.t_amb)
                q_up = self.g_cond * (tt[:, 1:] - tt[:, :-1])
                flux[:, :-1] += q_up
                flux[:, 1:] -= q_up
                tt += flux * (dt / mcp)
                q_heater = heater * np.clip(mcp * (self.heater_sp - tt[:, 0]) / dt, 0.0, self.heater_w)
                tt[:, 0] += q_heater * (dt / mcp)
                for _ in range(2):
                    for i in (2, 1, 0):
                        up, lo = tt[:, i], tt[:, i + 1]
                        inv = lo > up
                        mean = 0.5 * (up + lo)
                        tt[:, i], tt[:, i + 1] = np.where(inv, mean, up), np.where(inv, mean, lo)
                heater = heater * (tt[:, 0] < self.heater_sp - 1e-6)
                # ground
                cdt_g = self.c_g / dt
                t_g = (cdt_g * t_g + self.h_g * self.t_u - (q_hp - p_hp)) / (cdt_g + self.h_g)
                p_pumps = p_pump + f * self.bore_w + (self.dhw_pump_w * d["dhw_m3_s"][n] * hot / 6.71e-5).sum()
                p_th = (p_hp + p_pumps + p_fan.sum() + (q_heater / self.heater_eff).sum()) * 1e-3
                p_th_sum += p_th
                p_el_sum += p_th + d["p_other_kw"][n]
                n += 1
            out[k, :8] = t_air
            out[k, 8], out[k, 9] = p_th_sum / 5, p_el_sum / 5
        state = dict(t_air=t_air, t_mass=t_mass, fc_on=fc, t_loop=t_loop, t_tank=tt, tank_call=call,
                     coil_on=coil_req, heater_on=heater, t_ground=t_g)
        return state, out


def _median_time(fn, repeats):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--numpy-days", type=int, default=28)
    ap.add_argument("--scenarios", type=int, default=64)
    ap.add_argument("--scenario-days", type=int, default=28)
    args = ap.parse_args()
    jax.config.update("jax_enable_x64", True)

    from jbc.control.rule_based import RULE_BASED, open_loop_controls
    from jbc.sims import plant
    from jbc.sims.plant.params import scale
    from jbc.sims.weather.synthetic import synthetic_weather

    params = plant.default_params()
    drivers = plant.make_drivers(params, synthetic_weather("barcelona", seed=0))
    u = np.asarray(open_loop_controls(RULE_BASED["rb20"], drivers.t_out, plant.SUBSTEPS))
    k = u.shape[0]
    steps = k * plant.SUBSTEPS
    state0 = plant.initial_state(params)
    rows = []

    # 1. One year in one scan, float64 and float32.
    f32 = lambda t: jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float32), t)  # noqa: E731
    year_s = {}
    for name, (p, s, uu, d) in {"float64": (params, state0, u, drivers),
                                "float32": (f32(params), f32(state0), np.float32(u), f32(drivers))}.items():
        t0 = time.perf_counter()
        sim = jax.jit(plant.simulate).lower(p, s, uu, d).compile()
        t_compile = time.perf_counter() - t0
        ref = jax.block_until_ready(sim(p, s, uu, d)[1].values)
        assert np.all(np.isfinite(np.asarray(ref)))
        t_run = _median_time(lambda: jax.block_until_ready(sim(p, s, uu, d)[1].values), args.repeats)
        year_s[name] = (t_run, ref)
        rows.append(f"| one year RB 20, one `simulate` ({name}) | {steps} steps | compile {t_compile:.2f} s | "
                    f"**{t_run:.3f} s** ({t_run / steps * 1e6:.2f} us/step) |")
        print(rows[-1], flush=True)

    # 2. NumPy loop of the same step: check the answer, then time it.
    kn = args.numpy_days * 96
    npp = NumpyPlant(params, plant.prepare(params))
    dn = {f: np.asarray(getattr(drivers, f)) for f in ("t_out", "q_solar_w", "q_int_w", "q_int_rad_w",
                                                        "p_other_kw", "dhw_m3_s", "t_mains_c", "inf_extra")}
    s_np = {f: np.array(getattr(state0, f)) for f in ("t_air", "t_mass", "fc_on", "t_loop", "t_tank",
                                                      "tank_call", "coil_on", "heater_on", "t_ground")}
    _, ref = year_s["float64"]
    chans = plant.PLANT_CHANNELS
    cols = [chans.index(f"t_zone_{j}") for j in range(1, 9)] + [chans.index("p_th"), chans.index("p_el")]
    _, out = npp.run(s_np, u[:kn], dn)
    np.testing.assert_allclose(out, np.asarray(ref)[:kn, cols], rtol=1e-7, atol=1e-7)
    t_np = _median_time(lambda: npp.run(s_np, u[:kn], dn), max(1, min(args.repeats, 3)))
    us_np = t_np / (kn * 5) * 1e6
    us_jax = year_s["float64"][0] / steps * 1e6
    rows.append(f"| the same step as a NumPy loop (float64) | {kn * 5} steps | - | {t_np:.2f} s "
                f"({us_np:.1f} us/step): JAX is **{us_np / us_jax:.0f}x** faster per step |")
    print(rows[-1], flush=True)

    # 3. 64 scenarios: one vmap call against one after another.
    n, kb = args.scenarios, args.scenario_days * 96
    rng = np.random.default_rng(0)
    f_inf, f_ua = jnp.asarray(rng.uniform(0.8, 1.2, n)), jnp.asarray(rng.uniform(0.8, 1.2, n))
    d = drivers.isel(31 * 480, 31 * 480 + kb * plant.SUBSTEPS)  # from 1 February
    uk = jnp.asarray(u[31 * 96:31 * 96 + kb])

    # Parameters are arguments: closing over them makes XLA fold them into the program (1000x slower).
    def one(p, fi, fu, uk, d):
        p = scale(p, {"infiltration": fi, "fan_coil_ua": fu})
        return plant.simulate(p, plant.initial_state(p), uk, d)[1].values

    single = jax.jit(one)
    batched = jax.jit(jax.vmap(one, in_axes=(None, 0, 0, None, None)))
    t0 = time.perf_counter()
    jax.block_until_ready(single(params, f_inf[0], f_ua[0], uk, d))
    jax.block_until_ready(batched(params, f_inf, f_ua, uk, d))
    t_compile = time.perf_counter() - t0
    both = batched(params, f_inf, f_ua, uk, d)
    for i in (0, n // 2, n - 1):
        np.testing.assert_allclose(np.asarray(both[i]), np.asarray(single(params, f_inf[i], f_ua[i], uk, d)),
                                   rtol=1e-9, atol=1e-9)

    def loop():
        outs = [single(params, f_inf[i], f_ua[i], uk, d) for i in range(n)]
        return jax.block_until_ready(outs)

    t_loop = _median_time(loop, args.repeats)
    t_vmap = _median_time(lambda: jax.block_until_ready(batched(params, f_inf, f_ua, uk, d)), args.repeats)
    rows.append(f"| {n} scenarios x {args.scenario_days} days, one after another | {n * kb * 5} steps | "
                f"compile (both) {t_compile:.1f} s | {t_loop:.2f} s |")
    rows.append(f"| the same {n} in one `vmap` call | | | {t_vmap:.2f} s: **{t_loop / t_vmap:.1f}x** the "
                f"per-scenario throughput |")
    print("\n".join(rows[-2:]), flush=True)

    print("\n### Markdown for BENCHMARKS.md\n")
    print(f"Command: `python benchmarks/bench_plant.py --repeats {args.repeats}`; machine: 2-core CPU "
          f"({platform.machine()}, jax {jax.__version__}); date {datetime.date.today()}; medians of "
          f"{args.repeats} runs after compilation.\n")
    print("| what | size | compile | run (median) |\n|---|---|---|---|")
    print("\n".join(rows))


if __name__ == "__main__":
    main()
