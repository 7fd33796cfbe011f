"""The jbc command line, run in-process on small inputs."""

from __future__ import annotations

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


def test_simulate_writes_trajectory_figure_and_table(tmp_path, capsys):
    from jbc.signals import Trajectory

    out = tmp_path / "run"
    assert cli.main(["simulate", "--controller", "rb20", "--days", "0.5", "--warmup-days", "0.25",
                     "--out", str(out), "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "| RB 20" in text and "P_th (kW)" in text
    tr = Trajectory.from_hdf5(out / "rb20.h5")
    assert tr.n_steps == 48 and str(tr.datetimes()[0]) == "2017-02-01T00:15:00"
    assert (out / "rb20.png").stat().st_size > 10_000 and (out / "kpis.md").exists()
    assert not (out / "rb20.checkpoint.h5").exists()


@pytest.mark.parametrize("days, message", [("nan", "--days: expected a finite number of days > 0, got nan"),
                                           ("0", "--days: expected a finite number of days > 0, got 0")])
def test_simulate_refuses_bad_days(tmp_path, capsys, days, message):
    assert cli.main(["simulate", "--controller", "rb20", "--days", days, "--out", str(tmp_path), "--quiet"]) == 2
    assert message in capsys.readouterr().err


def test_simulate_refuses_a_period_outside_the_weather(tmp_path, capsys):
    assert cli.main(["simulate", "--controller", "rb20", "--start", "12-31", "--days", "3",
                     "--out", str(tmp_path), "--quiet"]) == 2
    assert "the run needs weather from" in capsys.readouterr().err
