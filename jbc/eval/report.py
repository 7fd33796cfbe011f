"""The study's report: Table 2 beside the paper's, its figures, and REPORT.md (``jbc reproduce``).

`format_table2` puts our closed-loop KPIs beside the paper's rows;
`closed_loop_figures` draws the study's closed-loop figures from the runs'
trajectory files; `plot_smrae` the identification errors per instance;
`comparisons` checks the paper's qualitative findings against ours, one
line each (agree / disagree, and where we disagree the measured reason);
`write_report` writes ``REPORT.md`` from a `jbc.experiments.study` run.
"""

from __future__ import annotations

import datetime
import json
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from jbc.constraints import COMFORT_BAND_C
from jbc.eval.figures import _family
from jbc.eval.tables import format_table

__all__ = ["closed_loop_figures", "comparisons", "format_table2", "plot_smrae", "plot_uncertainty", "write_report"]

#: Why a comparison comes out against the paper, where a measurement says so (REPORT.md links these).
KNOWN_REASONS = {
    "rb19_comfort": "our zones settle just below a 19 degC setpoint, where the paper's stay above it: the "
                    "thermostat's band sits below its setpoint, as in the EnergyPlus model's own thermostat "
                    "(issue 24 note, item 5)",
    "mpc_vs_rb": "a learned model that underestimates the heat pump's power where the MPC operates makes plans "
                 "that are not the cheap ones they look (BENCHMARKS.md, \"MPC settings\": the lever study)",
    "short_loops": "The quick profile's closed loops are two days after a one-day warm-up: KPIs of so short a "
                   "run move with the weather of those days",
}


def format_table2(rows: Mapping[str, Mapping], paper: Mapping[str, tuple]) -> str:
    """Table 2: per controller our P, P_th, C, Delta (and statuses, median step) beside the paper's four.

    ``rows``: ``{name: {"kpis": kpis_as_dict, "median_step_s"?, "solver_status"?, "fallback"}}``.
    """
    header = ["controller", "P (kW)", "P_th (kW)", "C (K)", "Delta (K)", "out (%)", "paper P", "paper P_th",
              "paper C", "paper Delta", "median step (s)", "fallback"]
    body = []
    for name, r in rows.items():
        k = r["kpis"]
        p = paper.get(name, (float("nan"),) * 4)
        body.append([name, k["grid_exchange_kw"], k["thermal_kw"], k["comfort_violation_k"],
                     k["deviation_per_violation_k"], 100.0 * k["violation_rate"], *p,
                     r.get("median_step_s", "-"), r.get("fallback", 0)])
    table = format_table(header, body, digits=[0, 2, 2, 3, 3, 1, 2, 2, 3, 3, 2, 0],
                         title="Table 2: closed-loop KPIs (ours) beside the paper's")
    return table + ("\n\nP: mean grid exchange |p_el - p_pv|; P_th: mean electric power of the thermal systems; "
                    f"C: mean comfort violation outside [{COMFORT_BAND_C[0]:g}, {COMFORT_BAND_C[1]:g}] degC summed "
                    "over the 8 zones; Delta: mean deviation per violating point; out: share of zone samples "
                    "outside the band. Paper: 1 February - 31 March, Barcelona (its Table 2).")


def plot_smrae(results: Mapping[str, Mapping], path, *, title: str = ""):
    """sMRAE of zone temperature and ``p_th`` per model instance, one hour and one day ahead (bars)."""
    from jbc.eval.figures import pyplot

    plt = pyplot()
    names = list(results)
    windows = list(next(iter(results.values())))
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), constrained_layout=True)
    x = np.arange(len(names))
    width = 0.8 / len(windows)
    for ax, (field, label) in zip(axes, (("smrae_t", "zone temperature"), ("smrae_p", "thermal power p_th"))):
        for j, w in enumerate(windows):
            ax.bar(x + (j - (len(windows) - 1) / 2) * width, [float(getattr(results[n][w], field)) for n in names],
                   width, label=f"{w} ahead")
        ax.set_xticks(x, names, rotation=30)
        ax.set_ylabel(f"sMRAE of {label} (-)")
        ax.set_title(f"{label}: lower is better")
        ax.grid(axis="y", alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(title or "identification errors per instance (test set)")
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return fig


def plot_uncertainty(rows: Mapping[str, Mapping[str, Mapping]], path, *, title: str = ""):
    """P and C of each family's MPC against the forecast-error level.

    ``rows``: ``{family: {level: kpis_as_dict}}``, levels in order (``"perfect"`` first).
    """
    from jbc.eval.figures import pyplot

    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), constrained_layout=True)
    for j, (family, by_level) in enumerate(rows.items()):
        levels = list(by_level)
        for ax, key, label in ((axes[0], "grid_exchange_kw", "mean grid exchange P (kW)"),
                               (axes[1], "comfort_violation_k", "mean comfort violation C (K)")):
            ax.plot(levels, [by_level[lv][key] for lv in levels], "o-", color=f"C{j}", label=family)
            ax.set_xlabel("forecast-error level (jbc.sims.forecast_error.LEVELS)")
            ax.set_ylabel(label)
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8, title="MPC")
    fig.suptitle(title or "MPC under forecast errors")
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return fig


