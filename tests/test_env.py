"""Env contract, terminations, randomization and rhythmic walking.

Compiled functions are shared per module: one wrapped (randomized, auto-reset)
batched reset/step, one walking rollout, one termination check. One env step is one
decision (a gait cycle, 70 ticks, in the default config); tests/test_decisions.py
checks it against a per-tick loop.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jp
import mujoco
import numpy as np
import pytest
from brax.envs.wrappers import training as brax_training
from mujoco import mjx

from vkhex import constants, layout
from vkhex.robot import gait as gait_lib
from vkhex.robot import kinematics
from vkhex.sim import env as vkenv
from vkhex.sim import rewards, rollout

BATCH = 4


@pytest.fixture(scope="module")
def env() -> vkenv.VkHexEnv:
    cfg = vkenv.default_config()
    cfg.push.interval_seconds = 0.3  # several pushes within a short test rollout
    return vkenv.VkHexEnv(cfg)


@pytest.fixture(scope="module")
def wrapped(env):
    """Brax's training wrappers with Table 3 randomization, as the trainers use them."""
    keys = jax.random.split(jax.random.PRNGKey(1), BATCH)
    rand = functools.partial(env.randomization_fn, rng=keys)
    w = brax_training.wrap(env, episode_length=2, action_repeat=1, randomization_fn=rand)
    return w, jax.jit(w.reset), jax.jit(w.step)


@pytest.fixture(scope="module")
def random_rollout(wrapped):
    """5 random-action decisions: 3.5 s per robot, with auto-resets."""
    _, reset, step = wrapped
    state = reset(jax.random.split(jax.random.PRNGKey(0), BATCH))
    key = jax.random.PRNGKey(2)
    states, cache_sizes = [], []
    for _ in range(5):
        key, k = jax.random.split(key)
        action = jax.random.uniform(k, (BATCH, layout.ACTION_SIZE), minval=-1, maxval=1)
        state = step(state, action)
        states.append(state)
        cache_sizes.append(step._cache_size())
    return states, cache_sizes


def test_layout_is_the_papers_17_and_7_plus_the_planner_state(env):
    assert layout.OBS_SIZE == 17
    assert layout.ACTION_SIZE == 7
    names = [n for n, _ in layout.OBS_LAYOUT]
    assert names == ["base_linvel", "base_angvel", "base_height", "last_action", "target_vel"]
    assert env.obs_layout == layout.OBS_LAYOUT + layout.PLANNER_LAYOUT
    assert env.observation_size == 17 + 36
    cfg = vkenv.default_config()
    cfg.obs.planner_state = False
    assert layout.obs_layout_for(cfg) == layout.OBS_LAYOUT


def test_reward_terms_match_config_scales(env):
    assert set(rewards.TERMS) == set(env.config.reward.scales.keys())
    reward_keys = {k for k in vkenv.METRIC_KEYS if k.startswith("reward/")}
    assert reward_keys == {f"reward/{t}" for t in rewards.TERMS}


def test_reset_and_step_shapes_and_metric_keys(wrapped, random_rollout):
    w, _, _ = wrapped
    states, _ = random_rollout
    s = states[0]
    assert s.obs.shape == (BATCH, env_obs_size := layout.size(w.obs_layout))
    assert s.reward.shape == (BATCH,)
    assert s.done.shape == (BATCH,)
    assert set(s.metrics) == set(vkenv.METRIC_KEYS)
    assert w.observation_size == env_obs_size == 53 and w.action_size == 7


