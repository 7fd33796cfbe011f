"""Monthly weather summary (temperature, irradiation, PV yield) and its figure."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from jbc.eval.tables import format_table
from jbc.sims.weather import Weather

MONTHS = ("Jan", "Feb", "Mar", "Apr", "May", "Jun", "Jul", "Aug", "Sep", "Oct", "Nov", "Dec")


@dataclass(frozen=True)
class MonthSummary:
    """Statistics of one calendar month, averaged over the years present.

    Attributes:
      month: 1-12.
      t_mean, t_min, t_max: mean, lowest and highest outdoor temperature, degC.
      ghi_kwh_m2_day: mean daily global horizontal irradiation, kWh/m2/day.
      pv_kwh: PV yield per month (mean over the years present), kWh.
      days: days of data in this month, all years together.
      years: how many years of this month the weather holds (may be fractional).
    """

    month: int
    t_mean: float
    t_min: float
    t_max: float
    ghi_kwh_m2_day: float
    pv_kwh: float
    days: float
    years: float


def monthly_summary(weather: Weather, p_pv_kw=None) -> list[MonthSummary]:
    """Per-month statistics of ``weather`` (months absent from it are left out).

    Args:
      weather: any step; months are local standard time of each interval.
      p_pv_kw: PV AC power ``[T]`` in kW on the weather's grid (interval
        means), e.g. ``jbc.sims.pv.pv_power(PAPER_PV, weather)``; zero if ``None``.
    """
    month_of = (weather.datetimes() - np.timedelta64(1, "s")).astype("datetime64[M]").astype(int) % 12 + 1
    t = np.asarray(weather.t_out, dtype=np.float64)
    ghi = np.asarray(weather.ghi, dtype=np.float64)
    pv = np.zeros_like(ghi) if p_pv_kw is None else np.asarray(p_pv_kw, dtype=np.float64)
    if pv.shape != ghi.shape:
        raise ValueError(f"monthly_summary: p_pv_kw must have the weather's shape {ghi.shape}, got {pv.shape}")
    h = weather.step_s / 3600.0
    rows = []
    for m in range(1, 13):
        sel = month_of == m
        if not sel.any():
            continue
        days = sel.sum() * h / 24.0
        days_in_month = (np.datetime64(f"2017-{m:02d}") + np.timedelta64(1, "M")
                         - np.datetime64(f"2017-{m:02d}")).astype("timedelta64[D]").astype(int)
        years = days / days_in_month
        rows.append(MonthSummary(m, float(t[sel].mean()), float(t[sel].min()), float(t[sel].max()),
                                 float(ghi[sel].sum() * h / 1000.0 / days), float(pv[sel].sum() * h / years),
                                 float(days), float(years)))
    return rows


def format_monthly_summary(rows: list[MonthSummary], title: str | None = None) -> str:
    """The summary as a table, with a whole-period row (PV: yield per year)."""
    body = [[MONTHS[r.month - 1], r.t_mean, r.t_min, r.t_max, r.ghi_kwh_m2_day, r.pv_kwh] for r in rows]
    if rows:
        w = np.array([r.days for r in rows])
        body.append(["all", float(np.average([r.t_mean for r in rows], weights=w)),
                     min(r.t_min for r in rows), max(r.t_max for r in rows),
                     float(np.average([r.ghi_kwh_m2_day for r in rows], weights=w)),
                     float(sum(r.pv_kwh for r in rows))])
    return format_table(["month", "T mean (C)", "T min (C)", "T max (C)", "GHI (kWh/m2/d)", "PV (kWh)"],
                        body, digits=[0, 1, 1, 1, 2, 0], title=title)


def plot_weather(weather: Weather, rows: list[MonthSummary], path, *, title: str = "") -> None:
    """A PNG: daily temperature band, daily irradiation, monthly PV yield."""
    from jbc.eval.figures import pyplot

    plt = pyplot()

    per_day = int(round(86400 / weather.step_s))
    n = weather.n_steps - weather.n_steps % per_day
    t = np.asarray(weather.t_out[:n]).reshape(-1, per_day)
    ghi = np.asarray(weather.ghi[:n]).reshape(-1, per_day).sum(axis=1) * weather.step_s / 3.6e6
    days = (weather.datetimes()[:n:per_day] - np.timedelta64(1, "s")).astype("datetime64[D]")
    fig, axes = plt.subplots(3, 1, figsize=(10, 9), constrained_layout=True)
    ax = axes[0]
    ax.fill_between(days, t.min(axis=1), t.max(axis=1), color="tab:red", alpha=0.25, label="daily min-max")
    ax.plot(days, t.mean(axis=1), color="tab:red", lw=1, label="daily mean")
    ax.set_ylabel("outdoor temperature (C)")
    ax.legend(loc="upper left")
    ax = axes[1]
    ax.bar(days, ghi, width=1.0, color="tab:orange")
    ax.set_ylabel("GHI (kWh/m2/day)")
    ax = axes[2]
    labels = [MONTHS[r.month - 1] for r in rows]
    ax.bar(labels, [r.pv_kwh for r in rows], color="tab:green")
    ax.set_ylabel("PV yield (kWh/month)")
    for a in axes[:2]:
        a.grid(alpha=0.3)
    fig.suptitle(title)
    fig.savefig(path, dpi=110)
    plt.close(fig)
