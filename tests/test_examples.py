"""The examples in ``examples/`` run, at small sizes, and give what they print.

Every example is imported from its path and its ``main(argv)`` called in
this process, so the programs they compile (the plant's blocks, its
drivers, the synthetic weather) are compiled once and shared: the
rule-based and the differentiable examples use the same run length, the
identification and the comparison the same open-loop chunks.

Compilation dominates (each example compiles its own closed-loop or
open-loop programs, 20-40 s on 2 CPU cores), so the default run keeps the
differentiable closed loop and checks that every example imports and parses
its options; the full runs of the examples whose library paths other
tests already run (rule-based control: ``test_runner``, ``test_cli``;
identification: ``test_readme``; EnergyPlus: ``test_cli``; calibration:
``test_calibration``) are marked ``slow``:
``python -m pytest -m slow tests/test_examples.py``.
"""

from __future__ import annotations

import importlib.util
import math
import sys

import numpy as np
import pytest

from jbc.sims.energyplus import energyplus_available
from tests.conftest import REPO

EXAMPLES = REPO / "examples"
#: One run length for the closed-loop examples (1 warm-up day + 1 recorded day), so they share compiled drivers.
CLOSED_LOOP_SIZE = ["--days", "1", "--warmup-days", "1"]
#: Central differences with steps of ~1e-6 K stay within one smooth piece of the KPIs; what is left is
#: float64 round-off of ~1e3 plant steps divided by 2 h (measured: 3e-10 to 4e-7).
FD_RTOL = 1e-5
#: Over a quarter-kelvin step the comfort violation's secant stays near its tangent (measured: 3-4 %, 1 day);
#: the grid exchange's does not (the exact tank switches add jumps), so it is not asserted.
SECANT_RTOL_COMFORT = 0.2


