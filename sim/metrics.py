"""Closed-loop tracking metrics (see ``docs/evaluation.md``, section 2)."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

# Max joint error (rad) above which a tracking run counts as lost in the result tables
# (scripts/tracking.py, scripts/tune_mpc.py): well above what computed torque reaches.
LOST_ABOVE = 0.05


def tracking_metrics(
    q: np.ndarray,
    q_ref: np.ndarray,
    joint_low: np.ndarray,
    joint_high: np.ndarray,
    solve_s: np.ndarray,
    dt: float,
    limit_hits: int,
    finite: bool,
    ee: np.ndarray | None = None,
    ee_ref: np.ndarray | None = None,
) -> dict[str, float | int | bool]:
    """Metrics of one closed-loop run.

    Args:
        q, q_ref: measured (true, noise-free) and reference joint positions (rad), (T, n).
        joint_low, joint_high: joint limits (rad), (n,).
        solve_s: controller time per step (s), (T_act,).
        dt: control period (s).
        limit_hits: clipped action components over the run.
        finite: whether the run stayed finite.
        ee, ee_ref: end-effector positions (m), (T, 3), or None where undefined.

    Returns:
        ``rmse`` and ``max_error`` (rad, over all joints and steps), ``ee_rmse_mm`` (or NaN),
        ``limit_hits``, ``joint_limit_violations`` (joint-step pairs outside the limits),
        ``finite``, ``solve_ms_p50``, ``solve_ms_p99``, ``missed_period_share``, ``steps``.
    """
    err = np.asarray(q) - np.asarray(q_ref)
    ok = np.all(np.isfinite(err), axis=1)
    e = err[ok]
    out: dict[str, float | int | bool] = {
        "rmse": float(np.sqrt(np.mean(e**2))) if e.size else float("nan"),
        "max_error": float(np.max(np.abs(e))) if e.size else float("nan"),
        "ee_rmse_mm": float("nan"),
        "limit_hits": int(limit_hits),
        "joint_limit_violations": int(np.count_nonzero((q[ok] < joint_low) | (q[ok] > joint_high))),
        "finite": bool(finite and ok.all()),
        "solve_ms_p50": float("nan"),
        "solve_ms_p99": float("nan"),
        "missed_period_share": float("nan"),
        "steps": int(len(q)),
    }
    if ee is not None and ee_ref is not None and len(ee):
        d = np.linalg.norm(np.asarray(ee) - np.asarray(ee_ref), axis=1)
        out["ee_rmse_mm"] = float(1000.0 * np.sqrt(np.mean(d[np.isfinite(d)] ** 2)))
    solve_s = np.asarray(solve_s, dtype=np.float64)
    if solve_s.size:
        out["solve_ms_p50"] = float(1000.0 * np.percentile(solve_s, 50))
        out["solve_ms_p99"] = float(1000.0 * np.percentile(solve_s, 99))
        out["missed_period_share"] = float(np.mean(solve_s > dt))
    return out


#: a command change within this share of the rate limit above it is rounding, not a violation
RATE_TOLERANCE = 1e-9


def action_rate_metrics(
    actions: np.ndarray, action_low: np.ndarray, action_high: np.ndarray, rate_limit: np.ndarray | None = None
) -> dict[str, float]:
    """How much the command changes from one control step to the next (chatter), as a share of
    each actuator's half range ``(high - low) / 2``, and against the actuators' rate limit.

    Args:
        actions: the controller's commands ``(T, d_a)``; clipped to the limits first, as the robot
            applies them.
        action_low, action_high: the actuator limits ``(d_a,)``.
        rate_limit: the largest accepted change per step ``(d_a,)`` (action units,
            ``robot.action_rate_limit``), or None.

    Returns:
        ``action_rate_rms``: RMS of ``(u_k - u_{k-1}) / half range`` over all steps and actuators;
        ``action_rate_max``: its largest magnitude (1 = half the range in one step). NaN for fewer
        than two finite commands. With a ``rate_limit`` also ``rate_violations``, the steps on
        which some actuator's change exceeds its limit (an int), and ``rate_limit_ratio_max``, the
        largest ``|u_k - u_{k-1}| / rate_limit`` (above 1 is a violation); the first command is
        not compared with anything (the runner does not know the command before it).
    """
    low, high = np.asarray(action_low, dtype=np.float64), np.asarray(action_high, dtype=np.float64)
    u = np.clip(np.asarray(actions, dtype=np.float64), low, high)
    u = u[np.all(np.isfinite(u), axis=1)]
    out: dict[str, float] = {"action_rate_rms": float("nan"), "action_rate_max": float("nan")}
    if rate_limit is not None:
        out |= {"rate_violations": 0, "rate_limit_ratio_max": float("nan")}
    if len(u) < 2:
        return out
    step = np.diff(u, axis=0)
    du = step / ((high - low) / 2.0)
    out |= {"action_rate_rms": float(np.sqrt(np.mean(du**2))), "action_rate_max": float(np.max(np.abs(du)))}
    if rate_limit is not None:
        ratio = np.abs(step) / np.asarray(rate_limit, dtype=np.float64)
        out |= {
            "rate_violations": int(np.count_nonzero((ratio > 1.0 + RATE_TOLERANCE).any(axis=1))),
            "rate_limit_ratio_max": float(ratio.max()),
        }
    return out


def kstep_rmse(
    predict: Callable[[np.ndarray, np.ndarray], np.ndarray],
    obs: np.ndarray,
    actions: np.ndarray,
    offsets: np.ndarray,
    ks: Sequence[int],
    stride: int = 10,
    columns: slice = slice(None),
) -> dict[int, float]:
    """k-step-ahead open-loop prediction RMSE of a model against recorded episodes.

    For every episode and every start ``t`` (every ``stride`` steps, while ``t + k`` stays in
    the episode) the model is rolled out from the true ``obs[t]`` with the recorded
    ``actions[t : t + k]``; its last prediction is compared with ``obs[t + k]``.

    Args:
        predict: ``(obs0 (d_o,), actions (k, d_a)) -> obs (k, d_o)``, e.g. ``robot.nominal.predict``.
        obs, actions: concatenated episodes, (N, d_o) and (N, d_a).
        offsets: episode boundaries, (E + 1,).
        ks: horizons (control steps).
        stride: steps between starts.
        columns: observation columns scored (default all), e.g. ``robot.position_slice``.

    Returns:
        ``{k: RMSE}`` over all starts and scored columns (units of the observation).
    """
    k_max = max(ks)
    sq: dict[int, list[np.ndarray]] = {k: [] for k in ks}
    for a, b in zip(offsets[:-1], offsets[1:], strict=True):
        for t in range(int(a), int(b) - min(ks), stride):
            horizon = min(k_max, int(b) - 1 - t)
            if horizon < min(ks):
                continue
            pred = predict(obs[t].astype(np.float64), actions[t : t + horizon].astype(np.float64))
            for k in ks:
                if k <= horizon:
                    sq[k].append((pred[k - 1, columns] - obs[t + k, columns]) ** 2)
    return {k: float(np.sqrt(np.mean(v))) if v else float("nan") for k, v in sq.items()}
