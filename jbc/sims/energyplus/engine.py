"""The worker side of an EnergyPlus co-simulation: one run, driven block by block over a pipe.

`serve` runs in its own process (EnergyPlus keeps global state and cannot
run two models in one process safely). It starts EnergyPlus through its
Python API and answers the parent from inside the API's callbacks:

- at each zone timestep's start it writes the current controls to the
  ``Schedule:Constant`` actuators;
- after each system timestep it integrates every ``mean`` sensor over the
  system timestep (so block means are exact over variable HVAC steps);
- after each zone timestep it reads every ``end`` sensor; after the last
  zone step of a 15-minute block it sends the block's values and waits for
  the next controls.

Warm-up days run under the initial controls, silently; the last warm-up
block is sent as the observation at the start. Messages (tuples):

parent -> worker: ``("step", u)`` (list of control values) or ``("close",)``.
worker -> parent: ``("ready", time_s, end, mean)`` once the run period
starts, ``("block", time_s, end, mean)`` after each block, ``("done",)``
when EnergyPlus reaches the end of the run period, ``("error", text)``
when it fails, and ``("warning", text)`` (before the next of those) for
each EnergyPlus warning that changes results (`results_changing`).
``time_s`` is seconds since the run period's first midnight (local standard
time) at the block's end. Texts are one line.

If the parent goes away (its end of the pipe closes, or the worker is
re-parented), the worker stops EnergyPlus and removes ``spec["cleanup_dir"]``
(the run folder), so a killed parent leaves nothing behind.
"""

from __future__ import annotations

import math
import os
import re
import shutil
import sys
import threading
import time
import traceback
from pathlib import Path

#: EnergyPlus' error-callback severities: continuation lines, information, warnings.
_CONTINUE, _INFO, _WARNING = 0, 1, 2
_MARKERS = ((re.compile(r"^\*\*\s*Severe\s*\*\*\s*"), "Severe: "), (re.compile(r"^\*\*\s*Fatal\s*\*\*\s*"), "Fatal: "),
            (re.compile(r"^\*\*\s*Warning\s*\*\*\s*"), "Warning: "), (re.compile(r"^\*\*\s*~~~\s*\*\*\s*"), ""),
            (re.compile(r"^\*{5,}\s*"), ""))
_MAX_CHARS = 2000


def one_paragraph(lines) -> str:
    """EnergyPlus message lines (or any text) as one line: ``** Severe  **`` becomes ``Severe:``, whitespace is collapsed.

    Longer than about 2000 characters, the middle is cut (``[...]``).
    """
    if isinstance(lines, str):
        lines = lines.splitlines()
    parts = []
    for ln in lines:
        ln = ln.strip()
        for pattern, label in _MARKERS:
            if pattern.match(ln):
                ln = label + pattern.sub("", ln, count=1)
                break
        ln = " ".join(ln.split())
        if ln:
            parts.append(ln)
    text = " ".join(parts)
    if len(text) > _MAX_CHARS:
        text = text[: _MAX_CHARS - 300] + " [...] " + text[-290:]
    return text


def read_error_file(run_dir: Path) -> str:
    """The severe and fatal messages of ``run_dir/eplusout.err`` (or its last lines) as one paragraph."""
    err = run_dir / "eplusout.err"
    if not err.exists():
        return "(EnergyPlus wrote no eplusout.err)"
    lines = err.read_text(errors="replace").splitlines()
    keep, inside = [], False
    for ln in lines:
        if re.match(r"\s*\*\*\s*(Severe|Fatal)\s*\*\*", ln):
            inside = True
        elif not re.match(r"\s*\*\*\s*~~~\s*\*\*", ln):
            inside = False
        if inside:
            keep.append(ln)
    return one_paragraph(keep[-40:] or lines[-20:])


