"""Example 5: your own robot from an MJCF, end to end: a plant with effects its rigid-body model
lacks, data, an ac-RKN with its inverse head, and the MPC on it against PD and computed torque.

    python examples/05_your_robot.py            # about a minute on 2 cores
    python examples/05_your_robot.py --smoke    # seconds: checks it runs
"""

import argparse
from pathlib import Path

import numpy as np
import torch

from acrkn_mpc import MPC, PD, ComputedTorque, Effects, make_reference, register_robot, robot_from_mjcf, run_closed_loop
from experiments.pipeline import RobotModelSpec, collect_and_train
from sim.collect import CollectConfig
from sim.robots.user import PLANAR_ARM_MJCF

# A 2-link arm in the vertical plane (sim/assets/planar2_arm.xml): any MJCF with one motor per
# hinge (or slide) joint works, given as a path or as the XML itself.
ARM = PLANAR_ARM_MJCF

# What the rigid-body model does not know: a 30 ms actuator lag, friction, a 0.5 kg payload.
EFFECTS = Effects(actuator_lag_s=0.03, coulomb=0.3, viscous=0.2, payload_kg=0.5)

p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
p.add_argument("--out", type=Path, default=Path("runs/example05"))
p.add_argument("--smoke", action="store_true", help="tiny data and model: only checks the example runs")
args = p.parse_args()
torch.set_num_threads(1)

register_robot(  # now make_robot("planar2") and the collectors know it
    "planar2", lambda **kw: robot_from_mjcf(ARM, name="planar2", effects=EFFECTS, ee_site="tip", **kw), replace=True
)
spec = RobotModelSpec(
    robot="planar2",
    episodes=80,
    collect=CollectConfig(noise_frac=0.15, noise_cutoff_hz=10.0, open_loop_share=0.0, start="random"),
)
spec = spec.smoke() if args.smoke else spec
trained = collect_and_train(spec, args.out / ("smoke" if args.smoke else "planar2"))
print(f"model {trained.checkpoint}")

from sim import make_robot  # noqa: E402  (after the registration, for readers: the robot by name)

robot = make_robot("planar2")
seeds = [1] if args.smoke else [101, 102, 103, 104, 105]
steps = 60 if args.smoke else None
controllers = {
    "PD": lambda: PD.for_robot(robot),
    "computed torque": lambda: ComputedTorque.for_robot(robot),
    "ac-RKN MPC": lambda: MPC(trained.model, horizon=15),
}
print(f"joint RMSE / max error (rad) on references {seeds}:")
for name, make in controllers.items():
    runs = [
        run_closed_loop(robot, make(), make_reference(robot, n_waypoints=3, seed=s), seed=s, n_steps=steps).metrics
        for s in seeds
    ]
    rmse, worst = np.mean([m["rmse"] for m in runs]), max(m["max_error"] for m in runs)
    print(f"  {name:16s} {rmse:.4f} / {worst:.4f}")
