"""Ruckig references: limits, shapes, windows."""

from __future__ import annotations

import numpy as np
import pytest

import sim
from sim import Reference, make_reference, make_robot, reference_from_waypoints

NAMES = sorted(sim.ROBOTS)
# Jerk by finite differences of the sampled acceleration: Ruckig's acceleration is continuous
# and piecewise linear, so |qdd[k+1] - qdd[k]| / dt <= j_max exactly; tolerance 1e-6 relative.
JERK_TOL = 1e-6


@pytest.mark.mujoco
@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("speed", [0.3, 0.8])
def test_reference_respects_limits(name, speed):
    robot = make_robot(name)
    ref = make_reference(robot, n_waypoints=3, seed=5, speed=speed)
    tol = 1e-9
    assert np.all(ref.q >= robot.joint_low - tol) and np.all(ref.q <= robot.joint_high + tol)
    assert np.all(np.abs(ref.qd) <= speed * robot.velocity_limit * (1 + 1e-9) + tol)
    assert np.all(np.abs(ref.qdd) <= speed * robot.acceleration_limit * (1 + 1e-9) + tol)
    jerk = np.diff(ref.qdd, axis=0) / ref.dt
    assert np.all(np.abs(jerk) <= speed * robot.jerk_limit * (1 + JERK_TOL))
    # the reference is really moving near its limits, so the bounds above are not vacuous
    assert np.max(np.abs(ref.qd) / (speed * robot.velocity_limit)) > 0.9


@pytest.mark.mujoco
def test_reference_starts_at_home_at_rest_and_is_consistent():
    robot = make_robot("panda")
    ref = make_reference(robot, n_waypoints=2, seed=0)
    assert isinstance(ref, Reference) and ref.dt == robot.dt
    assert np.allclose(ref.q[0], robot.home) and np.all(ref.qd[0] == 0)
    assert np.allclose(np.diff(ref.t), robot.dt)
    # velocity integrates to position (trapezoid), within the sampling error
    q_int = ref.q[0] + np.concatenate([[np.zeros(7)], np.cumsum(0.5 * (ref.qd[1:] + ref.qd[:-1]) * ref.dt, axis=0)])
    assert np.abs(q_int - ref.q).max() < 1e-3
    # it ends at rest on the last of the seed's waypoints
    waypoints = sim.reference.random_waypoints(robot, 2, np.random.default_rng(0))
    assert np.abs(ref.q[-1] - waypoints[-1]).max() < 1e-6 and np.all(np.abs(ref.qd[-1]) < 1e-9)
    assert not np.array_equal(ref.q, make_reference(robot, n_waypoints=2, seed=1).q)


class _Limits:
    dt = 0.01
    velocity_limit = np.array([1.0, 2.0])
    acceleration_limit = np.array([4.0, 4.0])
    jerk_limit = np.array([40.0, 40.0])


def test_reference_from_waypoints_visits_them():
    wp = np.array([[0.0, 0.0], [0.5, -0.3], [0.1, 0.4]])
    ref = reference_from_waypoints(_Limits(), wp, speed=0.5, hold_s=0.1)
    for point in wp:
        assert np.min(np.linalg.norm(ref.q - point, axis=1)) < 1e-6
    assert np.allclose(ref.q[-1], wp[-1])


def test_window_pads_with_the_last_sample():
    ref = reference_from_waypoints(_Limits(), np.array([[0.0, 0.0], [0.2, 0.1]]), speed=0.5)
    w = ref.window(3, lookahead=4)
    assert w.q.shape == w.qd.shape == w.qdd.shape == (5, 2)
    assert np.array_equal(w.q, ref.q[3:8])
    end = ref.window(len(ref) - 2, lookahead=3)
    assert np.array_equal(end.q, ref.q[[-2, -1, -1, -1]])


def _steps(n: int = 5) -> Reference:
    t = np.arange(n) * 0.01
    q = np.stack([np.linspace(0.0, 1.0, n), np.zeros(n)], axis=1)
    return Reference(t=t, q=q, qd=np.zeros_like(q), qdd=np.zeros_like(q), dt=0.01)


