"""The nominal rigid-body model of a robot: the paper's "analytical model" baseline.

Same kinematics and inertia as the plant, one torque motor per joint, none of the unmodelled
effects (no flexibility, friction, actuator lag, muscle activation, valve dynamics, deadzone or
backlash). Where the command is not a torque, the robot's idealised static actuator map turns
commands into torques and back.
"""

from __future__ import annotations

from collections.abc import Callable

import mujoco
import numpy as np

from sim.errors import ActionError

StaticMap = Callable[[np.ndarray, np.ndarray], np.ndarray]


class NominalModel:
    """Forward simulation and inverse dynamics of the nominal rigid-body model.

    Args:
        model: MJCF-compiled rigid model, one hinge and one ``motor`` actuator per joint.
        dt: control period (s).
        action_to_torque: static map ``(action, obs) -> tau``.
        torque_to_action: static map ``(tau, obs) -> action``.
        n_joints: number of joints.
        static_model: optional rigid model whose actuators implement the static map at the
            physics rate (``ctrl = action``, no actuator dynamics); ``predict`` uses it when
            given (needed where the map depends on velocity, which must be integrated
            implicitly), else holds ``action_to_torque`` at the start of each period.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        dt: float,
        action_to_torque: StaticMap,
        torque_to_action: StaticMap,
        n_joints: int,
        static_model: mujoco.MjModel | None = None,
    ) -> None:
        self.model = model
        self.static_model = static_model
        self._static_data = None if static_model is None else mujoco.MjData(static_model)
        self.data = mujoco.MjData(model)
        self.dt = dt
        self.n_joints = n_joints
        self.n_substeps = int(round(dt / model.opt.timestep))
        self._a2t = action_to_torque
        self._t2a = torque_to_action

    def _set(self, q: np.ndarray, qd: np.ndarray) -> None:
        self.data.qpos[:] = q
        self.data.qvel[:] = qd

    def inverse_dynamics(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        """Command that produces joint accelerations ``qdd`` at ``(q, qd)`` (``mj_inverse``).

        Args:
            q, qd, qdd: (n_joints,) or (T, n_joints), rad, rad/s, rad/s^2.

        Returns:
            Action in the robot's command space (via the static map), (d_a,) or (T, d_a).
        """
        q, qd, qdd = (np.asarray(v, dtype=np.float64) for v in (q, qd, qdd))
        if q.ndim == 2:
            return np.stack([self.inverse_dynamics(*row) for row in zip(q, qd, qdd, strict=True)])
        return self._t2a(self.inverse_torque(q, qd, qdd), np.concatenate([q, qd]))

    def inverse_torque(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        """Joint torques (Nm) of the rigid-body inverse dynamics, (n_joints,)."""
        self._set(q, qd)
        self.data.qacc[:] = qdd
        mujoco.mj_inverse(self.model, self.data)
        return self.data.qfrc_inverse.copy()

    def gravity(self, q: np.ndarray) -> np.ndarray:
        """Torques (Nm) that hold the arm at rest at ``q``."""
        return self.inverse_torque(q, np.zeros(self.n_joints), np.zeros(self.n_joints))

    def forward(self, q: np.ndarray, qd: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """Joint accelerations (rad/s^2) under joint torques ``tau`` (Nm)."""
        self._set(q, qd)
        self.data.ctrl[:] = tau
        mujoco.mj_forward(self.model, self.data)
        return self.data.qacc.copy()

    def step_torque(self, obs: np.ndarray, tau: np.ndarray, n_substeps: int | None = None) -> np.ndarray:
        """Integrate ``n_substeps`` physics steps (default: one control period) under ``tau``."""
        n = self.n_joints
        self._set(obs[:n], obs[n:])
        self.data.ctrl[:] = tau
        mujoco.mj_step(self.model, self.data, nstep=n_substeps or self.n_substeps)
        return np.concatenate([self.data.qpos, self.data.qvel])

    def predict(self, obs: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """Open-loop rollout from observation ``obs`` under a command sequence.

        Args:
            obs: initial observation ``[q, qd]``, (d_o,).
            actions: commands, (T, d_a); each is turned into a torque with the static map at
                the observation where it starts and held for one control period.

        Returns:
            Observations after each action, (T, d_o).
        """
        obs = np.asarray(obs, dtype=np.float64)
        actions = np.asarray(actions, dtype=np.float64)
        if obs.shape != (2 * self.n_joints,) or actions.ndim != 2:
            raise ActionError(
                f"predict expects obs ({2 * self.n_joints},) and actions (T, d_a), got {obs.shape} and {actions.shape}"
            )
        out = np.empty((len(actions), obs.size))
        if self.static_model is not None:
            return self._predict_static(obs, actions, out)
        for t, a in enumerate(actions):
            obs = self.step_torque(obs, self._a2t(a, obs))
            out[t] = obs
        return out

    def _predict_static(self, obs: np.ndarray, actions: np.ndarray, out: np.ndarray) -> np.ndarray:
        m, d, n = self.static_model, self._static_data, self.n_joints
        if m is None or d is None:
            raise ActionError("_predict_static needs the static model (static_model=None)")
        mujoco.mj_resetData(m, d)
        d.qpos[:], d.qvel[:] = obs[:n], obs[n:]
        for t, a in enumerate(actions):
            d.ctrl[:] = a
            mujoco.mj_step(m, d, nstep=self.n_substeps)
            out[t, :n], out[t, n:] = d.qpos, d.qvel
        return out

    def site_position(self, site: str, q: np.ndarray) -> np.ndarray:
        """Position (m) of a named site at joint angles ``q`` (forward kinematics)."""
        self.data.qpos[:] = q
        mujoco.mj_kinematics(self.model, self.data)
        return self.data.site(site).xpos.copy()
