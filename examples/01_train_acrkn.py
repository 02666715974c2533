"""Example 1: collect data on a simulated robot, train an ac-RKN (forward + inverse) on it, and
compare its k-step prediction error with copying the last observation.

    python examples/01_train_acrkn.py --robot hydraulic        # about 5 minutes on 2 cores
    python examples/01_train_acrkn.py --smoke                  # seconds: checks it runs
"""

import argparse
from pathlib import Path

import torch

from experiments.pipeline import RobotModelSpec, collect_and_train
from learned_models import build_model
from learned_models.data import load_episodes, make_windows, split_episodes
from learned_models.evaluate import k_step_rmse, plot_predictions

p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
p.add_argument("--robot", default="hydraulic", choices=("panda", "pam", "hydraulic"))
p.add_argument("--out", type=Path, default=Path("runs/example01"))
p.add_argument("--smoke", action="store_true", help="tiny data and model: only checks the example runs")
args = p.parse_args()
torch.set_num_threads(1)

spec = RobotModelSpec(robot=args.robot)
spec = spec.smoke() if args.smoke else spec
trained = collect_and_train(spec, args.out / ("smoke" if args.smoke else args.robot))
print(f"model {trained.checkpoint}")

episodes = load_episodes(trained.data)
test = make_windows(split_episodes(episodes, seed=0).test, spec.window, spec.stride)
ours = k_step_rmse(trained.model, *test, ks=spec.ks)
copy = k_step_rmse(build_model("copy_last", episodes.obs_dim, episodes.act_dim), *test, ks=spec.ks)
print("k-step RMSE on the test episodes (all observation entries):")
for k in spec.ks:
    print(f"  k={k:3d}: ac-RKN {ours.rmse[k]:.4f}   copy-last {copy.rmse[k]:.4f}")
plot = plot_predictions(
    trained.model,
    *test,
    args.out / f"{args.robot}_prediction.png",
    context=10,
    names=episodes.metadata.get("obs_names"),
)
print(f"wrote {plot}")
