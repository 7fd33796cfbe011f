"""Limits that the library and the command line both check, standard library only.

The command line checks its options against these before it imports JAX,
so a bad value is refused at once: the comfort band (``jbc mpc
--backoff``), the least data N4SID identifies a model from (``jbc
identify --points``) and the power model's data sets (``jbc identify
--ridge-data``). `jbc.constraints` re-exports the comfort band.
"""

from __future__ import annotations

#: The comfort band of the zone temperatures (degC, paper section 3): KPIs and the MPC's soft constraints.
COMFORT_BAND_C = (19.0, 24.0)
#: The LSS-NL power model's training data (`jbc.experiments.identification.identify_lss_nl`).
RIDGE_DATA = ("multisine", "held")
#: The LSS-NL ridge's prior means (`jbc.models.kernel_ridge.fit_kernel_ridge`).
RIDGE_MEANS = ("zero", "constant", "linear")
#: The LSS-NL power model of ``jbc identify`` where a caller gives none: the ridge on held-setpoint data,
#: around a linear prior mean, reading the zone temperatures less their mean over 48 blocks (12 h).
#: Chosen on the 1-14 February study (BENCHMARKS.md, "MPC settings": one 48-block mean gave the MPC the
#: grid exchange of two means over 4 and 96 blocks with 16 states per block instead of 24, its step in
#: 0.34 s against 0.46-0.52 s); the paper's is
#: ``{"ridge_data": "multisine", "ridge_mean": "zero", "memory": ()}`` (`PAPER_POWER_MODEL`).
POWER_MODEL = {"ridge_data": "held", "ridge_mean": "linear", "memory": (48.0,)}
PAPER_POWER_MODEL = {"ridge_data": "multisine", "ridge_mean": "zero", "memory": ()}


def n4sid_min_points(order: int, block_rows: int, n_inputs: int) -> int:
    """The fewest samples N4SID (`jbc.models.n4sid`) identifies ``order`` states from: ``(n_inputs + 2) i + order - 1``.

    With ``i = block_rows``, the block Hankel matrices have ``j = T - 2 i + 1`` columns, of which the
    future inputs span ``n_inputs * i``; the oblique projection, whose ``order`` leading singular
    vectors give the states, has rank ``j - n_inputs * i`` at most, so ``j - n_inputs * i >= order``.
    With fewer, the state sequence is divided by singular values at rounding level. Measured on the
    paper's multisine data (12 inputs): at 2 and 3 block rows the first finite model comes at exactly
    this count (orders 1, 4, 8 at 2 rows: 28, 31, 35 samples; order 12 at 3 rows: 53), NaN below; at
    5 to 30 block rows finite numbers already come from ``14 i`` samples whatever the order, but at 20
    block rows and order 8 the projection's singular values relative to the first are
    ``[1, 1e-16, ...]`` at 280 samples, 4 above rounding at 283, all 8 only from 287 (this count): the
    states below it are rounding noise. It exceeds N4SID's own bound ``T > 2 i + order + n_inputs``.
    """
    return (int(n_inputs) + 2) * int(block_rows) + int(order) - 1


def n4sid_max_order(block_rows: int, n_outputs: int) -> int:
    """The largest state dimension N4SID takes at ``block_rows`` block rows: ``n_outputs (block_rows - 1)``."""
    return int(n_outputs) * (int(block_rows) - 1)

#: The closed-loop settings of each model family where a caller gives none: comfort back-off (K), SQP
#: curvature and QP budget, and the online ``p_th`` bias (blocks; 0: off). Chosen on the 1-14 February
#: study (BENCHMARKS.md, "MPC settings"): BFGS gave the learned models' closed loops of exact
#: curvature at 0.6x the step time; the oracle plans with exact curvature, 6 QPs a step.
MPC_SETTINGS = {
    "LSS-NL": {"backoff_k": 0.0, "curvature": "bfgs", "max_iter": 12, "power_bias_blocks": 96},
    "ENC-DEC": {"backoff_k": 0.3, "curvature": "bfgs", "max_iter": 12, "power_bias_blocks": 96},
    "oracle": {"backoff_k": 0.2, "curvature": "exact", "max_iter": 6, "power_bias_blocks": 0},
}
