"""The JAX plant against EnergyPlus, and the rule-based order on synthetic weather."""

from __future__ import annotations

import numpy as np
import pytest

from jbc.constraints import AdmissibleSet
from jbc.control.rule_based import RULE_BASED
from jbc.control.runner import run_closed_loop
from jbc.eval.kpi import control_kpis
from jbc.sims import plant
from jbc.sims.plant import fidelity
from jbc.sims.weather import read_epw, synthetic_weather


@pytest.fixture(scope="module")
def rb20_trace_run(energym_dir):
    trace = fidelity.load_trace(energym_dir / "traces" / "rb20_febmar_iwec.npz")
    weather = read_epw(energym_dir / "ESP_Barcelona.081810_IWEC.epw", year=trace.year)
    traj = fidelity.run_like_trace(plant.energyplus_params(), trace, weather)
    return fidelity.fidelity_metrics(traj, trace)


def test_matches_energyplus_rb20_feb_mar(rb20_trace_run):
    m = rb20_trace_run
    # measured with the DoE fit (BENCHMARKS.md): zone MAE 0.19-0.21 K, P_th -0.1 %, grid -1.6 %, supply
    # MAE 1.32 K, daily P_th error slope 0.07 kW/K over the 59 days; bounds with a margin for numerics
    assert np.all(m["zone_mae_k"] <= 0.3), m["zone_mae_k"]
    assert abs(m["p_th_rel"]) <= 0.03, (m["p_th_kw"], m["p_th_ep_kw"])
    assert abs(m["grid_rel"]) <= 0.03, (m["grid_kw"], m["grid_ep_kw"])
    assert m["supply_mae_k"] <= 1.6
    assert abs(m["p_th_slope_kw_per_k"]) <= 0.1


@pytest.fixture(scope="module")
def synthetic_rb_kpis():
    weather = synthetic_weather("barcelona", seed=0)
    out = {}
    for name in ("rb19", "rb19_5", "rb20", "rb21"):
        # the paper's rule-based controllers as EnergyPlus ran them (no tank rule)
        res = run_closed_loop(RULE_BASED[name], plant.JaxPlant(), weather, start="02-01", n_blocks=59 * 96,
                              warmup_blocks=7 * 96, admissible=AdmissibleSet(tank_hp_margin_k=None))
        assert res.n_projected == 0
        out[name] = control_kpis(res.trajectory)
    return out


def test_rule_based_order_on_synthetic_weather(synthetic_rb_kpis):
    p = [float(synthetic_rb_kpis[n].grid_exchange_kw) for n in ("rb19", "rb19_5", "rb20", "rb21")]
    assert p == sorted(p) and len(set(p)) == 4, p
    assert 4.0 <= float(synthetic_rb_kpis["rb20"].thermal_kw) <= 6.0
    assert float(synthetic_rb_kpis["rb20"].comfort_violation_k) == 0.0
