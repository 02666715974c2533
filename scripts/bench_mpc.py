"""Benchmark (not a test): MPC step time on a panda-sized ac-RKN, against mpc.pytorch and IPOPT.

One MPC step = one ``solver.solve`` of the receding-horizon problem: the linearisation(s) along
the horizon, the solver's own work (backward pass / condensing + OSQP) and its rollouts,
warm-started from the previous plan shifted by one step. The problem: an untrained ac-RKN with
a fitted normaliser (obs 14 = [q, qd] of 7 joints, 7 torques in [-87, 87] x 4 / [-12, 12] x 3
Nm, lod 30, K 15), the cost of ``acrkn_mpc.MPC`` (:func:`acrkn_mpc.oracle.tracking_cost`
with the default ``MPCConfig``), a reference that the model reaches only with torques 1.2x
beyond the bounds (so the bounds are active), run in closed loop on the model itself.

At a few sampled steps of the iLQR run the same problem (x0, cost, bounds, horizon, initial
guess) is also solved by the SQP/RTI solver, by locuslab's mpc.pytorch (if ``import mpc``
works; ``pip install --no-deps mpc``) and by IPOPT on the CasADi export of the model; every
returned plan is scored by one shared cost evaluation (``controllers.evaluate_cost`` on the
nonlinear rollout).

    OPENBLAS_NUM_THREADS=1 python -m scripts.bench_mpc            # writes docs/results/mpc_timing.{json,md}
"""

from __future__ import annotations

import scripts.single_thread  # noqa: F401  (first: one BLAS / OpenMP thread, before numpy loads)

# isort: split
import argparse
import json
import os
import platform
import sys
import time
from functools import partial
from pathlib import Path

import casadi as ca
import numpy as np
import torch

from acrkn_mpc.dynamics import ACRKNDynamics
from acrkn_mpc.mpc import MPCConfig, tracking_cost
from controllers import (
    ILQR,
    OSQPMPC,
    Bounds,
    ILQRConfig,
    QPConfig,
    QuadraticCost,
    evaluate_cost,
    project_actions,
    rollout,
)
from learned_models.acrkn_casadi import acrkn_smoothed_step_function, acrkn_step_function
from learned_models.registry import ModelSizes, build_model
from scripts.machine_info import cpu_text

ROOT = Path(__file__).resolve().parents[1]

HIGH = np.array([87.0] * 4 + [12.0] * 3)  # Nm, panda-like torque limits
SIZES = ModelSizes(lod=30, encoder_hidden=(120,), decoder_hidden=(240,), control_hidden=(30, 30, 30))


def make_model(seed: int):
    """The panda-sized ac-RKN, untrained, normaliser fitted on synthetic panda-like windows."""
    torch.manual_seed(seed)
    model = build_model("acrkn", 14, 7, SIZES)
    g = np.random.default_rng(seed)
    obs = np.cumsum(g.normal(size=(16, 100, 14)) * 0.01, 1).astype(np.float32)
    act = (g.uniform(-0.5, 0.5, size=(16, 100, 7)) * HIGH).astype(np.float32)
    model.normalizer.fit(obs, act)
    return model.eval()


def make_reference(dyn: ACRKNDynamics, length: int) -> np.ndarray:
    """Outputs ``(length, 14)`` of the model under sinusoidal torques 1.2x beyond the bounds."""
    t = np.arange(length) * 0.01
    us = 1.2 * HIGH * np.sin(2 * np.pi * np.outer(t, 0.3 + 0.1 * np.arange(7)) + np.arange(7))
    _, ys = rollout(dyn, np.zeros(dyn.state_dim), us[None])
    return ys[0]


def shared_cost(dyn, x0: np.ndarray, cost: QuadraticCost, bounds: Bounds, us: np.ndarray) -> float:
    """The one cost evaluation of every solver's plan (projected into the bounds first)."""
    us = project_actions(bounds, np.asarray(us, dtype=np.float64), cost.u_prev)
    _, ys = rollout(dyn, x0, us[None])
    return float(evaluate_cost(cost, bounds, ys, us[None])[0])


