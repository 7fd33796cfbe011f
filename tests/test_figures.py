"""Figures: written as PNGs, legends readable (comfort band, words and units), the controllers compared.

Trajectories and KPIs are built by hand (no simulation); matplotlib runs on
its Agg backend (`jbc.eval.figures.pyplot`).
"""

from __future__ import annotations

import re

import jax.numpy as jnp
import numpy as np
import pytest

from jbc.control.runner import ClosedLoopResult
from jbc.eval.figures import channel_label, plot_closed_loop, plot_controller_comparison
from jbc.eval.forecast import ForecastErrors, plot_error_distributions
from jbc.eval.kpi import COMFORT_BAND_C, control_kpis, control_kpis_from_arrays
from jbc.eval.plant_comparison import plot_comparison
from jbc.experiments import closed_loops
from jbc.signals import Trajectory
from tests.helpers import assert_allclose, const_weather

RAW_NAME = re.compile(r"\b(t_zone_\d|sp_zone_\d|sp_tank_\d|sp_hp|t_out|t_supply|p_el|p_th|p_pv|p_other|ghi)\b")
BAND = f"comfort band {COMFORT_BAND_C[0]:g}-{COMFORT_BAND_C[1]:g} degC"


def run_trajectory(days: float = 2.0, *, offset_zone: int | None = None, offset_k: float = 0.0,
                   start_s: float = 1485907200.0) -> Trajectory:
    """A 15-minute run with every channel the figures draw (smooth daily cycles; ``offset_k`` on one zone)."""
    n = int(days * 96)
    h = np.arange(n) / 4.0
    day = np.sin(2 * np.pi * h / 24.0)
    cols = {f"t_zone_{j}": 21.0 + 1.5 * day + 0.1 * j for j in range(1, 9)}
    if offset_zone is not None:
        cols[f"t_zone_{offset_zone}"] = cols[f"t_zone_{offset_zone}"] + offset_k
    cols |= {f"sp_zone_{i}": np.full(n, 20.0) for i in range(1, 5)}
    cols |= {"sp_hp": 50.0 - 2.0 * day, "t_supply": 49.0 - 2.0 * day, "t_out": 10.0 + 4.0 * day,
             "p_th": 4.0 + day, "p_pv": np.maximum(3.0 * day, 0.0), "p_other": np.full(n, 0.5)}
    cols["p_el"] = cols["p_th"] + cols["p_other"]
    return Trajectory.from_columns(cols, start_s=start_s, step_s=900.0, utc_offset_h=1.0, units={"t_supply": "degC"})


def legend_texts(fig) -> list[str]:
    return [t.get_text() for ax in fig.axes if ax.get_legend() for t in ax.get_legend().get_texts()]


def assert_readable(texts: list[str]) -> None:
    raw = [t for t in texts if RAW_NAME.search(t)]
    assert not raw, f"raw channel names in the legend: {raw}"
    unitless = [t for t in texts if not re.search(r"\((degC|kW|K)\)|degC|K\)", t) and "min-max" not in t]
    assert not unitless, f"legend entries without a unit: {unitless}"


def test_channel_label_words_and_units():
    assert channel_label("t_zone_1") == "zone 1 air (degC)"
    assert channel_label("p_th", suffix=", hourly mean") == "thermal systems' electric power, hourly mean (kW)"
    assert channel_label("t_supply", "degC") == "heat-pump supply water (degC)"
    assert channel_label("mystery", "W") == "mystery (W)"


def test_closed_loop_figure_legend(tmp_path):
    path = tmp_path / "run.png"
    fig = plot_closed_loop(run_trajectory(), path, title="RB 20")
    assert path.stat().st_size > 10_000
    texts = legend_texts(fig)
    assert BAND in texts
    assert {"heat-pump supply setpoint (degC)", "heat-pump supply water (degC)", "outdoor air (degC)",
            "building electric demand, hourly mean (kW)", "PV production, hourly mean (kW)"} <= set(texts)
    assert_readable(texts)


