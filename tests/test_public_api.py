"""The public surface of ``jbc`` and of each subpackage is pinned: changing it is a decision, not an accident."""

import importlib
import subprocess
import sys

import pytest

PUBLIC = {
    "jbc": [
        "AdmissibleSet", "BARCELONA", "CHANNELS", "CONTROLS", "ClosedLoopResult", "ControlKPIs", "Controller",
        "DISTURBANCES", "ENERGYPLUS_PV", "Episode", "ForecastErrors", "HeatingCurve", "JaxPlant", "Location", "LssNl",
        "MODEL_INPUTS", "MpcConfig", "MpcController", "MpcProblem", "OUTPUTS", "PAPER_PV", "PVSystem", "Plant",
        "PlantParams", "Predictor", "RULE_BASED", "RuleBased", "SAFE_ACTION", "SqpSettings", "Status", "StepInfo",
        "Struct", "Trajectory", "Weather", "check_controls", "control_kpis", "default_params", "energyplus_params",
        "evaluate_models", "fit_lss_nl", "forecast_errors", "load_lss_nl", "poa_irradiance", "pv_power", "read_epw",
        "rollout", "rule_based", "run_closed_loop", "save_lss_nl", "solar_position", "static_field",
        "synthetic_weather", "write_epw",
    ],
    "jbc.sims": [
        "CONTROL_STEP_S", "Episode", "FORECAST_CHANNELS", "JaxPlant", "Plant", "PlantParams", "PlantState",
        "default_params", "energyplus_params",
    ],
    "jbc.data": [
        "ENERGYM_COMMIT", "ENERGYM_FILES", "ENERGYM_REPOSITORY", "ENERGYM_URL", "ENV", "Source", "cache_dir", "data_dir",
        "fetch", "path", "upgraded_name",
    ],
    "jbc.sims.weather": ["BARCELONA", "Location", "Weather", "read_epw", "resample", "synthetic_weather", "write_epw"],
    "jbc.sims.energyplus": [
        "ENERGYPLUS_VERSION", "EnergyPlusError", "EnergyPlusPlant", "EnergyPlusWarning", "Idf", "IdfObject", "Mapping",
        "energyplus_available", "load_mapping", "prepare_model", "upgrade_file", "upgrade_idf",
    ],
    "jbc.models": [
        "CONFIGS", "EncDec", "EncDecConfig", "KernelRidge", "LinearStateSpace", "LssNl", "MODEL_CHANNELS", "N4sidInfo",
        "Predictor", "RecurrentPredictor", "Standardizer", "SupportedPredictor", "TrainSettings", "filter_state",
        "fit_kernel_ridge", "fit_lss_nl", "fit_standardizer", "kalman_gain", "load_enc_dec", "load_lss_nl", "load_model",
        "n4sid", "predict_grad", "rbf_kernel", "save_enc_dec", "save_lss_nl", "simulate", "simulate_states",
        "train_enc_dec",
    ],
    "jbc.control": [
        "ClosedLoopResult", "Controller", "Forecast", "HeatingCurve", "JitMpcController", "MpcController", "MpcState",
        "Observation", "RULE_BASED", "RuleBased", "Status", "StepInfo", "block_step", "initial_carry",
        "open_loop_controls", "rollout", "rule_based", "run_closed_loop", "run_closed_loops",
    ],
    "jbc.experiments": [
        "CONTROL_SETS", "CalibrationResult", "ControllerRuns", "Dataset", "Identified", "LossScales", "MULTIPLIERS",
        "PAPER_ENCDEC", "PAPER_LSSNL", "PAPER_TABLE2", "PROFILES", "Profile", "TrainedFiles", "apply_multipliers", "calibrate", "compare_plants",
        "comparison_controls", "comparison_period", "evaluate_files", "generate", "identify_lss_nl", "load_dataset",
        "log_multipliers", "lssnl_training_set", "mpc_controller", "neural_training_set", "oracle_controller",
        "problem_after_rule_based", "reproduce", "ridge_training_set", "run_controllers", "save_dataset", "score_runs", "test_set", "train_enc_dec_files",
    ],
    "jbc.solvers": [
        "BandedLayout", "ClarabelBackend", "Cone", "IpmSettings", "JaxoptBackend", "Linearization", "MpcConfig",
        "MpcEvaluation", "MpcProblem", "OcpQP", "OcpSolution", "QP", "QPBackend", "QPSolution", "RiccatiBackend",
        "Rollout", "SqpSettings", "SqpSolution", "StageStructure", "chain", "default_backend", "default_controls",
        "evaluate", "horizon_jacobian", "linearize", "rollout", "solve", "solve_ocp_qp",
    ],
    "jbc.eval": [
        "COMFORT_BAND_C", "ControlKPIs", "ForecastErrors", "WINDOWS", "control_kpis", "control_kpis_from_arrays",
        "evaluate_models", "forecast_errors", "forecast_windows", "format_comparison_table", "format_energy_book",
        "format_forecast_table", "format_kpi_table", "format_monthly_summary", "format_table", "kpi_table_of_files",
        "monthly_summary",
        "plot_closed_loop", "plot_comparison", "plot_controller_comparison", "plot_error_against_outdoor",
        "plot_error_distributions", "plot_weather", "smrae", "with_kpi_legend",
    ],
}


@pytest.mark.parametrize("module", sorted(PUBLIC))
def test_public_names(module):
    mod = importlib.import_module(module)
    assert sorted(mod.__all__) == sorted(PUBLIC[module])
    missing = [name for name in mod.__all__ if not hasattr(mod, name)]
    assert not missing, missing


def test_protocols_are_met_by_their_implementations():
    import jbc
    from jbc.sims.energyplus import EnergyPlusPlant

    assert isinstance(jbc.JaxPlant(), jbc.Plant)
    assert all(hasattr(EnergyPlusPlant, m) for m in ("reset", "advance", "simulate", "metadata", "jittable"))
    assert isinstance(jbc.RULE_BASED["rb20"], jbc.Controller)
    assert issubclass(jbc.LssNl, jbc.Predictor)
    from jbc.models import RecurrentPredictor, SupportedPredictor
    from tests.helpers import synthetic_lss_nl

    assert isinstance(synthetic_lss_nl(0), RecurrentPredictor) and isinstance(synthetic_lss_nl(0), SupportedPredictor)
    assert isinstance(jbc.MpcController(synthetic_lss_nl(0)), jbc.Controller)


def test_import_leaves_jax_config_alone():
    code = "import jax, jbc; import jax.numpy as jnp; print(jnp.ones(1).dtype)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "float32"
