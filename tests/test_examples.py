"""The examples in ``examples/`` run, at small sizes, and print what their docstrings quote.

Every example is imported from its path and its ``main(argv)`` called in
this process, so the programs they compile (the plant's blocks, its
drivers, the synthetic weather) are compiled once and shared: the
rule-based and the differentiable examples use the same run length, the
identification and the comparison the same open-loop chunks.

Each docstring quotes the output of one or more runs, as
``python examples/<name>.py ARGS`` printed::, followed by an indented block
of lines. The test of a quoted run runs ``main(ARGS)`` and finds every
quoted line in what it printed: the same words, and every number within
`NUMBER_RTOL` of the quoted one (or of what the docstring states for the
run: "numbers within 10 %") or one unit of its last quoted digit (an
integer exactly: labels such as ``RB 20`` are numbers too; a line ending
in ``...`` is the start of a printed line). So a number in a
docstring is what the example prints, at the settings the docstring names.

Compilation dominates (each example compiles its own closed-loop or
open-loop programs, 20-40 s on 2 CPU cores), so the default run checks
that every example imports, parses its options and quotes a run; the full
runs, whose library paths other tests already run (rule-based control:
``test_runner``, ``test_cli``; gradients through the closed loop:
``test_runner``; identification: ``test_readme``; EnergyPlus:
``test_cli``; calibration: ``test_calibration``; MPC: ``test_sqp``,
``test_mpc``), are marked ``slow``:
``python -m pytest -m slow tests/test_examples.py``.
"""

from __future__ import annotations

import importlib.util
import math
import re
import sys
from dataclasses import dataclass
from pathlib import Path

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
#: How far a printed number may be from its quoted value, beyond one unit of the quoted last digit (which
#: covers a value on a rounding boundary), unless the docstring states more for the run. The examples are
#: deterministic on one platform; across float64 platforms their numbers differ by round-off (instruction
#: sets, fused multiply-adds, reduction orders, vectorised libm), which the plant, the gradients, the
#: calibration and EnergyPlus carry to far below the printed digits: with XLA's CPU code for SSE4.2
#: (``XLA_FLAGS=--xla_cpu_max_isa=SSE4_2``: no FMA, other vector widths, other rounding; the synthetic weather
#: then differs by ~1e-6 relative) every line quoted by rule_based_control, differentiable_closed_loop,
#: calibrate_plant and compare_plants printed the same digits as with AVX2. 1e-4 keeps a margin over that.
#: The identified models are not continuous in their data (identify_lss_nl.py's docstring): the examples
#: that identify one quote the lines that do not depend on it, or state their tolerance.
NUMBER_RTOL = 1e-4
_NUMBER = re.compile(r"([-+]?(?:\d+\.\d*|\.\d+|\d+)(?:[eE][-+]?\d+)?)")
_QUOTE = re.compile(r"``python examples/(?P<name>\w+)\.py(?P<args>[^`]*)``\s*printed(?P<intro>[^:]*)::\n\n"
                    r"(?P<block>(?:(?:    .*)?\n)+)")
_STATED_RTOL = re.compile(r"numbers within (\d+(?:\.\d+)?) %")


@dataclass(frozen=True)
class QuotedRun:
    """One run a docstring quotes: its options, the lines it printed (indentation removed) and how far its
    numbers may move (`NUMBER_RTOL`, or what the docstring states: "numbers within 10 %")."""

    argv: list[str]
    lines: list[str]
    rtol: float = NUMBER_RTOL


def quoted_runs(name: str) -> list[QuotedRun]:
    """The runs the docstring of ``examples/<name>.py`` quotes, in order."""
    runs = []
    for m in _QUOTE.finditer(load_example(name).__doc__):
        assert m["name"] == name, f"{name}.py quotes a run of {m['name']}.py"
        lines = [line.strip() for line in m["block"].splitlines() if line.strip()]
        stated = _STATED_RTOL.search(" ".join(m["intro"].split()))
        runs.append(QuotedRun(m["args"].split(), lines, float(stated[1]) / 100 if stated else NUMBER_RTOL))
    return runs


def _parts(line: str) -> tuple[list[str], list[str]]:
    """``(words, numbers)``: the text between the numbers (whitespace collapsed) and the numbers as printed."""
    pieces = _NUMBER.split(line)
    return [" ".join(t.split()) for t in pieces[0::2]], pieces[1::2]


