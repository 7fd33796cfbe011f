"""Control KPIs against hand-computed values and a plain loop."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jbc import signals
from jbc.eval.kpi import control_kpis, control_kpis_from_arrays, format_kpi_table, kpis_as_dict
from jbc.signals import Trajectory
from tests.helpers import assert_allclose


def loop_kpis(t_zone, p_el, p_pv, p_th, h):
    """The paper's definitions written as loops (the independent reference)."""
    n, nz = t_zone.shape
    viol, n_out = 0.0, 0
    for i in range(n):
        for r in range(nz):
            t = t_zone[i, r]
            if t > 24:
                viol += t - 24; n_out += 1
            elif t < 19:
                viol += 19 - t; n_out += 1
    imp = sum(max(a - b, 0) for a, b in zip(p_el, p_pv)) * h
    exp = sum(max(b - a, 0) for a, b in zip(p_el, p_pv)) * h
    return dict(P=np.mean(np.abs(p_el - p_pv)), P_th=np.mean(p_th), C=viol / n,
                Delta=viol / n_out if n_out else 0.0, rate=n_out / (n * nz), kh=viol * h, imp=imp, exp=exp,
                self=1 - exp / (p_pv.sum() * h))


def test_hand_example():
    t = np.full((4, 8), 20.0)
    t[1, 0] = 18.5   # 0.5 K below
    t[2, 7] = 25.0   # 1.0 K above
    p_el = np.array([5.0, 5.0, 2.0, 2.0]); p_pv = np.array([0.0, 1.0, 4.0, 0.0]); p_th = np.array([4, 4, 1, 1.0])
    k = control_kpis_from_arrays(jnp.asarray(t), jnp.asarray(p_el), jnp.asarray(p_pv), jnp.asarray(p_th))
    assert_allclose(k.grid_exchange_kw, (5 + 4 + 2 + 2) / 4)
    assert_allclose(k.thermal_kw, 2.5)
    assert_allclose(k.comfort_violation_k, 1.5 / 4)
    assert_allclose(k.deviation_per_violation_k, 0.75)
    assert_allclose(k.violation_rate, 2 / 32)
    assert_allclose(k.import_kwh, (5 + 4 + 2) * 0.25)
    assert_allclose(k.export_kwh, 2 * 0.25)
    assert_allclose(k.pv_self_consumption, 1 - 0.5 / (5 * 0.25))


def test_against_loop_on_random_data():
    rng = np.random.default_rng(1)
    t = rng.normal(21, 2, size=(200, 8))
    p_el = rng.uniform(0, 10, 200); p_pv = np.maximum(rng.normal(2, 3, 200), 0); p_th = rng.uniform(0, 8, 200)
    k = kpis_as_dict(control_kpis_from_arrays(jnp.asarray(t), jnp.asarray(p_el), jnp.asarray(p_pv),
                                              jnp.asarray(p_th)))
    ref = loop_kpis(t, p_el, p_pv, p_th, 0.25)
    for ours, theirs in [("grid_exchange_kw", "P"), ("thermal_kw", "P_th"), ("comfort_violation_k", "C"),
                         ("deviation_per_violation_k", "Delta"), ("violation_rate", "rate"),
                         ("discomfort_kh", "kh"), ("import_kwh", "imp"), ("export_kwh", "exp"),
                         ("pv_self_consumption", "self")]:
        assert_allclose(k[ours], ref[theirs], rtol=1e-12, err_msg=ours)


def test_no_violation_gives_zero_delta():
    t = jnp.full((5, 8), 21.0)
    z = jnp.zeros(5)
    k = control_kpis_from_arrays(t, z + 1, z, z)
    assert float(k.comfort_violation_k) == 0.0 and float(k.deviation_per_violation_k) == 0.0


def test_from_trajectory_jit_and_vmap():
    rng = np.random.default_rng(2)
    cols = {n: rng.normal(21, 2, 96) for n in signals.OUTPUTS}
    cols |= {"p_el": rng.uniform(1, 9, 96), "p_pv": rng.uniform(0, 5, 96), "p_th": rng.uniform(0, 5, 96)}
    tr = Trajectory.from_columns(cols, start_s=0.0, step_s=900.0)
    k = control_kpis(tr)
    kj = jax.jit(control_kpis)(tr)
    assert_allclose(kj.comfort_violation_k, k.comfort_violation_k)
    batch = jax.tree_util.tree_map(lambda v: jnp.stack([v, v + 1.0]), tr)
    kv = jax.vmap(control_kpis)(batch)
    assert_allclose(kv.thermal_kw, [k.thermal_kw, k.thermal_kw + 1.0])
    text = format_kpi_table({"RB 20": k}, extra={"RB 20": {"projected": 3}})
    assert "| RB 20" in text and "projected" in text
