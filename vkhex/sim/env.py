"""The VkHex MJX environment: paper §3's MDP with the whole hierarchy in the step.

One env step is one 100 Hz policy tick. Inside it, ``n_substeps`` physics steps
each run the whole low level as pure JAX (paper Fig. 3):

    action [7] -> gait.action_to_command -> gait.step (phase clock, latching,
    offset slew) -> trajectory.foot_offsets -> kinematics.ik_body -> control
    (SMC or PD) -> torques -> mjx.step

The class follows Brax's ``Env`` contract (``reset(rng) -> State``,
``step(state, action) -> State``, ``sys`` is the MJX model so Brax's
domain-randomization wrapper can swap it), so ``brax.envs.wrappers.training.wrap``
and Brax's trainers run on it unchanged.

Brax's ``AutoResetWrapper`` restores ``pipeline_state`` and ``obs`` from the
first reset state of each env slot, and leaves ``info`` alone. Everything that
must restart with an episode (physics, gait clock, controller integral, the
previous action, the command) therefore lives in ``SimState`` (the
``pipeline_state``); only the RNG lives in ``info``, so every episode still draws
fresh commands, noise and pushes.
"""

from __future__ import annotations

import jax
import jax.numpy as jp
import ml_collections
import mujoco
from brax.envs.base import Env, State
from flax import struct
from mujoco import mjx

from vkhex import constants, layout
from vkhex.robot import control, gait, kinematics, trajectory
from vkhex.sim import randomize, rewards

_GRAVITY = 9.81


def default_config() -> ml_collections.ConfigDict:
    """Everything that defines the task. Paper numbers are the defaults."""
    cfg = ml_collections.ConfigDict()
    cfg.ctrl_dt = 0.01  # s: the policy runs at 100 Hz (paper §4.5)
    cfg.episode_length = 1000  # policy steps (10 s)
    cfg.controller = "smc"  # "smc" (paper eqs. 7-9) or "pd" (baseline)
    cfg.initial_gait = "tripod"  # gait the planner holds until the first action
    # Baseline / diagnostic: a rhythmic gait name fixes duty and phase offsets to that
    # gait, so the policy chooses only the step length (the rest of its action is
    # ignored). None: the paper's task, the policy chooses all seven.
    cfg.fixed_gait = None

    cfg.gait = gait.default_config()
    cfg.trajectory = trajectory.default_config()
    cfg.kinematics = kinematics.default_config()
    cfg.control = control.default_config()
    cfg.reward = rewards.default_config()
    cfg.randomization = randomize.default_config()

    cfg.command = ml_collections.ConfigDict()
    # Target body velocity (paper §3.3, 3-D: vx, vy, vz = 0), m/s. The paper ramps
    # to 0.6 m/s; eval commands up to 1.1 m/s through the same keys.
    cfg.command.vx_range = (0.0, 0.6)
    cfg.command.vy_range = (0.0, 0.0)
    # "constant": one draw per episode; "ramp": linear from vx_range[0] to the
    # draw over ramp_seconds (paper §4.3's speed ramp).
    cfg.command.mode = "constant"
    cfg.command.ramp_seconds = 6.0

    cfg.termination = ml_collections.ConfigDict()
    cfg.termination.max_roll = 0.6  # rad (paper §3.5 gives no number)
    cfg.termination.max_pitch = 0.6  # rad
    # Body-centre height below which the robot counts as fallen, m. The nominal
    # stance stands ~0.30 m high.
    cfg.termination.min_height = 0.15
    cfg.termination.ground_margin = 0.0  # m: link lowest point below this touches
    cfg.termination.self_collision_margin = 0.0  # m
    cfg.termination.max_qvel = 100.0  # rad/s or m/s: beyond is "exploded physics"

    cfg.noise = ml_collections.ConfigDict()
    cfg.noise.enabled = True
    cfg.noise.scale = 1.0
    # Paper Table 4, Gaussian sigma.
    cfg.noise.joint_pos = 0.003  # rad, on the controller's joint measurement
    cfg.noise.joint_vel = 0.03  # rad/s, on the controller's joint measurement
    # N.m. Neither the 17-D observation nor the controller reads a torque sensor,
    # so this is kept for the privileged critic observation only.
    cfg.noise.joint_torque = 0.5
    cfg.noise.base_height = 0.01  # m
    cfg.noise.base_linvel = 0.1  # m/s
    cfg.noise.base_angvel = 0.1  # rad/s

    cfg.push = ml_collections.ConfigDict()
    cfg.push.enabled = True
    cfg.push.interval_seconds = 3.0  # "every certain number of steps" (paper §4.1)
    cfg.push.duration_seconds = 0.5  # paper §4.1
    cfg.push.max_force = 5.0  # N, magnitude U(0, 5] (paper §4.1)

    # Asymmetric actor-critic: the critic additionally sees true (noise-free)
    # state. The actor always sees exactly the 17-D layout.
    cfg.privileged_critic = False
    return cfg


