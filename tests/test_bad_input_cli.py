"""Bad input to ``jbc``: one line ``jbc <command>: error: ...`` and exit status 2, never a traceback.

Each case fails before any simulation (at parse time, at the output lock,
or in a stand-in for the library call), so the file runs in seconds.
"""

from __future__ import annotations

import errno
import fcntl
import os
import signal
import subprocess
import sys
import textwrap
import types
import warnings

import numpy as np
import pytest

import jbc
from jbc import _lock, cli


def run(argv, capsys):
    """``(status, stdout, stderr lines)`` of ``jbc ARGV`` in-process."""
    status = cli.main([str(a) for a in argv])
    captured = capsys.readouterr()
    return status, captured.out, captured.err.splitlines()


def assert_one_error(argv, capsys, command, message):
    status, out, err = run(argv, capsys)
    assert status == 2, (out, err)
    assert len(err) == 1, err
    assert err[0].startswith(f"jbc {command}: error: "), err
    assert message in err[0], err
    return err[0]


# -- numbers: refused at parse time, naming the option ----------------------------------------------------------------
@pytest.mark.parametrize("argv, message", [
    (["simulate", "--days", "inf"], "--days: expected a finite number of days > 0, got inf"),
    (["simulate", "--days", "nan"], "--days: expected a finite number of days > 0, got nan"),
    (["simulate", "--days", "-1"], "--days: expected a finite number of days > 0, got -1"),
    (["simulate", "--days", "0"], "--days: expected a finite number of days > 0, got 0"),
    (["simulate", "--days", "0.001"], "--days: expected at least one 15-minute block"),
    (["simulate", "--days", "two"], "--days: expected a finite number of days > 0, got two"),
    (["simulate", "--warmup-days", "-2"], "--warmup-days: expected a finite number of days >= 0, got -2"),
    (["simulate", "--warmup-days", "nan"], "--warmup-days: expected a finite number of days >= 0, got nan"),
    (["simulate", "--seed", "-1"], "--seed: expected an integer seed in [0, 4294967295], got -1"),
    (["simulate", "--controller", "rb99"], "--controller: invalid choice: 'rb99'"),
    (["weather", "--years", "0"], "--years: expected a whole number of years >= 1, got 0"),
    (["identify", "--points", "0"], "--points: expected a whole number of points >= 1, got 0"),
    (["identify", "--order", "2.5"], "--order: expected a whole number of states >= 1, got 2.5"),
    (["identify", "--block-rows", "1"], "--block-rows: expected a whole number of block rows >= 2, got 1"),
    (["identify", "--gamma", "0"], "--gamma: expected a finite gamma > 0, got 0"),
    (["identify", "--alpha", "inf"], "--alpha: expected a finite alpha > 0, got inf"),
    (["evaluate", "m.h5", "--test-seed", "x"], "--test-seed: expected an integer seed"),
    (["mpc", "--model", "m.h5", "--jacobian-lags", "-2"],
     "--jacobian-lags: expected a whole number of blocks >= 0, 'all' or 'auto', got -2"),
    (["mpc", "--model", "m.h5", "--reduced-order", "0"],
     "--reduced-order: expected a whole number of states >= 1, 'none' or 'auto', got 0"),
    (["train", "--instances", "0"], "--instances: expected a whole number of instances >= 1, got 0"),
    (["train", "--config", "huge"], "--config: invalid choice: 'huge'"),
    (["train", "--n-past", "1.5"], "--n-past: expected a whole number of encoder blocks >= 1, got 1.5"),
    (["compare-plants", "--idf", "m.idf", "--weather", "w.epw", "--days", "1.5"],
     "--days: expected a whole number of days >= 1, got 1.5"),
])
def test_numbers_are_checked_at_parse_time(argv, message, capsys, monkeypatch, tmp_path):
    monkeypatch.setattr(cli, "_enable_x64", lambda: pytest.fail("the command ran"))
    monkeypatch.chdir(tmp_path)
    (tmp_path / "m.h5").write_text("")  # --model must name an existing file
    assert_one_error(argv, capsys, argv[0], message)