@pytest.mark.parametrize("days, period", [(5, "daily"), (2, "hourly")])
def test_plant_comparison_shows_the_error_per_zone(tmp_path, days, period):
    ref = run_trajectory(days)
    cand = run_trajectory(days, offset_zone=3, offset_k=0.5)
    path = tmp_path / "cmp.png"
    fig = plot_comparison(cand, ref, path, title="test")
    assert path.stat().st_size > 10_000
    texts = legend_texts(fig)
    assert BAND in texts
    assert_readable(texts)
    err_ax = fig.axes[1]
    lines = {ln.get_label(): ln for ln in err_ax.get_lines() if ln.get_label().startswith("zone ")}
    assert sorted(lines) == sorted(f"zone {j} (MAE {0.5 if j == 3 else 0.0:.2f} K)" for j in range(1, 9))
    n_groups = days if period == "daily" else days * 24
    assert_allclose(lines["zone 3 (MAE 0.50 K)"].get_ydata(), np.full(n_groups, 0.5))
    assert_allclose(lines["zone 1 (MAE 0.00 K)"].get_ydata(), np.zeros(n_groups))
    assert period in err_ax.get_title()


def kpis_of(p_el: float, t_low: float):
    """KPIs of a 4-block run: constant demand, no PV, one zone at ``t_low`` in one block."""
    t = np.full((4, 8), 21.0)
    t[0, 0] = t_low
    z = jnp.zeros(4)
    return control_kpis_from_arrays(jnp.asarray(t), z + p_el, z, z + p_el - 0.5)


def test_controller_comparison_one_labelled_point_each(tmp_path):
    kpis = {"RB 19": kpis_of(4.8, 18.0), "RB 20": kpis_of(5.4, 21.0), "LSS-NL1": kpis_of(3.6, 18.5)}
    path = tmp_path / "controllers.png"
    fig = plot_controller_comparison(kpis, path)
    assert path.stat().st_size > 10_000
    ax = fig.axes[0]
    points = np.concatenate([c.get_offsets() for c in ax.collections])
    assert len(points) == 3
    labels = {a.get_text(): a.xy for a in ax.texts}
    assert set(labels) == set(kpis)
    for name, k in kpis.items():  # x: comfort violation C (K), y: grid exchange P (kW)
        assert_allclose(labels[name], [float(k.comfort_violation_k), float(k.grid_exchange_kw)])
    assert "comfort violation" in ax.get_xlabel() and "grid exchange" in ax.get_ylabel()
    assert set(legend_texts(fig)) == {"RB", "LSS-NL"}
    with pytest.raises(ValueError, match="at least one"):
        plot_controller_comparison({}, tmp_path / "none.png")


class _FakePlant:
    """Enough of a `Plant` for `run_controllers` once `run_closed_loop` is replaced."""

    name = "test plant"
    resumable = False

    def metadata(self):
        return {"plant": "test"}


class _Named:
    def __init__(self, name):
        self.name = name


@pytest.mark.parametrize("names", [("RB 19", "RB 20"), ("RB 20",)])
def test_run_controllers_writes_the_comparison_and_the_legend(tmp_path, monkeypatch, names):
    w = const_weather(days=3, start="2017-01-10")

    def fake_run(controller, plant, weather, **kwargs):
        traj = run_trajectory(1.0, start_s=float(w.start_s) + 900.0)
        return ClosedLoopResult(traj, 0, 0, None, None, 0.0)

    monkeypatch.setattr(closed_loops, "run_closed_loop", fake_run)
    out = tmp_path / "run"
    runs = closed_loops.run_controllers({n.replace(" ", "").lower(): _Named(n) for n in names}, _FakePlant(), w,
                                        start="01-10", days=1, warmup_days=0, out=out)
    assert (out / "controllers.png").exists() == (len(names) > 1)
    assert runs.comparison == ((out / "controllers.png") if len(names) > 1 else None)
    text = (out / "kpis.md").read_text()
    assert text.strip() == runs.table.strip()
    assert "Columns:" in text and "- admissible set:" in text and "- projected:" in text
    rows = [line for line in text.splitlines() if line.startswith("| RB")]
    assert len(rows) == len(names) and all(" ranges + tank rule (5 K) | " in r for r in rows)
    assert "- ranges + tank rule (5 K): each setpoint clipped to its range" in text
    assert_allclose(runs.kpis[names[0]].grid_exchange_kw, control_kpis(run_trajectory(1.0)).grid_exchange_kw)