def _last_digit(number: str) -> float:
    """One unit of the last digit of a printed number, ``"0.0740" -> 1e-4``, ``"1.21e-03" -> 1e-5``; 0 for an
    integer (``RB 20``, ``96 blocks``: labels and counts are exact)."""
    mantissa, _, exponent = number.lower().partition("e")
    if "." not in mantissa and not exponent:
        return 0.0
    return 10.0 ** (int(exponent or 0) - len(mantissa.partition(".")[2]))


def _matches(quoted: str, printed: str, rtol: float = NUMBER_RTOL) -> bool:
    prefix = quoted.endswith("...")
    q_words, q_numbers = _parts(quoted.removesuffix("...").rstrip())
    p_words, p_numbers = _parts(printed)
    if prefix:
        n = len(q_words)
        if len(p_words) < n or q_words[:-1] != p_words[:n - 1] or not p_words[n - 1].startswith(q_words[-1]):
            return False
        p_numbers = p_numbers[:len(q_numbers)]
    elif q_words != p_words:
        return False
    return all(abs(float(p) - float(q)) <= max(rtol * abs(float(q)), _last_digit(q) * (1 + 1e-9))
               for q, p in zip(q_numbers, p_numbers))


def check_printed(run: QuotedRun, printed: str) -> None:
    """Every quoted line of ``run`` is among the ``printed`` lines, its numbers within tolerance."""
    lines = printed.splitlines()
    for quoted in run.lines:
        if not any(_matches(quoted, line, run.rtol) for line in lines):
            words = _parts(quoted.removesuffix("..."))[0]
            near = [line for line in lines if words[0] and line.strip().startswith(words[0])]
            pytest.fail(f"quoted line not printed (numbers within {run.rtol:g} relative):\n  {quoted}\n"
                        f"printed lines like it:\n  "
                        + "\n  ".join(near or ["(none)"]))