def load_example(name: str):
    """The module ``examples/<name>.py`` (not on ``sys.path``: examples are scripts, not a package)."""
    spec = importlib.util.spec_from_file_location(f"jbc_example_{name}", EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("name", sorted(p.stem for p in EXAMPLES.glob("*.py")))
def test_example_imports_and_documents_its_options(name, capsys):
    module = load_example(name)
    assert "Run from the repository root" in module.__doc__
    with pytest.raises(SystemExit) as exit_:
        module.main(["--help"])
    assert exit_.value.code == 0 and "--" in capsys.readouterr().out


def test_every_example_is_tested_and_listed():
    scripts = sorted(p.stem for p in EXAMPLES.glob("*.py"))
    tested = {name.removeprefix("test_").split("__")[0] for name in globals() if name.startswith("test_")}
    assert set(scripts) <= tested, f"examples without a test: {set(scripts) - tested}"
    readme = (EXAMPLES / "README.md").read_text()
    for name in scripts:
        assert f"examples/{name}.py" in readme, f"examples/README.md does not list {name}.py"


@pytest.mark.slow  # its library path (run_closed_loop on the JAX plant) is test_runner's and test_cli's
def test_rule_based_control(tmp_path, capsys):
    out = load_example("rule_based_control").main(["--controller", "rb20", *CLOSED_LOOP_SIZE,
                                                   "--out", str(tmp_path)])
    k = out["kpis"]
    assert out["n_blocks"] == 96
    assert out["figure"].is_file() and out["figure"].stat().st_size > 10_000
    # February in Barcelona: the heat pump runs, RB 20 keeps the zones inside the comfort band
    assert 0.5 < k["thermal_kw"] < k["electricity_kwh"] / 24.0 < 20.0
    assert k["comfort_violation_k"] < 0.05
    # the grid balance: import - export = consumption - PV
    assert k["import_kwh"] - k["export_kwh"] == pytest.approx(k["electricity_kwh"] - k["pv_kwh"], rel=1e-9)
    assert 0 <= out["n_projected"] <= 96
    printed = capsys.readouterr().out
    assert "| RB 20" in printed and str(out["figure"]) in printed


def test_differentiable_closed_loop(capsys):
    out = load_example("differentiable_closed_loop").main([*CLOSED_LOOP_SIZE, "--steps", "2", "--variants", "4"])
    jac = out["jacobian"]  # [KPI (P, C), parameter (offset, slope)]
    assert np.all(np.isfinite(jac)) and np.all(jac != 0.0)
    assert jac[1, 0] < 0 and jac[1, 1] < 0  # a hotter supply (higher offset or flatter slope) violates less
    np.testing.assert_allclose(out["fd_small"], jac, rtol=FD_RTOL)
    assert np.all(out["rel_err_quarter"][1] < SECANT_RTOL_COMFORT)
    objective = [h["objective"] for h in out["history"]]
    assert len(objective) == 3 and objective[-1] < objective[0]
    v = out["variants"]
    assert v["kpis"].shape == (4, 2) and v["grad_grid"].shape == (4, 2)
    assert np.all(np.isfinite(v["grad_grid"])) and np.all(np.isfinite(v["grad_comfort"]))
    assert np.std(v["kpis"][:, 0]) > 0.01  # the envelope variants differ
    assert v["vmap_vs_single"] < 1e-9  # vmap == the unbatched program, to round-off
    assert "optax.adam" in capsys.readouterr().out


@pytest.mark.slow
def test_identify_lss_nl(tmp_path):
    out = load_example("identify_lss_nl").main(["--points", "300", "--test-days", "3", "--out", str(tmp_path)])
    assert out["n_train"] == 300 and out["n_test"] == 3 * 96
    assert out["model_file"].is_file()
    assert out["roundtrip_max_abs_diff"] == 0.0 and out["roundtrip_mae_t"] == out["errors"]["one day"]["mae_t"]
    assert out["spectral_radius"] < 1.0
    for window in ("one hour", "one day"):
        e = out["errors"][window]
        assert all(math.isfinite(x) for x in e.values())
        assert e["mae_t"] < 2.0 and 0.0 < e["smrae_p"] < 2.0  # a model of 300 points: coarse, but a model


def test_compare_plants__skips_cleanly(tmp_path, capsys, monkeypatch):
    module = load_example("compare_plants")
    out = module.main(["--idf", str(tmp_path / "missing.idf")])
    assert "missing.idf" in out["skipped"]
    assert "skipped" in capsys.readouterr().out
    # as a script: it returns, so the interpreter exits with status 0
    monkeypatch.setattr(sys, "argv", ["compare_plants.py", "--weather", str(tmp_path / "missing.epw")])
    import runpy

    runpy.run_path(str(EXAMPLES / "compare_plants.py"), run_name="__main__")
    assert "skipped" in capsys.readouterr().out


@pytest.mark.slow
@pytest.mark.shared
@pytest.mark.skipif(not energyplus_available(), reason='needs EnergyPlus 25.2: pip install "jbc[energyplus]"')
def test_compare_plants__energyplus(tmp_path, energym_dir):
    out = load_example("compare_plants").main(["--days", "1", "--out", str(tmp_path),
                                               "--idf", str(energym_dir / "Apartments_heavy_th.idf"),
                                               "--weather", str(energym_dir / "ESP_Barcelona.081810_IWEC.epw")])
    assert "skipped" not in out
    assert out["zone_mae_k"].shape == (8,) and np.all(out["zone_mae_k"] < 1.0)  # one day: within 1 K everywhere
    assert abs(out["p_th_rel"]) < 0.3
    assert (tmp_path / "rb20.png").is_file() and (tmp_path / "rb20_energyplus.h5").is_file()


@pytest.mark.slow
@pytest.mark.skipif(not (EXAMPLES / "calibrate_plant.py").exists(), reason="examples/calibrate_plant.py is absent")
def test_calibrate_plant():
    result = load_example("calibrate_plant").main(["--days", "1", "--steps", "3", "--warmup-days", "1"])
    assert len(result.loss_history) >= 3 and result.loss_history[-1] < result.loss_history[0]


@pytest.mark.slow  # identification and the SQP are test_readme's, test_sqp's and test_mpc's at small sizes
def test_mpc_one_problem(capsys):
    out = load_example("mpc_one_problem").main(["--horizon", "24", "--max-iter", "6"])
    assert out["status"].ok and out["objective"] < out["start_objective"]
    assert out["plan"].shape == (24, 9)
    assert "plan, every 8th block" in capsys.readouterr().out


@pytest.mark.slow  # the MPC's closed loop is test_mpc's at a small horizon
def test_mpc_closed_loop(capsys):
    out = load_example("mpc_closed_loop").main(["--days", "0.25", "--warmup-days", "1.05", "--horizon", "24"])
    assert set(out["kpis"]) == {"MPC", "RB 20"} and out["median_step_s"] > 0
    assert "step time median" in capsys.readouterr().out