@pytest.mark.parametrize("argv, message", [
    (["identify", "--points", "1"], "--points: expected at least 287 points for --order 8 and --block-rows 20 "
                                    "(N4SID needs (12 inputs + 2) x block rows + order - 1), got 1"),
    (["identify", "--points", "200"], "--points: expected at least 287 points for --order 8 and --block-rows 20"),
    (["identify", "--points", "286"], "--points: expected at least 287 points for --order 8 and --block-rows 20"),
    (["identify", "--points", "146", "--block-rows", "10"],
     "--points: expected at least 147 points for --order 8 and --block-rows 10"),
    (["identify", "--points", "30", "--block-rows", "2", "--order", "4"],
     "--points: expected at least 31 points for --order 4 and --block-rows 2"),
    (["identify", "--points", "4000", "--order", "200"],
     "--order: expected at most 152 states for --block-rows 20 (8 outputs x (block rows - 1)), got 200"),
    (["mpc", "--model", "m.h5", "--backoff", "3"],
     "--backoff: expected a back-off in [0, 2.5) K (less than half the comfort band [19, 24] degC), got 3"),
    (["mpc", "--model", "m.h5", "--backoff", "2.5"], "--backoff: expected a back-off in [0, 2.5) K"),
    (["mpc", "--model", "m.h5", "--backoff", "-1"], "--backoff: expected a finite back-off in K >= 0, got -1"),
    (["mpc", "--model", "models"], "--model: models is a folder, expected an .h5 model file or 'oracle'"),
    (["mpc", "--model", "oracle", "m.h5"], "--model oracle: run the oracle alone"),
    (["mpc", "--model", "m.h5", "--batch", "--plant", "energyplus"], "--batch: LSS-NL model files on --plant jax"),
    (["mpc", "--model", "m.h5", "models/../m.h5"], "--model: two files share the name m"),
    (["simulate", "--start", "13-40"], "--start: expected a date MM-DD or YYYY-MM-DD, optionally with ' HH:MM' "
                                       "(local standard time), got '13-40'"),
    (["mpc", "--model", "oracle", "--start", "02-30"], "--start: expected a date MM-DD or YYYY-MM-DD"),
    (["compare-plants", "--idf", "m.idf", "--weather", "w.epw", "--start", "2-1x"], "--start: expected a date"),
    (["evaluate", "m.h5", "--stop", "05-32"], "--stop: expected a date MM-DD or YYYY-MM-DD"),
])
def test_options_that_depend_on_others_are_checked_before_the_command(argv, message, capsys, monkeypatch, tmp_path):
    monkeypatch.setattr(cli, "_enable_x64", lambda: pytest.fail("the command ran"))
    monkeypatch.chdir(tmp_path)
    (tmp_path / "m.h5").write_text("")
    (tmp_path / "models").mkdir()
    out = [] if argv[0] == "evaluate" else ["--out", tmp_path / "out"]  # evaluate writes no folder
    assert_one_error([*argv, *out], capsys, argv[0], message)
    assert not (tmp_path / "out").exists()  # nothing created


def test_identify_accepts_the_least_points():
    for argv in (["--points", "287"], ["--points", "143", "--block-rows", "10", "--order", "4"],
                 ["--points", "28", "--block-rows", "2", "--order", "1"]):
        args = cli.build_parser().parse_args(["identify", *argv])
        args.check(args)


def test_identify_lss_nl_refuses_too_few_points_before_making_data(tmp_path, monkeypatch):
    from jbc.experiments import datasets, identification

    monkeypatch.setattr(datasets, "lssnl_training_set", lambda *args, **kwargs: pytest.fail("data were made"))
    with pytest.raises(ValueError, match=r"identify_lss_nl: points: expected at least 287 for order=8 and "
                                         r"block_rows=20 \(N4SID needs \(12 inputs \+ 2\) x block_rows \+ order - 1\), "
                                         r"got 200"):
        identification.identify_lss_nl(200, 1, out=tmp_path / "m.h5")
    with pytest.raises(ValueError, match=r"identify_lss_nl: order: expected 1 to 8 states for block_rows=2"):
        identification.identify_lss_nl(4000, 1, out=tmp_path / "m.h5", order=9, block_rows=2)
    assert not (tmp_path / "m.h5").exists()