def _bracketed(text: str, label: str) -> float | None:
    m = re.search(re.escape(label) + r"\s*=\s*\[\s*([-+0-9.Ee]+)\s*\]", text)
    try:
        return abs(float(m[1])) if m else None
    except ValueError:
        return None


def results_changing(lines: list[str]) -> str | None:
    """The text of an EnergyPlus warning that changes results, as one line; ``None`` for the others.

    ``lines``: the warning's first line and its continuation lines, without
    the ``**`` markers. Raised (see `jbc.sims.energyplus.EnergyPlusWarning`):

    - "Weather file location will be used rather than entered (IDF)
      Location object" when the latitude or longitude differs by more than
      1 degree or the time zone differs: EnergyPlus then runs the building
      at the weather file's site (sun positions, so solar gains and PV,
      and the clock of the weather rows). An elevation difference alone
      (the paper's model is sited at Tarrasa, 316 m, its Barcelona file at
      6 m) is not raised.
    """
    text = " ".join(ln.strip() for ln in lines)
    if text.startswith("Weather file location will be used rather than entered (IDF) Location object"):
        lat, lon = _bracketed(text, "Latitude difference"), _bracketed(text, "Longitude difference")
        tz = _bracketed(text, "Time Zone difference")
        known = [v for v in (lat, lon) if v is not None]
        unparsed = not known and tz is None  # an unknown wording: raise it rather than drop it
        if unparsed or any(v > 1.0 for v in known) or (tz is not None and tz > 0.0):
            return ("the weather file is for another place than the model's Site:Location, so EnergyPlus runs the "
                    "building at the weather file's latitude, longitude and time zone (sun positions, solar gains "
                    "and PV change); EnergyPlus: " + one_paragraph(lines))
    return None


def _watch_parent(parent_pid: int, on_gone, period_s: float = 0.5) -> None:
    """Call ``on_gone()`` once this process is re-parented (its parent died); runs in a daemon thread."""
    while os.getppid() == parent_pid:
        time.sleep(period_s)
    on_gone()