def test_reset_with_kinematics_steps_as_a_full_forward_pass_would(wrapped, monkeypatch):
    """The env's reset runs MJX's kinematics, not its whole forward pass (collisions,
    solver): the observation and every later step are the same as from a reset through
    mjx.forward, bit for bit (randomized models, random actions): the first step's state
    whole, and after the episode's auto-reset its observation, reward and done."""
    w, reset, step = wrapped
    keys = jax.random.split(jax.random.PRNGKey(5), BATCH)
    ours = reset(keys)
    monkeypatch.setattr(vkenv, "_mjx_kinematics", jax.jit(mjx.forward))
    full = jax.jit(lambda k: w.reset(k))(keys)
    assert not np.array_equal(
        np.asarray(ours.pipeline_state.data.qacc), np.asarray(full.pipeline_state.data.qacc)
    )
    np.testing.assert_array_equal(np.asarray(ours.obs), np.asarray(full.obs))
    action = jax.random.uniform(jax.random.PRNGKey(6), (BATCH, layout.ACTION_SIZE), minval=-1)
    for i in range(2):  # episode_length 2: the second step auto-resets
        ours, full = step(ours, action), step(full, action)
        for name in ("obs", "reward", "done"):
            np.testing.assert_array_equal(
                np.asarray(getattr(ours, name)), np.asarray(getattr(full, name)), err_msg=name
            )
        if i == 0:
            for a, b in zip(
                jax.tree.leaves(ours.pipeline_state),
                jax.tree.leaves(full.pipeline_state),
                strict=True,
            ):
                np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert np.all(np.asarray(ours.done) == 1)
    assert step._cache_size() == 1


def test_step_does_not_retrace(random_rollout):
    _, cache_sizes = random_rollout
    assert cache_sizes[-1] == 1, cache_sizes[:5]


def test_reward_is_the_sum_of_logged_terms(random_rollout):
    states, _ = random_rollout
    for s in states[::20]:
        total = sum(np.asarray(s.metrics[f"reward/{t}"]) for t in rewards.TERMS)
        np.testing.assert_allclose(total, np.asarray(s.reward), rtol=1e-5, atol=1e-5)


def test_living_never_pays_less_than_falling(env, wrapped, random_rollout):
    """With lambda = "auto" every step alive earns >= 0 and a fall earns -alpha lambda, so
    ending an episode early can never out-score staying up (rewards.py docstring)."""
    rc = env.config.reward
    lam = rewards.balance_lambda(rc)
    assert rc.balance_lambda is None and lam == pytest.approx(rewards.penalty_bound(rc))
    states, _ = random_rollout
    reward = np.stack([np.asarray(s.reward) for s in states])
    fell = np.stack([np.asarray(s.metrics["term/fell"]) for s in states]).astype(bool)
    assert reward[~fell].min() >= 0.0

    # A robot rolled past the limit falls on its next step: balance -alpha lambda plus
    # that step's penalties, each within its bound.
    _, _, step = wrapped
    state = states[-1]
    sim = state.pipeline_state
    roll = 0.5 * (env.config.termination.max_roll + 0.2)
    quat = jp.array([np.cos(roll), np.sin(roll), 0.0, 0.0])
    a = env._root_qadr + 3
    qpos = sim.data.qpos.at[:, a : a + 4].set(quat)
    out = step(
        state.replace(pipeline_state=sim.replace(data=sim.data.replace(qpos=qpos))),
        jp.zeros((BATCH, layout.ACTION_SIZE)),
    )
    assert np.all(np.asarray(out.metrics["term/roll_pitch"]) == 1.0)
    r = np.asarray(out.reward)
    assert np.all(r <= -rc.fall_alpha * lam + 1e-4)
    assert np.all(r >= -rc.fall_alpha * lam - lam - 1e-4)


def test_penalty_bound_follows_the_scales():
    rc = rewards.default_config()
    bound = 3.0 + 0.3 * rc.cot_clip + 0.1 * 2 + 0.35 + 0.25 * 4 + 1.0 * 1
    assert rewards.penalty_bound(rc) == pytest.approx(bound)
    rc.scales.vel = -0.1
    rc.scales.action_rate = 0.0
    rc.scales.clearance = 0.0
    assert rewards.penalty_bound(rc) == pytest.approx(0.1 + 0.3 * rc.cot_clip + 0.2 + 0.35)
    rc.balance_lambda = 1.5
    assert rewards.balance_lambda(rc) == 1.5


def test_long_random_rollout_has_no_nan(random_rollout):
    states, _ = random_rollout
    for s in states:
        assert np.all(np.isfinite(np.asarray(s.obs)))
        assert np.all(np.isfinite(np.asarray(s.reward)))
        for v in s.metrics.values():
            assert np.all(np.isfinite(np.asarray(v)))