def test_the_backoff_bound_is_mpc_configs():
    import argparse

    from jbc.constraints import COMFORT_BAND_C
    from jbc.solvers.mpc_problem import MpcConfig

    half = 0.5 * (COMFORT_BAND_C[1] - COMFORT_BAND_C[0])
    assert cli._backoff(repr(half - 1e-9)) == MpcConfig(backoff_k=half - 1e-9).backoff_k
    with pytest.raises(argparse.ArgumentTypeError):
        cli._backoff(repr(half))
    with pytest.raises(ValueError, match="MpcConfig.backoff_k"):
        MpcConfig(backoff_k=half)


def test_refusals_import_no_jax_and_create_nothing(tmp_path):
    (tmp_path / "m.h5").write_text("")
    (tmp_path / "folder.h5").mkdir()
    cases = [["simulate", "--start", "13-40"], ["mpc", "--model", "missing.h5"], ["mpc", "--model", "folder.h5"],
             ["mpc", "--model", "m.h5", "--backoff", "3"], ["mpc", "--model", "oracle", "--plant", "energyplus"],
             ["identify", "--points", "200"]]
    code = textwrap.dedent(f"""
        import contextlib, io, os, sys
        from jbc import cli
        for i, argv in enumerate({cases!r}):
            with contextlib.redirect_stderr(io.StringIO()) as err:
                status = cli.main(argv + ["--out", f"out{{i}}" + (".h5" if argv[0] == "identify" else "")])
            print(status, err.getvalue().count("error: --"), sorted(os.listdir(".")))
        print(sorted(m for m in sys.modules if m.split(".")[0] in ("jax", "jaxlib", "h5py")))
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         cwd=tmp_path).stdout.splitlines()
    assert out[:-1] == ["2 1 ['folder.h5', 'm.h5']"] * len(cases)  # exit 2, the option named, no out* created
    assert out[-1] == "[]"


def test_an_unknown_option_is_one_line(capsys):
    status, _, err = run(["simulate", "--bogus"], capsys)
    assert status == 2 and err == ["jbc: error: unrecognized arguments: --bogus"]


# -- --out -------------------------------------------------------------------------------------------------------------
def test_out_an_existing_file(tmp_path, capsys):
    f = tmp_path / "f"
    f.write_text("")
    assert_one_error(["simulate", "--out", f], capsys, "simulate", f"--out: {f} is a file, expected a folder")


def test_out_a_folder_where_a_file_is_expected(tmp_path, capsys):
    assert_one_error(["identify", "--out", tmp_path], capsys, "identify",
                     f"--out: {tmp_path} is a folder, expected a file name")


@pytest.mark.parametrize("where", ["under a file", "proc"])
def test_out_that_cannot_be_created(tmp_path, capsys, where):
    if where == "proc":
        if not os.path.isdir("/proc/self"):
            pytest.skip("no /proc here")
        out = "/proc/jbc-cannot-be-here"
    else:
        (tmp_path / "f").write_text("")
        out = tmp_path / "f" / "run"
    assert_one_error(["simulate", "--out", out, "--quiet"], capsys, "simulate",
                     f"--out {out}: cannot create the folder")


# -- failures while running: stand-ins for the library call ------------------------------------------------------------
def fail_with(monkeypatch, error):
    def run_controllers(*args, **kwargs):
        raise error

    monkeypatch.setattr(cli, "_simulation_weather", lambda args: (None, "no weather"))  # no compile
    monkeypatch.setattr("jbc.experiments.closed_loops.run_controllers", run_controllers)


def test_a_full_disk_names_the_output(tmp_path, capsys, monkeypatch):
    fail_with(monkeypatch, OSError(errno.ENOSPC, "No space left on device"))
    assert_one_error(["simulate", "--out", tmp_path, "--quiet"], capsys, "simulate",
                     f"No space left on device (writing to {tmp_path})")
    assert not (tmp_path / ".jbc.lock").exists()  # released


def test_a_read_only_disk_names_the_path(tmp_path, capsys, monkeypatch):
    path = tmp_path / "rb20.h5"
    fail_with(monkeypatch, OSError(errno.EROFS, "Read-only file system", str(path)))
    assert_one_error(["simulate", "--out", tmp_path, "--quiet"], capsys, "simulate",
                     f"error: {path}: Read-only file system")


def test_energyplus_errors_are_one_line(tmp_path, capsys, monkeypatch):
    from jbc.sims.energyplus import EnergyPlusError

    fail_with(monkeypatch, EnergyPlusError("EnergyPlus failed on m.idf:\n   ** Severe  ** bad schedule\n"))
    line = assert_one_error(["simulate", "--out", tmp_path, "--quiet"], capsys, "simulate",
                            "EnergyPlus failed on m.idf: | ** Severe  ** bad schedule")
    assert line.endswith("bad schedule")


def test_debug_shows_the_traceback(tmp_path, capsys, monkeypatch):
    fail_with(monkeypatch, ValueError("boom"))
    with pytest.raises(ValueError, match="boom"):
        cli.main(["--debug", "simulate", "--out", str(tmp_path), "--quiet"])
    with pytest.raises(ValueError, match="boom"):  # also after the command
        cli.main(["simulate", "--out", str(tmp_path), "--quiet", "--debug"])
    assert cli.main(["simulate", "--out", str(tmp_path), "--quiet"]) == 2
    assert not (tmp_path / ".jbc.lock").exists()


def test_a_bug_is_not_hidden(tmp_path, monkeypatch):
    fail_with(monkeypatch, TypeError("a bug"))
    with pytest.raises(TypeError, match="a bug"):
        cli.main(["simulate", "--out", str(tmp_path), "--quiet"])


def test_ctrl_c_is_one_line_and_130(tmp_path, capsys, monkeypatch):
    fail_with(monkeypatch, KeyboardInterrupt())
    status, _, err = run(["simulate", "--out", tmp_path, "--quiet"], capsys)
    assert status == 130 and err == ["jbc simulate: interrupted"]
    assert not (tmp_path / ".jbc.lock").exists()


# -- the output lock ---------------------------------------------------------------------------------------------------
def hold_by_hand(path, text="1234\njbc simulate\n"):
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    os.write(fd, text.encode())
    return fd


def test_a_second_run_on_the_same_out_is_refused(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(cli, "_enable_x64", lambda: pytest.fail("the command ran"))
    fd = hold_by_hand(tmp_path / ".jbc.lock")
    try:
        assert_one_error(["simulate", "--out", tmp_path, "--quiet"], capsys, "simulate",
                         f"--out {tmp_path}: in use by another jbc run (pid 1234, jbc simulate); wait for it or "
                         f"choose another --out")
        assert_one_error(["compare-plants", "--idf", "m.idf", "--weather", "w.epw", "--out", tmp_path],
                         capsys, "compare-plants", "in use by another jbc run (pid 1234, jbc simulate)")
    finally:
        os.close(fd)


def test_identify_locks_beside_its_model_file(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(cli, "_enable_x64", lambda: pytest.fail("the command ran"))
    fd = hold_by_hand(tmp_path / ".m.h5.jbc.lock", "99\njbc identify\n")
    try:
        assert_one_error(["identify", "--out", tmp_path / "m.h5", "--quiet"], capsys, "identify",
                         f"--out {tmp_path / 'm.h5'}: in use by another jbc run (pid 99, jbc identify)")
    finally:
        os.close(fd)


def test_the_lock_is_released_when_its_process_dies(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(cli, "_enable_x64", lambda: pytest.fail("the command ran"))
    code = textwrap.dedent(f"""
        import sys, time
        from jbc import _lock
        with _lock.hold({str(tmp_path / '.jbc.lock')!r}, "jbc simulate"):
            print("held", flush=True)
            time.sleep(60)
    """)
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "held"
        assert_one_error(["simulate", "--out", tmp_path, "--quiet"], capsys, "simulate",
                         f"in use by another jbc run (pid {proc.pid}, jbc simulate)")
    finally:
        proc.kill()
        proc.wait()
    with _lock.hold(tmp_path / ".jbc.lock", "test"):  # killed: the lock went with it
        assert (tmp_path / ".jbc.lock").read_text() == f"{os.getpid()}\ntest\n"
    assert not (tmp_path / ".jbc.lock").exists()


# -- warnings ----------------------------------------------------------------------------------------------------------
def test_library_warnings_are_one_line_each(tmp_path, capsys, monkeypatch):
    from jbc.sims.energyplus import plant

    site_warning = getattr(plant, "EnergyPlusWarning", UserWarning)  # being added beside this change

    def run_controllers(*args, **kwargs):
        warnings.warn("the EPW file's time zone (UTC+2)\ndiffers from its longitude", site_warning)
        warnings.warn("second", UserWarning)
        return types.SimpleNamespace(table="| table |", comparison=None)

    monkeypatch.setattr(cli, "_simulation_weather", lambda args: (None, "no weather"))
    monkeypatch.setattr("jbc.experiments.closed_loops.run_controllers", run_controllers)
    status, out, err = run(["simulate", "--out", tmp_path, "--quiet", "--days", "1"], capsys)
    assert status == 0 and "| table |" in out
    assert err == ["jbc simulate: warning: the EPW file's time zone (UTC+2) | differs from its longitude",
                   "jbc simulate: warning: second"]


# -- EnergyPlus missing ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("argv", [
    ["simulate", "--plant", "energyplus", "--idf", "m.idf"],
    ["compare-plants", "--idf", "m.idf", "--weather", "w.epw"],
    ["identify", "--plant", "energyplus", "--idf", "m.idf", "--weather", "w.epw"],
])
def test_missing_energyplus_says_how_to_install_it(argv, tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "pyenergyplus", None)  # import pyenergyplus fails
    monkeypatch.setitem(sys.modules, "pyenergyplus.api", None)
    out = tmp_path / ("m.h5" if argv[0] == "identify" else "run")
    line = assert_one_error([*argv, "--out", out, "--quiet"], capsys, argv[0],
                            "EnergyPlus 25.2 is not installed (no Python module pyenergyplus)")
    assert 'pip install ".[energyplus]"' in line and 'pip install "jbc[energyplus]"' in line


# -- evaluate: models keyed by a unique label --------------------------------------------------------------------------
def test_model_labels_are_unique():
    from jbc.experiments.identification import model_labels

    assert model_labels(["a.h5", "b.h5"]) == ["a", "b"]
    assert model_labels(["m.h5", "other/m.h5"]) == ["m", "other/m"]
    assert model_labels(["a/x/m.h5", "b/x/m.h5", "c.h5"]) == ["a/x/m", "b/x/m", "c"]
    assert model_labels(["x/deep/one/m.h5", "y/m.h5"]) == ["one/m", "y/m"]
    assert model_labels(["m.h5", "m.hdf5"]) == ["m.h5", "m.hdf5"]
    with pytest.raises(ValueError, match="MODEL.h5: m.h5 is given twice"):
        model_labels(["m.h5", "x/../m.h5"])


def test_evaluate_refuses_one_file_twice_and_missing_files(tmp_path, capsys):
    (tmp_path / "m.h5").write_text("")
    assert_one_error(["evaluate", tmp_path / "m.h5", tmp_path / "m.h5"], capsys, "evaluate", "is given twice")
    assert_one_error(["evaluate", tmp_path / "m.h5", tmp_path / "nope.h5"], capsys, "evaluate",
                     f"MODEL.h5: no such file {tmp_path / 'nope.h5'}")
    # a file that does not load is refused before the test set is made (no plant runs: no progress output)
    assert_one_error(["evaluate", tmp_path / "m.h5"], capsys, "evaluate", "is not a readable HDF5 file")


def test_evaluate_prints_a_row_per_model_and_names_a_nan_model(tmp_path, capsys, monkeypatch):
    from jbc.eval.forecast import ForecastErrors
    from jbc.experiments import identification

    (tmp_path / "other").mkdir()
    for p in ("m.h5", "other/m.h5", "test.h5"):
        (tmp_path / p).write_text("")

    def errors(x):
        return ForecastErrors(x, x, x, x, np.full(3, x), np.full(3, x))

    def evaluate_models(models, test):
        return {label: {w: errors(np.nan if "other" in path else 0.5) for w in ("one hour", "one day")}
                for label, path in models.items()}

    test = types.SimpleNamespace(n_steps=96, datetimes=lambda: [np.datetime64("2017-01-01T00:15")])
    monkeypatch.setattr("jbc.experiments.datasets.load_dataset", lambda path: (test, {}))
    monkeypatch.setattr(identification, "load_model", lambda path: (str(path), {}))
    monkeypatch.setattr("jbc.models.files.load_model", lambda path: (str(path), {}))  # the check before the test set
    monkeypatch.setattr(identification, "evaluate_models", evaluate_models)
    status, out, err = run(["evaluate", tmp_path / "m.h5", tmp_path / "other/m.h5", "--test-data",
                            tmp_path / "test.h5"], capsys)
    assert status == 0, err
    rows = [line.split("|")[1].strip() for line in out.splitlines() if line.startswith("| ")]
    assert rows.count("m") == 2 and rows.count("other/m") == 2  # two windows
    warning = (f"jbc evaluate: warning: model other/m ({tmp_path / 'other/m.h5'}): its forecasts hold NaN, so "
               f"its errors are NaN (one hour, one day ahead)")
    assert err == [warning]


# -- --version, --help without JAX -------------------------------------------------------------------------------------
def test_version(capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["--version"])
    assert exit_info.value.code == 0
    assert capsys.readouterr().out == f"jbc {jbc.__version__}\n"


def test_help_imports_no_jax():
    code = textwrap.dedent("""
        import contextlib, io, sys
        import jbc.cli
        parser = jbc.cli.build_parser()
        for argv in (["--help"], ["simulate", "--help"], ["evaluate", "--help"], ["energyplus", "upgrade", "--help"]):
            with contextlib.redirect_stdout(io.StringIO()), contextlib.suppress(SystemExit):
                jbc.cli.main(argv)
        heavy = sorted(m for m in sys.modules if m.split(".")[0] in ("jax", "jaxlib", "numpy", "h5py"))
        print(heavy)
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_the_controller_names_match_the_library():
    from jbc.control.rule_based import RULE_BASED

    assert cli.CONTROLLERS == tuple(RULE_BASED)


def test_the_model_sizes_and_the_comfort_band_match_the_library():
    from jbc import _limits, constraints, signals

    assert cli.MODEL_SIZES == (len(signals.MODEL_INPUTS), len(signals.OUTPUTS))
    assert constraints.COMFORT_BAND_C is _limits.COMFORT_BAND_C


def test_evaluate_help_explains_its_model_files(capsys):
    with pytest.raises(SystemExit):
        cli.main(["evaluate", "--help"])
    help_text = " ".join(capsys.readouterr().out.split())
    assert "MODEL.h5 model files to evaluate: LSS-NL (jbc identify) or ENC-" in help_text and "(jbc train)" in help_text


def test_sigterm_releases_the_lock_and_says_interrupted(tmp_path):
    code = textwrap.dedent(f"""
        import sys, time
        from jbc import cli

        def slow(args):
            print("running", flush=True)
            time.sleep(60)

        cli._cmd_simulate, cli._enable_x64 = slow, lambda: None  # a command that runs until stopped, no JAX
        sys.exit(cli.main(["simulate", "--out", {str(tmp_path)!r}, "--quiet"]))
    """)
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "running"
        assert (tmp_path / ".jbc.lock").exists()
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
        proc.wait()
    assert proc.returncode == 143 and err.splitlines() == ["jbc simulate: interrupted (SIGTERM)"]
    assert not (tmp_path / ".jbc.lock").exists()


def test_import_jbc_is_lazy_and_complete():
    code = "import sys, jbc; print(sorted(set(jbc.__all__) - set(dir(jbc))), 'jax' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[] False"
    assert jbc.Struct.__module__ == "jbc.pytree"
    assert jbc.rule_based.__module__ == "jbc.control.rule_based" and jbc.experiments.__name__ == "jbc.experiments"
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        jbc.nope  # noqa: B018


@pytest.mark.parametrize("argv, message", [
    (["mpc", "--model", "oracle", "--plant", "energyplus"], "--model oracle: the oracle is the JAX plant itself"),
    (["mpc", "--model", "oracle", "--support-min", "5"], "--model oracle: --support-min, --jacobian-lags and"),
    (["mpc", "--model", "no-such.h5"], "--model: no such file no-such.h5 (a model file, or 'oracle')"),
])
def test_mpc_model_oracle_or_a_file(argv, message, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert_one_error(argv + ["--out", str(tmp_path / "o")], capsys, "mpc", message)