def serve(conn, idf: str, epw: str, run_dir: str, spec: dict) -> None:
    """Run EnergyPlus on ``idf`` with ``epw`` in ``run_dir`` and serve blocks over ``conn``.

    ``spec``: ``actuators`` (schedule names, one per control), ``u0``
    (controls for the warm-up and the first block), ``fixed`` (schedule ->
    value held for the whole run), ``sensors`` (list of dicts with
    ``variable``, ``key`` and optional ``sin_of`` = [variable, key]: the
    value is multiplied by the sine of that angle in degrees), and
    ``zone_steps_per_block``; optional ``cleanup_dir``: the folder to remove
    when the parent goes away.

    Returns:
      whether the parent went away (the pipe closed or this process was re-parented).
    """
    run_dir = Path(run_dir)
    parent_pid = os.getppid()
    try:
        from pyenergyplus.api import EnergyPlusAPI
    except ImportError as err:  # checked by the parent; kept for a clear message
        conn.send(("error", f"pyenergyplus is not installed ({err})"))
        return False
    api = EnergyPlusAPI()
    state = api.state_manager.new_state()
    api.runtime.set_console_output_status(state, False)
    messages = {"current": None, "outbox": []}  # the warning being collected, texts to forward

    def flush_warning():
        if messages["current"] is not None:
            text = results_changing(messages["current"])
            if text is not None:
                messages["outbox"].append(text)
        messages["current"] = None

    def on_message(severity, message):
        """EnergyPlus' error-file messages: keep each warning with its continuation lines."""
        try:
            text = message.decode("utf-8", "replace") if isinstance(message, bytes) else str(message)
            if severity == _CONTINUE:
                if messages["current"] is not None:
                    messages["current"].append(text)
            elif severity != _INFO:
                flush_warning()
                if severity == _WARNING:
                    messages["current"] = [text]
        except Exception:  # noqa: BLE001 - never raise into EnergyPlus
            traceback.print_exc()

    api.functional.callback_error(state, on_message)
    ex = api.exchange
    sensors = spec["sensors"]
    for s in sensors:
        ex.request_variable(state, s["variable"], s["key"])
        if s.get("sin_of"):
            ex.request_variable(state, *s["sin_of"])
    n_block = int(spec["zone_steps_per_block"])
    ctx = dict(handles=None, u=list(spec["u0"]), acc=[0.0] * len(sensors), dt=0.0, end=[0.0] * len(sensors),
               steps=0, warm=True, stopped=False, failure=None, orphaned=False)

    def value(h):
        v = ex.get_variable_value(state, h[0])
        if h[1] is not None:
            v *= math.sin(math.radians(ex.get_variable_value(state, h[1])))
        return v

    def setup():
        acts = [ex.get_actuator_handle(state, "Schedule:Constant", "Schedule Value", n) for n in spec["actuators"]]
        fixed = [(ex.get_actuator_handle(state, "Schedule:Constant", "Schedule Value", n), v)
                 for n, v in spec["fixed"].items()]
        hs = []
        for s in sensors:
            h = ex.get_variable_handle(state, s["variable"], s["key"])
            h2 = ex.get_variable_handle(state, *s["sin_of"]) if s.get("sin_of") else None
            hs.append((h, h2))
        missing = [f"actuator Schedule:Constant {n!r}" for n, h in zip(spec["actuators"], acts) if h < 0]
        missing += [f"actuator Schedule:Constant {n!r}" for n, (h, _) in zip(spec["fixed"], fixed) if h < 0]
        missing += [f"variable {s['variable']!r} of {s['key']!r}" for s, (h, h2) in zip(sensors, hs)
                    if h < 0 or (h2 is not None and h2 < 0)]
        if missing:
            raise LookupError("the model has no " + "; no ".join(missing))
        ctx["handles"] = (acts, fixed, hs)

    def fail(err):
        traceback.print_exc()  # to the worker log
        ctx["failure"] = one_paragraph(f"{type(err).__name__}: {err}")
        ctx["stopped"] = True
        api.runtime.stop_simulation(state)

    live = threading.Lock()  # held while the state is deleted, so the watchdog never stops a deleted state

    def orphan():
        with live:
            ctx["orphaned"] = True
            if not ctx.get("deleted"):
                ctx["stopped"] = True
                api.runtime.stop_simulation(state)

    def exchange(st, report):
        """Send a block's report and wait for the next controls; a close (or a vanished parent) stops the run."""
        try:
            flush_warning()
            while messages["outbox"]:
                conn.send(("warning", messages["outbox"].pop(0)))
            conn.send(report)
            msg = conn.recv()
        except (EOFError, OSError):  # the parent went away
            msg = ("close",)
            ctx["orphaned"] = True
        if msg[0] == "close":
            ctx["stopped"] = True
            api.runtime.stop_simulation(st)
        else:
            ctx["u"] = list(msg[1])

    def begin_zone_step(st):
        if ctx["stopped"]:
            return
        try:
            if ctx["handles"] is None:
                if not ex.api_data_fully_ready(st):
                    return
                setup()
            acts, fixed, _ = ctx["handles"]
            for h, v in zip(acts, ctx["u"]):
                ex.set_actuator_value(st, h, v)
            for h, v in fixed:
                ex.set_actuator_value(st, h, v)
        except Exception as err:  # noqa: BLE001 - reported to the parent, the run stops
            fail(err)

    def end_system_step(st):
        if ctx["stopped"] or ctx["handles"] is None:
            return
        dt = ex.system_time_step(st)
        hs = ctx["handles"][2]
        acc = ctx["acc"]
        for i, h in enumerate(hs):
            acc[i] += value(h) * dt
        ctx["dt"] += dt

    def end_zone_step(st):
        if ctx["stopped"] or ctx["handles"] is None:
            return
        warm = bool(ex.warmup_flag(st))
        if ctx["warm"] and not warm:  # cannot happen mid-block: warm-up days are whole days
            ctx["warm"] = False
            ctx["steps"] = 0
        ctx["end"] = [value(h) for h in ctx["handles"][2]]
        ctx["steps"] += 1
        if ctx["steps"] % n_block:
            return
        mean = [a / ctx["dt"] if ctx["dt"] > 0 else float("nan") for a in ctx["acc"]]
        ctx["acc"], ctx["dt"] = [0.0] * len(sensors), 0.0
        if warm:
            ctx["last_warm"] = (list(ctx["end"]), mean)
            return
        exchange(st, ("block", ctx["steps"] * ex.zone_time_step(st) * 3600.0, ctx["end"], mean))

    def begin_run_period_step(st):
        # the first zone step of the run period: report the state at the start, take the first controls
        if ctx.get("ready_sent") or ctx["stopped"] or ctx["handles"] is None or ex.warmup_flag(st):
            return
        ctx["ready_sent"] = True
        end, mean = ctx.get("last_warm", ([float("nan")] * len(sensors),) * 2)
        exchange(st, ("ready", 0.0, end, mean))

    def begin(st):
        begin_zone_step(st)
        begin_run_period_step(st)
        begin_zone_step(st)

    api.runtime.callback_begin_zone_timestep_before_init_heat_balance(state, begin)
    api.runtime.callback_end_system_timestep_after_hvac_reporting(state, end_system_step)
    api.runtime.callback_end_zone_timestep_after_zone_reporting(state, end_zone_step)
    cleanup_dir = spec.get("cleanup_dir")

    def parent_gone():
        """The parent died while EnergyPlus computes: stop it; if it does not stop soon, remove the folder and exit."""
        orphan()
        time.sleep(10.0)
        if cleanup_dir:
            shutil.rmtree(cleanup_dir, ignore_errors=True)
        os._exit(1)

    threading.Thread(target=_watch_parent, args=(parent_pid, parent_gone), daemon=True).start()
    rc = api.runtime.run_energyplus(state, ["-d", str(run_dir), "-w", epw, idf])
    try:
        flush_warning()
        if ctx["orphaned"]:
            return True
        for text in messages["outbox"]:
            conn.send(("warning", text))
        if ctx["failure"]:
            conn.send(("error", ctx["failure"]))
        elif rc != 0 and not ctx["stopped"]:
            conn.send(("error", f"EnergyPlus exited with status {rc}: {read_error_file(run_dir)}"))
        elif not ctx.get("ready_sent") and not ctx["stopped"]:
            conn.send(("error", "EnergyPlus ended before the run period started: " + read_error_file(run_dir)))
        else:
            conn.send(("done",))
    except (BrokenPipeError, OSError):
        ctx["orphaned"] = True
    finally:
        with live:
            ctx["deleted"] = True
            api.state_manager.delete_state(state)
    return ctx["orphaned"]


def main(argv: list[str]) -> int:
    """``python -P engine.py FD``: serve one run over the socket ``FD`` (this file imports no jbc module).

    The first message is ``("start", idf, epw, run_dir, spec)``. When the
    parent went away, ``spec["cleanup_dir"]`` (if any) is removed before exit.
    """
    from multiprocessing.connection import Connection

    conn = Connection(int(argv[0]))
    try:
        msg = conn.recv()
    except EOFError:
        return 1
    if msg[0] != "start":
        conn.send(("error", f"expected a start message, got {msg[0]!r}"))
        return 1
    orphaned = serve(conn, *msg[1:])
    conn.close()
    cleanup_dir = msg[4].get("cleanup_dir")
    if orphaned and cleanup_dir:
        shutil.rmtree(cleanup_dir, ignore_errors=True)
        print(f"the parent went away: removed {cleanup_dir}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    import sys

    sys.exit(main(sys.argv[1:]))
