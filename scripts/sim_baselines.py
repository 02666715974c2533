"""How wrong is the analytical model, and how well does PD track? Baselines of the sim layer.

For each robot: collect a small data set with a fixed seed, score the nominal rigid-body model's
k-step open-loop prediction (rolled out from the true observation with the recorded commands)
against the true plant, and run the stated PD (and, for context, PD + the nominal model's
inverse dynamics) on three seeded references. Writes docs/results/sim_baselines.json and
docs/results/sim_baselines.md.

    python -m scripts.sim_baselines            # about a minute on 2 CPU cores
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import gymnasium
import mujoco
import numpy as np
import ruckig

import sim
from sim.metrics import kstep_rmse

ROOT = Path(__file__).resolve().parents[1]
KS = (1, 10, 50, 200)
DATA_SEED, REF_SEEDS = 0, (1, 2, 3)
N_EPISODES, STEPS = 4, 1000
STRIDE = 10


class PD:
    """The stated joint PD (``robot.pd_kp``, ``robot.pd_kd``) through the static map."""

    lookahead = 1

    def __init__(self, robot, feedforward: bool = False):
        self.robot, self.feedforward = robot, feedforward

    def reset(self) -> None:
        pass

    def act(self, obs, ref, valid=True):
        r, n = self.robot, self.robot.n_joints
        tau = r.pd_kp * (ref.q[0] - obs[:n]) + r.pd_kd * (ref.qd[0] - obs[n:])
        if self.feedforward:  # computed torque: + nominal inverse dynamics at the reference
            tau = tau + r.nominal.inverse_torque(ref.q[0], ref.qd[0], ref.qdd[0])
        return r.torque_to_action(tau, obs)


def _machine() -> str:
    cpu = platform.processor() or platform.machine()
    return f"{platform.node()} ({platform.system()} {platform.release()}, {cpu}, {os.cpu_count()} CPUs)"


def _robot_baselines(name: str, tmp: Path) -> dict:
    robot = sim.make_robot(name)
    path = sim.collect_episodes(name, N_EPISODES, STEPS, DATA_SEED, tmp / f"{name}.npz", progress=False)
    arrays, _ = sim.read_episodes(path)
    args = (arrays["obs"], arrays["action"], arrays["episode_offsets"], KS, STRIDE, robot.position_slice)
    nominal = kstep_rmse(robot.nominal.predict, *args)
    copy_last = kstep_rmse(lambda o, u: np.tile(o, (len(u), 1)), *args)
    pd, ct, rtf = [], [], []
    for seed in REF_SEEDS:
        ref = sim.make_reference(robot, n_waypoints=3, seed=seed)
        t0 = time.perf_counter()
        res = sim.run_closed_loop(robot, PD(robot), ref, seed=seed)
        rtf.append(ref.t[-1] / (time.perf_counter() - t0))
        pd.append(res.metrics["rmse"])
        ct.append(sim.run_closed_loop(robot, PD(robot, True), ref, seed=seed).metrics["rmse"])
    return {
        "nominal_rmse": {str(k): v for k, v in nominal.items()},
        "copy_last_rmse": {str(k): v for k, v in copy_last.items()},
        "pd_tracking_rmse": pd,
        "computed_torque_tracking_rmse": ct,
        "pd_realtime_factor": float(np.median(rtf)),
        "dt": robot.dt,
    }


def _markdown(out: dict) -> str:
    ks = [str(k) for k in KS]
    lines = [
        "## Simulated robots: the rigid-body model's prediction error and PD tracking",
        "",
        f"Measured on {out['machine']} with mujoco {out['versions']['mujoco']}, ruckig "
        f"{out['versions']['ruckig']}, numpy {out['versions']['numpy']}; data seed "
        f"{DATA_SEED}, reference seeds {list(REF_SEEDS)}; command `{out['command']}`. "
        f"k-step RMSE of joint positions (rad) of the nominal rigid-body model rolled out open "
        f"loop from the true observation with the recorded commands ({N_EPISODES} episodes x "
        f"{STEPS} control steps, a start every {STRIDE} steps; k in control steps), beside "
        f"copying the last observation; PD and computed-torque (PD + nominal inverse dynamics) "
        f"tracking RMSE (rad) on three Ruckig references (3 waypoints, speed 0.3).",
        "",
        "| robot | dt (s) | "
        + " | ".join(f"nominal k={k}" for k in ks)
        + " | "
        + " | ".join(f"copy k={k}" for k in ks)
        + " | PD RMSE (3 refs) | computed torque RMSE | real-time factor |",
        "|" + "---|" * (5 + 2 * len(ks)),
    ]
    for name, r in out["robots"].items():
        lines.append(
            f"| {name} | {r['dt']} | "
            + " | ".join(f"{r['nominal_rmse'][k]:.4g}" for k in ks)
            + " | "
            + " | ".join(f"{r['copy_last_rmse'][k]:.4g}" for k in ks)
            + " | "
            + ", ".join(f"{v:.4f}" for v in r["pd_tracking_rmse"])
            + " | "
            + ", ".join(f"{v:.4f}" for v in r["computed_torque_tracking_rmse"])
            + " | "
            + f"{r['pd_realtime_factor']:.0f}x |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(ROOT / "docs" / "results"))
    args = parser.parse_args(argv)
    versions = {
        "python": platform.python_version(),
        "numpy": np.__version__,
        "mujoco": mujoco.__version__,
        "ruckig": getattr(ruckig, "__version__", "?"),
        "gymnasium": gymnasium.__version__,
    }
    command = "python -m scripts.sim_baselines"
    print(f"machine: {_machine()}\nversions: {versions}\nseeds: data {DATA_SEED}, references {list(REF_SEEDS)}")
    t0 = time.perf_counter()
    robots = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name in ("panda", "pam", "hydraulic"):
            robots[name] = _robot_baselines(name, Path(tmp))
            print(name, json.dumps(robots[name]))
    out = {
        "robots": robots,
        "machine": _machine(),
        "versions": versions,
        "seeds": [DATA_SEED, *REF_SEEDS],
        "command": command,
        "ks": list(KS),
        "wall_s": round(time.perf_counter() - t0, 1),
    }
    dest = Path(args.out)
    dest.mkdir(parents=True, exist_ok=True)
    (dest / "sim_baselines.json").write_text(json.dumps(out, indent=1) + "\n")
    (dest / "sim_baselines.md").write_text(_markdown(out))
    print(f"wrote {dest / 'sim_baselines.json'} and {dest / 'sim_baselines.md'} in {out['wall_s']} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
