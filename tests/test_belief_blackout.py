"""A sensor blackout (observations missing for many steps in a row) on the shipped models: the
belief stays finite and inside its bounds however long it lasts, the MPC's diagnostics say it is
stale, the first usable observation restarts it as the first step does, and the MPC plans and
tracks again afterwards."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from acrkn_mpc import MPC, load_pretrained, make_reference, make_robot, run_closed_loop
from acrkn_mpc.belief import BOUND_SIGMAS, RESTART_AFTER, BeliefTracker, ObservationTracker
from acrkn_mpc.demo import SUPERVISOR
from acrkn_mpc.dynamics import FFNNDynamics
from controllers import ComputedTorque, Supervisor
from sim.reference import Reference

PLANNED = ("converged", "max_iterations")  # the statuses of a solve whose plan was sent


def _mid(model) -> np.ndarray:
    return (np.asarray(model.metadata["action_low"]) + np.asarray(model.metadata["action_high"])) / 2


def _typical_obs(model) -> np.ndarray:
    return model.normalizer.obs_mean.double().numpy().copy()


def _cov(tracker: BeliefTracker) -> np.ndarray:
    lat = tracker.belief.latent
    return np.stack([lat.cov_u[0].numpy(), lat.cov_l[0].numpy(), lat.cov_s[0].numpy()])


@pytest.mark.parametrize("robot", ["panda", "pam"])
@pytest.mark.parametrize("length", [10, 100, 1000, 10000])
def test_belief_stays_finite_and_bounded_through_a_blackout_of_any_length(robot, length):
    """Unbounded, the Panda's and pam's beliefs overflowed to inf / NaN after some 500-800
    missing steps (and stayed NaN after the next observation, so the MPC never planned again)."""
    model = load_pretrained(robot)
    mid, obs, nan = _mid(model), _typical_obs(model), np.full(model.obs_dim, np.nan)
    tracker = BeliefTracker(model, mid)
    for _ in range(30):
        tracker.update(obs)
        tracker.applied(mid)
    with np.errstate(over="raise", invalid="raise"):  # no overflow on the way either
        for _ in range(length):
            tracker.update(nan, valid=False)
            tracker.applied(mid)
    cov, initial = _cov(tracker), model.config.initial_cov
    assert np.isfinite(tracker.state()).all() and np.isfinite(cov).all()
    assert (cov[:2] <= initial).all() and (cov[2] ** 2 <= cov[0] * cov[1] + 1e-12).all()
    report = tracker.report()
    assert report["consecutive_missing"] == length and report["missing_observations"] == length
    assert report["belief_stale"] == (length >= RESTART_AFTER)
    tracker.update(obs)  # the first usable observation after it
    assert np.isfinite(tracker.state()).all() and np.isfinite(_cov(tracker)).all()
    report = tracker.report()
    assert report["belief_restarted"] == (length >= RESTART_AFTER)
    assert report["consecutive_missing"] == 0 and not report["belief_stale"]


def test_ffnn_state_stays_finite_through_a_long_blackout():
    """The FFNN baseline's state is its own prediction through a blackout; unclipped, the Panda's
    overflowed to inf after some 4500 steps."""
    model = load_pretrained("panda", "ffnn")
    mid, obs = _mid(model), _typical_obs(model)
    tracker = ObservationTracker(FFNNDynamics(model), mid)
    tracker.update(obs)
    for _ in range(10000):
        tracker.update(np.full_like(obs, np.nan), valid=False)
    std = model.normalizer.obs_std.double().numpy()
    assert np.isfinite(tracker.state()).all()
    assert (np.abs(tracker.state() - obs) <= BOUND_SIGMAS * std + 1e-12).all()
    assert tracker.report()["belief_stale"] and tracker.report()["consecutive_missing"] == 10000
    tracker.update(obs)
    np.testing.assert_array_equal(tracker.state(), obs)
    assert tracker.report()["belief_restarted"] and not tracker.report()["belief_stale"]


@pytest.mark.parametrize("missing", [RESTART_AFTER - 1, RESTART_AFTER])
def test_the_first_observation_after_a_stale_blackout_restarts_the_belief_as_the_first_step_does(missing):
    """From ``RESTART_AFTER`` missing steps in a row the next usable observation is filtered into
    the initial belief (what a fresh tracker does with its first observation); one step fewer
    and the model's prediction through the gap is kept."""
    model = load_pretrained("panda")
    mid = _mid(model)
    obs = _typical_obs(model)
    later = obs + 0.05 * model.normalizer.obs_std.double().numpy()
    fresh = BeliefTracker(model, mid)
    fresh.update(later)
    tracker = BeliefTracker(model, mid)
    for _ in range(30):
        tracker.update(obs)
        tracker.applied(mid)
    for _ in range(missing):
        tracker.update(np.full_like(obs, np.nan), valid=True)  # a NaN observation is missing too
        tracker.applied(mid)
    assert tracker.stale == (missing >= RESTART_AFTER)
    tracker.update(later)
    if missing >= RESTART_AFTER:
        assert tracker.restarted
        np.testing.assert_array_equal(tracker.state(), fresh.state())
        np.testing.assert_array_equal(_cov(tracker), _cov(fresh))
    else:
        assert not tracker.restarted
        assert np.abs(tracker.state() - fresh.state()).max() > 1e-3


