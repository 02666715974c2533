"""Example 4: MPC when the sensor drops observations (10 %, 30 %, 50 %): the ac-RKN predicts
through the gaps; PD holds the last observation.

    python examples/04_sensor_dropout.py --robot hydraulic        # the shipped pretrained model
    python examples/04_sensor_dropout.py --robot hydraulic --model my_model.pt  # e.g. from example 1
    python examples/04_sensor_dropout.py --smoke                  # a tiny throwaway model: checks it runs
"""

import argparse
from pathlib import Path

import torch

from acrkn_mpc import MPC, PD, make_reference, make_robot, run_closed_loop
from experiments import model_for_example

p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
p.add_argument("--robot", default="hydraulic", choices=("panda", "pam", "hydraulic"))
p.add_argument("--model", type=Path, default=None)
p.add_argument("--seed", type=int, default=1)
p.add_argument("--horizon", type=int, default=15)
p.add_argument("--out", type=Path, default=Path("runs/example04"))
p.add_argument("--smoke", action="store_true")
args = p.parse_args()
torch.set_num_threads(1)

model = model_for_example(args.robot, args.model, args.out, args.smoke)
robot = make_robot(args.robot)
ref = make_reference(robot, n_waypoints=2 if args.smoke else 3, seed=args.seed)
horizon = 4 if args.smoke else args.horizon
print(f"{'drop rate':>9s} {'PD RMSE':>8s} {'MPC RMSE':>9s}  MPC status of the last step")
for rate in (0.0, 0.1, 0.3, 0.5):
    pd = run_closed_loop(robot, PD.for_robot(robot), ref, seed=7, drop_rate=rate, n_steps=40 if args.smoke else None)
    mpc = MPC(model, horizon=horizon)
    r = run_closed_loop(robot, mpc, ref, seed=7, drop_rate=rate, n_steps=40 if args.smoke else None)
    assert r.metrics["finite"], r.metrics
    print(f"{rate:9.0%} {pd.metrics['rmse']:8.4f} {r.metrics['rmse']:9.4f}  {mpc.diagnostics.get('status')}")
print("(max_iterations is the usual status: the MPC runs one iteration a step by design, MPCConfig.max_iterations)")
