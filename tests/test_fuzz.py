"""Property-based fuzzing of the public API (issue 27): whatever it is handed, every public entry
returns a valid result or raises its layer's documented error, never anything else.

- a controller's command is finite, of shape ``(d_a,)`` and inside the actuator limits; an input
  it refuses raises ``controllers.ProblemError`` (PD, computed torque, any bad reference window)
  or ``ValueError`` (the learned-model controllers' observation check) and leaves no trace (the
  commands that follow equal those of a twin that never saw it); an observation with the right
  number of entries, in any shape, is acted on exactly as its raveled float64 vector;
- a ``sim.Reference`` (built, from waypoints, random) is well formed or ``SimError``;
- a config (``MPCConfig``, ``SupervisorConfig``, ``TrainConfig``, ``make_robot`` overrides) is
  built and then works, or is refused with ``ValueError`` (``SimError`` for a robot);
- a checkpoint loads as a usable model with finite weights or raises ``CheckpointError``, and no
  pickled code runs;
- a command line the parser refuses exits with status 2 and one error line, no traceback; so
  does one the sub-command refuses (its own checks, made before starting any work).

Each property runs twice: a few examples in the default suite (seconds), many in the slow suite
(``pytest -m slow tests/test_fuzz.py``, over 10,000 inputs in all; ``test_slow_fuzz_total``
prints the count per property). Examples are derandomised (the same inputs on every run).

Known bugs: an input class that shows a bug in a file this suite may not change is let through by
the property (its outcome widened, the hits counted as ``known``) and pinned by a strict xfail
test at the end of this file (``KNOWN_BUGS``); when the bug is fixed the xfail test passes and
fails the suite, and the entry is to be removed.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import functools
import importlib
import io
import json
import math
import pickle
import re
import warnings
from collections import Counter, defaultdict
from types import SimpleNamespace
from typing import Any

import fuzz_strategies as fs
import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from acrkn_mpc import MPC, PD, ComputedTorque, InverseFeedForward, MPCConfig, Supervisor, SupervisorConfig
from acrkn_mpc.cli import build_parser
from acrkn_mpc.cli import main as cli_main
from acrkn_mpc.mpc import EFFORT_REFERENCES, WARM_STARTS
from controllers import ProblemError
from learned_models.base import SequenceModel
from learned_models.errors import CheckpointError
from learned_models.pretrained import PRETRAINED_DIR, available, load_model, load_pretrained
from learned_models.train import TrainConfig
from sim import Reference, SimError, make_reference, make_robot, reference_from_waypoints
from sim.registry import MAX_SUBSTEPS, ROBOTS

pytestmark = pytest.mark.mujoco

ROBOT_NAMES = ("panda", "pam", "hydraulic")
H = 3  # the MPC's horizon here (short: each step is a few ms)

# examples per property: (default suite, slow suite); the slow column sums to >= 10,000
EXAMPLES: dict[str, tuple[int, int]] = {
    "observations": (120, 3000),
    "reference_windows": (80, 1500),
    "reference_class": (100, 1200),
    "waypoints": (50, 800),
    "make_reference": (40, 500),
    "mpc_config": (50, 800),
    "supervisor_config": (40, 500),
    "train_config": (80, 800),
    "make_robot": (50, 800),
    "checkpoints": (80, 1500),
    "pretrained_names": (40, 500),
    "cli_usage": (100, 1500),
    "cli_checks": (40, 500),
}
STATS: dict[str, Counter] = defaultdict(Counter)


def _profiles(name: str):
    default, slow = EXAMPLES[name]
    return pytest.mark.parametrize(
        "n_examples",
        [pytest.param(default, id="default"), pytest.param(slow, id="slow", marks=pytest.mark.slow)],
    )


def _fuzz(name: str, n_examples: int, *strategies: Any):
    """``@given(*strategies)`` with the settings of every property: ``n_examples`` derandomised
    examples, no deadline, no example database; each example counted in ``STATS[name]``."""
    STATS[name]["planned"] = n_examples

    def wrap(test):
        @functools.wraps(test)
        def counted(*args, **kwargs):
            STATS[name]["examples"] += 1
            with warnings.catch_warnings(), np.errstate(all="ignore"):
                warnings.simplefilter("ignore")  # overflow / casting warnings are not the contract
                return test(*args, **kwargs)

        return settings(
            max_examples=n_examples,
            deadline=None,
            derandomize=True,
            database=None,
            suppress_health_check=list(HealthCheck),
        )(given(*strategies)(counted))

    return wrap


# ============================================================================ known bugs
# id -> what is wrong (each has a strict xfail test below; the property lets the input through).
# None open: the bugs found so far are fixed, each with a plain regression test in the last section.
KNOWN_BUGS: dict[str, str] = {}


def _known(name: str, bug: str) -> None:
    assert bug in KNOWN_BUGS, bug
    STATS[name][f"known:{bug}"] += 1


# ============================================================================ shared objects
_CACHE: dict[Any, Any] = {}


def _cached(key: Any, build):
    if key not in _CACHE:
        _CACHE[key] = build()
    return _CACHE[key]


def robot(name: str):
    return _cached(("robot", name), lambda: make_robot(name))


def model(name: str, kind: str = "acrkn"):
    return _cached(("model", name, kind), lambda: load_pretrained(name, kind))


def base_reference(name: str) -> Reference:
    return _cached(("reference", name), lambda: make_reference(robot(name), n_waypoints=2, seed=3))


def typical_obs(name: str) -> np.ndarray:
    return _cached(("typical", name), lambda: np.asarray(make_robot(name).reset(0), dtype=np.float64))


CONTROLLERS = ("pd", "ct", "ff", "ff_robot", "mpc", "mpc_qp", "mpc_ffnn", "sup")


def _build(name: str, kind: str):
    r, m = robot(name), model(name)
    if kind == "pd":
        return PD.for_robot(r)
    if kind == "ct":
        return ComputedTorque.for_robot(r)
    if kind == "ff":
        return InverseFeedForward.for_robot(r, m)
    if kind == "ff_robot":
        return InverseFeedForward.for_robot(r, m, belief="robot", smoothing_window=1)
    if kind == "mpc":
        return MPC(m, horizon=H)
    if kind == "mpc_qp":
        return MPC(m, horizon=H, solver="qp")
    if kind == "mpc_ffnn":
        return MPC(model(name, "ffnn"), horizon=H, warm_start="shift")
    if kind == "sup":
        return Supervisor(MPC(m, horizon=H), ComputedTorque.for_robot(r))
    raise AssertionError(kind)


def controller(name: str, kind: str, twin: str = "a"):
    """A controller of ``kind`` on robot ``name``; ``twin`` "a" and "b" are two instances."""
    c = _cached(("controller", name, kind, twin), lambda: _build(name, kind))
    c.reset()
    return c


# the error a controller raises for an observation it refuses (the window's is ProblemError for all)
OBS_ERROR = {"pd": ProblemError, "ct": ProblemError, "sup": ValueError}


def rows_read(kind: str, c: Any, q: Any) -> int:
    """How many rows of the window a controller checks (and reads)."""
    if kind in ("pd", "ct"):
        return 1
    if kind.startswith("ff"):
        return c.lookahead + 1
    rows = len(q) if isinstance(q, np.ndarray) and q.ndim == 2 else 1  # MPC: a shorter window is padded
    return max(1, min(H + 1, rows))


def assert_command(action: Any, name: str) -> np.ndarray:
    """A valid command for robot ``name``: float ``(d_a,)``, finite, inside the actuator limits."""
    r = robot(name)
    a = np.asarray(action)
    assert a.shape == r.action_low.shape, f"command of shape {a.shape}, expected {r.action_low.shape}"
    assert a.dtype.kind == "f", f"command of dtype {a.dtype}"
    assert np.isfinite(a).all(), f"non-finite command {a}"
    assert (a >= r.action_low).all() and (a <= r.action_high).all(), f"command {a} outside the limits"
    return a


@dataclasses.dataclass
class Step:
    obs: Any
    flat: np.ndarray | None  # what the twin gets (the raveled float64 observation)
    valid: Any
    window: Any
    expect: str  # "act" (a command is due), "refuse" (the documented error is due), "either"
    error: type = ValueError  # the documented error of a refusal
    note: str = ""
    known: str | None = None  # a known bug this step runs into (any ValueError / TypeError then)


def drive(prop: str, name: str, kind: str, steps: list[Step]) -> None:
    """Run ``steps`` on controller "a" (every outcome checked), then the accepted steps alone,
    with raveled observations, on its twin "b": the commands must be equal (a refused input
    leaves no trace, the shape of an observation does not matter)."""
    a, b = controller(name, kind, "a"), controller(name, kind, "b")
    accepted, comparable = [], True
    for i, s in enumerate(steps):
        try:
            command = a.act(s.obs, s.window, s.valid)
        except (ValueError, TypeError) as exc:
            if s.known is not None:
                _known(prop, s.known)
                comparable = False
                continue
            if not isinstance(exc, ValueError):
                raise
            assert s.expect != "act", f"step {i} ({s.note}): refused an input it must act on: {exc!r}"
            assert isinstance(exc, s.error), f"step {i} ({s.note}): {type(exc).__name__}, not {s.error.__name__}"
            STATS[prop]["refused"] += 1
            comparable &= s.expect == "refuse"  # (an 'either' error may come after the state moved)
            continue
        assert s.expect != "refuse", f"step {i} ({s.note}): acted on an input it must refuse"
        accepted.append((s, assert_command(command, name).copy()))
        STATS[prop]["commands"] += 1
    if not comparable:
        return
    for i, (s, command) in enumerate(accepted):
        twin = b.act(s.flat, s.window, s.valid)
        np.testing.assert_array_equal(twin, command, err_msg=f"accepted step {i}: the twin's command differs")


# ============================================================================ observations
@st.composite
def observation_cases(draw: Any) -> tuple[str, str, list[Step]]:
    name = draw(st.sampled_from(ROBOT_NAMES))
    kind = draw(st.sampled_from(CONTROLLERS))
    ref, typical = base_reference(name), typical_obs(name)
    lookahead = controller(name, kind).lookahead
    k = draw(st.integers(0, len(ref) - 1))
    steps = []
    for _ in range(draw(st.integers(1, 6))):
        obs = draw(fs.observations(typical.size, typical))
        window = ref.window(min(k, len(ref) - 1), lookahead)
        k += obs.entries_ok  # (a refused step does not advance the reference: the twin never sees it)
        valid = draw(st.sampled_from(fs.VALID_FLAGS))
        expect = "act" if obs.entries_ok else "refuse"
        steps.append(Step(obs.value, obs.flat, valid, window, expect, OBS_ERROR.get(kind, ValueError), obs.label))
    return name, kind, steps


@_profiles("observations")
def test_observations_give_a_valid_command_or_the_documented_error(n_examples):
    """Any observation (shape, dtype, NaN, inf, 1e300, the wrong size, not numbers) with any
    valid flag, for a few steps, into PD, computed torque, the inverse feed-forward (both
    beliefs), the MPC (iLQR, QP, on the FFNN) and the supervised MPC on all three robots."""

    @_fuzz("observations", n_examples, observation_cases())
    def prop(case):
        drive("observations", *case)

    prop()


# ============================================================================ reference windows
@st.composite
def window_cases(draw: Any) -> tuple[str, str, list[Step]]:
    name = draw(st.sampled_from(ROBOT_NAMES))
    kind = draw(st.sampled_from(CONTROLLERS))
    c, ref, typical = controller(name, kind), base_reference(name), typical_obs(name)
    n = ref.q.shape[1]
    steps = []
    for _ in range(draw(st.integers(1, 4))):
        base = ref.window(draw(st.integers(0, len(ref) - 1)), c.lookahead + 2)
        fields = draw(fs.window_fields(base, n))
        q = fields["q"].value if fields["q"].present else None
        ok = fs.window_rows_ok(fields, rows_read(kind, c, q), n)
        expect = {True: "act", False: "refuse", None: "either"}[ok]
        obs = typical + np.asarray(draw(st.lists(st.floats(-0.2, 0.2), min_size=typical.size, max_size=typical.size)))
        label = ", ".join(f"{k} {f.label}" for k, f in fields.items())
        steps.append(Step(obs, obs.copy(), True, fs.make_window(fields), expect, ProblemError, label))
    return name, kind, steps


@_profiles("reference_windows")
def test_reference_windows_give_a_valid_command_or_a_problem_error(n_examples):
    """Reference windows with missing fields, too few rows, other column counts, 1-D rows, NaN /
    inf / absurd entries, strings: ``ProblemError`` where the rows a controller reads are not
    finite ``(rows, n_joints)``, a valid command where they are."""

    @_fuzz("reference_windows", n_examples, window_cases())
    def prop(case):
        drive("reference_windows", *case)

    prop()


# ============================================================================ sim.Reference
@st.composite
def reference_class_cases(draw: Any) -> dict[str, Any]:
    """``Reference`` fields: a well-formed set (``t = k dt``, finite ``(N, n)`` rows) with none, one
    or two of them broken (a shape, a NaN / inf / absurd entry, ``dt``), as arrays or lists."""
    rows, cols = draw(st.integers(1, 5)), draw(st.integers(1, 3))
    dt = draw(st.floats(1e-4, 0.1))
    case: dict[str, Any] = {"t": np.arange(rows) * dt, "dt": dt}
    for name in ("q", "qd", "qdd"):
        case[name] = draw(fs.hnp.arrays(np.float64, (rows, cols), elements=st.floats(-3, 3)))
    for name in draw(st.permutations(["t", "q", "qd", "qdd", "dt"]))[: draw(st.sampled_from([0, 0, 1, 1, 2]))]:
        if name == "dt":
            case["dt"] = draw(st.sampled_from([0.0, -0.01, True, np.float32(0.01), np.int64(1), 1e300, *fs.NON_FINITE]))
            continue
        arr = case[name]
        how = draw(st.sampled_from(["shape", "special", "special"]))
        if how == "special":
            arr = arr.copy()
            arr.flat[draw(st.integers(0, arr.size - 1))] = draw(st.sampled_from(fs.SPECIAL))
        else:
            arr = draw(
                st.sampled_from(
                    [
                        arr[:-1],
                        np.vstack([arr, arr[-1:]]) if arr.ndim == 2 else np.append(arr, arr[-1]),
                        arr.reshape(-1),
                        arr[..., None],
                        np.asarray(arr.flat[0]),
                    ]
                )
            )
        case[name] = arr
    for name in ("t", "q", "qd", "qdd"):
        if draw(st.integers(0, 5)) == 0:
            case[name] = np.asarray(case[name]).tolist()
    return case


def _reference_expected(case: dict[str, Any]) -> bool:
    t = np.asarray(case["t"], dtype=np.float64)
    if t.ndim != 1 or len(t) < 1 or not np.isfinite(t).all():
        return False
    q = np.asarray(case["q"], dtype=np.float64)
    if q.ndim != 2:
        return False
    for name in ("q", "qd", "qdd"):
        arr = np.asarray(case[name], dtype=np.float64)
        if arr.shape != (len(t), q.shape[1]) or not np.isfinite(arr).all():
            return False
    dt = case["dt"]
    return fs.is_real(dt) and math.isfinite(dt) and dt > 0


@_profiles("reference_class")
def test_reference_is_well_formed_or_a_sim_error(n_examples):
    """``sim.Reference(t, q, qd, qdd, dt)`` on arrays of every shape with NaN / inf and any dt:
    built exactly when the fields are finite ``(N,)`` / ``(N, n)`` with ``dt > 0``, else
    ``SimError``; a built one's windows are its rows, padded with the last."""

    @_fuzz(
        "reference_class",
        n_examples,
        reference_class_cases(),
        st.integers(-2, 8),
        st.one_of(st.integers(-1, 4), st.sampled_from([True, 1.0])),
    )
    def prop(case, k, lookahead):
        expected = _reference_expected(case)
        try:
            ref = Reference(**case)
        except SimError:
            assert not expected, "refused a well-formed reference"
            STATS["reference_class"]["refused"] += 1
            return
        assert expected, "accepted a malformed reference"
        STATS["reference_class"]["built"] += 1
        if not (fs.is_count(k, 0) and fs.is_count(lookahead, 0)):
            with pytest.raises(SimError):
                ref.window(k, lookahead)
            return
        w = ref.window(k, lookahead)
        rows = np.minimum(np.arange(k, k + lookahead + 1), len(ref) - 1)
        for name in ("q", "qd", "qdd"):
            np.testing.assert_array_equal(getattr(w, name), np.asarray(case[name], dtype=np.float64)[rows])

    prop()


