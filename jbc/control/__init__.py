"""Control: the controller protocol, rule-based controllers, the closed-loop runner.

This file only re-exports (`protocol`, `rule_based`, `mpc`, `mpc_jit`, `runner`, `batch`).
"""

from jbc.control.batch import run_closed_loops
from jbc.control.mpc import MpcController, MpcState
from jbc.control.mpc_jit import JitMpcController
from jbc.control.protocol import Controller, Forecast, Observation, Status, StepInfo
from jbc.control.rule_based import RULE_BASED, HeatingCurve, RuleBased, open_loop_controls, rule_based
from jbc.control.runner import ClosedLoopResult, block_step, initial_carry, rollout, run_closed_loop

__all__ = [
    "ClosedLoopResult",
    "Controller",
    "Forecast",
    "HeatingCurve",
    "JitMpcController",
    "MpcController",
    "MpcState",
    "Observation",
    "RULE_BASED",
    "RuleBased",
    "Status",
    "StepInfo",
    "block_step",
    "initial_carry",
    "open_loop_controls",
    "rollout",
    "rule_based",
    "run_closed_loop",
    "run_closed_loops",
]
