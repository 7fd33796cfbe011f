"""The EnergyPlus plant: same channels as the JAX plant, the trace's numbers, robust runs.

Needs EnergyPlus 25.2 (``pip install "jbc[energyplus]"``); the model runs
also need ``../shared/energym``. Short runs (one day) here; the two-month
check against the trace is ``slow``.
"""

from __future__ import annotations

import numpy as np
import pytest

from jbc import signals
from jbc.constraints import AdmissibleSet
from jbc.control.rule_based import RULE_BASED
from jbc.control.runner import ClosedLoopResult, run_closed_loop
from jbc.sims.interface import Plant
from jbc.eval.kpi import control_kpis
from jbc.sims.energyplus import EnergyPlusError, EnergyPlusPlant, Idf, energyplus_available, load_mapping
from jbc.sims.energyplus.mapping import parse_mapping
from jbc.sims.plant import PLANT_CHANNELS
from jbc.sims.plant.fidelity import load_trace
from tests.helpers import TINY_MAPPING, assert_allclose, tiny_idf, tiny_plant

pytestmark = pytest.mark.skipif(not energyplus_available(),
                                reason='needs EnergyPlus 25.2: pip install "jbc[energyplus]"')
IX = {c: i for i, c in enumerate(PLANT_CHANNELS)}
DAYS = 1  # EnergyPlus' results depend on the run period's length (the first day of a one-day and
          # of a two-day run differ): compare runs of equal length


@pytest.fixture(scope="module")
def trace(energym_dir):
    return load_trace(energym_dir / "traces" / "rb20_febmar_iwec.npz")


@pytest.fixture(scope="module")
def model_95(energym_dir):
    return energym_dir / "Apartments_heavy_th.idf"


def _open_loop(model, epw, u, days, **kw):
    with EnergyPlusPlant(model, **kw) as ep:
        obs0 = ep.open_run("02-01", days, epw, u_warmup=u[0])
        rows = [ep.step(x) for x in u[: 96 * days]]
        run_dir = ep.run_dir
    return obs0, np.array(rows), run_dir


@pytest.fixture(scope="module")
def short_run(model_95, iwec_epw, trace):
    """One day of the trace's controls on the published (9.5, upgraded on the fly) model."""
    return _open_loop(model_95, iwec_epw, trace.u_c, DAYS)


def test_short_run_matches_the_trace(short_run, trace):
    obs0, v, run_dir = short_run
    n = v.shape[0]
    c = trace.channels
    assert v.shape == (96 * DAYS, len(PLANT_CHANNELS)) and obs0.shape == (len(PLANT_CHANNELS),)
    assert not run_dir.exists(), "the run folder is removed on close"
    np.testing.assert_array_equal(v[:, :9], trace.u_c[:n])  # controls reported as applied
    # weather: EnergyPlus' own values, so exact to print precision
    assert_allclose(v[:, IX["t_out"]], c["Ext_T"][:n], atol=1e-9)
    assert_allclose(v[:, IX["rh"]], c["Ext_RH"][:n], atol=1e-9)
    # electricity books close: facility demand = thermal systems + lights and appliances
    assert_allclose(v[:, IX["p_el"]], v[:, IX["p_th"]] + v[:, IX["p_other"]], rtol=1e-9)
    assert_allclose(v[:, IX["p_other"]], (c["Pw_lights"] + c["Pw_appliances"])[:n] * 1e-3, rtol=1e-9)
    # same engine and model, but the on/off phase of fan coils and heat pump differs from the
    # trace's (a 59-day run's does too): zone means agree closely, one day's power means to 8 %;
    # the slow two-month test holds them to 1 %
    for j in range(1, 9):
        assert abs(v[:, IX[f"t_zone_{j}"]].mean() - c[f"Z0{j}_T"][:n].mean()) < 0.05
    assert v[:, IX["p_th"]].mean() == pytest.approx(c["P_th"][:n].mean() * 1e-3, rel=0.08)
    grid, grid_ep = np.abs(v[:, IX["p_el"]] - v[:, IX["p_pv"]]), np.abs(c["Fa_Pw_All"] - c["Fa_Pw_Prod"])[:n] * 1e-3
    assert grid.mean() == pytest.approx(grid_ep.mean(), rel=0.08)
    assert v[:, IX["p_pv"]].mean() == pytest.approx(c["Fa_Pw_Prod"][:n].mean() * 1e-3, rel=1e-3)
    unmapped = {k for k in PLANT_CHANNELS if np.isnan(v[:, IX[k]]).all()}
    assert unmapped == {"hp_on_frac", "hp_cop", "q_loop_imbalance", "heat_in", "heat_through"}


