"""Evaluation: forecast metrics, control KPIs, tables and figures."""
