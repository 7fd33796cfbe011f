"""Predictors: linear state space (N4SID, Kalman), RBF kernel ridge, and LSS-NL built from them.

This file only re-exports; one concept per module (`linear`, `n4sid`,
`scaling`, `kernel_ridge`, `lss_nl`; the predictor role in `protocol`).
"""

from jbc.models.kernel_ridge import KernelRidge, fit_kernel_ridge, predict_grad, rbf_kernel
from jbc.models.linear import LinearStateSpace, filter_state, kalman_gain, simulate, simulate_states
from jbc.models.lss_nl import LssNl, fit_lss_nl, load_lss_nl, save_lss_nl
from jbc.models.n4sid import N4sidInfo, n4sid
from jbc.models.protocol import MODEL_CHANNELS, Predictor, RecurrentPredictor, SupportedPredictor
from jbc.models.scaling import Standardizer, fit_standardizer

__all__ = [
    "KernelRidge",
    "LinearStateSpace",
    "LssNl",
    "MODEL_CHANNELS",
    "N4sidInfo",
    "Predictor",
    "RecurrentPredictor",
    "Standardizer",
    "SupportedPredictor",
    "filter_state",
    "fit_kernel_ridge",
    "fit_lss_nl",
    "fit_standardizer",
    "kalman_gain",
    "load_lss_nl",
    "n4sid",
    "predict_grad",
    "rbf_kernel",
    "save_lss_nl",
    "simulate",
    "simulate_states",
]
