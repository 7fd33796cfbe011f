"""Shared test helpers: one comparison function with named default tolerances, small plant inputs, HLO checks."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from jbc import calendar, signals
from jbc.sims.weather import BARCELONA, Weather

# Default tolerances under x64 (STYLE.md); loosen per test only with a reason.
RTOL = 1e-5
ATOL = 1e-8


def assert_allclose(actual, desired, rtol: float = RTOL, atol: float = ATOL, err_msg: str = ""):
    """The one comparison helper of the suite (numpy's, with our defaults)."""
    np.testing.assert_allclose(np.asarray(actual), np.asarray(desired), rtol=rtol, atol=atol,
                               err_msg=err_msg)


#: RB 20's controls at a 50 degC supply setpoint (`jbc.signals.CONTROLS` order).
RB20 = np.array([20.0] * 4 + [40.0] * 4 + [50.0])


def const_weather(t_out=5.0, days=3, ghi=0.0, start="2017-01-10", wind=2.0) -> Weather:
    """Hourly weather, constant in time (diffuse-only sun), from local midnight of ``start``."""
    n = 24 * days
    start_s = calendar.parse_local_time(start, year=2017, utc_offset_h=1.0) + 3600.0
    f = lambda v: jnp.full((n,), float(v))  # noqa: E731
    return Weather(ghi=f(ghi), dni=f(0.0), dhi=f(ghi), t_out=f(t_out), rh=f(70.0),
                   wind=None if wind is None else f(wind), location=BARCELONA, start_s=start_s, step_s=3600.0)


def unordered_lapack_calls(compiled_hlo: str) -> list[tuple[str, str]]:
    """Pairs of LAPACK custom calls (or while loops) in the entry computation that XLA may run at once.

    ``compiled_hlo`` is ``jax.jit(f).lower(...).compile().as_text()``. Two such
    operations are ordered when one is a data ancestor of the other; unordered
    batched LAPACK calls can deadlock XLA's CPU runtime (`jbc._lapack`).
    """
    import itertools
    import re

    entry = compiled_hlo[compiled_hlo.index("\nENTRY"):]
    entry = entry[:entry.index("\n}")]
    operands, heavy = {}, []
    for line in entry.splitlines()[1:]:
        m = re.match(r"\s*(?:ROOT )?%(\S+) = .*?\b([\w-]+)\((.*)", line)
        if m is None:
            continue
        name, op, rest = m.groups()
        operands[name] = set(re.findall(r"%([\w.-]+)", rest))
        if "lapack_" in line or op == "while":
            heavy.append(name)
    ancestors: dict[str, set[str]] = {}
    for name in operands:  # the entry computation lists operands before their users
        ancestors[name] = set()
        for o in operands[name]:
            if o in operands:
                ancestors[name] |= {o} | ancestors.get(o, set())
    return [(a, b) for a, b in itertools.combinations(heavy, 2)
            if a not in ancestors[b] and b not in ancestors[a]]


# The paper's model stands at Tarrasa (316 m), its weather is Barcelona airport's (6 m).
TARRASA = "Site:Location, Irec_Tarrasa, 41.5715219, 2.0117757, 1.0, 316;"


def tiny_idf(site: str = TARRASA, n_schedules: int = 9) -> str:
    """An EnergyPlus model with no zones, only ``n_schedules`` control schedules: starts in about 2 s."""
    schedules = "\n".join(f"Schedule:Constant, u{i}, , 20;" for i in range(n_schedules))
    return f"""
      Version, 25.2;
      Timestep, 20;
      SimulationControl, No, No, No, No, Yes, No, 1;
      Building, tiny, 0, Suburbs, 0.04, 0.4, FullExterior, 25, 6;
      GlobalGeometryRules, UpperLeftCorner, Counterclockwise, Relative;
      {site}
      RunPeriod, p, 1, 1, , 1, 2, , , Yes, Yes, No, Yes, Yes;
      {schedules}
    """


TINY_MAPPING = {"format": "jbc.energyplus_mapping", "format_version": 1, "zone_timesteps_per_block": 5,
                "controls": {c: f"u{i}" for i, c in enumerate(signals.CONTROLS)}, "channels": {}}


def tiny_plant(**kw):
    """An `EnergyPlusPlant` of `tiny_idf` (for tests of the process mechanics, not of the building)."""
    from jbc.sims.energyplus import EnergyPlusPlant, Idf
    from jbc.sims.energyplus.mapping import parse_mapping

    return EnergyPlusPlant(Idf.parse(tiny_idf(**kw)), mapping=parse_mapping(TINY_MAPPING), timeout_s=120)