class IpoptMX:
    """IPOPT on the benchmark problem: the formulation of ``controllers.CasadiNLP`` (multiple
    shooting, exact Hessian, ``bound_relax_factor 0``; actuator bounds only, as here), built on
    MX so that CasADi differentiates one step and maps it over the horizon. ``CasadiNLP``
    expands the horizon into SX, which for this model takes 36-60 s to build at T = 10 and
    ~130 s at T = 20 (measured), so it is not used here.

    ``smoothed=True``: the model with softplus for ReLU (``acrkn_smoothed_step_function``), its
    sharpness a parameter of each ``solve``, for continuation. ``IPOPT_PRINT_TIME=1`` in the
    environment prints CasADi's time per function: on the shipped panda model at T = 15 an IPOPT
    iteration costs about 1.2 s, the constraint Jacobian 0.7 s and the Hessian 0.5 s of it
    (a one-off on the AMD EPYC VM)."""

    def __init__(
        self,
        model,
        horizon: int,
        bounds: Bounds,
        tol: float,
        max_iter: int,
        print_level: int = 0,
        smoothed: bool = False,
    ) -> None:
        f = acrkn_smoothed_step_function(model) if smoothed else acrkn_step_function(model)
        self.f, self.T, self.bounds, self.smoothed = f, horizon, bounds, smoothed
        nx, nu, T = f.size1_in(0), f.size1_in(1), horizon
        self.nx, self.nu, n_z = nx, nu, 2 * model.config.lod
        U, X = ca.MX.sym("U", nu, T), ca.MX.sym("X", nx, T)
        x0, uprev = ca.MX.sym("x0", nx), ca.MX.sym("uprev", nu)
        yref, yw, uref = ca.MX.sym("yref", nx - n_z, T), ca.MX.sym("yw", nx - n_z, T), ca.MX.sym("uref", nu, T)
        uw, duw = ca.MX.sym("uw", nu), ca.MX.sym("duw", nu)
        extra = [ca.MX.sym("sharpness")] if smoothed else []
        args = [ca.horzcat(x0, X[:, : T - 1]), U] + [ca.repmat(a, 1, T) for a in extra]
        defects = X - f.map(T)(*args)
        ey, eu = X[n_z:, :] - yref, U - uref
        dU = U - ca.horzcat(uprev, U[:, : T - 1])
        J = ca.sum1(ca.sum2(yw * ey**2)) + ca.sum1(ca.sum2(ca.repmat(uw, 1, T) * eu**2))
        J += ca.sum1(ca.sum2(ca.repmat(duw, 1, T) * dU**2))
        nlp = {
            "x": ca.vertcat(ca.vec(U), ca.vec(X)),
            "f": J,
            "g": ca.vec(defects),
            "p": ca.vertcat(x0, uprev, ca.vec(yref), ca.vec(yw), ca.vec(uref), uw, duw, *extra),
        }
        opts = {
            "ipopt.tol": tol,
            "ipopt.max_iter": max_iter,
            "ipopt.print_level": print_level,  # 5: IPOPT's iteration log on stdout
            "ipopt.bound_relax_factor": 0.0,
            "ipopt.sb": "yes",
            "print_time": bool(os.environ.get("IPOPT_PRINT_TIME")),
        }
        self.solver = ca.nlpsol("bench_nlp", "ipopt", nlp, opts)

    def solve(
        self, x0: np.ndarray, cost: QuadraticCost, guess: np.ndarray, sharpness: float | None = None
    ) -> tuple[np.ndarray, dict]:
        """IPOPT from ``guess`` (its states: the rollout of ``guess``); ``sharpness`` is required
        for (and only for) a smoothed solver."""
        if (sharpness is None) == self.smoothed:
            raise ValueError("a smoothed IpoptMX needs a sharpness, a plain one takes none")
        T, nu, nx = self.T, self.nu, self.nx
        extra = [] if sharpness is None else [float(sharpness)]
        xs = [x0]
        for u in guess:
            xs.append(np.array(self.f(xs[-1], u, *extra)).ravel())
        w0 = np.concatenate([guess.ravel(), np.stack(xs[1:]).ravel()])
        p = np.concatenate(
            [x0, cost.u_prev]
            + [a.ravel() for a in (cost.y_ref, cost.y_weight, cost.u_ref)]
            + [cost.u_weight, cost.du_weight, extra]
        )
        lbx = np.concatenate([np.tile(self.bounds.action_low, T), np.full(T * nx, -np.inf)])
        ubx = np.concatenate([np.tile(self.bounds.action_high, T), np.full(T * nx, np.inf)])
        res = self.solver(x0=w0, p=p, lbx=lbx, ubx=ubx, lbg=0.0, ubg=0.0)
        stats = self.solver.stats()
        us = np.array(res["x"]).ravel()[: T * nu].reshape(T, nu)
        return us, {
            "status": stats["return_status"],
            "iterations": int(stats["iter_count"]),
            "objective": float(res["f"]),
        }


