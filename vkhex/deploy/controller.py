"""The robot-side controller: 100 Hz ticks with a policy decision every N of them, gait ->
trajectory -> IK -> SMC at 500 Hz.

Two rates, two calls::

    ctrl = Controller.from_bundle(load_bundle("policy.npz"), policy=OnnxPolicy("policy.onnx"))
    ctrl.reset(target_vel)
    every 10 ms:  ctrl.policy_step(sensors)          # a decision every decision_ticks calls
    every  2 ms:  tau = ctrl.substep(q, qd)          # joint torques (or ctrl.last.q_des)

``tick(sensors)`` does both for a loop that runs only at 100 Hz (one policy step, then
the n_substeps low-level steps on the same joint reading).

Decisions (env ``decision``, ``vkhex.robot.hierarchy.decision_ticks``): the policy runs on
the first call after ``reset`` and then on every ``decision_ticks``-th call, holding its
action in between, as the env's step does; with ``obs.window_mean`` its measured parts are
the means of the readings since the last decision (``vkhex.robot.observation.Window``), and
with ``obs.planner_state`` its observation carries the planner's state. A robot starts in
the gait its policy first asks for (env ``initial_gait`` "action"; "random" is a training
distribution and runs as "action" here). The stages are the env's own
(``vkhex.robot``, here on float64 NumPy) in the env's order (``vkhex.sim.env.VkHexEnv.step``):
the action latches a gait command with the heading of the target velocity; every substep
advances the phase clock, evaluates the foot trajectories at the nominal footholds, solves
the IK, differentiates the joint targets by finite difference and runs the joint controller.
What is only the robot's lives here: the two rates, the state between calls, the sensors.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from vkhex import constants, layout
from vkhex.deploy import faults
from vkhex.deploy.policy import Bundle, NumpyPolicy
from vkhex.robot import control, gait, hierarchy, kinematics, observation

PolicyFn = Callable[[np.ndarray], np.ndarray]  # obs [obs_size] -> action [7]


@dataclasses.dataclass(frozen=True)
class Sensors:
    """One 100 Hz reading.

    base_linvel: [3] body-frame linear velocity, m/s (needs an estimator on a robot).
    base_angvel: [3] body-frame angular velocity, rad/s (IMU gyro).
    base_height: body-centre height above the ground, m.
    q: [18] joint angles, rad; qd: [18] joint velocities, rad/s (JOINT_NAMES order).
    target_vel: [3] commanded body-frame velocity, m/s.
    """

    base_linvel: np.ndarray
    base_angvel: np.ndarray
    base_height: float
    q: np.ndarray
    qd: np.ndarray
    target_vel: np.ndarray


@dataclasses.dataclass(frozen=True)
class JointCommand:
    """One low-level step. feet: [6, 3] torso-frame foot targets, m; q_des [18] rad;
    qd_des [18] rad/s; tau [18] N·m. From ``tick`` every field has a leading
    [n_substeps] axis."""

    feet: np.ndarray
    q_des: np.ndarray
    qd_des: np.ndarray
    tau: np.ndarray


class Controller:
    """Stateful controller of one robot; config from the run's ``env`` config section."""

    def __init__(
        self,
        env_config: Mapping[str, Any],
        geometry: kinematics.LegGeometry,
        policy: PolicyFn | None,
        tau_max: np.ndarray | float,
        physics_dt: float,
        sensor_limits: faults.SensorLimits | None = None,
    ):
        self.config = env_config
        self.geometry = geometry
        self.policy = policy
        self.tau_max = faults.check_tau_max(tau_max)
        self.physics_dt = float(physics_dt)
        ctrl_dt = float(env_config["ctrl_dt"])
        self.n_substeps = round(ctrl_dt / self.physics_dt)
        if abs(self.n_substeps * self.physics_dt - ctrl_dt) > 1e-9:
            raise ValueError(f"ctrl_dt {ctrl_dt} is not a multiple of physics_dt {physics_dt}")
        self.hierarchy = hierarchy.Hierarchy.from_config(env_config, geometry, self.physics_dt, np)
        self.gait_params = self.hierarchy.gait
        self.footholds = self.hierarchy.footholds
        self.stance_height = kinematics.stance_height(env_config["kinematics"], geometry, np)
        self.decision_ticks = hierarchy.decision_ticks(env_config)
        self.obs_layout = layout.obs_layout_for(env_config)
        self.window_mean = bool((env_config.get("obs") or {}).get("window_mean", False))
        # faults: the checks of every input and their counters (vkhex.deploy.faults)
        self.faults = faults.Monitor(
            geometry, self.tau_max, ctrl_dt, self.physics_dt, sensor_limits
        )
        self.reset()

    @classmethod
    def from_bundle(
        cls, bundle: Bundle, policy: PolicyFn | None | str = "numpy", **overrides: Any
    ) -> Controller:
        """policy: a callable, None (actions given with set_action), or "numpy"; overrides:
        constructor arguments (tau_max for other servos, sensor_limits)."""
        if policy == "numpy":
            policy = NumpyPolicy(bundle)
        kwargs = {"tau_max": bundle.tau_max, "physics_dt": bundle.physics_dt, **overrides}
        return cls(bundle.env_config, bundle.geometry, policy, **kwargs)

    # ------------------------------------------------------------------ state
    def initial_action(self, gait_name: str | None = None) -> np.ndarray:
        """[7] the rhythmic gait held at reset (config ``initial_gait``; the tripod for
        "random" and "action", which take the first decision's offsets), zero step."""
        name = gait_name or self.config["initial_gait"]
        name = name if name in gait.RHYTHMIC_GAITS else "tripod"
        cmd = gait.rhythmic_command(name, 0.0, np.array([1.0, 0.0]))
        return gait.command_to_action(cmd, self.gait_params)

    def reset(
        self, target_vel: np.ndarray | None = None, initial_gait: str | None = None
    ) -> np.ndarray:
        """Standing start. Returns q_des [18] rad, the pose to put the robot in.

        initial_gait: a rhythmic gait name, or "action" (take the first decision's
        offsets); default the config's. The fault holds start again from their defaults
        (this pose, zero velocities, the command); ``faults.counts`` are kept."""
        self.start_gait = initial_gait or self.config["initial_gait"]
        self.ticks = 0  # policy_step calls since reset
        self.window = observation.window_start(np)
        self.last_action = self.initial_action(initial_gait)
        # faults: holds back to their defaults; a bad command is held at zero
        self.faults.reset(self.stance_height)
        self.command = self.faults.check(
            "target_vel", np.zeros(3) if target_vel is None else target_vel
        )
        self.gait_command = hierarchy.command(self.hierarchy, self.last_action, self.command)
        self.gait_state, self.q_des = hierarchy.start(self.hierarchy, self.gait_command)
        feet = hierarchy.foot_targets(self.hierarchy, self.gait_state)
        self.smc_state = control.smc_init(constants.NUM_JOINTS, np)
        self.faults.set_start(self.q_des, self._state())
        self.last = JointCommand(
            feet, self.q_des, np.zeros_like(self.q_des), np.zeros_like(self.q_des)
        )
        return self.q_des.copy()

    # ------------------------------------------------------------------ 100 Hz
    @staticmethod
    def reading(sensors: Sensors) -> dict[str, np.ndarray]:
        """The measured observation parts (``observation.MEASURED``) of one reading."""
        return {
            "base_linvel": np.asarray(sensors.base_linvel, np.float64),
            "base_angvel": np.asarray(sensors.base_angvel, np.float64),
            "base_height": np.atleast_1d(np.asarray(sensors.base_height, np.float64)),
        }

    def observation(self, sensors: Sensors) -> np.ndarray:
        """[obs_size] policy observation in ``self.obs_layout`` order (float64): the window's
        mean readings (config ``obs.window_mean``, once the window holds one) or this
        reading, the last action, the target velocity, the planner state if the layout
        has it."""
        if self.window_mean and self.window.count > 0:
            parts = dict(observation.window_mean(self.window))
        else:
            parts = self.reading(sensors)
        parts.update(last_action=self.last_action, target_vel=sensors.target_vel)
        if self.obs_layout != layout.OBS_LAYOUT:
            parts.update(observation.planner_parts(self.gait_state))
        return observation.build(parts, self.obs_layout)

    def set_action(self, action: np.ndarray, target_vel: np.ndarray) -> None:
        """Latches a [7] action in [-1, 1] (clipped) until the next decision. The first one
        after a reset with initial gait "action" (or "random") also sets the standing
        legs' phase offsets, as the env's first step does.

        A non-finite action keeps the last one, a bad target_vel its last good value
        (counted in ``faults``)."""
        # faults: both inputs checked (held where bad)
        self._latch(
            self.faults.action(action, self.last_action),
            self.faults.check("target_vel", target_vel),
        )

    def _latch(self, action: np.ndarray, target_vel: np.ndarray) -> None:
        action = np.clip(action, -1.0, 1.0)
        self.command = target_vel
        self.gait_command = hierarchy.command(self.hierarchy, action, self.command)
        if self.ticks == 0 and self.start_gait not in gait.RHYTHMIC_GAITS:
            self.gait_state = gait.rephase(self.gait_state, self.gait_command.offsets)
        self.last_action = action

    def follow_target(self, target_vel: np.ndarray) -> None:
        """Between decisions: the held action toward the current target velocity (its
        heading), as the env re-evaluates the command every tick."""
        self.command = np.asarray(target_vel, np.float64)
        self.gait_command = hierarchy.command(self.hierarchy, self.last_action, self.command)

    def policy_step(self, sensors: Sensors) -> np.ndarray:
        """One 100 Hz tick's policy work: adds the reading to the decision window, and on a
        decision tick runs the policy and latches its action (otherwise holds it).
        Returns the [7] action in force.

        Bad readings are held at their last good values and a non-finite action keeps the
        last one (counted in ``faults``), so the action is always finite."""
        if self.policy is None:
            raise ValueError("this Controller has no policy; call set_action instead")
        sensors = self.faults.sensors(sensors)  # faults: the readings the policy sees, checked
        return self._policy_step(sensors)

    def _policy_step(self, sensors: Sensors) -> np.ndarray:
        if self.ticks > 0:
            self.window = observation.window_add(self.window, self.reading(sensors))
        if self.ticks % self.decision_ticks == 0:
            action = self.policy(self.observation(sensors))
            # faults: a non-finite action (or one the policy held) keeps the last action
            self._latch(
                self.faults.action(action, self.last_action, self.policy), sensors.target_vel
            )
            self.window = observation.window_start(np)
        else:
            self.follow_target(sensors.target_vel)
        self.ticks += 1
        return self.last_action

    # ------------------------------------------------------------------ 500 Hz
    def substep(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """One physics-rate step on joint readings q [18] rad, qd [18] rad/s -> tau [18] N·m.

        The step's targets are kept in ``self.last`` (feet, q_des, qd_des, tau). Bad joint
        readings are held at their last good values; a substep whose torque is not finite
        is skipped and the previous torque sent again (counted in ``faults``).
        """
        q, qd = self.faults.joints(q, qd)  # faults: the joint readings, checked
        return self._substep(q, qd)

    def _state(self) -> tuple:
        return self.gait_state, self.smc_state, self.q_des

    def _substep(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        out = hierarchy.substep(
            self.hierarchy,
            self.gait_state,
            self.smc_state,
            self.q_des,
            self.gait_command,
            q,
            qd,
            self.tau_max,
        )
        # faults: a non-finite result is not taken; the torque within +-tau_max
        state, tau = self.faults.substep(self._state(), (out.gait, out.ctrl, out.q_des), out.tau)
        self.gait_state, self.smc_state, self.q_des = state
        if tau is not None:
            self.last = JointCommand(out.feet, out.q_des, out.qd_des, tau)
        return self.last.tau

    def tick(self, sensors: Sensors) -> JointCommand:
        """policy_step, then n_substeps substeps on sensors.q / sensors.qd (100 Hz loops).

        Each reading is checked once (as in policy_step and substep)."""
        if self.policy is None:
            raise ValueError("this Controller has no policy; call set_action instead")
        sensors = self.faults.sensors(sensors)  # faults: checked once for the whole tick
        q, qd = self.faults.joints(sensors.q, sensors.qd)
        self._policy_step(sensors)
        steps = []
        for _ in range(self.n_substeps):
            self._substep(q, qd)
            steps.append(self.last)
        return JointCommand(
            feet=np.stack([s.feet for s in steps]),
            q_des=np.stack([s.q_des for s in steps]),
            qd_des=np.stack([s.qd_des for s in steps]),
            tau=np.stack([s.tau for s in steps]),
        )