# ============================================================================ references from waypoints
JOINT_TOL = 1e-9


def _inside(name: str, q: np.ndarray) -> bool:
    r = robot(name)
    return bool(((q >= r.joint_low - JOINT_TOL) & (q <= r.joint_high + JOINT_TOL)).all())


def check_reference(ref: Any, name: str, speed: float, start: np.ndarray, goal: np.ndarray | None) -> None:
    """A reference the robot can follow: finite ``(N, n)``, N >= 2, sampled at ``dt``, from
    ``start`` to ``goal``, inside the joint limits and the speed-scaled velocity and acceleration
    limits."""
    r = robot(name)
    assert isinstance(ref, Reference)
    n = len(r.joint_low)
    assert ref.q.shape == ref.qd.shape == ref.qdd.shape == (len(ref), n) and len(ref) >= 2
    assert all(np.isfinite(a).all() for a in (ref.t, ref.q, ref.qd, ref.qdd))
    np.testing.assert_allclose(ref.t, np.arange(len(ref)) * r.dt, rtol=0, atol=1e-9)
    np.testing.assert_allclose(ref.q[0], start, rtol=0, atol=1e-9)
    if goal is not None:  # (with hold_s = 0 the last sample may come up to one sample before the goal)
        np.testing.assert_allclose(ref.q[-1], goal, rtol=0, atol=speed * r.velocity_limit.max() * r.dt + 1e-6)
    assert _inside(name, ref.q), "the reference leaves the joint limits"
    for arr, limit in ((ref.qd, r.velocity_limit), (ref.qdd, r.acceleration_limit)):
        assert (np.abs(arr) <= speed * limit * (1 + 1e-6) + 1e-9).all(), "a reference beyond the scaled limits"