def solve_by_continuation(ipopt: IpoptMX, x0, cost, guess: np.ndarray, sharpness: list[float], score):
    """IPOPT on the smoothed model, stage by stage in ``sharpness``, each from the last one's plan,
    stopping after the first stage that does not converge (the sharper problems are closer to the
    kinks where IPOPT cycles). Returns the stages' plan with the lowest ``score`` (the cost on the
    real model) and every stage's status, iterations and score."""
    us, stages, plans = guess, [], []
    for s in sharpness:
        us, info = ipopt.solve(x0, cost, us, sharpness=s)
        stages.append(dict(sharpness=s, **info, cost=score(us)))
        plans.append(us)
        if info["status"] != "Solve_Succeeded":
            break
    best = int(np.argmin([st["cost"] for st in stages]))
    stages[best]["chosen"] = True
    return plans[best], stages


def stages_text(stages: list[dict]) -> str:
    """One line of a continuation's stages: sharpness, status, iterations, cost on the real model."""
    return ", ".join(
        f"s={st['sharpness']:g} {st['status']} {st['iterations']} it. {st['cost']:.6g}"
        + (" (chosen)" if st.get("chosen") else "")
        for st in stages
    )


def _sharpness(text: str) -> float:
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"a softplus sharpness must be positive, got {text}")
    return value


def add_continuation_arguments(p: argparse.ArgumentParser) -> None:
    """``--smooth-sharpness`` and ``--no-ipopt-smooth``, the same in every script that runs
    :func:`solve_by_continuation`."""
    p.add_argument(
        "--smooth-sharpness",
        type=_sharpness,
        nargs="+",
        default=[1e2, 1e3, 1e4],
        help="ipopt_smooth: the softplus sharpness of each continuation stage, in order",
    )
    p.add_argument("--no-ipopt-smooth", action="store_true", help="no IPOPT by continuation (ipopt_smooth)")