@struct.dataclass
class SimState:
    """Per-episode state; Brax's auto-reset swaps it whole (see module docstring)."""

    data: mjx.Data
    gait: gait.GaitState
    ctrl: control.SMCState
    q_des: jax.Array  # [18] joint targets of the last substep, rad
    last_action: jax.Array  # [7]
    command: jax.Array  # [3] body-frame target velocity, m/s
    command_final: jax.Array  # [3] end point of a ramp, m/s
    command_locked: jax.Array  # [] bool: set by set_command, no per-episode draw
    step: jax.Array  # [] policy steps since reset (int32)
    push_force: jax.Array  # [3] world-frame force on the torso, N
    push_left: jax.Array  # [] policy steps the current push still lasts (int32)


METRIC_KEYS: tuple[str, ...] = (
    *(f"reward/{k}" for k in rewards.TERMS),
    "term/fell",
    "term/roll_pitch",
    "term/height",
    "term/link_ground",
    "term/self_collision",
    "term/nan",
    "speed",
    "speed_error",
    "cot",
    "power",
    "joint_rmse",
)


def _segment_distance(p1: jax.Array, q1: jax.Array, p2: jax.Array, q2: jax.Array) -> jax.Array:
    """Closest distance between segments [p1, q1] and [p2, q2]; points [..., 3] m."""
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a = jp.sum(d1 * d1, -1)
    e = jp.sum(d2 * d2, -1)
    f = jp.sum(d2 * r, -1)
    c = jp.sum(d1 * r, -1)
    b = jp.sum(d1 * d2, -1)
    denom = jp.maximum(a * e - b * b, 1e-12)
    s = jp.clip((b * f - c * e) / denom, 0.0, 1.0)
    t = (b * s + f) / jp.maximum(e, 1e-12)
    t = jp.clip(t, 0.0, 1.0)
    s = jp.clip((b * t - c) / jp.maximum(a, 1e-12), 0.0, 1.0)
    diff = (p1 + d1 * s[..., None]) - (p2 + d2 * t[..., None])
    return jp.linalg.norm(diff, axis=-1)


