"""Evaluation: forecast metrics, control KPIs, tables and figures (no pipelines: `jbc.experiments`).

This file only re-exports (`kpi`, `forecast`, `plant_comparison`, `figures`, `tables`, `weather_report`).
"""

from jbc.eval.figures import plot_closed_loop, plot_controller_comparison
from jbc.eval.forecast import (WINDOWS, ForecastErrors, evaluate_models, forecast_errors, forecast_windows,
                               format_forecast_table, plot_error_distributions, smrae)
from jbc.eval.kpi import (COMFORT_BAND_C, ControlKPIs, control_kpis, control_kpis_from_arrays, format_kpi_table,
                          kpi_table_of_files)
from jbc.eval.plant_comparison import (format_comparison_table, format_energy_book, plot_comparison,
                                      plot_error_against_outdoor)
from jbc.eval.tables import format_table, with_kpi_legend
from jbc.eval.weather_report import format_monthly_summary, monthly_summary, plot_weather

__all__ = [
    "COMFORT_BAND_C",
    "ControlKPIs",
    "ForecastErrors",
    "WINDOWS",
    "control_kpis",
    "control_kpis_from_arrays",
    "evaluate_models",
    "forecast_errors",
    "forecast_windows",
    "format_comparison_table",
    "format_energy_book",
    "format_forecast_table",
    "format_kpi_table",
    "format_monthly_summary",
    "format_table",
    "kpi_table_of_files",
    "monthly_summary",
    "plot_closed_loop",
    "plot_controller_comparison",
    "plot_comparison",
    "plot_error_against_outdoor",
    "plot_error_distributions",
    "plot_weather",
    "smrae",
    "with_kpi_legend",
]