def mpc_pytorch_solver(dyn: ACRKNDynamics, horizon: int, bounds: Bounds, iterations: int):
    """locuslab's mpc.pytorch on the same problem, or None when ``import mpc`` fails.

    Its cost is on ``tau_t = [x_t ; u_t]`` for t = 0 .. T-1 with ``x_0`` fixed, ours on
    ``y_{k+1}``, ``u_k`` and ``u_k - u_{k-1}`` (``u_{-1} = u_prev``); so it runs T + 1 stages
    on the augmented state ``[x_t ; u_{t-1}]`` (the rate term becomes a cross term of tau_t),
    stage t >= 1 carries the output cost of ``y_t``, and the extra action ``u_T`` (which moves
    nothing that is costed) only gets the effort weight. Exact, not an approximation.
    """
    try:
        from mpc import mpc as mpc_mod  # noqa: PLC0415
    except ImportError as err:
        print(f"mpc.pytorch skipped: `import mpc` failed ({err}); pip install --no-deps mpc", file=sys.stderr)
        return None
    nx, nu, T = dyn.state_dim, dyn.action_dim, horizon
    n_aug = nx + nu
    n_tau = n_aug + nu
    Cy = dyn._C  # (ny, nx) the output selection of the adapter

    torch_step = dyn.torch_dynamics.step_torch  # the differentiable side of the same step

    class Dyn(torch.nn.Module):
        def forward(self, xa, u):
            return torch.cat([torch_step(xa[:, :nx], u), u], dim=-1)

    module = Dyn()
    lo = torch.from_numpy(np.tile(bounds.action_low, (T + 1, 1, 1)))
    hi = torch.from_numpy(np.tile(bounds.action_high, (T + 1, 1, 1)))

    def solve(x0: np.ndarray, cost: QuadraticCost, guess: np.ndarray) -> np.ndarray:
        C = np.zeros((T + 1, n_tau, n_tau))
        c = np.zeros((T + 1, n_tau))
        ix, ip, iu = slice(0, nx), slice(nx, n_aug), slice(n_aug, n_tau)
        for t in range(T + 1):
            if t >= 1:
                W = cost.y_weight[t - 1]
                C[t, ix, ix] += 2 * Cy.T @ (W[:, None] * Cy)
                c[t, ix] += -2 * Cy.T @ (W * cost.y_ref[t - 1])
            C[t, iu, iu] += 2 * np.diag(cost.u_weight)
            if t < T:
                c[t, iu] += -2 * cost.u_weight * cost.u_ref[t]
                Wd = 2 * np.diag(cost.du_weight)
                C[t, iu, iu] += Wd
                C[t, ip, ip] += Wd
                C[t, iu, ip] -= Wd
                C[t, ip, iu] -= Wd
        quad = mpc_mod.QuadCost(torch.from_numpy(C[:, None]), torch.from_numpy(c[:, None]))
        x_init = torch.from_numpy(np.concatenate([x0, cost.u_prev])[None])
        u_init = torch.from_numpy(np.concatenate([guess, guess[-1:]])[:, None])
        ctrl = mpc_mod.MPC(
            n_aug,
            nu,
            T + 1,
            u_lower=lo,
            u_upper=hi,
            u_init=u_init,
            lqr_iter=iterations,
            grad_method=mpc_mod.GradMethods.AUTO_DIFF,
            exit_unconverged=False,
            verbose=-1,
            backprop=False,
            n_batch=1,
        )
        _, u_lqr, _ = ctrl(x_init, quad, module)
        return u_lqr[:T, 0].detach().numpy()

    return solve


def percentiles(times_s: list[float]) -> tuple[float, float]:
    a = 1e3 * np.asarray(times_s)
    return float(np.percentile(a, 50)), float(np.percentile(a, 99))


