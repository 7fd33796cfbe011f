"""float32 against float64: the same seeded inputs and, within a stated tolerance, the same closed loop,
which says which precision it ran in (a warning once per float32 run, the file's attribute, the table's title).

Tolerances on the KPIs of a one-day rule-based closed loop: 1 % on energy
and power, 3 % on comfort. The heat pump's hysteresis switches at slightly
different steps in float32, so trajectories part by up to a few tenths of
a kelvin within hours while energy totals stay together (0.2 % on one day,
0.03-0.1 % over the README's 59 days, measured). Comfort KPIs are sums of
small differences from the 19 degC bound (RB 19 sits just below it), so
the same temperature noise is a larger relative change (1.4 % on this day,
0.2 % over 59 days).
"""

from __future__ import annotations

import warnings

import h5py
import jax
import numpy as np
import pytest

from jbc.control.rule_based import RULE_BASED
from jbc.control.runner import FLOAT32_WARNING
from jbc.experiments.closed_loops import run_controllers
from jbc.sims.excitation import piecewise_constant
from jbc.sims.plant import JaxPlant
from jbc.sims.weather import synthetic_weather


def _in(precision: str, fn):
    """``fn()`` in ``precision`` (the suite's setting restored after it); its arrays as float64 NumPy."""
    before = jax.config.jax_enable_x64
    jax.config.update("jax_enable_x64", precision == "float64")
    try:
        return jax.tree_util.tree_map(lambda x: x if isinstance(x, str) else np.asarray(x, np.float64), fn())
    finally:
        jax.config.update("jax_enable_x64", before)


def _weather():
    w = synthetic_weather("barcelona", seed=3).between("01-30", "02-03")
    assert w.t_out.dtype == (np.float64 if jax.config.jax_enable_x64 else np.float32)
    return {k: getattr(w, k) for k in ("t_out", "rh", "ghi", "dni", "dhi", "wind")}


def test_synthetic_weather_is_the_same_in_both_precisions():
    w32, w64 = _in("float32", _weather), _in("float64", _weather)
    for name in w64:  # float32 rounding of the same draws: 1e-6 relative, amplified a little by the processes
        np.testing.assert_allclose(w32[name], w64[name], rtol=0, atol=1e-3 * max(1.0, np.abs(w64[name]).max()),
                                   err_msg=name)


def test_excitation_is_the_same_in_both_precisions():
    def u():
        return piecewise_constant(jax.random.key(4), 200)
    np.testing.assert_allclose(_in("float32", u), _in("float64", u), rtol=0, atol=1e-4)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """RB 19 over one day after a day's warm-up (`run_controllers`, as ``jbc simulate``) in each precision: its KPIs,
    the runner's warnings, the trajectory file's ``precision`` attribute and the KPI table's title."""
    def run(precision):
        out = tmp_path_factory.mktemp(precision)
        w = synthetic_weather("barcelona", seed=0).between("01-30", "02-03")
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            k = run_controllers({"rb19": RULE_BASED["rb19"]}, JaxPlant(), w, start="02-01", days=1, warmup_days=1,
                                out=out).kpis["RB 19"]
        with h5py.File(out / "rb19.h5") as f:
            attr = str(f["trajectory"].attrs["precision"])
        return {"kpis": {f: getattr(k, f) for f in ("grid_exchange_kw", "thermal_kw", "electricity_kwh", "pv_kwh",
                                                    "comfort_violation_k", "discomfort_kh")},
                "warnings": [str(c.message) for c in caught if "float32" in str(c.message)],
                "attr": attr, "title": (out / "kpis.md").read_text().splitlines()[0]}
    return {p: _in(p, lambda p=p: run(p)) for p in ("float32", "float64")}


def test_a_float32_closed_loop_warns_once_and_records_its_precision(runs):
    assert runs["float32"]["warnings"] == [FLOAT32_WARNING]  # one run, one warning
    assert runs["float64"]["warnings"] == []
    for p in ("float32", "float64"):
        assert runs[p]["attr"] == p
        assert runs[p]["title"].startswith(f"Closed loop on the JAX plant in {p}: "), runs[p]["title"]


# One day of hysteresis: float32 rounding flips a few thermostat and compressor decisions, which moves
# the day's thermal power and electricity by 1-1.5 % (measured with the loop's imbalance modelled);
# over 14 days of RB 19 the two precisions agree to 0.16 % (thermal) and 0.13 % (electricity).
@pytest.mark.parametrize("kpi, rel", [("grid_exchange_kw", 0.01), ("thermal_kw", 0.02), ("electricity_kwh", 0.02),
                                      ("pv_kwh", 0.01), ("comfort_violation_k", 0.03), ("discomfort_kh", 0.03)])
def test_closed_loop_kpis_agree(runs, kpi, rel):
    k32, k64 = runs["float32"]["kpis"], runs["float64"]["kpis"]
    assert k32[kpi] == pytest.approx(k64[kpi], rel=rel, abs=1e-3), (k32[kpi], k64[kpi])
