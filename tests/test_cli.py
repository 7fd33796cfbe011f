"""The jbc command line, run in-process on small inputs."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import h5py
import pytest

from jbc import cli


def test_weather_synthetic_summary_and_plot(tmp_path, capsys):
    png = tmp_path / "w.png"
    assert cli.main(["weather", "--seed", "3", "--plot", str(png)]) == 0
    out = capsys.readouterr().out
    assert "synthetic Barcelona, seed 3" in out
    for month in ("Jan", "Jun", "Dec", "all"):
        assert f"| {month}" in out
    assert png.stat().st_size > 10_000


def test_weather_epw(iwec_epw, capsys):
    assert cli.main(["weather", "--epw", str(iwec_epw), "--pv", "energyplus"]) == 0
    out = capsys.readouterr().out
    assert "ESP_Barcelona.081810_IWEC.epw" in out and "energyplus system" in out


def test_bad_input_is_a_clear_error(tmp_path, capsys):
    bad = tmp_path / "bad.epw"
    bad.write_text("not an epw\n")
    assert cli.main(["weather", "--epw", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("jbc weather: error:") and "header lines" in err


def test_help_lists_commands(capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["--help"])
    assert exit_info.value.code == 0
    out = capsys.readouterr().out
    for command in ("weather", "simulate", "compare-plants", "identify", "evaluate", "energyplus"):
        assert f"    {command}" in out, command


#: a closed loop of 192 blocks, two checkpoints (the runs below share one compilation)
SIMULATE = ["simulate", "--controller", "rb20", "--days", "1.75", "--warmup-days", "0.25"]


def test_simulate_writes_trajectory_figure_and_table(tmp_path, capsys):
    from jbc.signals import Trajectory

    out = tmp_path / "run"
    assert cli.main(SIMULATE + ["--out", str(out), "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "| RB 20" in text and "P_th (kW)" in text
    tr = Trajectory.from_hdf5(out / "rb20.h5")
    assert tr.n_steps == 168 and str(tr.datetimes()[0]) == "2017-02-01T00:15:00"
    assert (out / "rb20.png").stat().st_size > 10_000 and (out / "kpis.md").exists()
    assert not (out / "rb20.checkpoint.h5").exists()
    # jbc kpis: the file's KPIs over all of it (the run's own table row), or over a window of its days
    from jbc.eval.kpi import control_kpis

    assert cli.main(["kpis", str(out / "rb20.h5")]) == 0
    row = [r for r in capsys.readouterr().out.splitlines() if r.startswith("| RB 20")]
    assert row and row[0] in text and "median step" not in row[0]  # no solver columns for a rule-based run
    assert cli.main(["kpis", str(out / "rb20.h5"), "--skip-days", "1", "--days", "0.5"]) == 0
    window = control_kpis(tr.isel(96, 144))
    assert f"| {float(window.grid_exchange_kw):6.2f} |" in capsys.readouterr().out
    assert cli.main(["kpis", str(out / "rb20.h5"), "--skip-days", "1", "--days", "1"]) == 2
    assert "168 recorded blocks (1.75 days), fewer than --skip-days 1 + --days 1" in capsys.readouterr().err
    assert cli.main(["kpis", str(out / "rb20.png")]) == 2
    assert "not a readable HDF5 file" in capsys.readouterr().err


@pytest.mark.parametrize("days, message", [("nan", "--days: expected a finite number of days > 0, got nan"),
                                           ("0", "--days: expected a finite number of days > 0, got 0")])
def test_simulate_refuses_bad_days(tmp_path, capsys, days, message):
    assert cli.main(["simulate", "--controller", "rb20", "--days", days, "--out", str(tmp_path), "--quiet"]) == 2
    assert message in capsys.readouterr().err


def test_simulate_refuses_a_period_outside_the_weather(tmp_path, capsys):
    assert cli.main(["simulate", "--controller", "rb20", "--start", "12-31", "--days", "3",
                     "--out", str(tmp_path), "--quiet"]) == 2
    assert "the run needs weather from" in capsys.readouterr().err


def test_simulate_resumes_keeps_and_reruns(tmp_path, capsys, monkeypatch):
    from jbc.control import runner
    from jbc.experiments import closed_loops

    out = tmp_path / "run"
    argv = SIMULATE + ["--out", str(out), "--quiet"]
    save = runner._save_checkpoint
    monkeypatch.setattr(closed_loops, "plot_closed_loop", lambda *args, **kwargs: None)  # figures: tested above

    def save_then_stop(*args, **kwargs):  # Ctrl-C right after the first checkpoint (block 96 of 192)
        save(*args, **kwargs)
        raise KeyboardInterrupt

    monkeypatch.setattr(runner, "_save_checkpoint", save_then_stop)
    assert cli.main(argv) == 130 and (out / "rb20.checkpoint.h5").exists()
    monkeypatch.setattr(runner, "_save_checkpoint", save)
    capsys.readouterr()
    assert cli.main(argv) == 0
    assert capsys.readouterr().out.startswith("resuming RB 20 at block 96 of 192\n")
    assert not (out / "rb20.checkpoint.h5").exists()
    table = (out / "kpis.md").read_text()

    def no_run(*args, **kwargs):
        pytest.fail("a finished run with the same inputs ran again")

    monkeypatch.setattr(closed_loops, "run_closed_loop", no_run)
    assert cli.main(argv) == 0
    text = capsys.readouterr().out
    assert text.startswith(f"RB 20: done, kept ({out / 'rb20.h5'}, the same inputs)\n") and table.strip() in text
    assert (out / "kpis.md").read_text() == table

    calls = []
    monkeypatch.setattr(closed_loops, "run_closed_loop", lambda *a, **k: calls.append(k["n_blocks"]) or
                        runner.run_closed_loop(*a, **k))  # replaces no_run
    assert cli.main(argv + ["--force"]) == 0 and calls == [168]
    assert "kept" not in capsys.readouterr().out
    assert cli.main([*argv, "--seed", "1"]) == 0 and calls == [168, 168]
    assert capsys.readouterr().out.startswith(f"RB 20: {out / 'rb20.h5'} is a run of other inputs (weather, "
                                              "inputs_sha256); running it again\n")

    # another process computes the same record (no object addresses in it), so a later jbc run keeps this one
    with h5py.File(out / "rb20.h5") as f:
        recorded = f["trajectory"].attrs["run"]
    code = textwrap.dedent("""
        import json, jax
        jax.config.update("jax_enable_x64", True)
        from jbc.control.rule_based import RULE_BASED
        from jbc.control.runner import start_seconds
        from jbc.experiments.closed_loops import _run_record
        from jbc.sims.plant import JaxPlant
        from jbc.sims.weather import synthetic_weather
        w = synthetic_weather("barcelona", seed=1, years=1)
        print(json.dumps(_run_record(RULE_BASED["rb20"], JaxPlant(), w, start_seconds("02-01", w), 168, 24,
                                     "synthetic Barcelona seed 1")))
    """)
    fresh = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert json.loads(fresh) == json.loads(recorded)