def bench_horizon(model, dyn, H: int, args, rows: list, details: list) -> None:
    low, high = -HIGH, HIGH
    bounds = Bounds(low, high)
    base = MPCConfig()
    weights = tracking_cost(base, dyn.output_dim, low, high)
    n_total = args.warmup + args.steps
    ref = make_reference(dyn, n_total + H + 1)
    sample_steps = set(np.linspace(args.warmup, n_total - 1, args.samples).astype(int).tolist())
    samples = []
    timing = {}
    for name in ("ilqr", "qp"):
        if name == "ilqr":
            solver = ILQR(
                dyn,
                H,
                bounds,
                ILQRConfig(max_iterations=args.ilqr_iterations, compiled=False if args.no_compiled else None),
            )
        else:
            solver = OSQPMPC(
                dyn, H, bounds, QPConfig(sqp_iterations=args.sqp_iterations, max_iter=args.qp_max_iterations)
            )
        x, u_prev, plan, times = np.zeros(dyn.state_dim), np.zeros(dyn.action_dim), None, []
        for k in range(n_total):
            cost = weights.build(ref[k : k + H], u_prev=u_prev)
            guess = np.zeros((H, dyn.action_dim)) if plan is None else np.concatenate([plan[1:], plan[-1:]])
            t0 = time.perf_counter()
            sol = solver.solve(x, cost, warm_start=guess)
            dt = time.perf_counter() - t0
            if k >= args.warmup:
                times.append(dt)
            if name == "ilqr" and k in sample_steps:
                samples.append((x.copy(), cost, guess.copy(), sol.actions.copy(), dt))
            plan, u_prev = sol.actions, sol.first_action
            x = dyn.step(x[None], u_prev[None])[0]
        timing[name] = times
    # the sampled problems: every solver from the same x0, cost, bounds and initial guess
    costs: dict[str, list[float]] = {"ilqr": [], "qp": [], "mpc_pytorch": [], "ipopt": [], "ipopt_smooth": []}
    ext_times: dict[str, list[float]] = {"mpc_pytorch": [], "ipopt": [], "ipopt_smooth": [], "ilqr_same": []}
    qp = OSQPMPC(dyn, H, bounds, QPConfig(sqp_iterations=args.sqp_iterations, max_iter=args.qp_max_iterations))
    pt = mpc_pytorch_solver(dyn, H, bounds, args.ilqr_iterations) if not args.no_mpc_pytorch else None
    t_build = time.perf_counter()
    use_ipopt = not args.no_ipopt and H in args.ipopt_horizons
    ipopt = IpoptMX(model, H, bounds, args.ipopt_tol, args.ipopt_max_iter) if use_ipopt else None
    t_build = time.perf_counter() - t_build
    use_smooth = use_ipopt and not args.no_ipopt_smooth
    smooth = IpoptMX(model, H, bounds, args.ipopt_tol, args.ipopt_max_iter, smoothed=True) if use_smooth else None
    for i, (x0, cost, guess, us_ilqr, dt_ilqr) in enumerate(samples):
        costs["ilqr"].append(shared_cost(dyn, x0, cost, bounds, us_ilqr))
        ext_times["ilqr_same"].append(dt_ilqr)
        qp.reset()
        costs["qp"].append(shared_cost(dyn, x0, cost, bounds, qp.solve(x0, cost, warm_start=guess).actions))
        entry = {"horizon": H, "sample": i, "ilqr": costs["ilqr"][-1], "qp": costs["qp"][-1]}
        if args.converged_iterations:  # how far the real-time iterations are from iLQR's own optimum
            conv = ILQR(
                dyn,
                H,
                bounds,
                ILQRConfig(max_iterations=args.converged_iterations, compiled=False if args.no_compiled else None),
            )
            entry["ilqr_converged"] = shared_cost(dyn, x0, cost, bounds, conv.solve(x0, cost, warm_start=guess).actions)
        if pt is not None:
            t0 = time.perf_counter()
            us = pt(x0, cost, guess)
            ext_times["mpc_pytorch"].append(time.perf_counter() - t0)
            costs["mpc_pytorch"].append(shared_cost(dyn, x0, cost, bounds, us))
            entry["mpc_pytorch"] = costs["mpc_pytorch"][-1]
        if ipopt is not None and i >= len(samples) - args.ipopt_samples:  # the last (steady-state) ones
            t0 = time.perf_counter()
            us, info = ipopt.solve(x0, cost, guess)
            ext_times["ipopt"].append(time.perf_counter() - t0)
            costs["ipopt"].append(shared_cost(dyn, x0, cost, bounds, us))
            entry.update(ipopt=costs["ipopt"][-1], ipopt_info=info, ipopt_build_s=t_build)
            if smooth is not None:
                t0 = time.perf_counter()
                us, stages = solve_by_continuation(
                    smooth, x0, cost, guess, args.smooth_sharpness, partial(shared_cost, dyn, x0, cost, bounds)
                )
                ext_times["ipopt_smooth"].append(time.perf_counter() - t0)
                costs["ipopt_smooth"].append(shared_cost(dyn, x0, cost, bounds, us))
                entry.update(ipopt_smooth=costs["ipopt_smooth"][-1], ipopt_smooth_stages=stages)
        details.append(entry)
        print(
            f"  H={H} sample {i}: " + ", ".join(f"{k}={v:.6g}" for k, v in entry.items() if isinstance(v, float)),
            entry.get("ipopt_info", ""),
            entry.get("ipopt_smooth_stages", ""),
            flush=True,
        )
    sources = {
        "ilqr": timing["ilqr"],
        "qp": timing["qp"],
        "mpc_pytorch": ext_times["mpc_pytorch"],
        "ipopt": ext_times["ipopt"],
        "ipopt_smooth": ext_times["ipopt_smooth"],
    }
    for name, times in sources.items():
        if not times:  # a reference solver that did not run (not installed, or not at this horizon)
            continue
        p50, p99 = percentiles(times)
        own = name in ("ilqr", "qp")  # the project's solvers; the others are references
        iterations = {"ilqr": args.ilqr_iterations, "qp": args.sqp_iterations}.get(name)
        rows.append(
            dict(
                robot="panda",
                horizon=H,
                lod=SIZES.lod,
                solver=name,
                p50_ms=p50,
                p99_ms=p99,
                cost=costs[name][-1],
                compiled=bool(own and dyn.numpy_step.compiled and not args.no_compiled),
                iterations=iterations,
            )
        )
    print(
        "  "
        + "; ".join(
            f"{r['solver']} p50 {r['p50_ms']:.2f} ms p99 {r['p99_ms']:.2f} ms cost {r['cost']:.6g}"
            for r in rows
            if r["horizon"] == H
        )
    )