@pytest.mark.parametrize("field", ["q", "qd", "qdd"])
@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_a_reference_with_a_non_finite_row_is_refused_where_it_is_built_and_windowed(field, bad):
    """A NaN row is a broken reference: refused when the Reference is built, and, if the arrays
    were changed afterwards, by the controller that reads the row (PD used to turn it into a zero
    command)."""
    from controllers import PD, ProblemError
    from sim.errors import SimError

    good = _steps()
    arrays = {name: getattr(good, name).copy() for name in ("q", "qd", "qdd")}
    arrays[field][0, 1] = bad
    with pytest.raises(SimError, match=f"reference {field} row 0 must be finite"):
        Reference(t=good.t, dt=good.dt, **arrays)
    getattr(good, field)[4, 0] = bad  # changed after construction
    n = good.q.shape[1]
    pd = PD([1.0] * n, [0.1] * n, slice(0, n), slice(n, 2 * n), None, [-5.0] * n, [5.0] * n)
    pd.act(np.zeros(2 * n), good.window(3))  # row 3 is fine
    with pytest.raises(ProblemError, match=f"reference {field} row 0 must be finite"):
        pd.act(np.zeros(2 * n), good.window(4))
    with pytest.raises(ProblemError, match=f"reference {field} row 0 must be finite"):
        pd.act(np.zeros(2 * n), good.window(10))  # past the end: padded with the (bad) last row


def test_a_reference_of_inconsistent_shapes_or_a_bad_window_index_is_refused():
    from sim.errors import SimError

    ref = _steps()
    with pytest.raises(SimError, match=r"reference qd: expected shape \(5, n_joints\)"):
        Reference(t=ref.t, q=ref.q, qd=ref.qd[:4], qdd=ref.qdd, dt=0.01)
    with pytest.raises(SimError, match="reference q: expected shape"):
        Reference(t=ref.t, q=ref.q[:, 0], qd=ref.qd, qdd=ref.qdd, dt=0.01)
    with pytest.raises(SimError, match="dt must be"):
        Reference(t=ref.t, q=ref.q, qd=ref.qd, qdd=ref.qdd, dt=float("nan"))
    for k, lookahead in ((-1, 1), (0, -1), (1.5, 1)):
        with pytest.raises(SimError, match="must be an integer >= 0"):
            ref.window(k, lookahead)


def test_a_reference_of_lists_is_stored_as_float_arrays():
    """Lists (and int arrays) are converted where the reference is built: window() indexed the
    lists with an array and raised TypeError."""
    ref = Reference(t=[0, 1], q=[[0], [1]], qd=np.zeros((2, 1), dtype=int), qdd=[[0.0], [0.0]], dt=np.float32(0.5))
    for name in ("t", "q", "qd", "qdd"):
        arr = getattr(ref, name)
        assert isinstance(arr, np.ndarray) and arr.dtype == np.float64, name
    assert type(ref.dt) is float and ref.dt == 0.5
    np.testing.assert_array_equal(ref.window(1, 2).q, [[1.0], [1.0], [1.0]])
    with pytest.raises(sim.SimError, match="reference q: expected an array of numbers"):
        Reference(t=[0.0, 1.0], q=[["a"], ["b"]], qd=[[0.0], [0.0]], qdd=[[0.0], [0.0]], dt=0.5)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"hold_s": float("nan")}, "hold_s must be a finite number of seconds >= 0"),
        ({"hold_s": float("inf")}, "hold_s must be a finite number of seconds >= 0"),
        ({"hold_s": -1.0}, "hold_s must be a finite number of seconds >= 0"),
        ({"hold_s": "0.2"}, "hold_s must be a finite number of seconds >= 0"),
        ({"hold_s": 1e300}, "over 1000000 samples"),
        ({"hold_s": 5000.0}, "over 1000000 samples"),  # (3 holds of 5000 s at 10 ms: 1.5 million samples)
        ({"speed": 1e-300}, "speed must be a fraction in .* above 1e-06"),
        ({"speed": 1e-5}, "Ruckig found no trajectory"),  # (its calculation fails on such limits)
        ({"speed": 0.0}, "speed must be a fraction in"),
        ({"speed": "fast"}, "speed must be a fraction in"),
    ],
)
def test_reference_from_waypoints_refuses_bad_holds_speeds_and_absurd_lengths(kwargs, message):
    """Each was another exception (ValueError, OverflowError, RuckigError, TypeError) or, for a
    negative hold, a reference; a length cap (``MAX_REFERENCE_SAMPLES``) keeps a huge hold or a
    tiny speed from allocating an absurd reference; a speed not above ``MIN_SPEED`` is refused
    even where no segment would need Ruckig (a single waypoint)."""
    wp = np.array([[0.0, 0.0], [0.2, 0.1], [0.0, 0.0]])
    with pytest.raises(sim.SimError, match=message):
        reference_from_waypoints(_Limits(), wp, **kwargs)
    assert sim.reference.MAX_REFERENCE_SAMPLES == 1_000_000
    if "speed" in kwargs and kwargs["speed"] == 1e-300:
        with pytest.raises(sim.SimError, match=message):
            reference_from_waypoints(_Limits(), wp[:1], **kwargs)
    long = reference_from_waypoints(_Limits(), wp, hold_s=100.0)  # 5 min: a long soak is fine
    assert len(long) > 30_000 and np.isfinite(long.q).all()