def _hourly(traj, name: str) -> np.ndarray:
    from jbc.eval.figures import aggregate

    return np.asarray(aggregate(np.arange(traj.n_steps), np.asarray(traj[name]), 4)[1])


def closed_loop_figures(rows: Mapping[str, Mapping], files: Mapping[str, Path], folder, *,
                        period: str = "") -> list[Path]:
    """The study's closed-loop figures in ``folder``; returns their paths.

    - ``controllers.png``: P against C, violation rate against Delta, per controller;
    - ``supply_vs_outdoor.png``: heat-pump supply setpoint against outdoor temperature (hourly), with the
      rule-based controllers' heating curve;
    - ``zone_vs_outdoor.png``: the mean zone temperature against outdoor temperature (hourly), with the
      comfort band;
    - ``trajectories.png``: the first two days of each family's first run: mean zone temperature in the
      comfort band, and the normalised irradiance.
    """
    import jax.numpy as jnp

    from jbc.control.rule_based import HeatingCurve
    from jbc.eval.figures import comfort_band, plot_controller_comparison, pyplot
    from jbc.eval.kpi import ControlKPIs
    from jbc.signals import OUTPUTS, Trajectory

    folder = Path(folder)
    plt = pyplot()
    kpis = {n: ControlKPIs(**{k: jnp.asarray(v) for k, v in r["kpis"].items()}) for n, r in rows.items()}
    paths = [folder / "controllers.png"]
    plot_controller_comparison(kpis, paths[0], title=f"controllers compared, {period} (lower left is better)")
    trajs = {n: Trajectory.from_hdf5(p) for n, p in files.items()}
    families = list(dict.fromkeys(_family(n) for n in trajs))
    colour = {f: f"C{i}" for i, f in enumerate(families)}

    def scatter(ax, y_of, ylabel):
        seen = set()
        for n, t in trajs.items():
            f = _family(n)
            ax.scatter(_hourly(t, "t_out"), y_of(t), s=4, alpha=0.4, color=colour[f],
                       label=None if f in seen else f)
            seen.add(f)
        ax.set_xlabel("outdoor temperature t_out (degC, hourly mean)")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)

    fig, ax = plt.subplots(figsize=(7, 5), constrained_layout=True)
    scatter(ax, lambda t: _hourly(t, "sp_hp"), "heat-pump supply setpoint sp_hp (degC, hourly mean)")
    t_out = np.linspace(*ax.get_xlim(), 50)
    ax.plot(t_out, np.asarray(HeatingCurve()(jnp.asarray(t_out))), "k--", label="rule-based heating curve")
    ax.legend(fontsize=8, markerscale=3)
    ax.set_title(f"supply setpoint against outdoor temperature, {period}")
    paths.append(folder / "supply_vs_outdoor.png")
    fig.savefig(paths[-1], dpi=100)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(7, 5), constrained_layout=True)
    scatter(ax, lambda t: np.mean([_hourly(t, z) for z in OUTPUTS], axis=0),
            "mean zone temperature (degC, hourly mean over the 8 zones)")
    comfort_band(ax)
    ax.legend(fontsize=8, markerscale=3)
    ax.set_title(f"zone temperature against outdoor temperature, {period}")
    paths.append(folder / "zone_vs_outdoor.png")
    fig.savefig(paths[-1], dpi=100)
    plt.close(fig)

    first = {"RB": "RB 19.5"} if "RB 19.5" in trajs else {}  # the comfortable rule-based reference
    for n in trajs:
        first.setdefault(_family(n), n)
    fig, axes = plt.subplots(len(first), 1, figsize=(11, 2.6 * len(first)), sharex=True, squeeze=False,
                             constrained_layout=True)
    for ax, (f, n) in zip(axes[:, 0], first.items()):
        t = trajs[n]
        k = min(t.n_steps, 192)
        hours = np.arange(k) / 4.0
        zones = np.asarray(t.array(OUTPUTS))[:k]
        ax.fill_between(hours, zones.min(1), zones.max(1), color=colour[f], alpha=0.25, label="zones: min to max")
        ax.plot(hours, zones.mean(1), color=colour[f], label="zones: mean")
        comfort_band(ax)
        ax.set_ylabel("degC")
        ax.set_title(n, fontsize=9)
        twin = ax.twinx()
        ghi = np.asarray(t["ghi"])
        twin.plot(hours, ghi[:k] / max(float(ghi.max()), 1e-9), color="orange", lw=0.8,
                  label="irradiance (normalised)")
        twin.set_ylabel("GHI / its maximum in the run (-)")
        twin.set_ylim(0, 1.05)
        lines = ax.get_legend_handles_labels()
        extra = twin.get_legend_handles_labels()
        ax.legend(lines[0] + extra[0], lines[1] + extra[1], fontsize=7, loc="upper right")
    axes[-1, 0].set_xlabel("hours from the first recorded block")
    fig.suptitle(f"example trajectories: zone temperatures in the comfort band, {period}")
    paths.append(folder / "trajectories.png")
    fig.savefig(paths[-1], dpi=100)
    plt.close(fig)
    return paths


