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


def synthetic_lss_nl(seed: int = 0, *, order: int = 4, centres: int = 200):
    """A small LSS-NL with plausible units and no identification behind it (tests of the MPC's mechanics).

    Stable random linear part on standardised inputs and outputs with the training sets' typical means and
    scales; an RBF ridge of ``centres`` random centres with positive weights, so ``p_th`` is a few kW near
    the data. Float64.
    """
    from jbc.models import KernelRidge, LinearStateSpace, LssNl, Standardizer

    rng = np.random.default_rng(seed)
    n, m, p = order, len(signals.MODEL_INPUTS), len(signals.OUTPUTS)
    A = rng.normal(size=(n, n))
    A *= 0.9 / np.max(np.abs(np.linalg.eigvals(A)))
    lin = LinearStateSpace(jnp.asarray(A), jnp.asarray(0.3 * rng.normal(size=(n, m))),
                           jnp.asarray(0.5 * rng.normal(size=(p, n))), jnp.asarray(0.05 * rng.normal(size=(p, m))),
                           jnp.asarray(0.05 * rng.normal(size=(n, p))))
    u_mean = np.array([22.0] * 4 + [38.7] * 4 + [47.5, 127.0, 9.8, 71.6])
    u_scale = np.array([1.3] * 4 + [2.4] * 4 + [3.2, 189.0, 3.6, 12.4])
    y_mean, y_scale = np.full(p, 21.7), np.ones(p)
    ridge = KernelRidge(jnp.asarray(rng.normal(size=(centres, m + p))),
                        jnp.asarray(rng.uniform(0.05, 0.2, size=(centres, 1))), jnp.asarray(0.1),
                        Standardizer(jnp.asarray(np.concatenate([u_mean, y_mean])),
                                     jnp.asarray(np.concatenate([u_scale, y_scale]))))
    return LssNl(lin, Standardizer(jnp.asarray(u_mean), jnp.asarray(u_scale)),
                 Standardizer(jnp.asarray(y_mean), jnp.asarray(y_scale)), ridge)


def synthetic_problem(model, horizon: int = 8, seed: int = 0, config=None, sun: float = 0.0):
    """An `MpcProblem` for ``model`` with plausible February forecasts and a past of 8 blocks.

    ``sun``: peak irradiance (W/m2) of a day from the first block; 0 (night, the grid exchange never
    changes sign: a smooth problem) by default.
    """
    from jbc.solvers import MpcConfig, MpcProblem

    rng = np.random.default_rng(seed)
    k = np.arange(horizon)
    ghi = np.maximum(0.0, sun * np.sin(np.pi * (k % 96) / 48.0))
    u_nc = np.stack([ghi, 8.0 + 2.0 * np.sin(2 * np.pi * k / 96), np.full(horizon, 70.0)], axis=-1)
    past = np.concatenate([np.tile(np.concatenate([RB20, [100.0, 9.0, 70.0]]), (8, 1)),
                           20.5 + 0.3 * rng.normal(size=(8, 8)), np.full((8, 1), 3.0)], axis=1)
    state = model.init_state(jnp.asarray(past))
    return MpcProblem(model, state, jnp.asarray(u_nc), jnp.asarray(0.4 + 0.1 * rng.random(horizon)),
                      jnp.asarray(ghi / 100.0), config if config is not None else MpcConfig())