def _mostly(good: st.SearchStrategy[Any], bad: st.SearchStrategy[Any]) -> st.SearchStrategy[Any]:
    """``good`` three times in four, else ``bad``."""
    return st.one_of(good, good, good, bad)


@st.composite
def waypoint_cases(draw: Any) -> tuple[str, Any, Any, Any]:
    name = draw(st.sampled_from(ROBOT_NAMES))
    r = robot(name)
    n = len(r.joint_low)
    rows = draw(st.integers(0, 4))
    cols = draw(st.sampled_from([n] * 6 + [n - 1, n + 1]))
    inside = st.floats(0.0, 1.0)
    frac = np.asarray(draw(st.lists(st.lists(inside, min_size=cols, max_size=cols), min_size=rows, max_size=rows)))
    lo, hi = r.joint_low[:1].repeat(cols), r.joint_high[:1].repeat(cols)
    if cols == n:
        lo, hi = r.joint_low, r.joint_high
    wp = lo + frac.reshape(rows, cols) * (hi - lo) if rows else np.zeros((0, cols))
    if rows and draw(st.integers(0, 3)) == 0:  # a waypoint past a limit, or not finite
        i, j = draw(st.integers(0, rows - 1)), draw(st.integers(0, cols - 1))
        wp[i, j] += draw(st.sampled_from([-1.0, -0.01, 0.01, 1.0, *fs.NON_FINITE]))
    speed = draw(_mostly(st.floats(0.2, 1.0), st.sampled_from([0.0, -0.1, 1.5, 1e-300, *fs.NON_FINITE])))
    hold = draw(_mostly(st.floats(0.0, 0.5), st.sampled_from([0.0, -0.1, -5.0, 1e300, *fs.NON_FINITE])))
    return name, wp, speed, hold


@_profiles("waypoints")
def test_reference_from_waypoints_is_followable_or_a_sim_error(n_examples):
    """``reference_from_waypoints`` on waypoint arrays of any row and column count, past the joint
    limits, with NaN / inf, and any speed and hold: a reference inside the joint, velocity and
    acceleration limits, or ``SimError``."""

    @_fuzz("waypoints", n_examples, waypoint_cases())
    def prop(case):
        name, wp, speed, hold = case
        r = robot(name)
        shape_ok = wp.ndim == 2 and len(wp) >= 1 and wp.shape[1] == len(r.joint_low) and np.isfinite(wp).all()
        inside = shape_ok and _inside(name, wp)
        # (1e300 s of rest is no reference either: sim.reference.MAX_REFERENCE_SAMPLES caps its length)
        hold_ok = fs.finite_at_least(hold, 0.0) and hold <= 1e3
        expected = inside and 0 < speed <= 1 and speed > 1e-6 and hold_ok
        try:
            ref = reference_from_waypoints(r, wp, speed=speed, hold_s=hold)
        except SimError:
            assert not expected, "refused followable waypoints"
            STATS["waypoints"]["refused"] += 1
            return
        assert expected, "accepted waypoints it must refuse"
        check_reference(ref, name, speed, wp[0], wp[-1])
        STATS["waypoints"]["built"] += 1

    prop()


@st.composite
def make_reference_cases(draw: Any) -> tuple[str, dict[str, Any]]:
    name = draw(st.sampled_from(ROBOT_NAMES))
    fields = {
        "n_waypoints": _mostly(st.integers(1, 3), st.sampled_from([0, -1, 2.0, True, "2", None])),
        "seed": _mostly(st.integers(0, 2**32), st.sampled_from([-1, 1.5, "a", None])),
        "speed": _mostly(st.floats(0.2, 1.0), st.sampled_from([0.0, -0.5, 1.5, *fs.NON_FINITE])),
        "margin": _mostly(st.floats(0.0, 0.5), st.sampled_from([-0.1, -3.0, 0.5, 0.6, 5.0, *fs.NON_FINITE])),
        "hold_s": _mostly(st.floats(0.0, 0.5), st.sampled_from([-1.0, *fs.NON_FINITE])),
    }
    return name, draw(st.fixed_dictionaries({}, optional=fields))


@_profiles("make_reference")
def test_make_reference_is_followable_or_a_sim_error(n_examples):
    """``make_reference`` with any waypoint count, seed, speed, margin and hold: a reference from
    home inside the robot's limits, or ``SimError``."""

    @_fuzz("make_reference", n_examples, make_reference_cases())
    def prop(case):
        name, kw = case
        r = robot(name)
        n_ok = fs.is_count(kw.get("n_waypoints", 4), 1)
        speed = kw.get("speed", 0.3)
        speed_ok = 0 < speed <= 1
        seed = kw.get("seed", 0)
        seed_ok = seed is None or fs.is_count(seed, 0)
        margin = kw.get("margin", 0.15)
        margin_ok = fs.is_real(margin) and 0 <= margin < 0.5  # (0.5 would leave no range to draw from)
        hold_ok = fs.finite_at_least(kw.get("hold_s", 0.2), 0.0)
        expected = n_ok and speed_ok and seed_ok and margin_ok and hold_ok
        try:
            ref = make_reference(r, **kw)
        except SimError:
            assert not expected, "refused valid arguments"
            STATS["make_reference"]["refused"] += 1
            return
        assert expected, "accepted arguments it must refuse"
        check_reference(ref, name, speed, r.home, None)
        STATS["make_reference"]["built"] += 1

    prop()


# ============================================================================ configs
def _count_field(value: Any, low: int = 1) -> str:
    if fs.is_count(value, low):
        return "ok"
    if isinstance(value, (bool, np.bool_)):
        return "either"  # (True is 1 to Python: a config may take it)
    return "bad" if fs.is_real(value) else "type"