class VkHexEnv(Env):
    """VkHex walking at a commanded velocity, the paper's 7-D gait action."""

    def __init__(self, config: ml_collections.ConfigDict | None = None):
        self._config = config = config if config is not None else default_config()
        self._mj_model = mujoco.MjModel.from_xml_path(str(constants.SCENE_XML))
        self.sys = mjx.put_model(self._mj_model)
        m = self._mj_model
        phys_dt = float(m.opt.timestep)
        self._n_substeps = round(config.ctrl_dt / phys_dt)
        if abs(self._n_substeps * phys_dt - config.ctrl_dt) > 1e-9:
            raise ValueError(f"ctrl_dt {config.ctrl_dt} is not a multiple of {phys_dt}")
        self._phys_dt = phys_dt

        def name2id(kind, names):
            return jp.array([mujoco.mj_name2id(m, kind, n) for n in names], dtype=jp.int32)

        joint_ids = [
            mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n) for n in constants.JOINT_NAMES
        ]
        self._qadr = jp.array([m.jnt_qposadr[j] for j in joint_ids], dtype=jp.int32)
        self._vadr = jp.array([m.jnt_dofadr[j] for j in joint_ids], dtype=jp.int32)
        act_ids = [
            mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, n) for n in constants.ACTUATOR_NAMES
        ]
        self._act_ids = jp.array(act_ids, dtype=jp.int32)
        self._torso = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, constants.ROOT_BODY)
        self._torso_geom = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, constants.BODY_GEOM)
        self._link_geoms = name2id(mujoco.mjtObj.mjOBJ_GEOM, constants.LINK_GEOMS)
        self._foot_sites = name2id(mujoco.mjtObj.mjOBJ_SITE, constants.FOOT_SITES)
        self._femur_bodies = name2id(
            mujoco.mjtObj.mjOBJ_BODY, tuple(f"{leg}_femur" for leg in constants.LEGS)
        )
        self._tibia_bodies = name2id(
            mujoco.mjtObj.mjOBJ_BODY, tuple(f"{leg}_tibia" for leg in constants.LEGS)
        )
        leg_index = {leg: i for i, leg in enumerate(constants.LEGS)}
        # Neighbouring legs whose links can meet (same side, and across the front
        # and rear ends of the body).
        pairs = (("RF", "RM"), ("RM", "RR"), ("LF", "LM"), ("LM", "LR"), ("RF", "LF"), ("RR", "LR"))
        self._neighbours = jp.array(
            [(leg_index[a], leg_index[b]) for a, b in pairs], dtype=jp.int32
        )
        root = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, constants.ROOT_JOINT)
        self._root_qadr = int(m.jnt_qposadr[root])
        self._root_vadr = int(m.jnt_dofadr[root])
        self._femur_radius = float(
            m.geom_size[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "RF_femur"), 0]
        )
        self._foot_radius = float(
            m.geom_size[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, constants.FOOT_GEOMS[0]), 0]
        )

        self._gait_params = gait.GaitParams.from_config(config.gait)
        self._traj_params = trajectory.TrajectoryParams.from_config(config.trajectory)
        self._geom = kinematics.LegGeometry.from_model(m)
        self._stance_q = kinematics.stance_joint_angles(config.kinematics)
        self._footholds = kinematics.nominal_footholds(config.kinematics, self._geom)
        self._stance_height = float(kinematics.stance_height(config.kinematics, self._geom))
        self._smc_params = control.SMCParams.from_config(config.control.smc)
        self._pd_params = control.PDParams.from_config(config.control.pd)
        self._randomization_fn = randomize.make_randomization_fn(m, config.randomization)
        self._balance_lambda = rewards.balance_lambda(config.reward)
        # fixed_gait: the duty and offsets entries that replace the policy's (static).
        # .get: configs of runs made before this key existed have none.
        self._fixed_action = None
        if config.get("fixed_gait") is not None:
            fixed = gait.rhythmic_command(config.fixed_gait, 0.0, jp.array([1.0, 0.0]))
            self._fixed_action = gait.command_to_action(fixed, self._gait_params)[:-1]

    # ---------------------------------------------------------------- Brax API
    @property
    def observation_size(self):
        if self._config.privileged_critic:
            return {"state": (layout.OBS_SIZE,), "privileged_state": (self._privileged_size,)}
        return layout.OBS_SIZE

    @property
    def action_size(self) -> int:
        return layout.ACTION_SIZE

    @property
    def backend(self) -> str:
        return "mjx"

    @property
    def config(self) -> ml_collections.ConfigDict:
        return self._config

    @property
    def mj_model(self) -> mujoco.MjModel:
        return self._mj_model

    @property
    def dt(self) -> float:
        return self._config.ctrl_dt

    @property
    def randomization_fn(self):
        """Table 3 randomizer in Brax form, or None when disabled in config."""
        return self._randomization_fn if self._config.randomization.enabled else None

    @property
    def _privileged_size(self) -> int:
        # obs (17) + true linvel, angvel, height (7) + joint pos/vel (36) + torso quat (4)
        # + planner state (40, see _planner_features)
        return layout.OBS_SIZE + 7 + 2 * constants.NUM_JOINTS + 4 + 40

    # ------------------------------------------------------------ the MDP
    def _sample_command(self, rng: jax.Array) -> jax.Array:
        c = self._config.command
        kx, ky = jax.random.split(rng)
        vx = jax.random.uniform(kx, (), minval=c.vx_range[0], maxval=c.vx_range[1])
        vy = jax.random.uniform(ky, (), minval=c.vy_range[0], maxval=c.vy_range[1])
        return jp.array([vx, vy, 0.0])

    def _command_at(self, final: jax.Array, step: jax.Array) -> jax.Array:
        c = self._config.command
        if c.mode == "constant":
            return final
        if c.mode == "ramp":
            start = jp.array([c.vx_range[0], c.vy_range[0], 0.0])
            frac = jp.clip(step * self._config.ctrl_dt / c.ramp_seconds, 0.0, 1.0)
            return start + (final - start) * frac
        raise ValueError(f"unknown command mode {c.mode!r}")

    @staticmethod
    def _heading(command: jax.Array) -> jax.Array:
        v = command[:2]
        n = jp.linalg.norm(v)
        return jp.where(n > 1e-6, v / jp.maximum(n, 1e-6), jp.array([1.0, 0.0]))

    @staticmethod
    def _speed(command: jax.Array) -> jax.Array:
        """[] commanded planar speed, m/s (input of gait.step_residual's feed-forward)."""
        return jp.linalg.norm(command[:2])

    def initial_action(self) -> jax.Array:
        """The action the planner holds at reset: the configured rhythmic gait, no step."""
        cmd = gait.rhythmic_command(self._config.initial_gait, 0.0, jp.array([1.0, 0.0]))
        return gait.command_to_action(cmd, self._gait_params)

    def reset(self, rng: jax.Array) -> State:
        rng, k_cmd = jax.random.split(rng)
        final = self._sample_command(k_cmd)
        command = self._command_at(final, jp.zeros((), jp.int32))
        action0 = self.initial_action()
        gcmd = gait.action_to_command(
            action0, self._heading(command), self._gait_params, self._speed(command)
        )
        gstate = gait.init_state(gcmd, self._gait_params)
        feet = self._footholds + trajectory.foot_offsets(gstate, self._traj_params)
        q_des = kinematics.ik_body(feet, self._geom)

        qpos = jp.array(self._mj_model.qpos0)
        qpos = qpos.at[self._root_qadr + 2].set(self._stance_height)
        qpos = qpos.at[self._qadr].set(q_des)
        data = mjx.make_data(self.sys).replace(qpos=qpos, qvel=jp.zeros(self.sys.nv))
        data = mjx.forward(self.sys, data)

        sim = SimState(
            data=data,
            gait=gstate,
            ctrl=control.smc_init(constants.NUM_JOINTS),
            q_des=q_des,
            last_action=action0,
            command=command,
            command_final=final,
            command_locked=jp.zeros((), bool),
            step=jp.zeros((), jp.int32),
            push_force=jp.zeros(3),
            push_left=jp.zeros((), jp.int32),
        )
        rng, k_obs = jax.random.split(rng)
        obs = self._observation(sim, k_obs)
        metrics = {k: jp.zeros(()) for k in METRIC_KEYS}
        info = {"rng": rng}
        return State(sim, obs, jp.zeros(()), jp.zeros(()), metrics, info)

    def set_command(self, state: State, command: jax.Array) -> State:
        """Fixes the episode's target velocity (eval); command: [3] body frame, m/s."""
        sim: SimState = state.pipeline_state
        command = jp.asarray(command, jp.float32)
        now = self._command_at(command, sim.step)
        sim = sim.replace(command=now, command_final=command, command_locked=jp.ones((), bool))
        obs_slice = layout.slices(layout.OBS_LAYOUT)["target_vel"]
        obs = state.obs
        if isinstance(obs, dict):
            obs = {k: v.at[..., obs_slice].set(now) for k, v in obs.items()}
        else:
            obs = obs.at[..., obs_slice].set(now)
        return state.replace(pipeline_state=sim, obs=obs)

    def step(self, state: State, action: jax.Array) -> State:
        cfg = self._config
        sim: SimState = state.pipeline_state
        rng, k_cmd, k_push, k_noise, k_obs = jax.random.split(state.info["rng"], 5)

        # A fresh command at the start of every episode (see module docstring).
        draw = (sim.step == 0) & ~sim.command_locked
        final = jp.where(draw, self._sample_command(k_cmd), sim.command_final)
        command = self._command_at(final, sim.step)
        action = jp.clip(action, -1.0, 1.0)
        if self._fixed_action is not None:
            action = action.at[:-1].set(self._fixed_action)
        gcmd = gait.action_to_command(
            action, self._heading(command), self._gait_params, self._speed(command)
        )
        push_force, push_left = self._update_push(sim, k_push)

        tau_max = self.sys.actuator_ctrlrange[self._act_ids, 1]
        xfrc = jp.zeros((self.sys.nbody, 6)).at[self._torso, :3].set(push_force)
        noise_keys = jax.random.split(k_noise, self._n_substeps)

        def substep(carry, key):
            data, gstate, cstate, q_des_prev = carry
            gstate = gait.step(gstate, gcmd, self._gait_params, self._phys_dt)
            feet = self._footholds + trajectory.foot_offsets(gstate, self._traj_params)
            q_des = kinematics.ik_body(feet, self._geom)
            qd_des = (q_des - q_des_prev) / self._phys_dt
            q = data.qpos[self._qadr]
            qd = data.qvel[self._vadr]
            q_meas, qd_meas = self._joint_noise(q, qd, key)
            if cfg.controller == "smc":
                tau, cstate = control.smc_torque(
                    self._smc_params, cstate, q_des, qd_des, q_meas, qd_meas, tau_max, self._phys_dt
                )
            elif cfg.controller == "pd":
                tau = control.pd_torque(self._pd_params, q_des, qd_des, q_meas, qd_meas, tau_max)
            else:
                raise ValueError(f"unknown controller {cfg.controller!r}")
            ctrl = jp.zeros(self.sys.nu).at[self._act_ids].set(tau)
            data = mjx.step(self.sys, data.replace(ctrl=ctrl, xfrc_applied=xfrc))
            qd_new = data.qvel[self._vadr]
            per_step = jp.stack(
                [
                    jp.sum(jp.abs(tau * qd_new)),
                    jp.sum(jp.square(q_des - q)),
                    jp.sum(jp.square(qd_des - qd)),
                ]
            )
            return (data, gstate, cstate, q_des), per_step

        (data, gstate, cstate, q_des), per_step = jax.lax.scan(
            substep, (sim.data, sim.gait, sim.ctrl, sim.q_des), noise_keys
        )
        power, dq2, dqd2 = jp.mean(per_step, axis=0)

        # Exploded or NaN physics: end the episode and keep NaN out of everything.
        qpos_ok = jp.all(jp.isfinite(data.qpos))
        qvel_ok = jp.all(jp.isfinite(data.qvel)) & jp.all(
            jp.abs(data.qvel) < cfg.termination.max_qvel
        )
        nan = ~(qpos_ok & qvel_ok)
        data = jax.tree.map(lambda new, old: jp.where(nan, old, new), data, sim.data)
        power, dq2, dqd2 = (jp.where(nan, 0.0, x) for x in (power, dq2, dqd2))

        sim = SimState(
            data=data,
            gait=gstate,
            ctrl=cstate,
            q_des=jp.where(nan, sim.q_des, q_des),
            last_action=action,
            command=command,
            command_final=final,
            command_locked=sim.command_locked,
            step=sim.step + 1,
            push_force=push_force,
            push_left=push_left,
        )

        terms = self._terminations(data)
        fell = (
            terms["roll_pitch"] | terms["height"] | terms["link_ground"] | terms["self_collision"]
        )
        fell = fell | nan

        v_body = self._base_linvel(data)
        omega = self._base_angvel(data)
        speed = jp.linalg.norm(v_body[:2])
        mass = jp.sum(self.sys.body_mass)
        rc = cfg.reward
        cot = rewards.cost_of_transport(power, mass, speed, _GRAVITY, rc.cot_speed_guard)
        raw = {
            "balance": rewards.balance(fell, self._balance_lambda, rc.fall_alpha),
            "vel": rewards.velocity(command, v_body, rc.vel_k),
            "energy": jp.minimum(cot, rc.cot_clip),
            "joint": rewards.joint_tracking(jp.sqrt(dq2), jp.sqrt(dqd2), rc.joint_p, rc.joint_q),
            "rp": rewards.roll_pitch(omega, rc.rp_beta),
        }
        raw = {k: v if k == "balance" else jp.where(nan, 0.0, v) for k, v in raw.items()}
        reward = rewards.total(raw, rc.scales)

        obs = self._observation(sim, k_obs)
        obs = jax.tree.map(lambda x: jp.where(jp.isfinite(x), x, 0.0), obs)

        metrics = {f"reward/{k}": rc.scales[k] * raw[k] for k in rewards.TERMS}
        metrics.update({f"term/{k}": v.astype(jp.float32) for k, v in terms.items()})
        metrics["term/fell"] = fell.astype(jp.float32)
        metrics["term/nan"] = nan.astype(jp.float32)
        metrics["speed"] = jp.where(nan, 0.0, jp.dot(v_body[:2], self._heading(command)))
        metrics["speed_error"] = jp.where(nan, 0.0, jp.linalg.norm(command - v_body))
        metrics["cot"] = jp.where(nan, 0.0, cot)
        metrics["power"] = power
        metrics["joint_rmse"] = jp.sqrt(dq2 / constants.NUM_JOINTS)

        # Same dtypes as reset's state, or every second call would retrace.
        # Keys a wrapper added (Brax's eval wrapper adds "reward") pass through.
        metrics = {**state.metrics, **metrics}
        metrics = {k: jp.asarray(v).astype(jp.float32) for k, v in metrics.items()}
        reward = jp.asarray(reward).astype(jp.float32)
        info = dict(state.info)
        info["rng"] = rng
        return state.replace(
            pipeline_state=sim,
            obs=obs,
            reward=reward,
            done=fell.astype(jp.float32),
            metrics=metrics,
            info=info,
        )

    # ------------------------------------------------------------ pieces
    def _update_push(self, sim: SimState, rng: jax.Array) -> tuple[jax.Array, jax.Array]:
        p = self._config.push
        if not p.enabled:
            return jp.zeros(3), jp.zeros((), jp.int32)
        interval = max(1, round(p.interval_seconds / self._config.ctrl_dt))
        duration = max(1, round(p.duration_seconds / self._config.ctrl_dt))
        k_dir, k_mag = jax.random.split(rng)
        angle = jax.random.uniform(k_dir, (), minval=-jp.pi, maxval=jp.pi)
        # U(0, 5]: 1 - U[0, 1) lies in (0, 1].
        magnitude = p.max_force * (1.0 - jax.random.uniform(k_mag, ()))
        new_force = magnitude * jp.array([jp.cos(angle), jp.sin(angle), 0.0])
        start = (sim.step > 0) & (sim.step % interval == 0)
        force = jp.where(start, new_force, jp.where(sim.push_left > 0, sim.push_force, 0.0))
        left = jp.where(start, duration, jp.maximum(sim.push_left - 1, 0))
        return force, left.astype(jp.int32)

    def _joint_noise(
        self, q: jax.Array, qd: jax.Array, key: jax.Array
    ) -> tuple[jax.Array, jax.Array]:
        n = self._config.noise
        if not n.enabled:
            return q, qd
        k1, k2 = jax.random.split(key)
        q = q + n.scale * n.joint_pos * jax.random.normal(k1, q.shape)
        qd = qd + n.scale * n.joint_vel * jax.random.normal(k2, qd.shape)
        return q, qd

    def _torso_rot(self, data: mjx.Data) -> jax.Array:
        return data.xmat[self._torso]

    def _base_linvel(self, data: mjx.Data) -> jax.Array:
        """Body-frame linear velocity, m/s (free-joint qvel[0:3] is world frame)."""
        v_world = data.qvel[self._root_vadr : self._root_vadr + 3]
        return self._torso_rot(data).T @ v_world

    def _base_angvel(self, data: mjx.Data) -> jax.Array:
        """Body-frame angular velocity, rad/s (free-joint qvel[3:6] is body frame)."""
        return data.qvel[self._root_vadr + 3 : self._root_vadr + 6]

    def _base_height(self, data: mjx.Data) -> jax.Array:
        return data.qpos[self._root_qadr + 2]

    def _observation(self, sim: SimState, rng: jax.Array):
        data = sim.data
        true = {
            "base_linvel": self._base_linvel(data),
            "base_angvel": self._base_angvel(data),
            "base_height": self._base_height(data)[None],
        }
        n = self._config.noise
        noisy = dict(true)
        if n.enabled:
            keys = jax.random.split(rng, len(true))
            for key, name in zip(keys, true, strict=True):
                sigma = n.scale * n[name]
                noisy[name] = true[name] + sigma * jax.random.normal(key, true[name].shape)
        parts = {**noisy, "last_action": sim.last_action, "target_vel": sim.command}
        obs = jp.concatenate([parts[name] for name, _ in layout.OBS_LAYOUT])
        if not self._config.privileged_critic:
            return obs
        priv = jp.concatenate(
            [
                true["base_linvel"],
                true["base_angvel"],
                true["base_height"],
                data.qpos[self._qadr],
                data.qvel[self._vadr],
                data.qpos[self._root_qadr + 3 : self._root_qadr + 7],
                self._planner_features(sim.gait),
            ]
        )
        return {"state": obs, "privileged_state": jp.concatenate([obs, priv])}

    @staticmethod
    def _planner_features(g: gait.GaitState) -> jax.Array:
        """[40] what the planner will do next, which the 17-D observation hides: each
        leg's clock (sin, cos), latched duty and touchdown xy (the step length and
        heading latched at its last lift-off), and the realized offsets of legs 2..6
        (sin, cos). A critic that sees it can tell whether an action can still change
        the coming steps (it is latched only at lift-off)."""
        two_pi = 2.0 * jp.pi
        return jp.concatenate(
            [
                jp.sin(two_pi * g.clock),
                jp.cos(two_pi * g.clock),
                g.duty,
                g.touchdown.reshape(-1),
                jp.sin(two_pi * g.offsets[1:]),
                jp.cos(two_pi * g.offsets[1:]),
            ]
        )

    def _terminations(self, data: mjx.Data) -> dict[str, jax.Array]:
        """Paper §3.5, each condition separately. Geometry is exact for a flat floor."""
        t = self._config.termination
        rot = self._torso_rot(data)
        roll = jp.arctan2(rot[2, 1], rot[2, 2])
        pitch = -jp.arcsin(jp.clip(rot[2, 0], -1.0, 1.0))
        roll_pitch = (jp.abs(roll) > t.max_roll) | (jp.abs(pitch) > t.max_pitch)
        height = self._base_height(data) < t.min_height

        # Torso box: lowest corner. Leg capsules: lowest end minus radius.
        half = self.sys.geom_size[self._torso_geom]
        signs = jp.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
        corners = (
            data.geom_xpos[self._torso_geom] + (signs * half) @ data.geom_xmat[self._torso_geom].T
        )
        torso_low = jp.min(corners[:, 2])
        radius = self.sys.geom_size[self._link_geoms, 0]
        half_len = self.sys.geom_size[self._link_geoms, 1]
        axis_z = data.geom_xmat[self._link_geoms, 2, 2]
        link_low = data.geom_xpos[self._link_geoms, 2] - jp.abs(axis_z) * half_len - radius
        link_ground = (torso_low < t.ground_margin) | jp.any(link_low < t.ground_margin)

        # Neighbouring legs: femur [knee, ankle] and shank [ankle, foot] segments.
        knee = data.xpos[self._femur_bodies]
        ankle = data.xpos[self._tibia_bodies]
        foot = data.site_xpos[self._foot_sites]
        segs = jp.stack([jp.stack([knee, ankle], 1), jp.stack([ankle, foot], 1)], 1)  # [6, 2, 2, 3]
        radii = jp.array([self._femur_radius, self._foot_radius])
        a, b = self._neighbours[:, 0], self._neighbours[:, 1]
        sa = segs[a][:, :, None]  # [P, 2, 1, 2, 3]
        sb = segs[b][:, None, :]  # [P, 1, 2, 2, 3]
        dist = _segment_distance(sa[..., 0, :], sa[..., 1, :], sb[..., 0, :], sb[..., 1, :])
        reach = radii[:, None] + radii[None, :] + t.self_collision_margin
        self_collision = jp.any(dist < reach)
        return {
            "roll_pitch": roll_pitch,
            "height": height,
            "link_ground": link_ground,
            "self_collision": self_collision,
        }
