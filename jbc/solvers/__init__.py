"""Solvers: the MPC problem, the SQP that solves it, the QP representation and its backends.

This file only re-exports (`mpc_problem`, `sqp`, `linearize`, `banded_qp`,
`qp`, `clarabel_backend`, `jaxopt_backend`, `ocp_qp`, `riccati_backend`).
"""

from jbc.solvers.banded_qp import BandedLayout
from jbc.solvers.clarabel_backend import ClarabelBackend
from jbc.solvers.jaxopt_backend import JaxoptBackend
from jbc.solvers.linearize import Linearization, Rollout, chain, horizon_jacobian, linearize, rollout
from jbc.solvers.mpc_problem import MpcConfig, MpcEvaluation, MpcProblem, evaluate
from jbc.solvers.ocp_qp import IpmSettings, OcpQP, OcpSolution, solve_ocp_qp
from jbc.solvers.qp import QP, Cone, QPBackend, QPSolution, StageStructure
from jbc.solvers.riccati_backend import RiccatiBackend
from jbc.solvers.sqp import SqpSettings, SqpSolution, default_backend, default_controls, solve

__all__ = [
    "BandedLayout",
    "ClarabelBackend",
    "Cone",
    "IpmSettings",
    "JaxoptBackend",
    "Linearization",
    "MpcConfig",
    "MpcEvaluation",
    "MpcProblem",
    "OcpQP",
    "OcpSolution",
    "QP",
    "QPBackend",
    "QPSolution",
    "RiccatiBackend",
    "Rollout",
    "SqpSettings",
    "SqpSolution",
    "StageStructure",
    "chain",
    "default_backend",
    "default_controls",
    "evaluate",
    "horizon_jacobian",
    "linearize",
    "rollout",
    "solve",
    "solve_ocp_qp",
]