def _number_field(value: Any, low: float, strict: bool, allow_inf: bool = False) -> str:
    if isinstance(value, (bool, np.bool_)):
        return "either"
    if not fs.is_real(value):
        return "type"
    if math.isnan(value) or (value < low if not strict else value <= low):
        return "bad"
    if math.isinf(value):
        return "either" if allow_inf else "bad"
    return "ok"


def _choice_field(value: Any, choices: tuple) -> str:
    return "ok" if isinstance(value, str) and value in choices else "bad"


def _expected(verdicts: dict[str, str]) -> str:
    """'build', 'value_error' (ValueError due), 'error' (ValueError or TypeError due: a value of
    another type) or 'either' (built or ValueError)."""
    v = set(verdicts.values())
    if "type" in v:
        return "error"
    if "bad" in v:
        return "value_error"
    return "either" if "either" in v else "build"


def _construct(prop: str, build, expected: str):
    """``build()`` checked against ``expected``; the object, or None when it was refused."""
    allowed = (ValueError, TypeError) if expected == "error" else ValueError
    try:
        obj = build()
    except allowed:
        assert expected != "build", "refused a valid config"
        STATS[prop]["refused"] += 1
        return None
    assert expected in ("build", "either"), "accepted an invalid config"
    STATS[prop]["built"] += 1
    return obj


@st.composite
def _some_of(draw: Any, fields: dict[str, st.SearchStrategy[Any]], most: int = 4) -> dict[str, Any]:
    """Up to ``most`` of ``fields`` with values (the rest keep their defaults)."""
    keys = draw(st.lists(st.sampled_from(sorted(fields)), max_size=most, unique=True))
    return {k: draw(fields[k]) for k in keys}


def _clean_step(name: str, c: Any, k: int) -> np.ndarray:
    ref = base_reference(name)
    return assert_command(c.act(typical_obs(name), ref.window(k, c.lookahead)), name)


MPC_FIELDS = {
    "horizon": fs.counts(6),
    "max_iterations": fs.counts(3),
    "sqp_iterations": fs.counts(2),
    "qp_max_iterations": fs.counts(8),
    "solver": st.sampled_from(["ilqr", "qp", "ILQR", "", None, 1]),
    "warm_start": st.sampled_from([*WARM_STARTS, "cold", None]),
    "effort_reference": st.sampled_from([*EFFORT_REFERENCES, "x", None]),
    **{
        f: fs.maybe_wrong_type(fs.numbers(-10, 1e6))
        for f in ("position_weight", "velocity_weight", "terminal_factor", "effort_weight", "rate_weight")
    },
    "rate_limit": st.one_of(st.none(), fs.numbers(-1, 10)),
    "time_budget_s": st.one_of(st.none(), fs.numbers(-1, 1)),
    "jump_threshold": fs.maybe_wrong_type(fs.numbers(-1, 10)),
}


def _mpc_verdicts(kw: dict[str, Any]) -> dict[str, str]:
    out = {}
    for f, v in kw.items():
        if f in ("horizon", "max_iterations", "sqp_iterations", "qp_max_iterations"):
            out[f] = _count_field(v)
        elif f == "solver":
            out[f] = _choice_field(v, ("ilqr", "qp"))
        elif f == "warm_start":
            out[f] = _choice_field(v, WARM_STARTS)
        elif f == "effort_reference":
            out[f] = _choice_field(v, EFFORT_REFERENCES)
        elif f in ("rate_limit", "time_budget_s") and v is None:
            out[f] = "ok"
        elif f == "rate_limit":
            out[f] = _number_field(v, 0.0, strict=True, allow_inf=True)
        elif f in ("time_budget_s", "jump_threshold"):
            out[f] = _number_field(v, 0.0, strict=True)
        else:
            out[f] = _number_field(v, 0.0, strict=False)
    return out


@_profiles("mpc_config")
def test_mpc_config_is_refused_or_gives_an_mpc_that_commands(n_examples):
    """``MPCConfig`` with any field values (0, negatives, NaN, inf, bools, numpy scalars, strings):
    ``ValueError`` (``TypeError`` for a value of another type), or a config whose MPC on the
    shipped hydraulic model sends valid commands."""

    @_fuzz("mpc_config", n_examples, _some_of(MPC_FIELDS))
    def prop(kw):
        cfg = _construct("mpc_config", lambda: MPCConfig(**kw), _expected(_mpc_verdicts(kw)))
        if cfg is None:
            return
        mpc = MPC(model("hydraulic"), config=cfg)
        for k in range(2):
            _clean_step("hydraulic", mpc, k)
        STATS["mpc_config"]["commands"] += 2

    prop()


SUPERVISOR_FIELDS = {
    "enter_error": fs.maybe_wrong_type(fs.numbers(-1, 1)),
    "leave_error": fs.maybe_wrong_type(fs.numbers(-1, 1)),
    "leave_steps": fs.maybe_wrong_type(fs.counts(50)),
    "on_mismatch": st.booleans(),
    "fallback_patience": st.one_of(st.none(), fs.maybe_wrong_type(fs.counts(60))),
    "distrust_factor": fs.maybe_wrong_type(fs.numbers(-1, 10)),
}


@_profiles("supervisor_config")
def test_supervisor_config_is_refused_or_gives_a_supervisor_that_commands(n_examples):
    """``SupervisorConfig`` of any values: ``ValueError`` (``TypeError`` for another type) unless
    ``0 < leave_error <= enter_error`` are finite, ``leave_steps`` and ``fallback_patience`` (or
    None) are integers >= 1 and ``distrust_factor`` is finite >= 1; a built one supervises the MPC
    with computed torque and sends valid commands."""

    @_fuzz("supervisor_config", n_examples, _some_of(SUPERVISOR_FIELDS, 3))
    def prop(kw):
        enter, leave = kw.get("enter_error", 0.03), kw.get("leave_error", 0.02)
        patience = kw.get("fallback_patience", 50)
        verdicts = {
            "enter_error": _number_field(enter, 0.0, strict=True),
            "leave_error": _number_field(leave, 0.0, strict=True),
            "leave_steps": _count_field(kw.get("leave_steps", 40)),
            "fallback_patience": "ok" if patience is None else _count_field(patience),
            "distrust_factor": _number_field(kw.get("distrust_factor", 2.0), 1.0, strict=False),
        }
        if all(fs.is_real(v) for v in (enter, leave)) and not leave <= enter:
            verdicts["order"] = "bad"
        cfg = _construct("supervisor_config", lambda: SupervisorConfig(**kw), _expected(verdicts))
        if cfg is None:
            return
        sup = Supervisor(controller("hydraulic", "mpc", "cfg"), controller("hydraulic", "ct", "cfg"), cfg)
        for k in range(3):
            _clean_step("hydraulic", sup, k)
        STATS["supervisor_config"]["commands"] += 3

    prop()


TRAIN_FIELDS = {
    "epochs": fs.maybe_wrong_type(fs.counts(60)),
    "batch_size": fs.maybe_wrong_type(fs.counts(64)),
    "lr": fs.maybe_wrong_type(fs.numbers(-1, 1)),
    "grad_clip": fs.maybe_wrong_type(fs.numbers(-1, 10)),
    "imputation": fs.maybe_wrong_type(fs.numbers(-1, 2)),
    "keep_first": fs.maybe_wrong_type(fs.counts(10)),
    "patience": fs.maybe_wrong_type(fs.counts(20)),
    "max_minutes": fs.maybe_wrong_type(fs.numbers(-1, 10)),
    "seed": st.one_of(st.integers(-(2**31), 2**31), st.sampled_from([1.5, "0", None, True])),
    "variance_weight": fs.maybe_wrong_type(fs.numbers(-1, 10)),
    "rollout_steps": fs.maybe_wrong_type(fs.counts(10)),
    "rollout_weight": fs.maybe_wrong_type(fs.numbers(-1, 10)),
}


