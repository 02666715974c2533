"""Timing of one MPC step on a panda-sized problem: condensed vs sparse QP, and iLQR.

Run ``python -m controllers.bench`` (prints a table). The problem mimics the learned panda
model: nx = 37 (latent 30 + observation memory 7), nu = 7, ny = 14, horizon 20, a random
tanh-MLP residual dynamics in float64, soft bounds on the 7 "joint" outputs, rate bounds.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch

from controllers.dynamics import TorchDynamics
from controllers.ilqr import ILQR, ILQRConfig
from controllers.problem import Bounds, TrackingCost
from controllers.qp import OSQPMPC, QPConfig


@dataclass(frozen=True)
class BenchProblem:
    """A random panda-sized problem (see module docstring)."""

    dynamics: TorchDynamics
    bounds: Bounds
    weights: TrackingCost
    horizon: int
    x0: np.ndarray


def make_problem(
    nx: int = 37, nu: int = 7, ny: int = 14, horizon: int = 20, hidden: int = 64, seed: int = 0
) -> BenchProblem:
    """Build the benchmark problem (deterministic for a seed)."""
    g = torch.Generator().manual_seed(seed)
    A0 = torch.eye(nx, dtype=torch.float64) * 0.98
    W1 = torch.randn(hidden, nx + nu, generator=g, dtype=torch.float64) / np.sqrt(nx + nu)
    b1 = torch.randn(hidden, generator=g, dtype=torch.float64) * 0.1
    W2 = torch.randn(nx, hidden, generator=g, dtype=torch.float64) * 0.05 / np.sqrt(hidden)
    Bu = torch.randn(nx, nu, generator=g, dtype=torch.float64) * 0.05

    def step(x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        h = torch.tanh(torch.cat([x, u], dim=-1) @ W1.T + b1)
        return x @ A0.T + u @ Bu.T + h @ W2.T

    def output(x: torch.Tensor) -> torch.Tensor:
        return x[..., :ny]

    dyn = TorchDynamics(step, output, nx, nu, ny)
    joint = np.full(ny, np.inf)
    joint[:nu] = 0.5
    bounds = Bounds(-np.ones(nu), np.ones(nu), rate_max=np.full(nu, 0.3), output_low=-joint, output_high=joint)
    weights = TrackingCost(np.r_[np.full(nu, 100.0), np.full(ny - nu, 1.0)], 1e-2, 1e-1)
    return BenchProblem(dyn, bounds, weights, horizon, np.zeros(nx))


def reference(problem: BenchProblem, t: int) -> np.ndarray:
    """(T, ny) a smooth moving reference starting at control step t."""
    T, ny = problem.horizon, problem.dynamics.output_dim
    k = np.arange(t + 1, t + 1 + T)[:, None]
    return 0.6 * np.sin(0.05 * k + np.arange(ny)[None]) * (np.arange(ny) < 7)


def closed_loop(problem: BenchProblem, solver, steps: int) -> dict[str, np.ndarray]:
    """Run ``steps`` receding-horizon steps on the model itself; per-step timings (s)."""
    x, u_prev = problem.x0.copy(), np.zeros(problem.dynamics.action_dim)
    rows: dict[str, list[float]] = {"total_s": []}
    for t in range(steps):
        cost = problem.weights.build(reference(problem, t), u_prev=u_prev)
        t0 = time.perf_counter()
        sol = solver.step(x, cost)
        rows["total_s"].append(time.perf_counter() - t0)
        for key, val in sol.info.items():
            if isinstance(val, (int, float)) and not isinstance(val, bool):
                rows.setdefault(key, []).append(float(val))
        u_prev = sol.first_action
        x = sol.states[1]
    return {k: np.asarray(v) for k, v in rows.items()}


def run(steps: int = 100, warmup: int = 5) -> dict[str, dict[str, float]]:
    """Median and p99 step time (ms) and OSQP iterations for each solver."""
    torch.set_num_threads(1)
    out = {}
    solvers = {
        "qp_condensed": lambda p: OSQPMPC(p.dynamics, p.horizon, p.bounds, QPConfig("condensed")),
        "qp_sparse": lambda p: OSQPMPC(p.dynamics, p.horizon, p.bounds, QPConfig("sparse")),
        "ilqr_1it": lambda p: ILQR(p.dynamics, p.horizon, p.bounds, ILQRConfig(max_iterations=1)),
    }
    for name, make in solvers.items():
        p = make_problem()
        solver = make(p)
        res = closed_loop(p, solver, steps + warmup)
        row = {}
        for key, val in res.items():
            val = val[warmup:]
            scale = 1e3 if key.endswith("_s") else 1.0
            row[f"{key}_p50"] = float(np.median(val)) * scale
            row[f"{key}_p99"] = float(np.percentile(val, 99)) * scale
        out[name] = row
    return out


if __name__ == "__main__":
    for name, row in run().items():
        print(name)
        for key, val in row.items():
            print(f"  {key:28s} {val:10.3f}")
