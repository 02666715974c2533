"""Solvers and controllers that know nothing about neural networks.

Dynamics (protocol, torch with batched Jacobians, numpy adapter), the tracking cost, bounds,
box-DDP iLQR, RTI/SQP MPC on OSQP, a CasADi + IPOPT reference, PD / feed-forward / computed
torque, the Controller protocol, receding-horizon helpers, and a supervisor that hands
control to a fallback controller while the primary has lost the reference. See docs/controllers.md.
"""

from typing import TYPE_CHECKING

from controllers.baselines import PD, ComputedTorque, FeedForwardPD
from controllers.dynamics import (
    Dynamics,
    DynamicsBase,
    DynamicsStructure,
    NumpyDynamics,
    TorchDynamics,
    finite_difference_linearize,
    rollout,
)
from controllers.errors import ControllerError, ProblemError, SolverError
from controllers.ilqr import ILQR, ILQRConfig
from controllers.nlp import CasadiNLP, NLPConfig
from controllers.objective import evaluate_cost, output_violation, project_actions
from controllers.problem import (
    Bounds,
    LinearizedDynamics,
    MPCSolution,
    QuadraticCost,
    SolveStatus,
    TrackingCost,
)
from controllers.protocol import (
    Controller,
    ObservationRange,
    ReferenceWindow,
    check_plausible_reference,
    checked_reference,
    observation_range,
    plausible_observation,
)
from controllers.qp import OSQPMPC, QPConfig
from controllers.receding import (
    EffortReference,
    RecedingHorizon,
    RecedingHorizonMPC,
    Solver,
    StateEstimator,
    WarmStart,
    horizon_reference,
    reference_outputs,
    shift_plan,
)
from controllers.supervisor import Supervisor, SupervisorConfig

QPMPC = OSQPMPC

__all__ = [
    "PD",
    "ComputedTorque",
    "FeedForwardPD",
    "Dynamics",
    "DynamicsBase",
    "DynamicsStructure",
    "NumpyDynamics",
    "TorchDynamics",
    "finite_difference_linearize",
    "rollout",
    "ControllerError",
    "ProblemError",
    "SolverError",
    "ILQR",
    "ILQRConfig",
    "CasadiNLP",
    "NLPConfig",
    "evaluate_cost",
    "output_violation",
    "project_actions",
    "Bounds",
    "LinearizedDynamics",
    "MPCSolution",
    "QuadraticCost",
    "SolveStatus",
    "TrackingCost",
    "Controller",
    "ReferenceWindow",
    "check_plausible_reference",
    "checked_reference",
    "ObservationRange",
    "observation_range",
    "plausible_observation",
    "OSQPMPC",
    "QPMPC",
    "QPConfig",
    "EffortReference",
    "RecedingHorizon",
    "RecedingHorizonMPC",
    "Solver",
    "StateEstimator",
    "WarmStart",
    "horizon_reference",
    "reference_outputs",
    "shift_plan",
    "Supervisor",
    "SupervisorConfig",
]

if TYPE_CHECKING:  # static check: the controllers here implement the Controller protocol

    def _implements_controller(
        pd: PD, ff: FeedForwardPD, ct: ComputedTorque, mpc: RecedingHorizonMPC, sup: Supervisor
    ) -> list[Controller]:
        return [pd, ff, ct, mpc, sup]