def ratios(rows: list, details: list) -> list[dict]:
    out = []
    for H in sorted({r["horizon"] for r in rows}):
        by = {r["solver"]: r for r in rows if r["horizon"] == H}
        d = [e for e in details if e["horizon"] == H]
        item = {"horizon": H}
        for name in ("ilqr", "qp"):
            if "mpc_pytorch" in by:
                item[f"mpc_pytorch_time_over_{name}"] = by["mpc_pytorch"]["p50_ms"] / by[name]["p50_ms"]
        for ref in ("ipopt", "ipopt_smooth"):  # cost ratios over each IPOPT that ran
            for name in ("ilqr", "qp", "mpc_pytorch", "ilqr_converged"):
                both = [e for e in d if ref in e and name in e]
                if both:
                    item[f"{name}_cost_over_{ref}"] = float(np.median([e[name] / e[ref] for e in both]))
        if "mpc_pytorch" in by:
            item["mpc_pytorch_cost_over_ilqr"] = float(np.median([e["mpc_pytorch"] / e["ilqr"] for e in d]))
        if "ipopt" in by:
            item["ipopt_time_over_ilqr"] = by["ipopt"]["p50_ms"] / by["ilqr"]["p50_ms"]
        out.append(item)
    return out


def machine() -> str:
    try:
        load = os.getloadavg()[0]
    except OSError:
        load = float("nan")
    return (
        f"{platform.processor() or platform.machine()} ({cpu_text()}), {os.cpu_count()} CPU cores (shared), "
        f"load avg {load:.1f}, "
        f"{platform.system()} {platform.release()}, Python {platform.python_version()}"
    )


def versions() -> str:
    import osqp

    try:
        import numba

        nb = f"numba {numba.__version__}"
    except ImportError:
        nb = "numba not installed"
    try:
        import mpc  # noqa: F401

        pt = "mpc.pytorch 0.0.6 (pip --no-deps)"
    except ImportError:
        pt = "mpc.pytorch not installed"
    return (
        f"numpy {np.__version__}, torch {torch.__version__} (1 thread), casadi {ca.__version__} (IPOPT), "
        f"osqp {osqp.__version__}, {nb}, {pt}"
    )