def test_upgraded_model_runs_like_the_shipped_v25(short_run, energym_dir, iwec_epw, trace):
    _, v, _ = short_run
    _, v25, _ = _open_loop(energym_dir / "v25" / "Apartments_heavy_th_v25.idf", iwec_epw, trace.u_c, DAYS)
    np.testing.assert_array_equal(v25, v)


def test_interleaved_runs_do_not_collide(iwec_epw):
    # Two runs stepped in turn, each in its own process and folder, each reading back its own controls
    # (the tiny model: process mechanics in seconds; the building's runs are checked against the trace above)
    mapping = parse_mapping({**TINY_MAPPING, "channels": {
        "t_zone_1": {"variable": "Schedule Value", "keys": ["u0"], "agg": "end"},
        "t_out": {"variable": "Site Outdoor Air Drybulb Temperature", "keys": ["Environment"], "agg": "end"}}})
    model = Idf.parse(tiny_idf())
    u = np.tile(RULE_BASED["rb20"].controls(12.0), (8, 1))
    u[:, 0] = 19.0 + 0.25 * np.arange(8)
    u21 = u.copy()
    u21[:, 0] += 2.0
    with EnergyPlusPlant(model, mapping=mapping) as a, EnergyPlusPlant(model, mapping=mapping) as b:
        a.open_run("02-01", 1, iwec_epw, u_warmup=u[0])
        b.open_run("02-01", 1, iwec_epw, u_warmup=u21[0])
        assert a.run_dir != b.run_dir
        ra, rb = [], []
        for k in range(8):
            ra.append(a.step(u[k]))
            rb.append(b.step(u21[k]))
    ra, rb = np.array(ra), np.array(rb)
    np.testing.assert_array_equal(ra[:, IX["t_zone_1"]], u[:, 0])
    np.testing.assert_array_equal(rb[:, IX["t_zone_1"]], u21[:, 0])
    np.testing.assert_array_equal(ra[:, IX["t_out"]], rb[:, IX["t_out"]])  # the same weather in both
    with EnergyPlusPlant(model, mapping=mapping) as alone:  # and the same as a run on its own
        alone.open_run("02-01", 1, iwec_epw, u_warmup=u[0])
        np.testing.assert_array_equal(np.array([alone.step(x) for x in u]), ra)


def test_close_early_releases_everything(iwec_epw):
    ep = tiny_plant()  # the process mechanics only: a model that starts in seconds
    ep.open_run("02-01", 1, iwec_epw)
    ep.step(RULE_BASED["rb20"].controls(12.0))
    proc, run_dir = ep._proc, ep.run_dir
    ep.close()
    assert proc.poll() is not None and not run_dir.exists()
    with pytest.raises(RuntimeError, match="no run in progress"):
        ep.step(np.full(9, 45.0))
    ep.close()  # twice is fine


def test_fatal_error_carries_energyplus_messages(tmp_path, iwec_epw):
    model = Idf.parse("""
      Version, 25.2;
      Timestep, 20;
      SimulationControl, No, No, No, No, Yes, No, 1;
      Building, tiny, 0, Suburbs, 0.04, 0.4, FullExterior, 25, 6;
      RunPeriod, p, 1, 1, , 1, 2, , , Yes, Yes, No, Yes, Yes;
      Schedule:Constant, s, , 1;
      ThermostatSetpoint:SingleHeating, t, no_such_schedule;
    """)
    with EnergyPlusPlant(model, timeout_s=120) as ep, pytest.raises(EnergyPlusError) as err:
        ep.open_run("02-01", 1, iwec_epw)
    assert "Fatal" in str(err.value) or "Severe" in str(err.value)


def test_bad_arguments(model_95, iwec_epw, trace):
    with EnergyPlusPlant(model_95) as ep:
        with pytest.raises(ValueError, match="whole number of days"):
            ep.open_run("02-01", 1.5, iwec_epw)
        with pytest.raises(ValueError, match="midnight"):
            ep.open_run("02-01 06:00", 1, iwec_epw)
        with pytest.raises(ValueError, match="u_warmup"):
            ep.open_run("02-01", 1, iwec_epw, u_warmup=np.full(9, 60.0))
    with pytest.raises(ValueError, match="no such IDF"):
        EnergyPlusPlant("missing.idf")