def test_random_actions_fall_and_auto_reset(random_rollout):
    """Episodes end (the wrapper's 2-decision limit, or a fall); the wrapper must then
    restart them."""
    states, _ = random_rollout
    dones = np.stack([np.asarray(s.done) for s in states])
    assert dones.sum() > 0
    steps = np.stack([np.asarray(s.pipeline_state.step) for s in states])
    assert np.any(np.diff(steps, axis=0) < 0), "episode counter never restarted"


def test_pushes_have_the_papers_magnitude(random_rollout):
    states, _ = random_rollout
    forces = np.stack([np.asarray(s.pipeline_state.push_force) for s in states])
    mag = np.linalg.norm(forces, axis=-1)
    assert mag.max() > 0.0, "no push was applied"
    assert mag.max() <= 5.0 + 1e-5
    assert np.all(np.abs(forces[..., 2]) < 1e-6), "pushes are horizontal"


def test_randomization_ranges(env):
    keys = jax.random.split(jax.random.PRNGKey(3), 256)
    sys_v, in_axes = env.randomization_fn(env.sys, keys)
    m = env.mj_model
    rc = env.config.randomization
    torso = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, constants.ROOT_BODY)
    com = np.asarray(sys_v.body_ipos)[:, torso] - m.body_ipos[torso]
    assert np.all(np.abs(com) <= rc.com_offset + 1e-7) and np.abs(com).max() > 0.8 * rc.com_offset
    legs = [
        mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"{leg}_{link}")
        for leg in constants.LEGS
        for link in ("coxa", "femur", "tibia")
    ]
    dmass = np.asarray(sys_v.body_mass)[:, legs] - m.body_mass[legs]
    assert np.all(np.abs(dmass) <= rc.link_mass_offset + 1e-7)
    np.testing.assert_allclose(np.asarray(sys_v.body_mass)[:, torso], m.body_mass[torso])
    inertia = np.asarray(sys_v.body_inertia)[:, 1:] / m.body_inertia[1:]
    assert inertia.min() >= 0.8 - 1e-6 and inertia.max() <= 1.2 + 1e-6
    torque = np.asarray(sys_v.actuator_ctrlrange)[..., 1] / m.actuator_ctrlrange[:, 1]
    assert torque.min() >= 0.8 - 1e-6 and torque.max() <= 1.2 + 1e-6
    assert torque.std() > 0.05, "each actuator gets its own draw"
    fric_ids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, g) for g in constants.FOOT_GEOMS]
    fric = np.asarray(sys_v.geom_friction)[:, fric_ids, 0]
    assert fric.min() >= 0.5 - 1e-6 and fric.max() <= 1.2 + 1e-6
    assert in_axes.body_mass == 0 and in_axes.body_pos is None


# ------------------------------------------------------------------ terminations
@pytest.fixture(scope="module")
def terminations(env):
    """Jitted (qpos -> (termination flags, neighbouring legs' clearance m)) through
    mjx.forward of the env's model."""

    def fn(qpos):
        data = mjx.forward(env.sys, mjx.make_data(env.sys).replace(qpos=qpos))
        return env._terminations(data)

    return jax.jit(fn)


def _stance_qpos(env, height=None, joints=None, quat=(1.0, 0.0, 0.0, 0.0)) -> jax.Array:
    qpos = np.array(env.mj_model.qpos0)
    qpos[2] = env._stance_height if height is None else height
    qpos[3:7] = quat
    q = kinematics.stance_joint_angles(env.config.kinematics, np)
    if joints is not None:
        for name, value in joints.items():
            q[constants.JOINT_NAMES.index(name)] = value
    qpos[np.asarray(env._qadr)] = q
    return jp.asarray(qpos)


def _flags(terminations, qpos) -> dict[str, bool]:
    return {k: bool(v) for k, v in terminations(qpos)[0].items()}


def test_nominal_stance_terminates_nothing(env, terminations):
    assert not any(_flags(terminations, _stance_qpos(env)).values())


def test_roll_beyond_limit_terminates(env, terminations):
    angle = env.config.termination.max_roll + 0.1
    quat = (np.cos(angle / 2), np.sin(angle / 2), 0.0, 0.0)
    flags = _flags(terminations, _stance_qpos(env, height=0.6, quat=quat))
    assert flags["roll_pitch"]
    angle = env.config.termination.max_pitch + 0.1
    quat = (np.cos(angle / 2), 0.0, np.sin(angle / 2), 0.0)
    assert _flags(terminations, _stance_qpos(env, height=0.6, quat=quat))["roll_pitch"]
    angle = env.config.termination.max_roll - 0.1
    quat = (np.cos(angle / 2), np.sin(angle / 2), 0.0, 0.0)
    assert not _flags(terminations, _stance_qpos(env, height=0.6, quat=quat))["roll_pitch"]


