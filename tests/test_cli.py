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
    with pytest.raises(SystemExit):
        cli.main(["--help"])
    assert "weather" in capsys.readouterr().out
