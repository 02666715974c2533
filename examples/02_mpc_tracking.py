"""Example 2: MPC on a learned ac-RKN tracking a Ruckig reference, against PD and computed torque.

    python examples/02_mpc_tracking.py --robot panda --model runs/example01/panda/panda_acrkn_inverse_seed0.pt
    python examples/02_mpc_tracking.py --smoke
Without --model it uses the shipped pretrained model of the robot (`load_pretrained`); --smoke
trains a tiny throwaway model instead (it only checks that the example runs).
"""

import argparse
from pathlib import Path

import torch

from acrkn_mpc import MPC, PD, ComputedTorque, make_reference, make_robot, run_closed_loop
from acrkn_mpc.demo import DEFAULT_HORIZON
from experiments import model_for_example

p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
p.add_argument("--robot", default="panda", choices=("panda", "pam", "hydraulic"))
p.add_argument("--model", type=Path, default=None, help="a trained ac-RKN checkpoint for this robot")
p.add_argument("--solver", default="ilqr", choices=("ilqr", "qp"))
p.add_argument("--horizon", type=int, default=None, help="default: the demo's (acrkn_mpc.demo.DEFAULT_HORIZON)")
p.add_argument("--seed", type=int, default=1, help="reference seed")
p.add_argument("--out", type=Path, default=Path("runs/example02"))
p.add_argument("--smoke", action="store_true")
args = p.parse_args()
torch.set_num_threads(1)

model = model_for_example(args.robot, args.model, args.out, args.smoke)
robot = make_robot(args.robot)
ref = make_reference(robot, n_waypoints=2 if args.smoke else 4, seed=args.seed)
n_steps = 60 if args.smoke else None
horizon = 5 if args.smoke else (args.horizon or DEFAULT_HORIZON[args.robot])
controllers = {
    "PD": PD.for_robot(robot),
    "PD + rigid-body feed-forward": ComputedTorque.for_robot(robot),
    f"ac-RKN MPC ({args.solver}, H={horizon})": MPC(model, horizon=horizon, solver=args.solver),
}
print(f"{'controller':34s} {'RMSE rad':>9s} {'max rad':>8s} {'p50 ms':>7s} {'p99 ms':>7s}")
for name, controller in controllers.items():
    r = run_closed_loop(robot, controller, ref, n_steps=n_steps)
    m = r.metrics
    print(f"{name:34s} {m['rmse']:9.4f} {m['max_error']:8.4f} {m['solve_ms_p50']:7.2f} {m['solve_ms_p99']:7.2f}")
args.out.mkdir(parents=True, exist_ok=True)
print(f"wrote {r.plot(args.out / f'{args.robot}_mpc.png')}")