def _measured(rows: Mapping[str, Mapping], names, what: str) -> str:
    """What the runs' own per-step diagnostics say about ``what`` (``"P"`` or ``"C"``) for ``names``."""
    parts = []
    for n in names:
        t, e = rows[n].get("t_zone_bias_k"), rows[n].get("p_el_bias_kw")
        if what == "C" and t is not None and abs(t) >= 0.1:
            parts.append(f"{n}'s applied blocks predicted the zones {abs(t):.2f} K "
                         f"{'warmer' if t > 0 else 'colder'} than the plant made them")
        elif what == "P" and e is not None and abs(e) >= 0.5:
            parts.append(f"{n}'s applied blocks predicted p_el {abs(e):.2f} kW {'above' if e > 0 else 'below'} "
                         "what the plant drew")
    return "; ".join(parts) + (" (per-step diagnostics, kpis.md of the run)" if parts else "")


def comparisons(rows: Mapping[str, Mapping], errors: Mapping[str, Mapping] | None, *,
                short: bool = False) -> list[tuple[str, bool | None, str]]:
    """The paper's findings checked on ours: ``(finding, agrees (None: not measured), reason if not)``.

    A reason comes from the runs' own diagnostics where they measured one (a model's bias in the
    loop), else from `KNOWN_REASONS`.
    """
    def reason(*texts: str) -> str:  # sentences: each after the first starts with a capital
        kept = [t for t in texts if t]
        return ". ".join(kept[:1] + [t[0].upper() + t[1:] for t in kept[1:]])

    def p(n):
        return rows[n]["kpis"]["grid_exchange_kw"]

    def c(n):
        return rows[n]["kpis"]["comfort_violation_k"]

    fam = {f: [n for n in rows if _family(n) == f] for f in ("LSS-NL", "ENC-DEC", "RB")}
    out = []
    rb = [f"RB {s}" for s in ("19", "19.5", "20", "21")]
    if all(n in rows for n in rb):
        ok = all(p(a) < p(b) for a, b in zip(rb, rb[1:]))
        out.append(("RB: P grows with the zone setpoint (19 < 19.5 < 20 < 21)", ok, "" if ok else
                    KNOWN_REASONS["short_loops"] * short))
        ok = c("RB 19") <= 0.135 * 1.5
        out.append(("RB 19 keeps C near the paper's 0.135 K", ok, "" if ok else KNOWN_REASONS["rb19_comfort"]))
    for f in ("LSS-NL", "ENC-DEC"):
        if fam[f] and "RB 19.5" in rows:
            worse = [n for n in fam[f] if p(n) >= p("RB 19.5")]
            out.append((f"every {f} MPC uses less grid energy P than RB 19.5", not worse,
                        reason(_measured(rows, worse, "P") or KNOWN_REASONS["mpc_vs_rb"],
                               KNOWN_REASONS["short_loops"] * short) if worse else ""))
            out_of_band = [n for n in fam[f] if c(n) > 0.11]
            out.append((f"every {f} MPC keeps C at most about 0.1 K (the paper's largest: 0.105)", not out_of_band,
                        reason(_measured(rows, out_of_band, "C"), KNOWN_REASONS["short_loops"] * short)
                        if out_of_band else ""))
    if fam["LSS-NL"] and fam["ENC-DEC"]:
        ok = np.mean([p(n) for n in fam["LSS-NL"]]) < np.mean([p(n) for n in fam["ENC-DEC"]])
        out.append(("LSS-NL MPCs use less P than ENC-DEC MPCs (paper: 3.61-3.94 against 4.03-4.42 kW)", ok,
                    "" if ok else KNOWN_REASONS["mpc_vs_rb"]))
        ok = np.mean([c(n) for n in fam["ENC-DEC"]]) < np.mean([c(n) for n in fam["LSS-NL"]])
        out.append(("ENC-DEC MPCs keep comfort better than LSS-NL MPCs (mean C)", ok,
                    "" if ok else reason(_measured(rows, fam["ENC-DEC"], "C"), KNOWN_REASONS["short_loops"] * short)))
    if "oracle" in rows and "RB 19.5" in rows:
        ok = p("oracle") < p("RB 19.5") and c("oracle") <= 0.11
        out.append(("the oracle MPC (not in the paper) beats RB 19.5 on P at C at most about 0.1 K", ok, ""))
    if errors:
        lss = [e["one hour"][0] for n, e in errors.items() if _family(n) == "LSS-NL"]
        enc = [e["one hour"][0] for n, e in errors.items() if _family(n) == "ENC-DEC"]
        if lss and enc:
            ok = max(enc) < min(lss)
            out.append(("ENC-DEC's one-hour temperature MAE is below every LSS-NL's (paper: 0.19-0.24 against "
                        "0.62-0.77 K)", ok, ""))
    return out


