"""The VkHex MJX environment: paper §3's MDP with the whole hierarchy in the step.

One env step is one policy decision: ``ticks_per_step`` 100 Hz ticks with the action held
(config ``decision``; one tick, the paper's MDP, with ``decision.cycles = None``). The
reward is evaluated once per decision on the window's means (``vkhex.sim.rewards``), the
measured observation parts are the window's mean readings, and ``step_trace`` also returns
what every tick did. Inside each tick, ``n_substeps`` physics steps each run the whole low
level as pure JAX (paper Fig. 3), the same ``vkhex.robot`` stages that the robot runs in
NumPy (``vkhex.deploy``):

    action [7] -> gait.action_to_command -> gait.step (phase clock, latching,
    offset slew) -> trajectory.foot_offsets -> kinematics.ik_body -> control
    (SMC or PD) -> torques -> mjx.step

composed once in ``vkhex.robot.hierarchy`` (``command`` per tick, ``substep`` per step).

The observation is ``vkhex.robot.observation.build`` of the measured parts, the geometric
terminations are ``vkhex.robot.terminations`` on ``mjx.Data``.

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

from typing import Any, NamedTuple

import jax
import jax.numpy as jp
import ml_collections
import mujoco
from brax.envs.base import Env, State
from flax import struct
from mujoco import mjx

from vkhex import constants, layout
from vkhex.robot import (
    control,
    gait,
    hierarchy,
    kinematics,
    mjcf,
    observation,
    terminations,
    trajectory,
)
from vkhex.sim import randomize, rewards

_GRAVITY = 9.81

# MJX's step and kinematics, each jitted on its own. A jitted function called while an outer
# program traces is traced once per argument signature, its jaxpr then reused by every
# later program of the process (JAX's trace cache), where a bare call runs MJX's Python
# again inside each: the env's step, a rollout, a sweep and a trainer's update each
# contain the physics. XLA inlines the call, so the compiled programs compute the same.
# Measured (2-core CPU, jax 0.10.2, -O0 flags of tests/conftest.py, 4 envs, one process:
# vmapped env.step, then a 2-decision scan of it, then step_trace): tracing 4.8 / 3.2 /
# 3.7 s -> 3.9 / 0.4 / 0.8 s, XLA 8.7 / 7.1 / 8.4 s -> 6.1 / 6.4 / 5.9 s; a 3-decision
# rollout's final state bitwise equal; test_env + test_decisions + test_paper_eval +
# test_rollout_cli in one process each, the two trees side by side: 301 -> 239 s.
_mjx_step = jax.jit(mjx.step)
# A reset needs only the pose (the observation reads the torso's xmat; every other field
# is recomputed by the first step's forward pass, which reads only qpos, qvel, controls,
# applied forces and the solver's warm start, none of them set by a forward pass): MJX's
# kinematics instead of its whole forward pass (collisions, the constraint solver).
# Measured (2-core CPU, jitted reset of Brax's training wrappers, 4 randomized envs, cold):
# compile 8.5 s (XLA 5.4) -> 2.3 s (XLA 1.2); observations, rewards and later states bitwise
# equal (tests/test_env.py). A pre-step state's forward-only fields (contacts, qacc, ...)
# are then unset.
_mjx_kinematics = jax.jit(mjx.kinematics)


def batched_like(tree: Any, key: jax.Array) -> Any:
    """``tree`` unchanged in value, each leaf made a function of ``key``.

    Under ``jax.vmap`` a leaf built from constants (zeros, or what ``reset`` makes inside
    a vmapped function) is unbatched, while the same carry leaving a ``lax.scan`` body is
    batched: the scan's batching rule then traces its body again until the two agree (3
    times for the tick scan, whose body holds the substep scan and ``mjx.step``). Keys
    are batched wherever the env is vmapped, so a carry tied to one is batched from the
    first trace (2-core CPU: a 4-decision rollout traced in 10.8 s before). Values, dtypes
    and weak types are unchanged (a select of the leaf with itself; size-0 leaves add a
    zero)."""
    raw = jax.random.key_data(key) if jax.dtypes.issubdtype(key.dtype, jax.dtypes.prng_key) else key
    false = (jp.ravel(raw)[0] * 0).astype(bool)  # batched wherever key is

    def tie(x: jax.Array) -> jax.Array:
        x = jp.asarray(x)
        if x.size:
            return jp.where(false, x, x)
        # jnp.where hands a size-0 operand back as it is (unbatched).
        return x | false if x.dtype == jp.bool_ else x + false.astype(x.dtype)

    return jax.tree.map(tie, tree)


def default_config() -> ml_collections.ConfigDict:
    """Everything that defines the task: paper numbers where the paper gives them; every
    other value is vkhex's, and every deviation from the printed MDP is a named key whose
    comment says why (``vkhex.learn.experiment.preset_env_overrides("paper")`` restores
    the paper's).
    """
    cfg = ml_collections.ConfigDict()
    cfg.ctrl_dt = 0.01  # s: the policy ticks at 100 Hz (paper §4.5)
    cfg.episode_seconds = 10.0  # s of robot time per episode
    cfg.controller = "smc"  # "smc" (paper eqs. 7-9) or "pd" (baseline)
    # How an episode starts. Every leg stands on its foothold until its first lift-off
    # (gait.standing_start), so the start pose is the same whatever the phase offsets:
    # "random": offsets drawn uniformly on the circle, a new draw every episode (the policy
    # meets every gait it may have to leave; no gait is favoured); "action": the offsets of
    # the first action (a robot starts in the gait its policy asks for); a rhythmic gait's
    # name: that gait (the rhythmic-gait rollouts and the paper preset use "tripod").
    cfg.initial_gait = "random"
    # Baseline / diagnostic: a rhythmic gait name fixes duty and phase offsets to that
    # gait, so the policy chooses only the step length (the rest of its action is
    # ignored). None: the paper's task, the policy chooses all seven.
    cfg.fixed_gait = None

    # When the policy decides (issue 12). The paper's policy acts on every 100 Hz tick, but
    # duty and step latch only at a leg's lift-off (2 of 70 tripod ticks) and phase offsets
    # slew over a second, so a tick's action almost never changes what the robot does, and
    # a tick's reward (instantaneous velocity) mostly measures the wobble inside a gait
    # cycle. cycles: decide every this many gait cycles (the action is held in between,
    # the reward and the measured observation are means over the window); None: every
    # tick (the paper). 1.0: one decision per gait cycle, 70 ticks at T = 0.7 s, so every
    # leg lifts off (and latches the decision) once in every window and the window mean
    # spans each gait's whole pattern (half a cycle splits a quadruped's three phases
    # unevenly; docs/hierarchy.md). Measured (issue 12, eleventh session; SAC from scratch
    # with reward.energy_speed "capped"): on one H200 (fast, 2048 envs, seed 0) walking
    # 0.1-0.6 m/s within 15 % at 204,800 decisions / 248 s, compile included; on the 2-core
    # CPU (cpu preset, 20k decisions) 2 of 3 seeds with a walking checkpoint, against none
    # for the one seed run with 0.5 and 40k decisions (eval/results/track_sac_*.json).
    cfg.decision = ml_collections.ConfigDict()
    cfg.decision.cycles = 1.0
    cfg.obs = ml_collections.ConfigDict()
    # Measured parts (velocities, height) as the mean of the window's noisy readings
    # (the robot averages its own sensors between decisions) instead of the last one:
    # at Table 4's 0.1 m/s velocity noise a single reading is as large as a low command.
    cfg.obs.window_mean = True
    # The planner's state (vkhex.layout.PLANNER_LAYOUT) after the paper's 17 entries.
    cfg.obs.planner_state = True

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
    # A fresh draw every this many seconds within an episode (None: one per episode), so
    # that training meets changes of command, as a speed ramp brings them.
    cfg.command.resample_seconds = 5.0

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
    # N.m. Neither the observation nor the controller reads a torque sensor,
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
    # state. The actor always sees exactly the policy's layout.
    cfg.privileged_critic = False
    return cfg


decision_ticks = hierarchy.decision_ticks  # ticks per decision of a config (re-exported)

# What a config made before a key existed meant by its absence (runs trained before issue
# 12): one decision per tick on the last reading, the 17-D observation, eq. 11's Gaussian
# kernel, eq. 12 at the actual speed, no action-rate term, one command per episode, legs
# starting inside their swing. ``complete_config`` fills these in, so old runs evaluate as
# they were trained.
LEGACY_DEFAULTS: dict[str, object] = {
    "decision.cycles": None,
    "obs.window_mean": False,
    "obs.planner_state": False,
    "reward.vel_kernel": "gauss",
    "reward.vel_sigma": 0.1,
    "reward.vel_norm": "l2",
    "reward.vel_sigma_relative": None,
    "reward.energy_speed": "actual",
    "reward.scales.action_rate": 0.0,
    "reward.scales.clearance": 0.0,
    "reward.action_rate_circular": False,
    "command.resample_seconds": None,
    "gait.standing_start": False,
    "gait.planned_speed_max": None,
}


def complete_config(cfg: ml_collections.ConfigDict) -> ml_collections.ConfigDict:
    """A copy of an env config with the keys it lacks filled in: ``LEGACY_DEFAULTS`` where
    the key's absence meant the old behaviour, else ``default_config()``'s value."""
    out = ml_collections.ConfigDict(cfg.to_dict())
    if "episode_seconds" not in out and "episode_length" in out:  # ticks, one per step
        out.episode_seconds = float(out.episode_length) * float(out.ctrl_dt)

    def fill(node, default, prefix):
        for key, value in default.items():
            path = f"{prefix}{key}"
            if isinstance(value, ml_collections.ConfigDict):
                if key not in node:
                    node[key] = ml_collections.ConfigDict()
                fill(node[key], value, f"{path}.")
            elif key not in node:
                node[key] = LEGACY_DEFAULTS.get(path, value)

    fill(out, default_config(), "")
    return out


def episode_steps(cfg) -> int:
    """Env steps (decisions) per episode of an env config (runs made before
    ``episode_seconds`` existed give ``episode_length`` ticks)."""
    if "episode_seconds" not in cfg:
        return int(cfg["episode_length"])
    step_seconds = hierarchy.decision_ticks(cfg) * float(cfg["ctrl_dt"])
    return max(1, round(float(cfg["episode_seconds"]) / step_seconds))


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
    step: jax.Array  # [] 100 Hz ticks since reset (int32)
    push_force: jax.Array  # [3] world-frame force on the torso, N
    push_left: jax.Array  # [] ticks the current push still lasts (int32)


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
    "clearance",
    "fault/action",
)

_TERMINATIONS = ("roll_pitch", "height", "link_ground", "self_collision")


class Tick(NamedTuple):
    """What one 100 Hz tick measured (true values unless named ``noisy_*``).

    v_body [3] m/s and omega [3] rad/s body frame; height [] m; noisy: the measured
    observation parts with Table 4 noise (``observation.MEASURED``); power [] W (mean
    |tau qd| over the substeps); dq2 [] rad^2 and dqd2 [] (rad/s)^2, summed squared joint
    tracking errors (substep means); terms: the four termination conditions; clearance [] m:
    the neighbouring legs' smallest gap (below 0: self-collision); nan: exploded physics
    (the tick was undone); fell: any of them.
    """

    v_body: jax.Array
    omega: jax.Array
    height: jax.Array
    noisy: dict[str, jax.Array]
    power: jax.Array
    dq2: jax.Array
    dqd2: jax.Array
    terms: dict[str, jax.Array]
    clearance: jax.Array
    nan: jax.Array
    fell: jax.Array


class VkHexEnv(Env):
    """VkHex walking at a commanded velocity, the paper's 7-D gait action.

    One ``step`` is one policy decision: ``ticks_per_step`` 100 Hz ticks with the action
    held (one tick, the paper's MDP, when ``decision.cycles`` is None).
    """

    def __init__(self, config: ml_collections.ConfigDict | None = None):
        # A run's config from before a key existed gets what its absence meant.
        self._config = config = complete_config(config) if config is not None else default_config()
        self._mj_model = mujoco.MjModel.from_xml_path(str(constants.SCENE_XML))
        self.sys = mjx.put_model(self._mj_model)
        m = self._mj_model
        phys_dt = float(m.opt.timestep)
        self._n_substeps = round(config.ctrl_dt / phys_dt)
        if abs(self._n_substeps * phys_dt - config.ctrl_dt) > 1e-9:
            raise ValueError(f"ctrl_dt {config.ctrl_dt} is not a multiple of {phys_dt}")
        self._phys_dt = phys_dt
        self._ticks = hierarchy.decision_ticks(config)
        self._episode_steps = episode_steps(config)
        self._obs_layout = layout.obs_layout_for(config)
        obs_cfg = config.get("obs") or {}
        self._window_mean = bool(obs_cfg.get("window_mean", False))
        rewards.validate(config.reward)
        if config.initial_gait not in ("random", "action", *gait.RHYTHMIC_GAITS):
            raise ValueError(
                f"initial_gait {config.initial_gait!r} is not random, action or a gait"
            )

        ids = mjcf.joint_ids(m)
        self._qadr = jp.asarray(ids.qadr, dtype=jp.int32)
        self._vadr = jp.asarray(ids.vadr, dtype=jp.int32)
        self._act_ids = jp.asarray(ids.act, dtype=jp.int32)
        self._torso = ids.torso
        self._root_qadr = ids.root_qadr
        self._root_vadr = ids.root_vadr
        self._term_ids = mjcf.termination_ids(m)
        self._term_params = terminations.TerminationParams.from_config(config.termination)

        geometry = mjcf.leg_geometry(m)
        self._hierarchy = hierarchy.Hierarchy.from_config(config, geometry, phys_dt, jp)
        self._gait_params = self._hierarchy.gait
        circular = bool(config.reward.get("action_rate_circular", False))
        self._rate_periodic = gait.periodic_entries(self._gait_params) if circular else ()
        self._stance_height = kinematics.stance_height(config.kinematics, geometry, jp)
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
        size = layout.size(self._obs_layout)
        if self._config.privileged_critic:
            return {"state": (size,), "privileged_state": (size + self._privileged_extra,)}
        return size

    @property
    def obs_layout(self) -> tuple[tuple[str, int], ...]:
        """The policy's observation layout (``vkhex.layout.obs_layout_for`` of the config)."""
        return self._obs_layout

    @property
    def action_size(self) -> int:
        return layout.ACTION_SIZE

    @property
    def periodic_entries(self) -> tuple[int, ...]:
        """Action entries that are angles (``gait.periodic_entries``)."""
        return gait.periodic_entries(self._gait_params)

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
        """Seconds of robot time per env step (one decision)."""
        return self._ticks * self._config.ctrl_dt

    @property
    def tick_dt(self) -> float:
        """Seconds per 100 Hz tick (the resolution of ``step_trace``)."""
        return self._config.ctrl_dt

    @property
    def ticks_per_step(self) -> int:
        """100 Hz ticks per env step (``hierarchy.decision_ticks`` of the config)."""
        return self._ticks

    @property
    def episode_steps(self) -> int:
        """Env steps per training episode (``episode_steps`` of the config)."""
        return self._episode_steps

    @property
    def randomization_fn(self):
        """Table 3 randomizer in Brax form, or None when disabled in config."""
        return self._randomization_fn if self._config.randomization.enabled else None

    @property
    def _privileged_extra(self) -> int:
        # true linvel, angvel, height (7) + joint pos/vel (36) + torso quat (4)
        # + planner state (40, see _planner_features)
        return 7 + 2 * constants.NUM_JOINTS + 4 + 40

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

    def _draws_command(self, tick: jax.Array) -> jax.Array:
        """[] bool: a fresh command is drawn at this tick (episode start, resample)."""
        every = self._config.command.get("resample_seconds")
        if every is None or self._config.command.mode != "constant":
            return tick == 0
        period = max(1, round(float(every) / self._config.ctrl_dt))
        return tick % period == 0

    def initial_action(self) -> jax.Array:
        """The action the planner holds at reset: the configured rhythmic gait (the tripod
        for "random" and "action", which take their offsets at the first step), no step."""
        name = self._config.initial_gait
        name = name if name in gait.RHYTHMIC_GAITS else "tripod"
        cmd = gait.rhythmic_command(name, 0.0, jp.array([1.0, 0.0]))
        return gait.command_to_action(cmd, self._gait_params)

    def reset(self, rng: jax.Array) -> State:
        rng, k_cmd = jax.random.split(rng)
        final = self._sample_command(k_cmd)
        command = self._command_at(final, jp.zeros((), jp.int32))
        action0 = self.initial_action()
        gstate, q_des = hierarchy.start(
            self._hierarchy, hierarchy.command(self._hierarchy, action0, command)
        )

        qpos = jp.array(self._mj_model.qpos0)
        qpos = qpos.at[self._root_qadr + 2].set(self._stance_height)
        qpos = qpos.at[self._qadr].set(q_des)
        data = mjx.make_data(self.sys).replace(qpos=qpos, qvel=jp.zeros(self.sys.nv))
        data = _mjx_kinematics(self.sys, data)

        sim = SimState(
            data=data,
            gait=gstate,
            ctrl=control.smc_init(constants.NUM_JOINTS, jp),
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
        reading = self._noisy(self._measure(data), k_obs)
        obs = self._observation(sim, reading)
        metrics = {k: jp.zeros(()) for k in METRIC_KEYS}
        info = {"rng": rng}
        return State(sim, obs, jp.zeros(()), jp.zeros(()), metrics, info)

    def set_command(self, state: State, command: jax.Array) -> State:
        """Fixes the episode's target velocity (eval); command: [3] body frame, m/s."""
        sim: SimState = state.pipeline_state
        command = jp.asarray(command, jp.float32)
        now = self._command_at(command, sim.step)
        sim = sim.replace(command=now, command_final=command, command_locked=jp.ones((), bool))
        obs = state.obs
        if isinstance(obs, dict):
            obs = {k: observation.with_part(v, "target_vel", now) for k, v in obs.items()}
        else:
            obs = observation.with_part(obs, "target_vel", now)
        return state.replace(pipeline_state=sim, obs=obs)

    def step(self, state: State, action: jax.Array) -> State:
        """One decision: ``ticks_per_step`` ticks with ``action`` held."""
        return self.step_trace(state, action)[0]

    def step_trace(self, state: State, action: jax.Array) -> tuple[State, dict[str, jax.Array]]:
        """``step``, and what each of its ticks did: a dict of [ticks_per_step, ...] arrays
        (speed along the command m/s, power W, swing [6], duty [6], offsets [6], qpos,
        command [3], done: fell at or before that tick). Evaluation reads it; training
        calls ``step``, whose jit drops it."""
        cfg = self._config
        sim: SimState = state.pipeline_state
        rng, k_cmd, k_start, k_ticks = jax.random.split(state.info["rng"], 4)

        # Commands: drawn at the start of every episode (see module docstring) and every
        # command.resample_seconds, unless set_command locked them.
        draw = self._draws_command(sim.step) & ~sim.command_locked
        final = jp.where(draw, self._sample_command(k_cmd), sim.command_final)
        # A non-finite action entry is held at the previous decision's value (counted in
        # fault/action), so no NaN reaches the planner; the robot runtime does the same
        # (vkhex.deploy.faults).
        finite = jp.isfinite(action)
        action_fault = ~jp.all(finite)
        action = jp.clip(jp.where(finite, action, sim.last_action), -1.0, 1.0)
        if self._fixed_action is not None:
            action = action.at[:-1].set(self._fixed_action)
        first = sim.step == 0
        if cfg.initial_gait == "random":
            drawn = jax.random.uniform(k_start, (constants.NUM_LEGS - 1,))
            sim = sim.replace(
                gait=gait.rephase(sim.gait, jp.where(first, drawn, sim.gait.offsets[1:]))
            )
        elif cfg.initial_gait == "action":
            cmd0 = hierarchy.command(self._hierarchy, action, sim.command)
            sim = sim.replace(
                gait=gait.rephase(sim.gait, jp.where(first, cmd0.offsets, sim.gait.offsets[1:]))
            )
        previous = sim.last_action
        tau_max = self.sys.actuator_ctrlrange[self._act_ids, 1]

        def one_tick(carry, key):
            sim, window, fell_before = carry
            command = self._command_at(final, sim.step)
            sim, tick = self._tick(sim, action, command, tau_max, key)
            alive = ~fell_before
            window = observation.window_add(window, tick.noisy, alive.astype(jp.float32))
            fell = fell_before | tick.fell
            trace = {
                "tick": tick,
                "alive": alive,
                "done": fell,
                "command": command,
                "swing": gait.in_swing(sim.gait),
                "duty": sim.gait.duty,
                "offsets": sim.gait.offsets,
                "qpos": sim.data.qpos,
            }
            return (sim, window, fell), trace

        keys = jax.random.split(k_ticks, self._ticks)
        carry = batched_like((sim, observation.window_start(jp), jp.zeros((), bool)), k_ticks)
        (sim, window, fell), trace = jax.lax.scan(one_tick, carry, keys)
        sim = sim.replace(last_action=action, command_final=final)
        ticks: Tick = trace["tick"]
        w = trace["alive"].astype(jp.float32)
        n = jp.maximum(jp.sum(w), 1.0)

        def mean(x: jax.Array) -> jax.Array:
            """Mean over the ticks up to and including the fall: [ticks, ...] -> [...]."""
            return jp.tensordot(w, x, axes=1) / n

        command = sim.command
        v_mean = mean(ticks.v_body)
        power = mean(ticks.power)
        terms = {k: jp.any(ticks.terms[k] & trace["alive"]) for k in _TERMINATIONS}
        nan = jp.any(ticks.nan & trace["alive"])
        mass = jp.sum(self.sys.body_mass)
        rc = cfg.reward
        speed = jp.linalg.norm(v_mean[:2])
        # The window's closest approach of neighbouring legs (alive ticks; the first always is).
        gap = jp.min(jp.where(trace["alive"], ticks.clearance, jp.inf))
        raw = {
            "balance": rewards.balance(fell, self._balance_lambda, rc.fall_alpha),
            "vel": rewards.velocity(command, v_mean, rc),
            "energy": rewards.energy(power, mass, speed, jp.linalg.norm(command[:2]), _GRAVITY, rc),
            "joint": mean(
                jax.vmap(rewards.joint_tracking, in_axes=(0, 0, None, None))(
                    jp.sqrt(ticks.dq2), jp.sqrt(ticks.dqd2), rc.joint_p, rc.joint_q
                )
            ),
            "rp": mean(jax.vmap(rewards.roll_pitch, in_axes=(0, None))(ticks.omega, rc.rp_beta)),
            "action_rate": rewards.action_rate(action, previous, self._rate_periodic),
            "clearance": rewards.clearance(gap, rc.clearance_band),
        }
        raw = {k: v if k == "balance" else jp.where(nan, 0.0, v) for k, v in raw.items()}
        reward = rewards.total(raw, rc.scales)

        last = jax.tree.map(lambda x: x[-1], ticks.noisy)
        reading = observation.window_mean(window) if self._window_mean else last
        obs = self._observation(sim, reading)
        obs = jax.tree.map(lambda x: jp.where(jp.isfinite(x), x, 0.0), obs)

        metrics = {f"reward/{k}": rc.scales[k] * raw[k] for k in rewards.TERMS}
        metrics.update({f"term/{k}": v.astype(jp.float32) for k, v in terms.items()})
        metrics["term/fell"] = fell.astype(jp.float32)
        metrics["term/nan"] = nan.astype(jp.float32)
        metrics["fault/action"] = action_fault.astype(jp.float32)
        metrics["speed"] = jp.dot(v_mean[:2], gait.heading(command))
        metrics["speed_error"] = jp.linalg.norm(command - v_mean)
        metrics["cot"] = rewards.cost_of_transport(power, mass, speed, _GRAVITY, rc.cot_speed_guard)
        metrics["power"] = power
        metrics["joint_rmse"] = mean(jp.sqrt(ticks.dq2 / constants.NUM_JOINTS))
        metrics["clearance"] = gap

        # Same dtypes as reset's state, or every second call would retrace.
        # Keys a wrapper added (Brax's eval wrapper adds "reward") pass through.
        metrics = {**state.metrics, **metrics}
        metrics = {k: jp.asarray(v).astype(jp.float32) for k, v in metrics.items()}
        reward = jp.asarray(reward).astype(jp.float32)
        info = dict(state.info)
        info["rng"] = rng
        out = state.replace(
            pipeline_state=sim,
            obs=obs,
            reward=reward,
            done=fell.astype(jp.float32),
            metrics=metrics,
            info=info,
        )
        per_tick = {
            "speed": jax.vmap(jp.dot)(
                ticks.v_body[:, :2], jax.vmap(gait.heading)(trace["command"])
            ),
            "power": ticks.power,
            "swing": trace["swing"],
            "duty": trace["duty"],
            "offsets": trace["offsets"],
            "qpos": trace["qpos"],
            "command": trace["command"],
            "done": trace["done"].astype(jp.float32),
            "clearance": ticks.clearance,
            **{f"term/{k}": ticks.terms[k].astype(jp.float32) for k in _TERMINATIONS},
        }
        return out, per_tick

    def _tick(
        self,
        sim: SimState,
        action: jax.Array,
        command: jax.Array,
        tau_max: jax.Array,
        key: jax.Array,
    ) -> tuple[SimState, Tick]:
        """One 100 Hz tick: the stack's substeps under ``action`` toward ``command``."""
        k_push, k_noise, k_obs = jax.random.split(key, 3)
        gcmd = hierarchy.command(self._hierarchy, action, command)
        push_force, push_left = self._update_push(sim, k_push)
        xfrc = jp.zeros((self.sys.nbody, 6)).at[self._torso, :3].set(push_force)
        noise_keys = jax.random.split(k_noise, self._n_substeps)

        def substep(carry, key):
            data, gstate, cstate, q_des_prev = carry
            q = data.qpos[self._qadr]
            qd = data.qvel[self._vadr]
            q_meas, qd_meas = self._joint_noise(q, qd, key)
            out = hierarchy.substep(
                self._hierarchy, gstate, cstate, q_des_prev, gcmd, q_meas, qd_meas, tau_max
            )
            tau, q_des, qd_des = out.tau, out.q_des, out.qd_des
            ctrl = jp.zeros(self.sys.nu).at[self._act_ids].set(tau)
            data = _mjx_step(self.sys, data.replace(ctrl=ctrl, xfrc_applied=xfrc))
            qd_new = data.qvel[self._vadr]
            per_step = jp.stack(
                [
                    jp.sum(jp.abs(tau * qd_new)),
                    jp.sum(jp.square(q_des - q)),
                    jp.sum(jp.square(qd_des - qd)),
                ]
            )
            return (data, out.gait, out.ctrl, q_des), per_step

        (data, gstate, cstate, q_des), per_step = jax.lax.scan(
            substep, (sim.data, sim.gait, sim.ctrl, sim.q_des), noise_keys
        )
        power, dq2, dqd2 = jp.mean(per_step, axis=0)

        # Exploded or NaN physics: end the episode and keep NaN out of everything.
        nan = terminations.exploded(data.qpos, data.qvel, self._term_params)
        data = jax.tree.map(lambda new, old: jp.where(nan, old, new), data, sim.data)
        power, dq2, dqd2 = (jp.where(nan, 0.0, x) for x in (power, dq2, dqd2))
        sim = sim.replace(
            data=data,
            gait=gstate,
            ctrl=cstate,
            q_des=jp.where(nan, sim.q_des, q_des),
            command=command,
            step=sim.step + 1,
            push_force=push_force,
            push_left=push_left,
        )
        terms, clearance = self._terminations(data)
        fell = (
            terms["roll_pitch"] | terms["height"] | terms["link_ground"] | terms["self_collision"]
        )
        true = self._measure(data)
        tick = Tick(
            v_body=jp.where(nan, 0.0, true["base_linvel"]),
            omega=jp.where(nan, 0.0, true["base_angvel"]),
            height=true["base_height"][0],
            noisy=self._noisy(true, k_obs),
            power=power,
            dq2=dq2,
            dqd2=dqd2,
            terms=terms,
            clearance=clearance,
            nan=nan,
            fell=fell | nan,
        )
        return sim, tick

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
        return observation.body_linvel(self._torso_rot(data), v_world)

    def _base_angvel(self, data: mjx.Data) -> jax.Array:
        """Body-frame angular velocity, rad/s (free-joint qvel[3:6] is body frame)."""
        return data.qvel[self._root_vadr + 3 : self._root_vadr + 6]

    def _base_height(self, data: mjx.Data) -> jax.Array:
        return data.qpos[self._root_qadr + 2]

    def _measure(self, data: mjx.Data) -> dict[str, jax.Array]:
        """The true values of the measured observation parts (``observation.MEASURED``)."""
        return {
            "base_linvel": self._base_linvel(data),
            "base_angvel": self._base_angvel(data),
            "base_height": self._base_height(data)[None],
        }

    def _noisy(self, true: dict[str, jax.Array], rng: jax.Array) -> dict[str, jax.Array]:
        """One reading of the measured parts with Table 4 noise (if enabled)."""
        n = self._config.noise
        if not n.enabled:
            return dict(true)
        keys = jax.random.split(rng, len(true))
        return {
            name: true[name] + n.scale * n[name] * jax.random.normal(key, true[name].shape)
            for key, name in zip(keys, true, strict=True)
        }

    def _observation(self, sim: SimState, reading: dict[str, jax.Array]):
        """The policy's observation from a reading of the measured parts (the last one, or
        the decision window's mean) and the planner's state."""
        data = sim.data
        parts = {**reading, "last_action": sim.last_action, "target_vel": sim.command}
        if self._obs_layout != layout.OBS_LAYOUT:
            parts.update(observation.planner_parts(sim.gait))
        obs = observation.build(parts, self._obs_layout)
        if not self._config.privileged_critic:
            return obs
        true = self._measure(data)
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

    def _terminations(self, data: mjx.Data) -> tuple[dict[str, jax.Array], jax.Array]:
        """Paper §3.5, each condition separately (vkhex.robot.terminations), and the
        neighbouring legs' clearance [] m (``terminations.self_clearance``)."""
        ids = self._term_ids
        pose = terminations.pose(data, ids)
        sizes = terminations.sizes(self.sys, ids)
        return terminations.check_with_clearance(pose, sizes, self._term_params)