def load_example(name: str):
    """The module ``examples/<name>.py`` (not on ``sys.path``: examples are scripts, not a package)."""
    spec = importlib.util.spec_from_file_location(f"jbc_example_{name}", EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


SCRIPTS = sorted(p.stem for p in EXAMPLES.glob("*.py"))
#: The examples that write files, and where by default (relative to the working directory, as the CLI's ``out/``).
WRITES = {"rule_based_control", "identify_lss_nl", "compare_plants", "mpc_closed_loop"}


def run_quoted(name: str, index: int, capsys, extra=()) -> tuple[dict, str]:
    """``main`` of the ``index``-th run quoted by ``examples/<name>.py`` (plus ``extra`` options), checked
    against its quoted lines; returns what ``main`` returned and what it printed."""
    run = quoted_runs(name)[index]
    capsys.readouterr()
    out = load_example(name).main([*run.argv, *extra])
    printed = capsys.readouterr().out
    check_printed(run, printed)
    return out, printed


@pytest.mark.parametrize("name", SCRIPTS)
def test_example_imports_documents_its_options_and_quotes_a_run(name, capsys):
    module = load_example(name)
    assert "Run from the repository root" in module.__doc__
    runs = quoted_runs(name)
    assert runs and all(run.lines for run in runs), f"{name}.py quotes no run of itself"
    for run in runs:
        module.parse_args(run.argv)  # the quoted options exist
    if name in WRITES:
        assert module.parse_args([]).out == Path("out/examples") / name
    else:
        assert not hasattr(module.parse_args([]), "out")
    with pytest.raises(SystemExit) as exit_:
        module.main(["--help"])
    assert exit_.value.code == 0 and "--" in capsys.readouterr().out


def test_every_example_is_tested_and_listed():
    tested = {name.removeprefix("test_").split("__")[0] for name in globals() if name.startswith("test_")}
    assert set(SCRIPTS) <= tested, f"examples without a test: {set(SCRIPTS) - tested}"
    readme = (EXAMPLES / "README.md").read_text()
    for name in SCRIPTS:
        assert f"examples/{name}.py" in readme, f"examples/README.md does not list {name}.py"


def test_quoted_lines_match_only_within_tolerance():
    doc = ("Run it.\n\n``python examples/x.py --days 1`` printed (float64)::\n\n"
           "    | RB 20 |   5.97 | 1.53e-02 |\n    loss 45.22 -> 12.1 in 30 steps ...\n\nAfter.\n")
    (m,) = _QUOTE.finditer(doc)
    run = QuotedRun(m["args"].split(), [line.strip() for line in m["block"].splitlines() if line.strip()])
    assert run.argv == ["--days", "1"] and len(run.lines) == 2
    row, loss = run.lines
    assert _matches(row, "| RB 20 | 5.97 | 1.53e-02 |")
    assert _matches(row, "|   RB 20  |   5.98 | 1.54e-02 |")  # one unit of the last quoted digit
    assert not _matches(row, "| RB 20 | 5.99 | 1.53e-02 |")
    assert not _matches(row, "| RB 20 | 5.97 | 1.55e-02 |")
    assert not _matches(row, "| RB 19 | 5.97 | 1.53e-02 |")  # a number in the words is a number too
    assert not _matches(row, "| RB 20 | 5.97 | 1.53e-02 | 3 |")  # the whole line, without "..."
    assert _matches(loss, "loss 45.22 -> 12.1 in 30 steps (28 s with compilation)")
    assert not _matches(loss, "loss 45.22 -> 12.3 in 30 steps (28 s with compilation)")
    assert not _matches(loss, "the loss 45.22 -> 12.1 in 30 steps")
    with pytest.raises(pytest.fail.Exception, match="quoted line not printed"):
        check_printed(run, "| RB 20 | 5.97 | 1.53e-02 |\nloss 45.22 -> 13.1 in 30 steps\n")
    check_printed(run, "header\n| RB 20 | 5.97 | 1.53e-02 |\nloss 45.22 -> 12.1 in 30 steps, 3 s\n")
    # a docstring may state a wider tolerance for a run whose numbers move more across platforms
    (m,) = _QUOTE.finditer(doc.replace("(float64)", "(float64; numbers within\n10 % across platforms)"))
    assert _STATED_RTOL.search(" ".join(m["intro"].split()))[1] == "10"
    assert _matches(row, "| RB 20 | 6.5 | 1.6e-02 |", rtol=0.1)
    assert not _matches(row, "| RB 20 | 6.6 | 1.6e-02 |", rtol=0.1)


@pytest.mark.slow  # its library path (grad through `rollout`) is test_runner's; the example compiles four programs
def test_differentiable_closed_loop(capsys):
    out, printed = run_quoted("differentiable_closed_loop", 0, capsys)
    assert quoted_runs("differentiable_closed_loop")[0].argv[:4] == CLOSED_LOOP_SIZE  # shares the programs
    jac = out["jacobian"]  # [KPI (P, C), parameter (offset, slope)]
    assert np.all(np.isfinite(jac)) and np.all(jac != 0.0)
    assert jac[1, 0] < 0 and jac[1, 1] < 0  # a hotter supply (higher offset or flatter slope) violates less
    np.testing.assert_allclose(out["fd_small"], jac, rtol=FD_RTOL)
    # the relaxed plant: C's trend across +-0.25 K is its gradient, within the trend's own standard error
    assert np.all(np.abs(out["trend"][1] - jac[1]) <= 2 * out["trend_se"][1])
    objective = [h["objective"] for h in out["history"]]
    assert len(objective) == 3 and objective[-1] < objective[0]
    v = out["variants"]
    assert v["kpis"].shape == (4, 2) and v["grad_grid"].shape == (4, 2)
    assert np.all(np.isfinite(v["grad_grid"])) and np.all(np.isfinite(v["grad_comfort"]))
    assert np.std(v["kpis"][:, 0]) > 0.01  # the envelope variants differ
    assert v["vmap_vs_single"] < 1e-9  # vmap == the unbatched program, to round-off
    assert "optax.adam" in printed


@pytest.mark.slow  # a second compilation of the closed loop (exact thermostats) and 80 runs of it
def test_differentiable_closed_loop__exact_thermostats(capsys):
    out, _ = run_quoted("differentiable_closed_loop", 1, capsys)
    jac, trend, se = out["jacobian"], out["trend"], out["trend_se"]
    np.testing.assert_allclose(out["fd_small"], jac, rtol=FD_RTOL)  # the slope of one tooth, exactly
    # ... which is not the KPI's trend: C's trend is under a tenth of its gradient, and ten standard errors from it
    assert np.all(np.abs(trend[1]) < 0.1 * np.abs(jac[1])) and np.all(np.abs(trend[1] - jac[1]) > 10 * se[1])
    assert np.all(out["scatter"][1] > 0.01)  # the runs scatter about the line by more than 0.01 K


@pytest.mark.slow  # its library path (run_closed_loop on the JAX plant) is test_runner's and test_cli's
def test_rule_based_control(tmp_path, capsys):
    out, printed = run_quoted("rule_based_control", 0, capsys, extra=["--out", str(tmp_path)])
    k = out["kpis"]
    assert out["n_blocks"] == 96
    assert out["figure"].is_file() and out["figure"].stat().st_size > 10_000
    assert out["trajectory"].is_file() and out["trajectory"].parent == tmp_path
    # February in Barcelona: the heat pump runs, RB 20 keeps the zones inside the comfort band
    assert 0.5 < k["thermal_kw"] < k["electricity_kwh"] / 24.0 < 20.0
    assert k["comfort_violation_k"] < 0.05
    # the grid balance: import - export = consumption - PV
    assert k["import_kwh"] - k["export_kwh"] == pytest.approx(k["electricity_kwh"] - k["pv_kwh"], rel=1e-9)
    assert 0 <= out["n_projected"] <= 96
    assert "| RB 20" in printed and str(out["figure"].resolve()) in printed


@pytest.mark.slow
def test_identify_lss_nl(tmp_path, capsys):
    out, printed = run_quoted("identify_lss_nl", 0, capsys, extra=["--out", str(tmp_path)])
    assert out["n_train"] == 300 and out["n_test"] == 3 * 96
    assert out["model_file"].is_file() and str(out["model_file"].resolve()) in printed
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
def test_compare_plants__energyplus(tmp_path, energym_dir, capsys):
    out, _ = run_quoted("compare_plants", 0, capsys, extra=[
        "--out", str(tmp_path), "--idf", str(energym_dir / "Apartments_heavy_th.idf"),
        "--weather", str(energym_dir / "ESP_Barcelona.081810_IWEC.epw")])
    assert "skipped" not in out
    assert out["zone_mae_k"].shape == (8,) and np.all(out["zone_mae_k"] < 1.0)  # one day: within 1 K everywhere
    assert abs(out["p_th_rel"]) < 0.3
    assert (tmp_path / "rb20.png").is_file() and (tmp_path / "rb20_energyplus.h5").is_file()


@pytest.mark.slow
def test_calibrate_plant(capsys):
    out, _ = run_quoted("calibrate_plant", 0, capsys)
    history = out["result"].loss_history
    assert len(history) >= 3 and history[-1] < history[0]
    assert out["identified"] == {"infiltration": True, "fan_coil_ua": True, "mass_capacity": False}
    # the mass capacity is the flat direction: its curvature three orders below the others'
    H = out["hessian"]
    assert H[2, 2] < 1e-2 * min(H[0, 0], H[1, 1])


@pytest.mark.slow  # identification and the SQP are test_readme's, test_sqp's and test_mpc's at small sizes
def test_mpc_one_problem(capsys):
    out, _ = run_quoted("mpc_one_problem", 0, capsys)
    assert out["status"].ok and out["objective"] < out["start_objective"]
    assert out["plan"].shape == (24, 9)
    assert set(out["on_the_plant"]) == {"the plan", "RB 20"}


@pytest.mark.slow  # the MPC's closed loop is test_mpc's at a small horizon
def test_mpc_closed_loop(tmp_path, capsys):
    out, printed = run_quoted("mpc_closed_loop", 0, capsys, extra=["--out", str(tmp_path)])
    assert set(out["kpis"]) == {"MPC", "RB 19", "RB 19.5", "RB 20", "RB 21"} and out["median_step_s"] > 0
    assert out["beats_rule_based"] is False  # what the docstring says, from the KPIs
    for path in out["files"].values():
        assert path.parent == tmp_path and path.is_file() and path.stat().st_size > 1000
    assert "step time median" in printed