def write_markdown(path: Path, rows, rat, details, args, machine_str, command) -> None:
    lines = ["## MPC step time", ""]
    lines += [
        f"Panda-sized ac-RKN (obs 14, 7 torques, bounds +-87 Nm x 4 / +-12 Nm x 3, lod {SIZES.lod}, K 15, "
        "control MLP 30-30-30, decoder 240; untrained, normaliser fitted), the cost of `acrkn_mpc.MPC` "
        f"(default `MPCConfig` weights), a reference that needs torques 1.2x beyond the bounds. "
        f"iLQR {args.ilqr_iterations} iteration(s) per step, QP {args.sqp_iterations} SQP iteration(s) "
        f"(RTI, OSQP capped at {args.qp_max_iterations} iterations), "
        f"closed loop on the model itself, {args.steps} timed steps after {args.warmup} warm-up steps.",
        "",
        "One step = one `solver.solve` from the shifted previous plan: linearisation along the horizon "
        "(analytic batched Jacobians), the solver (iLQR backward pass + batched line-search rollouts; "
        "or condensing + OSQP + line-search rollouts), not the belief filter. mpc.pytorch and IPOPT "
        f"are timed on {args.samples} (IPOPT: {args.ipopt_samples}, horizons {args.ipopt_horizons} only, "
        f"tol {args.ipopt_tol:g}, at most {args.ipopt_max_iter} iterations) problems sampled from the iLQR run "
        "(same x0, cost, bounds, horizon, initial guess); IPOPT's build time is excluded. "
        + (
            "`ipopt_smooth` = IPOPT by continuation on the model with its ReLUs replaced by softplus of "
            "sharpness s = " + ", ".join(f"{v:g}" for v in args.smooth_sharpness) + " in turn (each stage from "
            "the last one's plan, the same tol and iteration cap, until a stage does not converge), the stage "
            "plan with the lowest cost on the real model; its time is the whole continuation's. "
            if not (args.no_ipopt or args.no_ipopt_smooth)
            else ""
        )
        + "`cost` = one shared evaluation (`controllers.evaluate_cost` on the nonlinear rollout of each "
        "solver's plan) on the last sampled problem (the one IPOPT solves; every solver, same problem).",
        "",
        "| horizon | solver | compiled (numba) | iterations | p50 (ms) | p99 (ms) | cost |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        its = "" if r.get("iterations") is None else r["iterations"]
        compiled = "yes" if r.get("compiled") else "no"
        lines.append(
            f"| {r['horizon']} | {r['solver']} | {compiled} | {its} | {r['p50_ms']:.2f} | {r['p99_ms']:.2f} "
            f"| {r['cost']:.6g} |"
        )
    lines += ["", "Ratios (same run; time ratios of p50; cost ratios = median over the sampled problems):", ""]
    for item in rat:
        lines.append(
            f"- horizon {item['horizon']}: " + ", ".join(f"{k} {v:.3g}" for k, v in item.items() if k != "horizon")
        )
    lines += [
        "",
        "Every sampled problem (shared cost of each solver's plan; `ilqr_converged` = iLQR run to "
        f"{args.converged_iterations} iterations from the same guess, not timed):",
        "",
    ]
    for e in details:
        lines.append(
            f"- H={e['horizon']} sample {e['sample']}: "
            + ", ".join(f"{k} {v:.6g}" for k, v in e.items() if isinstance(v, float) and k != "ipopt_build_s")
        )
    ip = [e for e in details if "ipopt_info" in e]
    if ip:
        lines += [
            "",
            "IPOPT runs: "
            + "; ".join(
                f"H={e['horizon']} {e['ipopt_info']['status']} in {e['ipopt_info']['iterations']} it. "
                f"(build {e['ipopt_build_s']:.1f} s)"
                for e in ip
            ),
        ]
    cont = [e for e in details if "ipopt_smooth_stages" in e]
    if cont:
        lines += [
            "",
            "IPOPT by continuation (`ipopt_smooth`): "
            + "; ".join(f"H={e['horizon']} sample {e['sample']}: {stages_text(e['ipopt_smooth_stages'])}" for e in cont)
            + ".",
        ]
    lines += [
        "",
        f"Command: `{command}`",
        "",
        f"Machine: {machine_str}. Versions: {versions()}.",
        "",
        "Caveat: the machine may be shared (its load average when this run started is in the machine line), "
        "so absolute times are noisy; compare solvers within this run as ratios.",
        "",
    ]
    path.write_text("\n".join(lines))


def plot_timing(rows: list[dict], path: Path) -> Path:
    """p50 (line) and p99 (dashed) step time against horizon per solver, log scale, with the
    10 ms (100 Hz) line."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4))
    for i, solver in enumerate(dict.fromkeys(r["solver"] for r in rows)):
        rs = sorted((r for r in rows if r["solver"] == solver), key=lambda r: r["horizon"])
        h = [r["horizon"] for r in rs]
        ax.semilogy(h, [r["p50_ms"] for r in rs], "o-", color=f"C{i}", label=f"{solver} p50")
        ax.semilogy(h, [r["p99_ms"] for r in rs], "--", color=f"C{i}", lw=0.8, label=f"{solver} p99")
    ax.axhline(10.0, color="k", lw=0.8, ls=":", label="10 ms (100 Hz)")
    ax.set_xlabel("horizon (control steps)")
    ax.set_ylabel("MPC step time (ms)")
    ax.set_title("linearise + solve, panda-sized ac-RKN (lod 30)")
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--plot-only", action="store_true", help="only redraw docs/mpc_timing.png from the JSON")
    p.add_argument("--horizons", type=int, nargs="+", default=[10, 20, 50])
    p.add_argument("--steps", type=int, default=50, help="timed closed-loop steps per solver and horizon")
    p.add_argument("--warmup", type=int, default=5)
    p.add_argument("--samples", type=int, default=3, help="problems solved by the reference solvers")
    p.add_argument("--ipopt-samples", type=int, default=1)
    p.add_argument("--ipopt-horizons", type=int, nargs="+", default=[20], help="IPOPT is slow: only these")
    p.add_argument("--ilqr-iterations", type=int, default=MPCConfig().max_iterations)
    p.add_argument("--sqp-iterations", type=int, default=MPCConfig().sqp_iterations)
    p.add_argument("--qp-max-iterations", type=int, default=MPCConfig().qp_max_iterations, help="OSQP's cap per QP")
    p.add_argument("--ipopt-tol", type=float, default=1e-8)
    p.add_argument("--ipopt-max-iter", type=int, default=250, help="the shipped table's")
    p.add_argument("--converged-iterations", type=int, default=100, help="iLQR iterations of the converged run")
    p.add_argument("--no-mpc-pytorch", action="store_true")
    p.add_argument(
        "--no-compiled", action="store_true", help="the numpy model step and iLQR sweep instead of the numba kernels"
    )
    p.add_argument("--no-ipopt", action="store_true", help="no IPOPT (neither plain nor by continuation)")
    add_continuation_arguments(p)
    p.add_argument("--seed", type=int, default=0)
    default_out = ROOT / "docs" / "results" / "mpc_timing"
    p.add_argument("--out", type=Path, default=default_out, help="JSON / Markdown path without suffix")
    args = p.parse_args(argv)
    # the docs' plot only for the docs' table; another --out gets its plot beside it
    plot_path = ROOT / "docs" / "mpc_timing.png" if args.out == default_out else args.out.with_suffix(".png")
    if args.plot_only:
        print(plot_timing(json.loads(args.out.with_suffix(".json").read_text())["rows"], plot_path))
        return
    torch.set_num_threads(1)
    model = make_model(args.seed)
    dyn = ACRKNDynamics(model)
    if args.no_compiled:
        dyn.numpy_step.compiled = False
    rows, details = [], []
    for H in args.horizons:
        print(f"horizon {H}", flush=True)
        bench_horizon(model, dyn, H, args, rows, details)
    rat = ratios(rows, details)
    machine_str = machine()
    command = "OPENBLAS_NUM_THREADS=1 python -m scripts.bench_mpc " + " ".join(
        argv if argv is not None else sys.argv[1:]
    )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    payload = {"machine": machine_str, "rows": rows, "ratios": rat, "details": details}  # the keys first
    args.out.with_suffix(".json").write_text(json.dumps(payload, indent=2) + "\n")
    write_markdown(args.out.with_suffix(".md"), rows, rat, details, args, machine_str, command.strip())
    plot_timing(rows, plot_path)
    for item in rat:
        print(item)


if __name__ == "__main__":
    main()
