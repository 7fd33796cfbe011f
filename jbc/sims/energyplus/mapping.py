"""Which EnergyPlus schedule each control sets and which variables each channel reads.

A mapping is a small JSON file (``apartments.json`` is the default, for the
Energym apartments model): ``controls`` (control channel -> the
``Schedule:Constant`` it sets), ``fixed`` (other actuated schedules and the
value they hold), ``zone_timesteps_per_block`` and ``channels``. A channel
is either ``{"sum": [channels]}`` or ``{"agg": "end"|"mean", "scale": s,
"terms": [...]}`` / the shorthand ``{"variable", "keys": [...], "agg",
"scale"}``: the sum of its terms (one per key) times ``scale``, taken at
the block's end or as the block mean over the system timesteps. A term
may carry ``"sin_of": [variable, key]``: multiplied by the sine of that
angle (degrees), e.g. direct normal irradiance to horizontal.

Channels of `jbc.sims.plant.PLANT_CHANNELS` that a mapping does not give
are NaN in the observations; the controls are the values applied.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from jbc import signals

MAPPING_FORMAT = "jbc.energyplus_mapping"
MAPPING_VERSION = 1
AGGREGATIONS = ("end", "mean")


@dataclass(frozen=True)
class Sensor:
    variable: str
    key: str
    sin_of: tuple[str, str] | None = None

    def as_dict(self) -> dict:
        return {"variable": self.variable, "key": self.key, "sin_of": list(self.sin_of) if self.sin_of else None}


@dataclass(frozen=True)
class Mapping:
    """A parsed mapping; `sensors` are the distinct variables to request.

    Attributes:
      controls: schedule names in `jbc.signals.CONTROLS` order.
      fixed: schedule name -> value for the whole run.
      zone_steps_per_block: EnergyPlus zone timesteps per 15-minute block.
      sensors: distinct (variable, key, sin_of) to read.
      channels: channel -> (aggregation, scale, sensor indices), sums resolved.
      source: where it was read from.
    """

    controls: tuple[str, ...]
    fixed: dict
    zone_steps_per_block: int
    sensors: tuple[Sensor, ...]
    channels: dict
    source: str

    def values(self, names, end, mean) -> np.ndarray:
        """Channel values ``[len(names)]`` from one block's sensor readings; NaN where unmapped."""
        end, mean = np.asarray(end, float), np.asarray(mean, float)
        out = np.full(len(names), np.nan)
        for i, n in enumerate(names):
            spec = self.channels.get(n)
            if spec is None:
                continue
            agg, scale, idx = spec
            out[i] = scale * float(np.sum((end if agg == "end" else mean)[list(idx)]))
        return out


def _terms(name: str, spec: dict, where: str) -> list[Sensor]:
    if "terms" in spec:
        raw = spec["terms"]
    elif "variable" in spec:
        raw = [{"variable": spec["variable"], "key": k} for k in spec.get("keys", [])]
    else:
        raise ValueError(f"{where}: channel {name!r}: expected 'sum', 'terms' or 'variable' and 'keys'")
    if not raw:
        raise ValueError(f"{where}: channel {name!r}: no terms")
    terms = []
    for t in raw:
        if not isinstance(t, dict) or not isinstance(t.get("variable"), str) or not isinstance(t.get("key"), str):
            raise ValueError(f"{where}: channel {name!r}: each term needs a 'variable' and a 'key' (strings)")
        sin_of = t.get("sin_of")
        if sin_of is not None and (len(sin_of) != 2 or not all(isinstance(s, str) for s in sin_of)):
            raise ValueError(f"{where}: channel {name!r}: 'sin_of' must be [variable, key]")
        terms.append(Sensor(t["variable"], t["key"], tuple(sin_of) if sin_of else None))
    return terms


def parse_mapping(data: dict, *, source: str = "<mapping>") -> Mapping:
    """Validate a mapping dict; ``ValueError`` naming the field at fault."""
    if data.get("format") != MAPPING_FORMAT or data.get("format_version") != MAPPING_VERSION:
        raise ValueError(f"{source}: not a jbc EnergyPlus mapping (expected format {MAPPING_FORMAT!r} version "
                         f"{MAPPING_VERSION}, got {data.get('format')!r} version {data.get('format_version')!r})")
    controls = data.get("controls", {})
    missing = [c for c in signals.CONTROLS if c not in controls]
    if missing:
        raise ValueError(f"{source}: 'controls' lacks {missing}")
    fixed = {str(k): float(v) for k, v in data.get("fixed", {}).items()}
    n = data.get("zone_timesteps_per_block")
    if not isinstance(n, int) or n < 1:
        raise ValueError(f"{source}: 'zone_timesteps_per_block' must be a positive integer, got {n!r}")
    sensors: list[Sensor] = []
    channels: dict = {}
    raw = data.get("channels", {})
    sums = {}
    for name, spec in raw.items():
        if "sum" in spec:
            sums[name] = spec["sum"]
            continue
        agg = spec.get("agg")
        if agg not in AGGREGATIONS:
            raise ValueError(f"{source}: channel {name!r}: 'agg' must be one of {AGGREGATIONS}, got {agg!r}")
        idx = []
        for s in _terms(name, spec, source):
            if s not in sensors:
                sensors.append(s)
            idx.append(sensors.index(s))
        channels[name] = (agg, float(spec.get("scale", 1.0)), tuple(idx))
    for name, parts in sums.items():
        bad = [p for p in parts if p not in channels]
        if bad:
            raise ValueError(f"{source}: channel {name!r} sums {bad}, which are not variable channels")
        aggs = {channels[p][0] for p in parts}
        scales = {channels[p][1] for p in parts}
        if len(aggs) != 1 or len(scales) != 1:
            raise ValueError(f"{source}: channel {name!r} sums channels of different aggregation or scale")
        channels[name] = (aggs.pop(), scales.pop(), tuple(i for p in parts for i in channels[p][2]))
    return Mapping(tuple(str(controls[c]) for c in signals.CONTROLS), fixed, n, tuple(sensors), channels, source)


def load_mapping(path: str | Path | None = None) -> Mapping:
    """Read a mapping file; the default is the Energym apartments mapping shipped with jbc."""
    if path is None:
        text, source = resources.files("jbc.sims.energyplus").joinpath("apartments.json").read_text(), "apartments.json"
    else:
        path = Path(path)
        if not path.is_file():
            raise ValueError(f"mapping: no such file {path}")
        text, source = path.read_text(), str(path)
    try:
        data = json.loads(text)
    except json.JSONDecodeError as err:
        raise ValueError(f"{source}: not valid JSON ({err})") from None
    return parse_mapping(data, source=source)