def _train_verdicts(kw: dict[str, Any]) -> dict[str, str]:
    out = {}
    for f, v in kw.items():
        if f in ("epochs", "batch_size", "patience"):
            out[f] = _count_field(v, 1)
        elif f in ("keep_first", "rollout_steps"):
            out[f] = _count_field(v, 0)
        elif f == "seed":
            out[f] = _count_field(v, -(2**63))
        elif f == "lr":
            out[f] = _number_field(v, 0.0, strict=True)
        elif f in ("grad_clip", "max_minutes"):
            out[f] = _number_field(v, 0.0, strict=True, allow_inf=True)
        elif f == "imputation":
            out[f] = _number_field(v, 0.0, strict=False)
            if out[f] == "ok" and not v < 1:
                out[f] = "bad"
        else:
            out[f] = _number_field(v, 0.0, strict=False)
    return out


@_profiles("train_config")
def test_train_config_is_refused_unless_every_field_is_usable(n_examples):
    """``TrainConfig`` with any field values: counts are integers (``epochs``, ``batch_size``,
    ``patience`` >= 1; ``keep_first``, ``rollout_steps`` >= 0), ``lr`` finite > 0, ``grad_clip``
    and ``max_minutes`` > 0, ``imputation`` in [0, 1), weights finite >= 0; else ``ValueError``
    (``TypeError`` for another type)."""

    @_fuzz("train_config", n_examples, _some_of(TRAIN_FIELDS))
    def prop(kw):
        cfg = _construct("train_config", lambda: TrainConfig(**kw), _expected(_train_verdicts(kw)))
        if cfg is not None:
            assert dataclasses.asdict(cfg).keys() == {f.name for f in dataclasses.fields(TrainConfig)}

    prop()


# ============================================================================ make_robot
def _override_values(default: Any) -> st.SearchStrategy[Any]:
    if isinstance(default, tuple):
        n = len(default)
        scaled = st.sampled_from([1.0, 0.5, 2.0, 0.0, -1.0]).map(lambda f: tuple(f * v for v in default))
        return st.one_of(
            scaled,
            scaled.map(list),
            st.sampled_from([default[:-1], default + (1.0,), (fs.NAN,) * n, (fs.INF,) * n, "abc", 1.0, None]),
            st.just(np.asarray(default)),
        )
    if isinstance(default, str):
        return st.sampled_from([default, "nope.json", "", 5])
    return st.one_of(
        st.sampled_from([1.0, 0.5, 2.0, 0.0, -1.0, 1e6]).map(lambda f: f * default if default else f),
        st.sampled_from([*fs.NON_FINITE, "abc", None, True, [1.0], np.float64(default), np.int64(1)]),
    )


DT_VALUES = (0.001, 0.002, 0.005, 0.01, 0.02, 0.0015, 0.03, 0.0, -0.01, fs.NAN)
TIMESTEP_VALUES = (0.001, 0.0005, 0.002, 0.0025, 1e-6, 0.0, -0.001, fs.NAN, fs.INF)


@st.composite
def robot_cases(draw: Any) -> tuple[Any, dict[str, Any]]:
    name = draw(st.sampled_from([*ROBOT_NAMES] * 6 + ["Panda", "", "quadrotor", None, 5]))
    if name not in ROBOTS:
        return name, {}
    cls = ROBOTS[name][0]
    fields = {f.name: getattr(cls(), f.name) for f in dataclasses.fields(cls)}
    keys = draw(st.lists(st.sampled_from([*fields, "bogus"]), max_size=3, unique=True))
    overrides = {}
    for key in keys:
        if key == "dt":
            overrides[key] = draw(st.sampled_from(DT_VALUES))
        elif key == "timestep":
            overrides[key] = draw(st.sampled_from(TIMESTEP_VALUES))
        elif key == "bogus":
            overrides[key] = 1.0
        else:
            overrides[key] = draw(_override_values(fields[key]))
    return name, overrides


@_profiles("make_robot")
def test_make_robot_builds_a_working_robot_or_raises_a_sim_error(n_examples):
    """``make_robot`` with unknown names, unknown overrides and override values of every kind
    (scaled, zero, negative, NaN, inf, strings, wrong lengths, numpy scalars): ``SimError``
    (``UnknownRobotError``, ``OverrideError``), or a robot with ordered joint limits, its home
    inside them and at most ``MAX_SUBSTEPS`` physics steps per control step, that resets to a
    finite observation and steps (or reports ``SimError``)."""

    @_fuzz("make_robot", n_examples, robot_cases())
    def prop(case):
        name, overrides = case
        try:
            r = make_robot(name, **overrides)
        except SimError as exc:
            assert "\n" not in str(exc), f"a message of several lines: {exc}"
            STATS["make_robot"]["refused"] += 1
            return
        assert name in ROBOTS and "bogus" not in overrides, "built a robot from an unknown name or override"
        for key in overrides:
            value = overrides[key]
            assert not (fs.is_real(value) and not math.isfinite(value)), f"accepted {key}={value}"
        STATS["make_robot"]["built"] += 1
        assert (r.joint_low < r.joint_high).all(), "a robot with crossed joint limits"
        assert ((r.home >= r.joint_low) & (r.home <= r.joint_high)).all(), "a robot whose home is outside its limits"
        assert 1 <= r.n_substeps <= MAX_SUBSTEPS, f"{r.n_substeps} physics steps per control step"
        obs = np.asarray(r.reset(0))
        assert obs.shape == (r.obs_dim,) and np.isfinite(obs).all(), "a reset to a non-finite observation"
        try:
            obs = r.step((r.action_low + r.action_high) / 2)
        except SimError:
            return
        assert np.isfinite(obs).all()

    prop()


# ============================================================================ checkpoints
SMALL_CHECKPOINTS = ("hydraulic_ffnn", "hydraulic_acrkn")


def _base(stem: str) -> tuple[bytes, dict[str, Any]]:
    path = PRETRAINED_DIR / f"{stem}.pt"
    return _cached(("ckpt", stem), lambda: (path.read_bytes(), torch.load(path, map_location="cpu", weights_only=True)))


def _tensor(values: list[float]) -> torch.Tensor:
    return torch.tensor(values, dtype=torch.float32)


def _mutate_tensor(draw: Any, t: Any) -> Any:
    if not isinstance(t, torch.Tensor):
        return draw(fs.plain_values(_tensor))
    how = draw(st.sampled_from(["non_finite", "shape", "dtype", "scale", "plain", "zero"]))
    t = t.clone()
    if how == "non_finite" and t.numel():
        t.view(-1)[draw(st.integers(0, t.numel() - 1))] = draw(st.sampled_from(fs.NON_FINITE))
    elif how == "shape":
        t = draw(st.sampled_from([t.reshape(-1), t[..., :1], torch.zeros(1), torch.zeros(0), t.unsqueeze(0)]))
    elif how == "dtype":
        t = t.to(draw(st.sampled_from([torch.float64, torch.float16, torch.int64, torch.bool, torch.complex64])))
    elif how == "scale":
        t = t * draw(st.sampled_from([1e30, -1e30, 0.0, -1.0]))
    elif how == "zero":
        t = torch.zeros_like(t)
    else:
        return draw(fs.plain_values(_tensor))
    return t


def _mutate(draw: Any, payload: dict[str, Any]) -> dict[str, Any]:
    """A crafted payload: the real one with 1-3 random changes (a header, a config field, a
    weight, a metadata entry set, dropped or added)."""
    payload = copy.deepcopy(payload)
    for _ in range(draw(st.integers(1, 3))):
        where = draw(st.sampled_from(["top", "config", "config", "state_dict", "state_dict", "metadata", "metadata"]))
        holder = payload if where == "top" else payload.get(where)
        if not isinstance(holder, dict):
            continue
        keys = sorted(holder, key=str) + ["zz_extra"]
        key = draw(st.sampled_from(keys))
        if draw(st.integers(0, 4)) == 0:
            holder.pop(key, None)
            continue
        if where == "state_dict":
            holder[key] = _mutate_tensor(draw, holder.get(key))
        elif where == "top" and key in ("format", "version", "model_type"):
            special = {
                "format": ["acrkn-mpc-model ", "", None, ["acrkn-mpc-model"]],
                "version": [0, 2, "1", 1.0, True, None, torch.tensor([1, 1]), torch.tensor(1), [1]],
                "model_type": ["lstm", "", None, ["acrkn"], {"a": 1}, torch.tensor(1), "ACRKN"],
            }[key]
            holder[key] = draw(st.sampled_from(special))
        else:
            holder[key] = draw(fs.plain_values(_tensor))
    return payload