def write_report(out, profile, results: Mapping, *, code: str, machine: str, wall_s: float,
                 descriptions: Mapping[str, str] | None = None) -> Path:
    """``out/REPORT.md`` from a study run's stage results (`jbc.experiments.study.reproduce`).

    ``descriptions``: a line per stage name for the stage table.
    """
    descriptions = descriptions or {}
    out = Path(out)
    lines = [f"# jbc study: profile `{profile.name}`", "",
             f"Made by `jbc reproduce --profile {profile.name}` on {datetime.date.today().isoformat()}, jbc "
             f"{code}, {machine}; {wall_s / 60:.1f} min in this call. Paper: Schubnel et al. (2020), \"State "
             "space models for building control: how deep should you go?\".", "", "## Profile", ""]
    lines += ["| setting | value |", "|---|---|"]
    lines += [f"| {k} | {json.dumps(v)} |" for k, v in profile.options().items()]
    lines += ["", "## Stages", "", "| stage | what | wall time (s) | this call |", "|---|---|---|---|"]
    for name, r in results.items():
        lines.append(f"| {name} | {descriptions.get(name, '')} | {r.wall_s:.1f} | "
                     f"{'cached' if r.cached else 'ran'} |")
    table = results.get("table")
    rows = table.summary["rows"] if table else {}
    forecast = results.get("forecast")
    errors = forecast.summary["errors"] if forecast else None
    if table:
        lines += ["", "## Table 2: closed loop", "", (table.folder / "table2.md").read_text().strip(), ""]
        lines += [f"![{Path(f).stem}]({f})" for f in table.summary["figures"]]
    lines += ["", "## Findings of the paper, on ours", ""]
    short = profile.days < 14
    for finding, ok, reason in comparisons(rows, errors, short=short):
        verdict = "not measured" if ok is None else ("agree" if ok else "disagree")
        lines.append(f"- **{verdict}**: {finding}" + (f". Why: {reason}" if reason and not ok else ""))
    unc = results.get("uncertainty")
    if unc:
        lines += ["", "## Forecast uncertainty (not in the paper: it assumes perfect forecasts)", "",
                  "| MPC | level | P (kW) | C (K) |", "|---|---|---|---|"]
        for family, by_level in unc.summary["rows"].items():
            lines += [f"| {family}1 | {lv} | {k['grid_exchange_kw']:.2f} | {k['comfort_violation_k']:.3f} |"
                      for lv, k in by_level.items()]
        lines += ["", f"![P and C against the forecast-error level]({unc.summary['figure']})"]
    if forecast:
        lines += ["", "## Identification: forecast errors on the test set (appendix B)", "",
                  (forecast.folder / "forecast.md").read_text().strip(), "",
                  "![sMRAE per instance](forecast/smrae.png)", "",
                  "![errors one day ahead](forecast/errors_one_day.png)"]
    if "weather" in results:
        lines += ["", "## Weather", "", (results["weather"].folder / "weather.md").read_text().strip(), "",
                  "![weather](weather/weather.png)"]
    path = out / "REPORT.md"
    path.write_text("\n".join(lines) + "\n")
    return path
