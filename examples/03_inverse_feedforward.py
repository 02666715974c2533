"""Example 3: the ac-RKN's inverse model as a feed-forward term (PD + inverse head) against PD.

python examples/03_inverse_feedforward.py --robot hydraulic        # the shipped pretrained model
python examples/03_inverse_feedforward.py --robot hydraulic --model my_model.pt  # e.g. from example 1
python examples/03_inverse_feedforward.py --robot pam --belief robot  # override the model's setting
python examples/03_inverse_feedforward.py --smoke

The head's belief follows the robot or the reference (``InverseFeedForward(belief=...)``); a
shipped model carries the better one for its robot, another checkpoint defaults to "robot".
"""

import argparse
from pathlib import Path

import torch

from acrkn_mpc import PD, InverseFeedForward, make_reference, make_robot, run_closed_loop
from experiments import model_for_example

p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
p.add_argument("--robot", default="hydraulic", choices=("panda", "pam", "hydraulic"))
p.add_argument("--model", type=Path, default=None)
p.add_argument("--seed", type=int, default=1)
p.add_argument("--out", type=Path, default=Path("runs/example03"))
p.add_argument("--belief", choices=("robot", "reference"), default=None, help="default: the model's setting")
p.add_argument("--smoke", action="store_true")
args = p.parse_args()
torch.set_num_threads(1)

model = model_for_example(args.robot, args.model, args.out, args.smoke)
robot = make_robot(args.robot)
ref = make_reference(robot, n_waypoints=2 if args.smoke else 4, seed=args.seed)
for name, controller in {
    "PD": PD.for_robot(robot),
    "PD + ac-RKN inverse": InverseFeedForward.for_robot(
        robot, model, **({"belief": args.belief} if args.belief else {})
    ),
}.items():
    r = run_closed_loop(robot, controller, ref, n_steps=60 if args.smoke else None)
    print(f"{name:22s} RMSE {r.metrics['rmse']:.4f} rad, max {r.metrics['max_error']:.4f} rad")
args.out.mkdir(parents=True, exist_ok=True)
print(f"wrote {r.plot(args.out / f'{args.robot}_inverse_ff.png')}")