SETTINGS_CONTENTS = st.one_of(
    st.none(),
    st.none(),
    st.none(),
    st.binary(max_size=64),
    st.text(max_size=40).map(str.encode),
    fs.plain_values().map(lambda v: json.dumps(v).encode()),
    st.sampled_from([b"[" * 100_000, b'{"mpc": {"horizon": 3}}', b'{"mpc": 3}', b'{"x": {}}', b"\xff\xfe"]),
)


@st.composite
def checkpoint_cases(draw: Any) -> tuple[bytes, bytes | None, str]:
    stem = draw(st.sampled_from(SMALL_CHECKPOINTS))
    raw, payload = _base(stem)
    kind = draw(
        st.sampled_from(["bytes", "truncated", "flipped", "crafted", "crafted", "crafted", "evil", "real", "real"])
    )
    if kind == "bytes":
        data = draw(st.sampled_from([b"", b"PK\x03\x04", b"\x80\x02"])) + draw(st.binary(max_size=2048))
    elif kind == "truncated":
        data = raw[: draw(st.integers(0, len(raw) - 1))]
    elif kind == "flipped":
        buf = bytearray(raw)
        for _ in range(draw(st.integers(1, 8))):
            buf[draw(st.integers(0, len(buf) - 1))] ^= draw(st.integers(1, 255))
        data = bytes(buf)
    elif kind == "real":
        data = raw
    else:
        crafted = _mutate(draw, payload) if kind == "crafted" else copy.deepcopy(payload)
        if kind == "evil":
            where = draw(st.sampled_from(["payload", "metadata", "state_dict", "raw"]))
            if where == "raw":
                crafted = {"format": crafted["format"], "x": fs.Evil()}
                return pickle.dumps(crafted, protocol=draw(st.integers(0, 5))), None, "evil raw pickle"
            if where == "payload":
                crafted = fs.Evil()
            else:
                crafted[where]["zz"] = fs.Evil()
            kind = f"evil in {where}"
        buf = io.BytesIO()
        torch.save(crafted, buf)
        data = buf.getvalue()
    return data, draw(SETTINGS_CONTENTS), kind


def check_loaded(m: Any) -> None:
    """A usable model: typed sizes, finite weights, positive normaliser scales, a forward pass."""
    assert isinstance(m, SequenceModel)
    assert fs.is_count(m.obs_dim) and fs.is_count(m.act_dim), (m.obs_dim, m.act_dim)
    for key, value in m.state_dict().items():
        if value.is_floating_point():
            assert torch.isfinite(value).all(), f"{key} not finite"
        if key.startswith("normalizer.") and key.endswith("_std"):
            assert (value > 0).all(), f"{key} not > 0"
    assert isinstance(m.metadata, dict)
    with torch.no_grad():
        out = m(
            m.normalizer.obs_mean.reshape(1, 1, -1).repeat(1, 3, 1),
            m.normalizer.act_mean.reshape(1, 1, -1).repeat(1, 3, 1),
        )
    for name, value in out._asdict().items():
        assert value is None or torch.isfinite(value).all(), f"the loaded model's {name} is not finite"


@_profiles("checkpoints")
def test_checkpoints_load_as_usable_models_or_raise_checkpoint_error(n_examples, tmp_path):
    """Random bytes, truncated and bit-flipped real checkpoints, ``torch.save`` of crafted payloads
    (headers, configs, weights, metadata changed or dropped), pickles that would run code, each
    with a settings file of random content beside it, through ``SequenceModel.load``,
    ``load_model`` and ``load_pretrained``: a usable model or ``CheckpointError`` (without torch's
    advice to load with ``weights_only=False``); nothing unpickled runs."""

    @_fuzz(
        "checkpoints",
        n_examples,
        checkpoint_cases(),
        st.sampled_from(["SequenceModel.load", "load_model", "load_pretrained"]),
    )
    def prop(case, loader):
        data, settings_text, kind = case
        path = tmp_path / "fuzz_acrkn.pt"
        path.write_bytes(data)
        beside = tmp_path / "fuzz_acrkn.settings.json"
        beside.unlink(missing_ok=True)
        if settings_text is not None:
            beside.write_bytes(settings_text)
        load = {
            "SequenceModel.load": lambda: SequenceModel.load(path),
            "load_model": lambda: load_model(path),
            "load_pretrained": lambda: load_pretrained("fuzz", "acrkn", directory=tmp_path),
        }[loader]
        try:
            m = load()
        except CheckpointError as exc:
            advice = str(exc).replace(" ", "").replace("`", "")
            assert "weights_only=False" not in advice and "weights_onlysettoFalse" not in advice, "torch's advice"
            STATS["checkpoints"]["refused"] += 1
        else:
            check_loaded(m)
            STATS["checkpoints"]["loaded"] += 1
        assert not fs.PWNED, f"unpickling ran code ({kind}): {fs.PWNED}"

    prop()


NAME_ALPHABET = st.characters(codec="utf-8", categories=["L", "N"], include_characters="_-./\\ \x00é")


@_profiles("pretrained_names")
def test_pretrained_names_load_a_shipped_model_or_raise_checkpoint_error(n_examples):
    """``load_pretrained(name, kind)`` with typos, paths (``../x``, ``a/b``, ``a\\b``), NUL bytes,
    300-character names and non-strings: the shipped model of that name, or ``CheckpointError``."""
    shipped = set(available())
    names = sorted({s.rsplit("_", 1)[0] for s in shipped})
    junk = ["Panda", "quadrotor", "", ".", "..", "../panda", "panda/..", "a\\b", "pa\x00nda", "a" * 300, "panda.pt"]

    @_fuzz(
        "pretrained_names",
        n_examples,
        st.one_of(st.sampled_from(names + junk), st.text(NAME_ALPHABET, max_size=12), st.sampled_from([None, 5, b"x"])),
        st.one_of(st.sampled_from(["acrkn", "ffnn", "lstm", "", "../acrkn", "b" * 300, None]), st.text(max_size=6)),
    )
    def prop(name, kind):
        try:
            m = load_pretrained(name, kind)
        except CheckpointError as exc:
            assert f"{name}_{kind}" not in shipped, f"refused the shipped {name}_{kind}: {exc}"
            assert "weights_only=False" not in str(exc)
            STATS["pretrained_names"]["refused"] += 1
            return
        assert f"{name}_{kind}" in shipped and m.metadata.get("robot") == name
        STATS["pretrained_names"]["loaded"] += 1

    prop()


# ============================================================================ command line
def _subparsers() -> dict[str, Any]:
    import argparse

    action = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    return dict(action.choices)


@contextlib.contextmanager
def no_work():
    """Every way a sub-command starts its work fails the test instead (a guard: the argv
    strategies are built never to get there)."""

    def started(*args, **kwargs):
        raise AssertionError("the command started its work before refusing its arguments")

    import acrkn_mpc.cli as cli
    import acrkn_mpc.mpc_collect
    import learned_models.data
    import learned_models.pretrained
    import sim

    threads = torch.get_num_threads()
    with pytest.MonkeyPatch.context() as mp:
        for module, attr in (
            (learned_models.data, "load_dataset"),
            (sim, "collect_episodes"),
            (acrkn_mpc.mpc_collect, "collect_mpc_episodes"),
            (learned_models.pretrained, "load_model"),
            (SequenceModel, "load"),
        ):
            mp.setattr(module, attr, started)
        for name in ("demo", "bench"):  # (no check of theirs runs before the work)
            mp.setattr(importlib.import_module(f"{cli.__name__}.{name}"), "run", started)
        try:
            yield
        finally:
            torch.set_num_threads(threads)