def test_reference_from_no_waypoints_is_refused():
    with pytest.raises(sim.SimError, match=r"waypoints must be finite \(W, 2\) with W >= 1, got \(0, 2\)"):
        reference_from_waypoints(_Limits(), np.zeros((0, 2)))
    with pytest.raises(sim.SimError, match="waypoints must be finite"):
        reference_from_waypoints(_Limits(), [[0.0, "x"]])


@pytest.mark.mujoco
@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"seed": -1}, "seed must be an integer >= 0 or None"),
        ({"seed": 1.5}, "seed must be an integer >= 0 or None"),
        ({"seed": "a"}, "seed must be an integer >= 0 or None"),
        ({"seed": True}, "seed must be an integer >= 0 or None"),
        ({"margin": 0.5}, r"margin must be a fraction of the joint range in \[0, 0\.5\)"),
        ({"margin": 0.6}, r"margin must be a fraction of the joint range in \[0, 0\.5\)"),
        ({"margin": float("nan")}, r"margin must be a fraction of the joint range in \[0, 0\.5\)"),
        ({"margin": -0.1}, r"margin must be a fraction of the joint range in \[0, 0\.5\)"),
        ({"hold_s": float("nan")}, "hold_s must be a finite number of seconds >= 0"),
        ({"hold_s": -1.0}, "hold_s must be a finite number of seconds >= 0"),
        ({"speed": 1.5}, "speed must be a fraction in"),
    ],
)
def test_make_reference_refuses_bad_seeds_margins_and_holds(kwargs, message):
    """Seeds and margins were numpy's errors (or, for a negative hold, a reference)."""
    robot = make_robot("hydraulic")
    with pytest.raises(sim.SimError, match=message):
        make_reference(robot, n_waypoints=2, **kwargs)


@pytest.mark.mujoco
def test_make_reference_takes_numpy_seeds_none_and_a_margin_just_below_a_half():
    robot = make_robot("hydraulic")
    a, b = make_reference(robot, 2, seed=np.int64(3)), make_reference(robot, 2, seed=3)
    np.testing.assert_array_equal(a.q, b.q)
    assert len(make_reference(robot, 2, seed=None)) > 2
    mid = (robot.joint_low + robot.joint_high) / 2
    narrow = make_reference(robot, 2, seed=0, margin=0.49)
    assert np.abs(narrow.q[-1] - mid).max() <= 0.01 * (robot.joint_high - robot.joint_low).max() + 1e-9
