"""Faults around the EnergyPlus plant: a foreign weather file warns, a killed parent leaves no run folder.

EnergyPlus runs here use a tiny model (no zones, the nine control
schedules) that starts in about 2 s; the runs of the paper's model are
``slow``. Tests that need no EnergyPlus run everywhere.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

from jbc.sims.energyplus import (
    EnergyPlusError,
    EnergyPlusPlant,
    EnergyPlusWarning,
    Idf,
    energyplus_available,
)
from jbc.sims.energyplus.engine import one_paragraph, read_error_file, results_changing
from jbc.sims.energyplus.mapping import parse_mapping
from jbc.sims.energyplus.plant import (
    OWNER_FILE,
    RUN_DIR_PREFIX,
    _process_space,
    sweep_stale_run_dirs,
)
from tests.helpers import TINY_MAPPING, tiny_idf, tiny_plant

needs_energyplus = pytest.mark.skipif(not energyplus_available(),
                                      reason='needs EnergyPlus 25.2: pip install ".[energyplus]"')
REPO = Path(__file__).resolve().parents[1]
CHICAGO = "LOCATION,Chicago Ohare Intl Ap,IL,USA,TMY3,725300,41.98,-87.92,-6.0,201.0"
@pytest.fixture
def chicago_epw(iwec_epw, tmp_path) -> Path:
    """The Barcelona IWEC data under Chicago O'Hare's LOCATION line."""
    lines = iwec_epw.read_text(encoding="latin-1").splitlines()
    path = tmp_path / "chicago.epw"
    path.write_text("\n".join([CHICAGO, *lines[1:]]) + "\n", encoding="latin-1")
    return path


# -- EnergyPlus' warnings that change results -------------------------------------------

LOCATION_WARNING = [
    "Weather file location will be used rather than entered (IDF) Location object.",
    "..Location object=IREC_TARRASA",
    "..Weather File Location=Chicago Ohare Intl Ap IL USA TMY3 WMO#=725300",
    "..due to location differences, Latitude difference=[0.41] degrees, Longitude difference=[89.93] degrees.",
    "..Time Zone difference=[7.0] hour(s), Elevation difference=[36.39] percent, [115.00] meters.",
]


def test_results_changing_picks_the_location_mismatch():
    text = results_changing(LOCATION_WARNING)
    assert text is not None and "\n" not in text
    assert "another place" in text and "Longitude difference=[89.93] degrees" in text
    # the paper's own pairing: only the elevation differs (EnergyPlus warns on every run): not raised
    home = [LOCATION_WARNING[0], "..Location object=IREC_TARRASA", "..Weather File Location=BARCELONA - ESP IWEC",
            ("..due to location differences, Latitude difference=[0.29] degrees, Longitude difference=[5.82E-002] "
             "degrees."), "..Time Zone difference=[0.0] hour(s), Elevation difference=[98.10] percent, [310.00] meters."]
    assert results_changing(home) is None
    # a time zone alone changes the clock of the weather rows
    tz_only = home[:4] + ["..Time Zone difference=[1.0] hour(s), Elevation difference=[0.0] percent, [0.0] meters."]
    assert "Time Zone difference=[1.0]" in results_changing(tz_only)
    assert results_changing(["SimHVAC: Maximum iterations (25) exceeded for all HVAC loops"]) is None


@needs_energyplus
def test_foreign_weather_file_warns(chicago_epw):
    with tiny_plant() as ep:
        with pytest.warns(EnergyPlusWarning, match=r"weather file is for another place than the model's "
                                                   r"Site:Location.*Weather File Location=Chicago Ohare.*"
                                                   r"Longitude difference=\[89\.93\] degrees.*"
                                                   r"Time Zone difference=\[7\.0\] hour"):
            ep.open_run("02-01", 1, chicago_epw)
        ep.step(np.array([20.0] * 4 + [40.0] * 4 + [50.0]))
        assert len(ep.run_warnings) == 1 and "\n" not in ep.run_warnings[0]


@needs_energyplus
def test_home_weather_file_does_not_warn(iwec_epw):
    with tiny_plant() as ep, warnings.catch_warnings():
        warnings.simplefilter("error", EnergyPlusWarning)
        ep.open_run("02-01", 1, iwec_epw)
        assert ep.run_warnings == []


@needs_energyplus
@pytest.mark.slow
def test_foreign_weather_file_warns_on_the_papers_model(energym_dir, chicago_epw):
    with EnergyPlusPlant(energym_dir / "Apartments_heavy_th.idf") as ep, \
            pytest.warns(EnergyPlusWarning, match=r"Location object=IREC_TARRASA.*Chicago.*Time Zone difference"):
        ep.open_run("02-01", 1, chicago_epw)


# -- EnergyPlusError: one paragraph --------------------------------------------------------

def test_error_file_reads_as_one_paragraph(tmp_path):
    (tmp_path / "eplusout.err").write_text(
        "Program Version,EnergyPlus, Version 25.2.0\n"
        "   ** Warning ** Something minor.\n"
        "   **   ~~~   ** ..a detail of the warning\n"
        "   ** Severe  ** GetSchedule: Schedule:Constant = X not found.\n"
        "   **   ~~~   ** ..referenced by ThermostatSetpoint:SingleHeating = T\n"
        "   **  Fatal  ** Errors occurred on processing input file. Preceding condition(s) cause termination.\n"
        "   ************* Fatal error -- final processing.  Program exited before simulations began.\n")
    text = read_error_file(tmp_path)
    assert text == ("Severe: GetSchedule: Schedule:Constant = X not found. ..referenced by "
                    "ThermostatSetpoint:SingleHeating = T Fatal: Errors occurred on processing input file. "
                    "Preceding condition(s) cause termination.")
    assert one_paragraph("a\n\n  b\tc\n") == "a b c"
    assert len(one_paragraph(["x" * 5000])) <= 2000


@needs_energyplus
def test_fatal_error_is_one_paragraph(iwec_epw):
    model = Idf.parse(tiny_idf() + "ThermostatSetpoint:SingleHeating, t, no_such_schedule;")
    with EnergyPlusPlant(model, mapping=parse_mapping(TINY_MAPPING), timeout_s=120) as ep, \
            pytest.raises(EnergyPlusError, match=r"^EnergyPlus failed on <Idf>: EnergyPlus exited with status 1: "
                                                 r"Severe: .*NO_SUCH_SCHEDULE.* Fatal: ") as err:
        ep.open_run("02-01", 1, iwec_epw)
    assert "\n" not in str(err.value)


@needs_energyplus
def test_missing_actuator_is_one_paragraph(iwec_epw):
    with tiny_plant(n_schedules=8) as ep, \
            pytest.raises(EnergyPlusError, match=r"^EnergyPlus failed on <Idf>: LookupError: the model has no "
                                                 r"actuator Schedule:Constant 'u8'$"):  # no schedule u8 (sp_hp)
        ep.open_run("02-01", 1, iwec_epw)


# -- run folders after a killed parent -------------------------------------------------------

KILLED_PARENT = """
import sys, time
from jbc.sims.energyplus import EnergyPlusPlant, Idf
from jbc.sims.energyplus.mapping import parse_mapping
model, mapping, epw, block = sys.argv[1:5]
ep = EnergyPlusPlant(Idf.read(model) if model.endswith('.idf') else Idf.parse(model),
                     mapping=None if mapping == '-' else parse_mapping(__import__('json').loads(mapping)))