def test_mapping_validation():
    m = load_mapping()
    assert len(m.controls) == len(signals.CONTROLS)
    with pytest.raises(ValueError, match="not a jbc EnergyPlus mapping"):
        parse_mapping({"format": "x"})
    good = {"format": "jbc.energyplus_mapping", "format_version": 1, "zone_timesteps_per_block": 5,
            "controls": dict(zip(signals.CONTROLS, m.controls)), "channels": {}}
    with pytest.raises(ValueError, match="'controls' lacks"):
        parse_mapping({**good, "controls": {}})
    with pytest.raises(ValueError, match="'agg'"):
        parse_mapping({**good, "channels": {"t_out": {"variable": "v", "keys": ["k"], "agg": "max"}}})
    with pytest.raises(ValueError, match="sums"):
        parse_mapping({**good, "channels": {"p_th": {"sum": ["p_hp"]}}})


@pytest.mark.slow
def test_rb20_february_march_matches_the_trace(model_95, iwec_epw, trace):
    """The issue's check: RB 20, 1 Feb - 31 Mar, IWEC, through jbc's runner, against the trace."""
    with EnergyPlusPlant(model_95) as ep:
        res = run_closed_loop(RULE_BASED["rb20"], ep, iwec_epw, start="02-01", n_blocks=59 * 96,
                                         admissible=AdmissibleSet(tank_hp_margin_k=None), u_warmup=trace.u_c[0])
    tr, c = res.trajectory, trace.channels
    assert_allclose(np.asarray(tr.values[:, :9]), trace.u_c, atol=1e-12)
    kpi = control_kpis(tr)
    p_ep, p_th_ep = np.abs(c["Fa_Pw_All"] - c["Fa_Pw_Prod"]).mean() * 1e-3, c["P_th"].mean() * 1e-3
    dz = [float(np.mean(tr[f"t_zone_{j}"])) - c[f"Z0{j}_T"].mean() for j in range(1, 9)]
    print(f"P {float(kpi.grid_exchange_kw):.4f} vs {p_ep:.4f} kW, P_th {float(kpi.thermal_kw):.4f} vs {p_th_ep:.4f} kW, "
          f"zone mean differences {np.round(dz, 4)} K")
    assert float(kpi.grid_exchange_kw) == pytest.approx(p_ep, rel=0.01)
    assert float(kpi.thermal_kw) == pytest.approx(p_th_ep, rel=0.01)
    assert max(abs(d) for d in dz) < 0.05


def test_cli_upgrade_and_simulate(model_95, iwec_epw, trace, tmp_path, capsys):
    """The upgrade and a rule-based closed loop (RB 20 gives the trace's controls), each through the command
    line (one day: the building's runs take ~10 s)."""
    from jbc.cli import main
    from jbc.signals import Trajectory

    assert main(["energyplus", "upgrade", str(model_95), str(tmp_path / "m25.idf")]) == 0
    assert Idf.read(tmp_path / "m25.idf").version == "25.2"
    assert (tmp_path / "m25.interface.json").exists()
    assert main(["simulate", "--plant", "energyplus", "--idf", str(tmp_path / "m25.idf"), "--weather", str(iwec_epw),
                 "--controller", "rb20", "--days", "1", "--warmup-days", "0", "--out", str(tmp_path / "sim"),
                 "--quiet"]) == 0
    tr = Trajectory.from_hdf5(tmp_path / "sim" / "rb20.h5")
    assert tr.n_steps == 96 and (tmp_path / "sim" / "rb20.png").exists()
    assert tr.channels[:9] == signals.CONTROLS and "hp_cop" not in tr.channels
    assert str(tr.datetimes()[0]) == "2017-02-01T00:15:00"
    assert_allclose(np.asarray(tr.values[:, :9]), trace.u_c[:96], atol=1e-12)
    res = ClosedLoopResult.of_trajectory(tr)
    assert res.n_projected == 0 and res.n_fallback == 0
    with EnergyPlusPlant(model_95) as ep:
        assert isinstance(ep, Plant) and not ep.jittable and not ep.resumable
    assert "Closed loop on the EnergyPlus plant" in capsys.readouterr().out
    assert main(["simulate", "--plant", "energyplus", "--out", str(tmp_path / "x")]) == 2
    assert "--idf" in capsys.readouterr().err


@pytest.mark.slow  # another EnergyPlus run and a JAX one (about 15 s); the suite's EnergyPlus runs are above
def test_cli_compare_plants(model_95, iwec_epw, tmp_path, capsys):
    from jbc.cli import main
    from jbc.signals import Trajectory

    assert main(["compare-plants", "--idf", str(model_95), "--weather", str(iwec_epw), "--days", "1",
                 "--controls", "random", "--out", str(tmp_path / "cmp"), "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "| random" in out and (tmp_path / "cmp" / "random.png").exists()
    assert Trajectory.from_hdf5(tmp_path / "cmp" / "random_energyplus.h5").n_steps == 96
    assert main(["compare-plants", "--idf", str(model_95), "--weather", str(iwec_epw), "--controls", "rb7"]) == 2