def test_low_body_terminates(env, terminations):
    low = env.config.termination.min_height - 0.01
    flags = _flags(terminations, _stance_qpos(env, height=low))
    assert flags["height"]


def test_shank_on_ground_terminates(env, terminations):
    # Feet 5 cm into the floor: the lower tibia capsule touches, the torso does not.
    flags = _flags(terminations, _stance_qpos(env, height=env._stance_height - 0.05))
    assert flags["link_ground"] and not flags["height"]


def test_torso_on_ground_terminates(env, terminations):
    # Legs folded up, torso lying on the floor.
    folded = {f"{leg}_knee": 1.5 for leg in constants.LEGS}
    flags = _flags(terminations, _stance_qpos(env, height=0.03, joints=folded))
    assert flags["link_ground"]


def test_neighbouring_legs_crossing_terminates(env, terminations):
    # RF swung back and RM swung forward into each other.
    crossed = {"RF_hip": -1.0, "RM_hip": 1.0}
    assert _flags(terminations, _stance_qpos(env, height=0.6, joints=crossed))["self_collision"]
    apart = {"RF_hip": 0.3, "RM_hip": -0.3}
    assert not _flags(terminations, _stance_qpos(env, height=0.6, joints=apart))["self_collision"]
    # The clearance the reward reads is the termination's gap: it shrinks as the two legs
    # swing toward each other and is negative when they cross.
    gaps = [
        float(terminations(_stance_qpos(env, height=0.6, joints={"RF_hip": -h, "RM_hip": h}))[1])
        for h in (0.0, 0.3, 0.6, 1.0)
    ]
    assert gaps[0] > gaps[1] > gaps[2] > 0.0 > gaps[3], gaps


def test_nan_physics_ends_episode_without_leaking(wrapped, random_rollout):
    _, _, step = wrapped
    state = random_rollout[0][-1]
    sim = state.pipeline_state
    bad = sim.data.qvel.at[0, 0].set(jp.nan)
    state = state.replace(pipeline_state=sim.replace(data=sim.data.replace(qvel=bad)))
    out = step(state, jp.zeros((BATCH, layout.ACTION_SIZE)))
    assert float(out.metrics["term/nan"][0]) == 1.0
    assert float(out.done[0]) == 1.0
    assert np.all(np.isfinite(np.asarray(out.obs)))
    assert np.all(np.isfinite(np.asarray(out.reward)))


# ------------------------------------------------------------------ walking
WALKS = (("tripod", 0.1), ("tripod", 0.3), ("tripod", 0.5), ("quadruped", 0.2), ("wave", 0.1))


@pytest.fixture(scope="module")
def walks():
    """5.6 s (8 decisions) of each rhythmic gait on the nominal model, no noise, no
    pushes, starting in the gait ("action")."""
    cfg = vkenv.default_config()
    cfg.noise.enabled = False
    cfg.push.enabled = False
    cfg.initial_gait = "action"
    env = vkenv.VkHexEnv(cfg)
    actions = jp.stack([rollout.rhythmic_action(env, g, v) for g, v in WALKS])
    commands = jp.array([[v, 0.0, 0.0] for _, v in WALKS])
    steps = 8

    def one(key, command, action):
        state = env.set_command(env.reset(key), command)

        def body(s, _):
            n = env.step(s, action)
            return n.replace(done=jp.zeros_like(n.done)), (n.done, n.metrics["speed"])

        return jax.lax.scan(body, state, None, length=steps)[1]

    keys = jax.random.split(jax.random.PRNGKey(0), len(WALKS))
    done, speed = jax.jit(jax.vmap(one))(keys, commands, actions)
    return np.asarray(done), np.asarray(speed)