def _hold(q: np.ndarray, horizon: int) -> SimpleNamespace:
    q = np.repeat(q[None], horizon + 1, 0)
    return SimpleNamespace(q=q, qd=np.zeros_like(q), qdd=np.zeros_like(q))


def test_mpc_diagnostics_say_the_belief_is_stale_during_a_blackout_and_it_plans_after_it():
    """During a blackout the MPC plans on the prediction (its status is the solve's) and its
    diagnostics count the missing steps in a row and flag the belief stale from
    ``RESTART_AFTER`` on; the first observation after 1000 missing steps restarts the belief and
    the MPC plans from it. Unbounded, the latent mean had overflowed to about 1e83 by then, and so
    did every plan's predicted outputs after it (in a closed loop it went NaN and every later step
    replayed the shifted old plan, status "fallback_shifted_plan")."""
    model = load_pretrained("panda")
    mpc = MPC(model, horizon=15)
    obs = _typical_obs(model)
    window = _hold(obs[:7], mpc.lookahead)
    for _ in range(5):
        mpc.act(obs, window)
    d = mpc.diagnostics
    assert d["consecutive_missing"] == 0 and d["belief_stale"] is False and d["belief_restarted"] is False
    length = 1000
    for k in range(1, length + 1):
        action = mpc.act(np.full_like(obs, np.nan), window, valid=False)
        d = mpc.diagnostics
        assert d["consecutive_missing"] == k and d["missing_observations"] == k
        assert d["belief_stale"] == (k >= RESTART_AFTER)
        assert np.isfinite(action).all()
    for k in range(20):
        action = mpc.act(obs, window)
        d = mpc.diagnostics
        assert d["belief_restarted"] == (k == 0) and d["belief_stale"] is False and d["consecutive_missing"] == 0
        assert d["status"] in PLANNED, (k, d["status"])
        # a plan about the arm held at obs (measured: within 6.7 of it on the first step, 1 after
        # five), not about an overflowed belief
        assert np.abs(d["predicted_outputs"] - obs).max() < 20.0, k
    latent_bound = BOUND_SIGMAS * np.sqrt(model.config.initial_cov)  # (BeliefBounds)
    assert np.abs(mpc.tracker.state()[: 2 * model.config.lod]).max() <= latent_bound


class _Blackout:
    """A controller whose observations are missing (``valid=False``, NaN) on steps ``[a, b)``."""

    def __init__(self, inner, a: int, b: int) -> None:
        self.inner, self.a, self.b = inner, a, b
        self.lookahead = inner.lookahead

    @property
    def diagnostics(self) -> dict:
        return self.inner.diagnostics

    def reset(self) -> None:
        self.inner.reset()
        self.k, self.stale, self.mode = 0, [], []

    def act(self, obs, reference, valid=True):
        dark = self.a <= self.k < self.b
        action = self.inner.act(np.full_like(obs, np.nan) if dark else obs, reference, valid=valid and not dark)
        self.stale.append(bool(self.inner.diagnostics["belief_stale"]))
        self.mode.append(self.inner.diagnostics.get("supervisor_mode", "primary"))
        self.k += 1
        return action


