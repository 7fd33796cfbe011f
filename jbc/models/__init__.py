"""Predictors: linear state space (N4SID, Kalman), RBF kernel ridge, LSS-NL built from them, and ENC-DEC.

This file only re-exports; one concept per module (`linear`, `n4sid`,
`scaling`, `kernel_ridge`, `lss_nl`, `enc_dec` and its training
`enc_dec_training`; any model file by `files.load_model`; the predictor
role in `protocol`). The ENC-DEC names are imported on first use (PEP 562),
so that the linear models do not pay for importing Flax.
"""

import importlib

from jbc.models.files import load_model
from jbc.models.kernel_ridge import KernelRidge, fit_kernel_ridge, predict_grad, rbf_kernel
from jbc.models.linear import LinearStateSpace, filter_state, kalman_gain, simulate, simulate_states
from jbc.models.lss_nl import LssNl, fit_lss_nl, load_lss_nl, save_lss_nl
from jbc.models.n4sid import N4sidInfo, n4sid
from jbc.models.protocol import MODEL_CHANNELS, Predictor, RecurrentPredictor, SupportedPredictor
from jbc.models.scaling import Standardizer, fit_standardizer

_LAZY = {"EncDec": "jbc.models.enc_dec", "EncDecConfig": "jbc.models.enc_dec", "CONFIGS": "jbc.models.enc_dec",
         "load_enc_dec": "jbc.models.enc_dec", "save_enc_dec": "jbc.models.enc_dec",
         "TrainSettings": "jbc.models.enc_dec_training", "train_enc_dec": "jbc.models.enc_dec_training"}

__all__ = [
    "CONFIGS",
    "EncDec",
    "EncDecConfig",
    "KernelRidge",
    "LinearStateSpace",
    "LssNl",
    "MODEL_CHANNELS",
    "N4sidInfo",
    "Predictor",
    "RecurrentPredictor",
    "Standardizer",
    "SupportedPredictor",
    "TrainSettings",
    "filter_state",
    "fit_kernel_ridge",
    "fit_lss_nl",
    "fit_standardizer",
    "kalman_gain",
    "load_enc_dec",
    "load_lss_nl",
    "load_model",
    "n4sid",
    "predict_grad",
    "rbf_kernel",
    "save_enc_dec",
    "save_lss_nl",
    "simulate",
    "simulate_states",
    "train_enc_dec",
]


def __getattr__(name: str):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'jbc.models' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value