@pytest.mark.parametrize("i", range(len(WALKS)), ids=[f"{g}-{v}" for g, v in WALKS])
def test_rhythmic_gait_walks_at_commanded_speed(walks, i):
    gait_name, v = WALKS[i]
    done, speed = walks
    assert not done[i].any(), f"{gait_name} at {v} m/s fell"
    mean = speed[i, 2:].mean()  # after the first 1.4 s
    assert abs(mean - v) <= 0.15 * v, f"{gait_name}: {mean:.3f} m/s for {v} m/s"


def test_fixed_gait_leaves_the_policy_only_the_step_length():
    cfg = vkenv.default_config()
    cfg.fixed_gait = "tripod"
    cfg.noise.enabled = cfg.push.enabled = False
    env = vkenv.VkHexEnv(cfg)
    step = jax.jit(env.step)
    # Reset jitted, as the trainers run it: an eager reset compiles op by op (about a
    # minute on 2 cores) and places its arrays so that the step compiles once more.
    state = jax.jit(env.reset)(jax.random.PRNGKey(0))
    action = jp.array([1.0, -0.3, 0.9, 0.2, -0.7, 0.4, 0.5])
    out = step(state, action)
    want = rollout.rhythmic_action(env, "tripod", 0.0)
    np.testing.assert_allclose(out.pipeline_state.last_action[:-1], want[:-1], atol=1e-6)
    assert float(out.pipeline_state.last_action[-1]) == pytest.approx(0.5)


def test_step_residual_reads_the_commanded_speed():
    """With gait.step_residual a zero residual latches s = v (1 - P) T at lift-off."""
    cfg = vkenv.default_config()
    cfg.fixed_gait = "tripod"
    cfg.gait.step_residual = 0.05
    cfg.noise.enabled = cfg.push.enabled = False
    cfg.randomization.enabled = False
    env = vkenv.VkHexEnv(cfg)
    v = 0.3
    action = jp.zeros(layout.ACTION_SIZE)

    def body(s, _):
        return env.step(s, action), None

    def run(key):
        state = env.set_command(env.reset(key), jp.array([v, 0.0, 0.0]))
        # 1.4 s (2 decisions): both tripod groups have lifted off at least once.
        return jax.lax.scan(body, state, None, length=2)[0]

    # Reset inside the one jitted function (an eager reset compiles op by op).
    state = jax.jit(run)(jax.random.PRNGKey(0))
    gs = state.pipeline_state.gait
    duty, _ = gait_lib.RHYTHMIC_GAITS["tripod"]
    want = 0.5 * v * (1.0 - duty) * cfg.gait.cycle_time
    np.testing.assert_allclose(np.asarray(gs.touchdown)[:, 0], want, rtol=1e-4)


def test_env_step_holds_non_finite_actions(wrapped, random_rollout):
    """Property test (hypothesis) over wide and non-finite actions on the compiled,
    randomized, batched step: the state, observation and reward stay finite, a NaN or
    infinite entry is held at the previous action (fault/action counts it) and a huge
    finite one is clipped to [-1, 1]."""
    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as st

    _, _, step = wrapped
    state = random_rollout[0][-1]
    entry = st.one_of(
        st.sampled_from([np.nan, np.inf, -np.inf, 1e30, -1e30]),
        st.floats(-3.0, 3.0, allow_nan=False),
    )

    @settings(max_examples=8, deadline=None, suppress_health_check=list(HealthCheck))
    @given(st.lists(entry, min_size=BATCH * 7, max_size=BATCH * 7))
    def run(values):
        action = np.asarray(values, np.float32).reshape(BATCH, 7)
        out = step(state, jp.asarray(action))
        sim = out.pipeline_state
        for leaf in jax.tree.leaves((sim.gait, sim.ctrl, sim.q_des, sim.last_action, out.obs)):
            assert np.all(np.isfinite(np.asarray(leaf, float)))
        assert np.all(np.isfinite(np.asarray(out.reward)))
        bad = ~np.all(np.isfinite(action), axis=1)
        np.testing.assert_array_equal(np.asarray(out.metrics["fault/action"]), bad)
        prev = np.asarray(state.pipeline_state.last_action)
        want = np.clip(np.where(np.isfinite(action), action, prev), -1.0, 1.0)
        # An episode that ended on this step restarts (auto-reset) with the reset action.
        live = np.asarray(out.done) == 0
        np.testing.assert_allclose(np.asarray(sim.last_action)[live], want[live], atol=1e-6)

    run()