def _held_to(reference: Reference, n: int) -> Reference:
    """``reference`` followed by its last sample held, ``n`` samples in all."""
    pad = max(0, n - len(reference))
    held = lambda x: np.concatenate([x, np.repeat(x[-1:], pad, 0)])  # noqa: E731
    still = lambda x: np.concatenate([x, np.zeros((pad, x.shape[1]))])  # noqa: E731
    t = np.concatenate([reference.t, reference.t[-1] + reference.dt * np.arange(1, pad + 1)])
    return Reference(t, held(reference.q), still(reference.qd), still(reference.qdd), reference.dt)


def _blackout_run(controller, start: int, length: int, after: int, seed: int = 1):
    robot = make_robot("panda")
    n = start + length + after
    reference = _held_to(make_reference(robot, n_waypoints=3, seed=seed), n + 1)
    wrapped = _Blackout(controller(robot), start, start + length)
    result = run_closed_loop(robot, wrapped, reference, n_steps=n, record_states=False)
    q = result.obs[:, robot.position_slice]
    error = np.abs(q - reference.q[: len(q)]).max(axis=1)
    return result, error, wrapped


@pytest.mark.mujoco
def test_panda_mpc_tracks_again_within_1_s_of_a_100_step_blackout():
    """Measured (reference 1, the blackout on steps 200-299, mid-motion): the arm 0.71 rad off at
    its end, below 0.05 rad for good 109 steps (0.55 s) after it (references 2 / 3: 26 / 48),
    0.0099 rad at most over the last 100 steps."""
    model = load_pretrained("panda")
    result, error, run = _blackout_run(lambda robot: MPC(model, horizon=15), 200, 100, 300)
    assert result.error is None
    assert error[:200].max() < 0.01 and error[300] > 0.3  # tracking before, lost in the dark
    assert run.stale[200 + RESTART_AFTER - 1] and not run.stale[200 + RESTART_AFTER - 2] and not run.stale[300]
    assert error[300 + 200 :].max() < 0.05
    assert error[-100:].max() < 0.02


@pytest.mark.mujoco
def test_supervised_panda_mpc_tracks_again_after_a_1000_step_blackout():
    """After 1000 dark steps (5 s) the arm is some 3 rad from the reference, beyond what the MPC
    comes back from on its own (holding a pose, it recovers from 0.5 rad off in every joint in
    about 100 steps and loses the arm from 1 rad off): under the demo's supervisor computed torque
    brings it back and the MPC, its belief restarted, takes over again. Measured (the blackout on
    steps 50-1049, references 1 / 2 / 3, the compiled model step and sweep): the arm 4.8 / 3.9 /
    2.8 rad off at its end, below 0.05 rad for good 359 / 221 / 199 steps after it, the MPC in
    charge again 464 / 281 / 256 steps after it, 0.0041 / 0.0074 / 0.0081 rad at most over the
    last 100 steps. The blind phase is chaotic: with the numpy step (the same numbers to 1e-12 a
    step) reference 1 ends 3.2 rad off and is back for good after 267 steps."""
    model = load_pretrained("panda")

    def supervised(robot):
        return Supervisor(
            MPC(model, horizon=15), ComputedTorque.for_robot(robot), SUPERVISOR, position_slice=robot.position_slice
        )

    result, error, run = _blackout_run(supervised, 50, 1000, 600)
    assert result.error is None
    assert error[1050] > 1.0 and all(run.stale[50 + RESTART_AFTER - 1 : 1050])
    assert error[1050 + 420 :].max() < 0.05
    assert run.mode[1050 + 500 :] == ["primary"] * 100  # the MPC is in charge again
    assert error[-100:].max() < 0.02
