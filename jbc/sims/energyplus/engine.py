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
when it fails. ``time_s`` is seconds since the run period's first midnight
(local standard time) at the block's end.
"""

from __future__ import annotations

import math
import traceback
from pathlib import Path


def read_error_file(run_dir: Path) -> str:
    err = run_dir / "eplusout.err"
    if not err.exists():
        return "(EnergyPlus wrote no eplusout.err)"
    lines = err.read_text(errors="replace").splitlines()
    keep = [ln for ln in lines if any(s in ln for s in ("** Severe", "**  Fatal", "** Fatal", "**   ~~~"))]
    return "\n".join(keep[-40:] or lines[-20:])


def serve(conn, idf: str, epw: str, run_dir: str, spec: dict) -> None:
    """Run EnergyPlus on ``idf`` with ``epw`` in ``run_dir`` and serve blocks over ``conn``.

    ``spec``: ``actuators`` (schedule names, one per control), ``u0``
    (controls for the warm-up and the first block), ``fixed`` (schedule ->
    value held for the whole run), ``sensors`` (list of dicts with
    ``variable``, ``key`` and optional ``sin_of`` = [variable, key]: the
    value is multiplied by the sine of that angle in degrees), and
    ``zone_steps_per_block``.
    """
    run_dir = Path(run_dir)
    try:
        from pyenergyplus.api import EnergyPlusAPI
    except ImportError as err:  # checked by the parent; kept for a clear message
        conn.send(("error", f"pyenergyplus is not installed ({err})"))
        return
    api = EnergyPlusAPI()
    state = api.state_manager.new_state()
    api.runtime.set_console_output_status(state, False)
    ex = api.exchange
    sensors = spec["sensors"]
    for s in sensors:
        ex.request_variable(state, s["variable"], s["key"])
        if s.get("sin_of"):
            ex.request_variable(state, *s["sin_of"])
    n_block = int(spec["zone_steps_per_block"])
    ctx = dict(handles=None, u=list(spec["u0"]), acc=[0.0] * len(sensors), dt=0.0, end=[0.0] * len(sensors),
               steps=0, warm=True, stopped=False, failure=None)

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
            raise KeyError("the model has no " + "; no ".join(missing))
        ctx["handles"] = (acts, fixed, hs)

    def fail(exc_text):
        ctx["failure"] = exc_text
        ctx["stopped"] = True
        api.runtime.stop_simulation(state)

    def exchange(st, report):
        """Send a block's report and wait for the next controls; a close (or a vanished parent) stops the run."""
        try:
            conn.send(report)
            msg = conn.recv()
        except (EOFError, OSError):  # the parent went away
            msg = ("close",)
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
        except Exception:  # noqa: BLE001 - reported to the parent, the run stops
            fail(traceback.format_exc())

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
    rc = api.runtime.run_energyplus(state, ["-d", str(run_dir), "-w", epw, idf])
    try:
        if ctx["failure"]:
            conn.send(("error", ctx["failure"]))
        elif rc != 0 and not ctx["stopped"]:
            conn.send(("error", f"EnergyPlus exited with status {rc}:\n{read_error_file(run_dir)}"))
        elif not ctx.get("ready_sent") and not ctx["stopped"]:
            conn.send(("error", "EnergyPlus ended before the run period started:\n" + read_error_file(run_dir)))
        else:
            conn.send(("done",))
    except (BrokenPipeError, OSError):
        pass
    finally:
        api.state_manager.delete_state(state)


def main(argv: list[str]) -> int:
    """``python -P engine.py FD``: serve one run over the socket ``FD`` (this file imports no jbc module).

    The first message is ``("start", idf, epw, run_dir, spec)``.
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
    serve(conn, *msg[1:])
    conn.close()
    return 0


if __name__ == "__main__":
    import sys

    sys.exit(main(sys.argv[1:]))