def run_cli(argv: list[str]) -> tuple[Any, str, str]:
    """``main(argv)``: (exit code or return value, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = cli_main(argv)
        except SystemExit as exc:
            code = exc.code
    return code, out.getvalue(), err.getvalue()


USAGE_LINE = re.compile(r"^acrkn-mpc( [a-z]+)?: error: \S")


@st.composite
def usage_error_argv(draw: Any) -> tuple[list[str], list[str]]:
    """An argv with at least one chunk the parser refuses, and the words its error may name."""
    parsers = _subparsers()
    command = draw(st.sampled_from([*parsers, *parsers, "quadrotor", ""]))
    if command not in parsers:
        return [command] if command else [], ["COMMAND", "invalid choice", "required"]
    options = fs.options_of(parsers[command])
    chunks = [draw(fs.valid_chunk(o)) for o in draw(st.lists(st.sampled_from(options), max_size=5))]
    bad, names = [], ["unrecognized arguments", "required", "expected", "invalid"]
    for _ in range(draw(st.integers(1, 2))):
        chunk, word = draw(fs.invalid_chunk(options))
        bad.append(chunk)
        names.append(word)
    chunks = draw(st.permutations(chunks + bad))
    positional = []
    if command == "evaluate" and draw(st.integers(0, 4)):
        positional = ["ckpt.pt"]
    argv = [command, *positional, *[t for c in chunks for t in c]]
    return argv, names + [t for c in chunks for t in c if t.startswith("--")]


@_profiles("cli_usage")
def test_cli_usage_errors_exit_2_with_one_line(n_examples):
    """``acrkn-mpc`` with an unknown command, or a sub-command's options with random valid values
    plus at least one refused value, too few values, an unknown option or a value for a flag:
    exit status 2, nothing on stdout, the usage and one ``acrkn-mpc CMD: error: ...`` line naming
    the problem on stderr, no traceback; no work starts."""

    @_fuzz("cli_usage", n_examples, usage_error_argv())
    def prop(case):
        argv, names = case
        with no_work():
            code, out, err = run_cli(argv)
        assert code == 2, f"exit {code!r} for {argv}: {err[-300:]}"
        assert out == "" and "Traceback" not in err
        lines = [line for line in err.splitlines() if line.strip()]
        assert lines and USAGE_LINE.match(lines[-1]), f"last stderr line {lines[-1:]}"
        assert sum(": error:" in line for line in lines) == 1
        assert any(word in lines[-1] for word in names), f"{lines[-1]!r} names none of {names}"
        STATS["cli_usage"]["exit_2"] += 1

    prop()


def _safe_chunks(draw: Any, parser: Any, skip: tuple[str, ...]) -> list[str]:
    """Options with values the parser accepts (none that looks like an option)."""
    options = [
        dataclasses.replace(o, valid=tuple(v for v in o.valid if v.strip() and not v.startswith("-")))
        for o in fs.options_of(parser, skip=skip + ("--threads", "--no-progress"))
    ]
    options = [o for o in options if o.flag_only or o.valid]
    chosen = draw(st.lists(st.sampled_from(options), max_size=4, unique_by=lambda o: o.flag))
    return [t for o in chosen for t in draw(fs.valid_chunk(o))]


PATHS = ("--out", "--json", "--plot", "--data", "--pam-file")  # (never a path a check might create)


@st.composite
def checked_argv(draw: Any) -> list[str]:
    """A command line the parser accepts and the sub-command refuses before any work."""
    parsers = _subparsers()
    case = draw(st.sampled_from(["ks", "ks_eval", "needs_mpc_model", "start_with_mpc", "mpc_with_pd_only"]))
    if case in ("ks", "ks_eval"):
        command = "train" if case == "ks" else "evaluate"
        window = draw(st.integers(1, 60))
        ks = draw(st.lists(st.integers(1, 80), min_size=1, max_size=3))
        ks.append(draw(st.integers(max(window - 4, 1), window + 80)))  # (MIN_CONTEXT = 5)
        head = [command] + (["ckpt.pt"] if command == "evaluate" else [])
        args = ["--window", str(window), "--ks", *map(str, ks)]
        return head + _safe_chunks(draw, parsers[command], ("--window", "--ks") + PATHS) + args
    skip = ("--mpc-model", "--references", "--run-steps", "--mpc", "--start", "--override", "--open-loop-share")
    rest = _safe_chunks(draw, parsers["collect"], skip + PATHS)
    if case == "needs_mpc_model":
        extra = draw(st.sampled_from([["--references", "3"], ["--run-steps", "5"], ["--mpc", "horizon=3"]]))
    elif case == "start_with_mpc":
        extra = ["--mpc-model", "m.pt", "--start", draw(st.sampled_from(["home", "random"]))]
    else:
        extra = [
            "--mpc-model",
            "m.pt",
            *draw(st.sampled_from([["--override", "payload_kg=1"], ["--open-loop-share", "0.5"]])),
        ]
    return ["collect", *rest, *extra]


@_profiles("cli_checks")
def test_cli_checks_after_parsing_refuse_with_a_usage_error_before_any_work(n_examples):
    """Command lines the parser accepts but the sub-command refuses (a k-step horizon longer than
    the window, MPC-collection flags without ``--mpc-model``, PD-collection flags with it): a usage
    error like the parser's own (exit status 2, nothing on stdout, the usage and one
    ``acrkn-mpc CMD: error: ...`` line naming a flag, no traceback), before any data is read or any
    episode runs."""

    @_fuzz("cli_checks", n_examples, checked_argv())
    def prop(argv):
        with no_work():
            code, out, err = run_cli(argv)
        assert code == 2, f"{argv}: exit {code!r}: {err[-300:]}"
        assert out == "" and "Traceback" not in err
        lines = [line for line in err.splitlines() if line.strip()]
        assert lines and lines[0].startswith(f"usage: acrkn-mpc {argv[0]} "), lines[:1]
        assert re.match(rf"^acrkn-mpc {argv[0]}: error: \S", lines[-1]), f"last stderr line {lines[-1:]}"
        assert sum(": error:" in line for line in lines) == 1
        assert "--" in lines[-1], f"the message names no flag: {lines[-1]!r}"
        STATS["cli_checks"]["refused"] += 1

    prop()


# ============================================================================ the bugs found, one test each
# (each was a strict xfail of KNOWN_BUGS while it was open; an open one gets ``@_xfail(id)``)
def _xfail(bug: str):
    return pytest.mark.xfail(strict=True, reason=KNOWN_BUGS[bug])


def _window(name: str, rows: int) -> SimpleNamespace:
    w = base_reference(name).window(0, rows - 1)
    return SimpleNamespace(q=w.q.copy(), qd=w.qd.copy(), qdd=w.qdd.copy())


@pytest.mark.parametrize("kind", ["mpc", "ff", "sup"])
@pytest.mark.parametrize("obs", [{"q": 0.0}, object()], ids=["dict", "object"])
def test_an_observation_that_is_not_an_array_is_a_value_error(kind, obs):
    """(Was numpy's TypeError from MPC, InverseFeedForward and Supervisor; PD's was ProblemError.)"""
    c = controller("hydraulic", kind)
    with pytest.raises(ValueError, match="array of"):
        c.act(obs, _window("hydraulic", c.lookahead + 1))


@pytest.mark.parametrize("q", ["x", None])
def test_mpc_window_q_that_is_not_an_array_is_a_problem_error(q):
    """(Found by the window property: was a TypeError, len() of unsized object.)"""
    window = _window("hydraulic", H + 1)
    window.q = q
    with pytest.raises(ProblemError):
        controller("hydraulic", "mpc").act(typical_obs("hydraulic"), window)


def test_mpc_window_with_q_and_qd_of_other_lengths_acts_or_refuses_before_moving():
    """(Found by the window property: was numpy's concatenate ValueError after the belief moved.)"""
    mpc = controller("hydraulic", "mpc")
    mpc.act(typical_obs("hydraulic"), _window("hydraulic", H + 1))
    state = mpc.tracker.state().copy()
    window = _window("hydraulic", H + 1)
    window.q = window.q[:1]
    try:
        assert_command(mpc.act(typical_obs("hydraulic"), window), "hydraulic")
    except ProblemError:
        np.testing.assert_array_equal(mpc.tracker.state(), state)


@pytest.mark.parametrize("name", ["panda", "pam"])
def test_mpc_with_the_inverse_effort_reference_pads_a_short_window(name):
    """(Was the inverse chain's ValueError, after the belief had moved.)"""
    mpc = controller(name, "mpc")
    assert mpc.config.effort_reference == "inverse"
    assert_command(mpc.act(typical_obs(name), _window(name, 2)), name)


def test_a_reference_built_from_lists_gives_windows():
    """(Was a TypeError from window(): the lists were stored as they came.)"""
    ref = Reference(t=[0.0, 0.01], q=[[0.0], [1.0]], qd=[[0.0], [0.0]], qdd=[[0.0], [0.0]], dt=0.01)
    np.testing.assert_array_equal(ref.window(1, 1).q, [[1.0], [1.0]])


@pytest.mark.parametrize("hold", [fs.NAN, fs.INF, -1.0, 1e300])
def test_reference_from_waypoints_refuses_a_bad_hold_with_a_sim_error(hold):
    """(NaN / inf / 1e300 were ValueError / OverflowError, -1 was accepted.)"""
    r = robot("hydraulic")
    with pytest.raises(SimError, match="hold_s"):
        reference_from_waypoints(r, np.vstack([r.home, r.home + 0.1]), hold_s=hold)


def test_reference_from_no_waypoints_is_a_sim_error():
    """(Was an IndexError.)"""
    with pytest.raises(SimError, match="W >= 1"):
        reference_from_waypoints(robot("hydraulic"), np.zeros((0, 3)))


def test_reference_from_waypoints_at_a_tiny_speed_is_a_sim_error():
    """(Was ruckig's RuckigError.)"""
    r = robot("hydraulic")
    with pytest.raises(SimError):
        reference_from_waypoints(r, np.vstack([r.home, r.home + 0.1]), speed=1e-300)


@pytest.mark.parametrize("seed", [-1, 1.5, "a"])
def test_make_reference_refuses_a_bad_seed_with_a_sim_error(seed):
    """(Was numpy's ValueError / TypeError.)"""
    with pytest.raises(SimError, match="seed"):
        make_reference(robot("hydraulic"), seed=seed)


@pytest.mark.parametrize("margin", [0.5, 0.6, fs.NAN, fs.INF])
def test_make_reference_refuses_a_margin_outside_zero_to_a_half_with_a_sim_error(margin):
    """(Was numpy's ValueError / OverflowError; 0.5 would leave no range to draw from.)"""
    with pytest.raises(SimError, match=r"margin must be a fraction of the joint range in \[0, 0\.5\)"):
        make_reference(robot("panda"), margin=margin)
    assert _inside("panda", make_reference(robot("panda"), margin=0.49).q)


@pytest.mark.parametrize("hold", [fs.NAN, fs.INF, -1.0])
def test_make_reference_refuses_a_bad_hold_with_a_sim_error(hold):
    """(NaN / inf were ValueError / OverflowError, -1 was accepted.)"""
    with pytest.raises(SimError, match="hold_s"):
        make_reference(robot("hydraulic"), hold_s=hold)


@pytest.mark.parametrize("value", ["nope.json", 5, ""])
def test_make_robot_refuses_a_missing_parameters_file_with_a_sim_error(value):
    """(Was FileNotFoundError / IsADirectoryError.)"""
    with pytest.raises(SimError, match="parameters_file"):
        make_robot("panda", parameters_file=value)


@pytest.mark.parametrize("timestep", [0.0, 1e-6])
def test_make_robot_refuses_a_zero_or_tiny_physics_step(timestep):
    """(0 was a ZeroDivisionError; 1e-6 was accepted: 5,000 physics steps per control step.)"""
    with pytest.raises(SimError, match="timestep"):
        make_robot("panda", timestep=timestep)


@pytest.mark.parametrize(
    ("overrides", "field"),
    [
        ({"joint_low": (2.0,) * 4}, "joint_low"),
        ({"joint_low": (1.5, 1.2, 1.5, 1.5)}, "joint_low"),
        ({"home": (5.0,) * 4}, "home"),
    ],
    ids=["crossed", "equal", "home"],
)
def test_make_robot_refuses_crossed_limits_and_a_home_outside(overrides, field):
    """(Crossed limits and a home outside were accepted; equal limits were MuJoCo's ValueError.)"""
    with pytest.raises(SimError, match=field):
        make_robot("pam", **overrides)


@pytest.mark.parametrize(
    ("name", "overrides"),
    [
        ("pam", {"link_mass": (-1.0,) * 4}),
        ("pam", {"link_length": (0.0,) * 4}),
        ("hydraulic", {"no_load_speed": (0.0,) * 3}),
    ],
)
def test_make_robot_refuses_non_positive_physical_parameters_with_a_sim_error(name, overrides):
    """(Were MuJoCo's ValueError and a ZeroDivisionError.)"""
    (field,) = overrides
    with pytest.raises(SimError, match=f"{field} must be > 0"):
        make_robot(name, **overrides)


@pytest.mark.parametrize(
    "kw", [{"enter_error": fs.INF}, {"leave_steps": 2.5}, {"leave_steps": fs.NAN}, {"leave_steps": fs.INF}]
)
def test_supervisor_config_refuses_infinite_thresholds_and_fractional_steps(kw):
    """(Found by the config property: these were accepted; fixed alongside.)"""
    with pytest.raises(ValueError):
        SupervisorConfig(**kw)


CLI_LATE = {
    "train --encoder -5": ["train", "--encoder", "-5"],
    "train --decoder 0": ["train", "--decoder", "0"],
    "train --control-hidden -1": ["train", "--control-hidden", "-1"],
    "collect --noise-frac nan": ["collect", "--noise-frac", "nan"],
    "collect --noise-frac -1": ["collect", "--noise-frac", "-1"],
    "collect --noise-cutoff-hz -5": ["collect", "--noise-cutoff-hz", "-5"],
    "collect --open-loop-share 2": ["collect", "--open-loop-share", "2"],
    "collect --speed 0 5": ["collect", "--speed", "0", "5"],
}


@pytest.mark.parametrize("argv", list(CLI_LATE.values()), ids=list(CLI_LATE))
def test_cli_refuses_bad_sizes_and_excitation_before_any_work(argv):
    """(Were type=int / type=float: the mistake surfaced after the data was read or during the
    collection, not as a usage error.)"""
    with no_work():
        code, out, err = run_cli(argv)
    assert code == 2 and USAGE_LINE.match(err.splitlines()[-1]), (code, err[-300:])
    assert argv[1] in err.splitlines()[-1]


# ============================================================================ the slow run's total
@pytest.mark.slow
def test_slow_fuzz_total(request, capsys):
    """The slow suite's count: every property's examples (with ``-m slow``, >= 10,000 in all)."""
    slow = all(STATS[name]["planned"] == n for name, (_, n) in EXAMPLES.items())
    lines = [f"{'property':<20} {'examples':>8}  outcomes"]
    for name in EXAMPLES:
        s = STATS[name]
        outcomes = ", ".join(f"{k} {v}" for k, v in sorted(s.items()) if k not in ("examples", "planned"))
        lines.append(f"{name:<20} {s['examples']:>8}  {outcomes}")
    total = sum(STATS[name]["examples"] for name in EXAMPLES)
    lines.append(f"{'total':<20} {total:>8}")
    with capsys.disabled():
        print("\nfuzz examples run:\n" + "\n".join(lines))
    request.node.user_properties.append(("fuzz_examples", total))
    if slow:
        assert total >= 10_000