if block == 'warmup':  # report the folder as soon as the worker starts, before EnergyPlus is ready
    import threading
    def report():
        while ep._proc is None:
            time.sleep(0.02)
        print(ep.run_dir, ep._proc.pid, flush=True)
    threading.Thread(target=report, daemon=True).start()
    ep.open_run('02-01', 1, epw)
else:
    ep.open_run('02-01', 1, epw)
    print(ep.run_dir, ep._proc.pid, flush=True)
time.sleep(300)
"""


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def _kill_parent_and_wait(args, *, wait_before_kill_s=0.0, limit_s=10.0):
    """Start a parent process running EnergyPlus, SIGKILL it; the run folder and worker after ``limit_s``."""
    proc = subprocess.Popen([sys.executable, "-c", KILLED_PARENT, *args], cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline().split()
        assert line, proc.stderr.read()
        run_dir, worker = Path(line[0]), int(line[1])
        assert run_dir.is_dir() and run_dir.name.startswith(f"{RUN_DIR_PREFIX}{proc.pid}-")
        time.sleep(wait_before_kill_s)
    finally:
        proc.kill()
        proc.wait()
    t0 = time.monotonic()
    while (run_dir.exists() or _alive(worker)) and time.monotonic() - t0 < limit_s:
        time.sleep(0.1)
    return run_dir, worker


@needs_energyplus
@pytest.mark.skipif(os.name != "posix", reason="SIGKILL and re-parenting are POSIX")
def test_killed_parent_leaves_no_run_folder(iwec_epw):
    run_dir, worker = _kill_parent_and_wait([tiny_idf(), json.dumps(TINY_MAPPING), str(iwec_epw), "ready"])
    assert not run_dir.exists(), "the worker removes the run folder when its parent dies"
    assert not _alive(worker)


@needs_energyplus
@pytest.mark.slow
@pytest.mark.skipif(os.name != "posix", reason="SIGKILL and re-parenting are POSIX")
def test_parent_killed_during_the_warmup_leaves_no_run_folder(energym_dir, iwec_epw):
    run_dir, worker = _kill_parent_and_wait([str(energym_dir / "Apartments_heavy_th.idf"), "-", str(iwec_epw),
                                             "warmup"], wait_before_kill_s=5.0, limit_s=15.0)
    assert not run_dir.exists(), "the worker stops EnergyPlus mid warm-up and removes the run folder"
    assert not _alive(worker)


def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def _fake_run_dir(parent: Path, name: str, owners: dict | None) -> Path:
    d = parent / f"{RUN_DIR_PREFIX}{name}"
    (d / "out").mkdir(parents=True)
    (d / "out" / "eplusout.eso").write_text("x" * 1000)
    if owners is not None:
        (d / OWNER_FILE).write_text(json.dumps({**_process_space(), **owners}))
    return d


@pytest.mark.skipif(os.name != "posix", reason="pid checks are POSIX")
def test_stale_run_folders_are_swept(tmp_path):
    dead = _dead_pid()
    stale = _fake_run_dir(tmp_path, "stale", {"parent": dead, "worker": dead})
    stale_no_worker = _fake_run_dir(tmp_path, "early", {"parent": dead, "worker": None})
    live = _fake_run_dir(tmp_path, "live", {"parent": os.getpid(), "worker": dead})
    kept = _fake_run_dir(tmp_path, "kept", None)  # keep_run_dir: no owner file
    elsewhere = _fake_run_dir(tmp_path, "elsewhere", {"parent": dead, "worker": dead, "host": "another-host"})
    garbled = _fake_run_dir(tmp_path, "garbled", None)
    (garbled / OWNER_FILE).write_text("{not json")
    assert sorted(sweep_stale_run_dirs(tmp_path)) == sorted([stale, stale_no_worker])
    assert not stale.exists() and not stale_no_worker.exists()
    assert all(d.exists() for d in (live, kept, elsewhere, garbled))
    assert socket.gethostname() != "another-host"


@needs_energyplus
@pytest.mark.skipif(os.name != "posix", reason="pid checks are POSIX")
def test_next_start_sweeps_stale_folders(iwec_epw):
    dead = _dead_pid()
    stale = _fake_run_dir(Path(tempfile.gettempdir()), f"{dead}-test-stale", {"parent": dead, "worker": dead})
    try:
        with tiny_plant() as ep:
            ep.open_run("02-01", 1, iwec_epw)
            owners = json.loads((ep.run_dir / OWNER_FILE).read_text())
            assert owners["parent"] == os.getpid() and owners["worker"] == ep._proc.pid
        assert not stale.exists()
    finally:
        if stale.exists():
            import shutil

            shutil.rmtree(stale)


@needs_energyplus
def test_kept_run_folder_has_no_owner_and_stays(iwec_epw):
    import shutil

    with tiny_plant() as ep:
        ep.keep_run_dir = True
        ep.open_run("02-01", 1, iwec_epw)
        run_dir = ep.run_dir
    try:
        assert run_dir.is_dir() and not (run_dir / OWNER_FILE).exists()
        assert run_dir not in sweep_stale_run_dirs()
    finally:
        shutil.rmtree(run_dir, ignore_errors=True)
