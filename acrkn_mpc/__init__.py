"""acrkn-mpc: model predictive control on learned action-conditional Recurrent Kalman Networks.

This package is the one place that joins the layers ``learned_models``, ``controllers`` and
``sim`` (see ``docs/design.md``). Public API::

    from acrkn_mpc import MPC, InverseFeedForward, PD, ComputedTorque, Supervisor, load_pretrained
    from acrkn_mpc import make_robot, make_reference, run_closed_loop
"""

from acrkn_mpc.dynamics import ACRKNDynamics
from acrkn_mpc.feedforward import InverseFeedForward
from acrkn_mpc.mpc import MPC, MPCConfig
from controllers import PD, ComputedTorque, FeedForwardPD, MPCSolution, Supervisor, SupervisorConfig
from learned_models.acrkn import ACRKN, ACRKNConfig
from learned_models.pretrained import load_pretrained
from sim import make_reference, make_robot, run_closed_loop

__version__ = "0.1.0"

__all__ = [
    "ACRKN",
    "ACRKNConfig",
    "ACRKNDynamics",
    "MPC",
    "MPCConfig",
    "MPCSolution",
    "InverseFeedForward",
    "PD",
    "ComputedTorque",
    "FeedForwardPD",
    "Supervisor",
    "SupervisorConfig",
    "load_pretrained",
    "make_robot",
    "make_reference",
    "run_closed_loop",
]