def test_run_controllers_refuses_two_controllers_of_one_name(tmp_path):
    w = const_weather(days=3, start="2017-01-10")
    with pytest.raises(ValueError, match="controllers: two controllers are named RB 20; give each its own name"):
        closed_loops.run_controllers({"a": _Named("RB 20"), "b": _Named("RB 20")}, _FakePlant(), w, start="01-10",
                                     days=1, warmup_days=0, out=tmp_path)


def with_columns(traj: Trajectory, cols: dict) -> Trajectory:
    """``traj`` with ``cols`` added or replaced (units from the registry, kW for the rest)."""
    merged = {**{c: np.asarray(traj[c]) for c in traj.channels}, **cols}
    return Trajectory.from_columns(merged, start_s=traj.start_s, step_s=traj.step_s, utc_offset_h=traj.utc_offset_h,
                                   units={"t_supply": "degC", **{c: "kW" for c in cols if c.startswith(("q_", "p_"))}})


def test_daily_error_slope_and_its_figure(tmp_path):
    # A candidate whose thermal power is off by 0.3 kW per K of daily mean outdoor temperature (and by a
    # constant 0.5 kW): the slope recovers 0.3; with fewer than 3 days there is none.
    from jbc.eval.plant_comparison import plot_error_against_outdoor
    from jbc.sims.plant.fidelity import daily_error_slope

    ref = run_trajectory(days=6)
    t_day = np.repeat(np.asarray([4.0, 9.0, 6.0, 12.0, 7.0, 10.0]), 96)
    ref = with_columns(ref, {"t_out": t_day + np.asarray(ref["t_out"]) - 10.0})
    daily_t = np.asarray(ref["t_out"]).reshape(6, 96).mean(1)
    err = np.repeat(0.5 + 0.3 * daily_t, 96)
    cand = with_columns(ref, {"p_th": np.asarray(ref["p_th"]) + err})
    slope, t, e = daily_error_slope(cand, ref)
    assert slope == pytest.approx(0.3, abs=1e-9)
    assert_allclose(t, daily_t, rtol=1e-12)
    assert np.isnan(daily_error_slope(cand.isel(0, 192), ref.isel(0, 192))[0])
    path = tmp_path / "slope.png"
    fig = plot_error_against_outdoor({"rb20": (cand, ref), "short": (cand.isel(0, 192), ref.isel(0, 192))}, path)
    assert path.stat().st_size > 10_000
    ax = fig.axes[0]
    texts = [t.get_text() for t in ax.get_legend().get_texts()] + [ax.get_ylabel(), ax.get_title()]
    assert "rb20: slope +0.300 kW/K" in texts[0] and "too few days" in texts[1]
    assert not any(RAW_NAME.search(t) for t in texts), texts


def test_energy_book_table_lists_every_term_for_both_plants():
    from jbc.eval.plant_comparison import format_energy_book
    from jbc.sims.plant.fidelity import BOOK_TERMS

    ref = run_trajectory(days=1)
    cols = {t: np.full(96, 1.0 + i) for i, t in enumerate(BOOK_TERMS)}
    a, b = with_columns(ref, cols), with_columns(ref, {t: v + 0.5 for t, v in cols.items()})
    table = format_energy_book({"rb20": (a, b)}, names=("JAX", "E+"))
    for term in BOOK_TERMS + ("loop_residual",):
        assert f"| {term} (" in table
    assert "rb20: JAX / E+" in table and "1.00 / 1.50" in table  # q_hp
    # a plant that lacks a term shows NaN, not a number
    assert "nan / " in format_energy_book({"x": (ref, b)})


def test_error_distributions_show_one_colour_and_legend_entry_per_model_family(tmp_path):
    rng = np.random.default_rng(0)

    def errors(scale):
        return {"one day": ForecastErrors(0.0, 0.0, 0.0, 0.0, rng.normal(0, scale, 800), rng.normal(0, scale, 100))}

    results = {f"lssnl{i}": errors(0.5) for i in (1, 2, 3)} | {f"enc_dec{i}": errors(0.3) for i in (1, 2)}
    fig = plot_error_distributions(results, tmp_path / "errors.png", title="test")
    assert (tmp_path / "errors.png").stat().st_size > 0
    assert legend_texts(fig) == ["lssnl (3)", "enc_dec (2)"] * 2
    colours = {tuple(p.get_edgecolor()) for p in fig.axes[0].patches}
    assert len(colours) == 2
