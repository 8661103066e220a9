"""The decision structure and the reward terms against independent references.

One decision of the default env (a gait cycle, 70 ticks, the action held) against a
plain Python loop of 70 steps of the per-tick env (``decision.cycles = None``, the
paper's MDP) under the same action, with the decision's reward and observation rebuilt in
NumPy from the loop's ticks. Noise, pushes and randomization are off and the command is
fixed, so both see the same physics. The reward functions themselves against NumPy
formulas written out here.
"""

from __future__ import annotations

import jax
import jax.numpy as jp
import numpy as np
import pytest

from vkhex import layout
from vkhex.robot import gait, observation
from vkhex.sim import env as vkenv
from vkhex.sim import rewards

COMMAND = (0.25, 0.0, 0.0)
ACTION = (-0.2, 0.3, -0.6, 0.1, 0.5, -0.4, 0.2)


def _config(cycles):
    cfg = vkenv.default_config()
    cfg.decision.cycles = cycles
    cfg.noise.enabled = cfg.push.enabled = cfg.randomization.enabled = False
    cfg.initial_gait = "tripod"
    # A band wider than the legs' gaps at this command (0.1-0.2 m), so r_clearance is not 0
    # and the test sees which tick's gap the decision takes.
    cfg.reward.clearance_band = 0.5
    return cfg


@pytest.fixture(scope="module")
def decision_and_ticks():
    """(decision env, its state after reset and after one step, per-tick env, the
    per-tick states of 70 steps from the same reset)."""
    dec_env = vkenv.VkHexEnv(_config(vkenv.default_config().decision.cycles))
    tick_env = vkenv.VkHexEnv(_config(None))
    assert dec_env.ticks_per_step == 70 and tick_env.ticks_per_step == 1
    key = jax.random.PRNGKey(3)
    command = jp.asarray(COMMAND)
    action = jp.asarray(ACTION)

    # The command an argument, as in tests/test_rollout_cli.py, whose loop test jits this
    # same reset (and this env's step_trace): one compilation for both modules.
    s0 = jax.jit(lambda k, c: dec_env.set_command(dec_env.reset(k), c))(key, command)
    s1 = jax.jit(dec_env.step)(s0, action)

    # Reset jitted too, as the trainers do (an eager reset's arrays are placed
    # differently, and jit compiles once more for them).
    step = jax.jit(tick_env.step)
    t = jax.jit(lambda k, c: tick_env.set_command(tick_env.reset(k), c))(key, command)
    ticks = []
    for _ in range(dec_env.ticks_per_step):
        t = step(t, action)
        ticks.append(t)
    return dec_env, s0, s1, tick_env, ticks, step


def test_one_decision_is_the_ticks_of_a_loop(decision_and_ticks):
    dec_env, _, s1, _, ticks, step = decision_and_ticks
    assert step._cache_size() == 1, "the per-tick step retraced"
    end = ticks[-1].pipeline_state
    sim = s1.pipeline_state
    np.testing.assert_allclose(sim.data.qpos, end.data.qpos, atol=2e-5)
    np.testing.assert_allclose(sim.data.qvel, end.data.qvel, atol=2e-3)
    for a, b in zip(sim.gait, end.gait, strict=True):
        np.testing.assert_allclose(np.asarray(a, float), np.asarray(b, float), atol=1e-5)
    assert int(sim.step) == int(end.step) == dec_env.ticks_per_step
    np.testing.assert_allclose(sim.last_action, jp.asarray(ACTION), atol=1e-7)
    assert float(s1.done) == 0.0


def _numpy_reward_terms(env, ticks, previous, action):
    """The decision's raw terms from the per-tick loop, in NumPy (rewards.py docstring)."""
    rc = env.config.reward
    v = np.stack([np.asarray(env._base_linvel(t.pipeline_state.data)) for t in ticks])
    omega = np.stack([np.asarray(env._base_angvel(t.pipeline_state.data)) for t in ticks])
    power = np.array([float(t.metrics["power"]) for t in ticks])
    mass = float(np.sum(env.mj_model.body_mass))
    cmd = np.asarray(COMMAND)
    cmd_speed, speed = np.linalg.norm(cmd[:2]), np.linalg.norm(v.mean(axis=0)[:2])
    assert rc.vel_norm in ("l2", "along"), rc.vel_norm
    if rc.vel_norm == "along":
        err = _along_error(cmd, v.mean(axis=0))
    else:
        err = np.linalg.norm(cmd - v.mean(axis=0))
    if rc.vel_sigma_relative is None:
        width = rc.vel_sigma
    else:
        width = rc.vel_sigma_relative * max(cmd_speed, rc.vel_sigma_floor)
    if rc.energy_speed == "capped":
        ref = max(min(speed, cmd_speed), rc.energy_speed_floor)
    else:
        ref = max(cmd_speed if rc.energy_speed == "command" else speed, rc.cot_speed_guard)
    cot = power.mean() / (mass * 9.81 * ref)
    joint = np.array([float(t.metrics["reward/joint"]) for t in ticks]) / rc.scales.joint
    rp = 1.0 - np.exp(-rc.rp_beta * np.sum(omega**2, axis=1))
    gap = min(_numpy_clearance(env, t.pipeline_state.data.qpos) for t in ticks)
    return {
        "balance": rewards.penalty_bound(rc),
        "vel": 1.0 - np.exp(-err / width),
        "energy": min(cot, rc.cot_clip),
        "joint": joint.mean(),
        "rp": rp.mean(),
        "action_rate": np.mean(_circular_change(action, previous, env.periodic_entries) ** 2),
        "clearance": float(np.clip(1.0 - gap / rc.clearance_band, 0.0, 1.0)),
    }


def _numpy_clearance(env, qpos) -> float:
    """Neighbouring legs' smallest segment gap, m, on native MuJoCo's kinematics of qpos,
    with the closest points found by brute force (terminations.NEIGHBOURS pairs)."""
    import mujoco

    from vkhex.robot import mjcf, terminations

    m = env.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = np.asarray(qpos, np.float64)
    mujoco.mj_kinematics(m, d)
    ids = mjcf.termination_ids(m)
    knee, ankle, foot = (
        d.xpos[ids.femur_bodies],
        d.xpos[ids.tibia_bodies],
        d.site_xpos[ids.foot_sites],
    )
    radii = (m.geom_size[ids.femur_geom, 0], m.geom_size[ids.foot_geom, 0])
    margin = float(env.config.termination.self_collision_margin)
    t = np.linspace(0.0, 1.0, 201)[:, None]
    segs = [(knee, ankle), (ankle, foot)]
    best = np.inf
    for a, b in terminations.NEIGHBOURS:
        for i, (p0, p1) in enumerate(segs):
            for j, (q0, q1) in enumerate(segs):
                pa = p0[a] + t * (p1[a] - p0[a])
                pb = q0[b] + t * (q1[b] - q0[b])
                dist = np.min(np.linalg.norm(pa[:, None] - pb[None], axis=-1))
                best = min(best, dist - radii[i] - radii[j] - margin)
    return best


def _circular_change(action, previous, periodic):
    """a - a_prev, on the periodic entries the short way round (rewards docstring)."""
    d = np.asarray(action, np.float64) - np.asarray(previous, np.float64)
    for i in periodic:
        d[i] = (d[i] + 1.0) % 2.0 - 1.0
    return d


def test_decision_reward_is_eq15_on_the_window_means(decision_and_ticks):
    dec_env, s0, s1, _, ticks, _ = decision_and_ticks
    rc = dec_env.config.reward
    raw = _numpy_reward_terms(dec_env, ticks, s0.pipeline_state.last_action, ACTION)
    for name in rewards.TERMS:
        got = float(s1.metrics[f"reward/{name}"])
        assert got == pytest.approx(rc.scales[name] * raw[name], rel=2e-3, abs=2e-4), name
    want = sum(rc.scales[k] * raw[k] for k in rewards.TERMS)
    assert float(s1.reward) == pytest.approx(want, rel=2e-3, abs=5e-4)


def test_decision_observation_is_the_window_mean_and_the_planner(decision_and_ticks):
    dec_env, _, s1, tick_env, ticks, _ = decision_and_ticks
    # Noise off: each tick's reading is its true state.
    readings = [tick_env._measure(t.pipeline_state.data) for t in ticks]
    sl = layout.slices(dec_env.obs_layout)
    obs = np.asarray(s1.obs)
    for name in observation.MEASURED:
        want = np.mean([np.asarray(r[name]) for r in readings], axis=0)
        np.testing.assert_allclose(obs[sl[name]], want, atol=2e-4, err_msg=name)
    np.testing.assert_allclose(obs[sl["last_action"]], ACTION, atol=1e-6)
    np.testing.assert_allclose(obs[sl["target_vel"]], COMMAND, atol=1e-6)
    planner = observation.planner_parts(ticks[-1].pipeline_state.gait)
    for name, _ in layout.PLANNER_LAYOUT:
        np.testing.assert_allclose(obs[sl[name]], np.asarray(planner[name]), atol=1e-4)


def test_trace_holds_every_tick(decision_and_ticks):
    dec_env, s0, _, _, ticks, _ = decision_and_ticks
    _, trace = jax.jit(dec_env.step_trace)(s0, jp.asarray(ACTION))
    assert trace["speed"].shape == (dec_env.ticks_per_step,)
    want = np.array([float(t.metrics["speed"]) for t in ticks])
    np.testing.assert_allclose(np.asarray(trace["speed"]), want, atol=2e-3)
    # Two compilations of the same float32 physics round differently, and Newton at 2
    # iterations carries that into later ticks: 0.4 % of a tick's power where it is small
    # (5e-5 against a 0.49 peak in this window), hence the floor at 0.1 % of the peak.
    power = np.array([float(t.metrics["power"]) for t in ticks])
    np.testing.assert_allclose(
        np.asarray(trace["power"]), power, rtol=1e-3, atol=1e-3 * np.abs(power).max()
    )
    swing = np.stack([np.asarray(gait.in_swing(t.pipeline_state.gait)) for t in ticks])
    np.testing.assert_array_equal(np.asarray(trace["swing"]), swing)


# ------------------------------------------------------------------ terms vs NumPy
def _along_error(cmd: np.ndarray, v: np.ndarray) -> float:
    """|cmd - v| along the command's planar heading (cmd [3] with a planar part)."""
    return float(abs((cmd - v)[:2] @ (cmd[:2] / np.linalg.norm(cmd[:2]))))


def test_velocity_kernels_against_numpy():
    rc = rewards.default_config()
    rc.vel_norm, rc.vel_sigma_relative = "l2", None  # the fixed width first
    rng = np.random.default_rng(0)
    for _ in range(20):
        cmd, v = rng.uniform(-0.6, 0.6, 3), rng.uniform(-0.6, 0.6, 3)
        err = np.linalg.norm(cmd - v)
        rc.vel_kernel = "laplace"
        got = float(rewards.velocity(jp.asarray(cmd), jp.asarray(v), rc))
        assert got == pytest.approx(1 - np.exp(-err / rc.vel_sigma), rel=1e-5, abs=1e-6)
        rc.vel_kernel = "gauss"
        got = float(rewards.velocity(jp.asarray(cmd), jp.asarray(v), rc))
        assert got == pytest.approx(1 - np.exp(-rc.vel_k * err**2), rel=1e-5, abs=1e-6)
    rc.vel_kernel = "laplace"
    assert float(rewards.velocity(jp.zeros(3), jp.zeros(3), rc)) == pytest.approx(0.0, abs=1e-4)
    # "l1": |along| + |across| + |vertical| in the command's planar frame.
    rc.vel_norm = "l1"
    for _ in range(20):
        cmd, v = rng.uniform(-0.6, 0.6, 3), rng.uniform(-0.6, 0.6, 3)
        cmd[2] = 0.0
        h = cmd[:2] / np.linalg.norm(cmd[:2])
        d = cmd - v
        err = abs(d[:2] @ h) + abs(d[1] * h[0] - d[0] * h[1]) + abs(d[2])
        got = float(rewards.velocity(jp.asarray(cmd), jp.asarray(v), rc))
        assert got == pytest.approx(1 - np.exp(-err / rc.vel_sigma), rel=1e-5, abs=1e-6)
    # "along": |along| only; a sideways or vertical error costs nothing.
    rc.vel_norm = "along"
    for _ in range(20):
        cmd, v = rng.uniform(-0.6, 0.6, 3), rng.uniform(-0.6, 0.6, 3)
        cmd[2] = 0.0
        err = _along_error(cmd, v)
        got = float(rewards.velocity(jp.asarray(cmd), jp.asarray(v), rc))
        assert got == pytest.approx(1 - np.exp(-err / rc.vel_sigma), rel=1e-5, abs=1e-6)
    # A lateral error does not flatten the along-command slope (it does under "l2").
    lat = jp.array([0.0, 0.03, 0.0])
    cmd = jp.array([0.1, 0.0, 0.0])
    for norm, flat in (("l1", False), ("along", False), ("l2", True)):
        rc.vel_norm = norm
        slope = (
            float(rewards.velocity(cmd, jp.array([0.09, 0, 0]) + lat, rc))
            - float(rewards.velocity(cmd, jp.array([0.1, 0, 0]) + lat, rc))
        ) / 0.01
        assert (slope < 0.3 / rc.vel_sigma) == flat, (norm, slope)
    # vel_sigma_relative r: the width is r max(|v_cmd,xy|, vel_sigma_floor), so the same
    # fractional error costs the same at every command above the floor.
    rc.vel_norm, rc.vel_sigma_relative, rc.vel_sigma_floor = "along", 0.5, 0.1
    for _ in range(20):
        cmd, v = rng.uniform(-0.6, 0.6, 3), rng.uniform(-0.6, 0.6, 3)
        cmd[2] = 0.0
        err = _along_error(cmd, v)
        width = 0.5 * max(np.linalg.norm(cmd[:2]), 0.1)
        got = float(rewards.velocity(jp.asarray(cmd), jp.asarray(v), rc))
        assert got == pytest.approx(1 - np.exp(-err / width), rel=1e-5, abs=1e-6)
    fifteen_percent = [
        float(rewards.velocity(jp.array([c, 0.0, 0.0]), jp.array([1.15 * c, 0.0, 0.0]), rc))
        for c in (0.1, 0.3, 0.6)
    ]
    np.testing.assert_allclose(fifteen_percent, 1 - np.exp(-0.15 / 0.5), rtol=1e-5)
    below_floor = float(rewards.velocity(jp.array([0.02, 0, 0]), jp.array([0.07, 0, 0]), rc))
    assert below_floor == pytest.approx(1 - np.exp(-0.05 / 0.05), rel=1e-5)
    rc.vel_sigma_relative = 0.0
    with pytest.raises(ValueError, match="vel_sigma_relative"):
        rewards.validate(rc)


def test_energy_divides_by_the_commanded_or_the_actual_speed():
    rc = rewards.default_config()
    rc.energy_speed = "command"  # the default is "capped" (the next test)
    mass, g = 2.0, 9.81
    # 20 W walking 0.4 m/s commanded 0.2: "command" ranks the power at the command.
    got = float(rewards.energy(jp.float32(20.0), mass, jp.float32(0.4), jp.float32(0.2), g, rc))
    assert got == pytest.approx(20.0 / (mass * g * 0.2), rel=1e-5)
    rc.energy_speed = "actual"
    got = float(rewards.energy(jp.float32(20.0), mass, jp.float32(0.4), jp.float32(0.2), g, rc))
    assert got == pytest.approx(20.0 / (mass * g * 0.4), rel=1e-5)
    # Below the guard speed the denominator is held; huge powers are clipped.
    got = float(rewards.energy(jp.float32(5.0), mass, jp.float32(0.0), jp.float32(0.0), g, rc))
    assert got == pytest.approx(5.0 / (mass * g * rc.cot_speed_guard), rel=1e-5)
    got = float(rewards.energy(jp.float32(1e4), mass, jp.float32(0.3), jp.float32(0.3), g, rc))
    assert got == pytest.approx(rc.cot_clip)


def test_capped_energy_pays_neither_slowing_nor_overshooting():
    """The "capped" energy term: power over m g min(|v|, |v_cmd|), held at
    energy_speed_floor. Against a NumPy reading of the formula, and the property it exists
    for: with a power that grows more slowly than the speed (a CoT falling with speed, as
    every rhythmic gait's does here), the term is lowest at the command."""
    rc = rewards.default_config()
    rc.energy_speed = "capped"
    mass, g = 2.0, 9.81
    rng = np.random.default_rng(1)
    for _ in range(20):
        p, v, c = rng.uniform(1, 40), rng.uniform(0, 0.7), rng.uniform(0, 0.6)
        want = min(p / (mass * g * max(min(v, c), rc.energy_speed_floor)), rc.cot_clip)
        got = float(rewards.energy(jp.float32(p), mass, jp.float32(v), jp.float32(c), g, rc))
        assert got == pytest.approx(want, rel=1e-5)
    speeds = np.linspace(0.06, 0.16, 11)  # commanded 0.1; 10 kg, 15 W + 120 W per m/s
    terms = [
        float(rewards.energy(jp.float32(15 + 120 * v), 10.0, jp.float32(v), jp.float32(0.1), g, rc))
        for v in speeds
    ]
    assert max(terms) < rc.cot_clip
    assert speeds[int(np.argmin(terms))] == pytest.approx(0.1)


def test_action_rate_balance_and_paper_overrides():
    a, b = np.linspace(-1, 1, 7), np.linspace(1, -1, 7)
    got = float(rewards.action_rate(jp.asarray(a), jp.asarray(b)))
    assert got == pytest.approx(np.mean((a - b) ** 2), rel=1e-6)
    # Across the seam of the offsets' circle: -0.95 -> 0.95 is a change of 0.1, not 1.9.
    periodic = (1, 2, 3, 4, 5)
    got = float(rewards.action_rate(jp.asarray(a), jp.asarray(b), periodic))
    want = np.mean(_circular_change(a, b, periodic) ** 2)
    assert got == pytest.approx(want, rel=1e-6) and want < np.mean((a - b) ** 2)
    seam = np.zeros(7)
    seam[2], seam[0] = 0.95, 0.95
    prev = -seam
    got = float(rewards.action_rate(jp.asarray(seam), jp.asarray(prev), periodic))
    assert got == pytest.approx((1.9**2 + 0.1**2) / 7, rel=1e-5)
    assert float(rewards.balance(jp.asarray(True), 3.0, 2.0)) == -6.0
    assert float(rewards.balance(jp.asarray(False), 3.0, 2.0)) == 3.0
    cfg = rewards.default_config()
    for key, value in rewards.PAPER_OVERRIDES:
        node = cfg
        *parents, leaf = key.split(".")
        for name in parents:
            node = node[name]
        assert node[leaf] != value, f"{key} is already the paper's: not a deviation"
    with pytest.raises(ValueError, match="vel_kernel"):
        bad = rewards.default_config()
        bad.vel_kernel = "cauchy"
        rewards.validate(bad)


def test_a_config_from_before_the_decisions_keeps_its_meaning():
    """A run's env config without the issue-12 keys is completed with what their absence
    meant (per-tick decisions, 17-D observation, eq. 11/12 as printed), not the new
    defaults, so old runs evaluate as they were trained."""
    import ml_collections

    old = vkenv.default_config().to_dict()
    for key in ("decision", "obs", "episode_seconds"):
        del old[key]
    for key in ("vel_kernel", "vel_sigma", "energy_speed"):
        del old["reward"][key]
    del old["reward"]["scales"]["action_rate"]
    del old["reward"]["scales"]["clearance"]
    del old["reward"]["clearance_band"]
    del old["gait"]["standing_start"]
    del old["reward"]["action_rate_circular"]
    old["episode_length"] = 500
    cfg = vkenv.complete_config(ml_collections.ConfigDict(old))
    assert vkenv.decision_ticks(cfg) == 1 and vkenv.episode_steps(cfg) == 500
    assert layout.obs_layout_for(cfg) == layout.OBS_LAYOUT
    assert cfg.reward.vel_kernel == "gauss" and cfg.reward.energy_speed == "actual"
    assert cfg.reward.scales.action_rate == 0.0 and cfg.gait.standing_start is False
    assert cfg.reward.action_rate_circular is False
    assert cfg.reward.scales.clearance == 0.0
    # Keys it has are kept; a current config is unchanged.
    assert cfg.reward.scales.vel == old["reward"]["scales"]["vel"]
    assert vkenv.complete_config(vkenv.default_config()).to_dict() == (
        vkenv.default_config().to_dict()
    )


def test_vmapped_scans_batch_each_body_once(monkeypatch):
    """Under jax.vmap, lax.scan's batching rule traces its body again for as long as a
    carry enters unbatched and leaves batched; the tick scan's body holds the substep
    scan and mjx.step, so each extra pass costs seconds of every trace (a rollout traced
    in 10.8 s with 3 passes, 5 s with 1). ``env.batched_like`` ties the carries to a key:
    the trainers' ``vmap(env.step)`` and an evaluation rollout (reset inside the vmap)
    batch every large body once. Tracing only, nothing compiles."""
    from jax._src.interpreters import batching
    from jax._src.lax.control_flow import loops

    from vkhex.sim import rollout

    bodies: set[int] = set()  # scan bodies of more than 100 equations (ours, not MJX's)
    seen: dict[int, int] = {}  # body -> times batched
    scan_rule = batching.fancy_primitive_batchers[loops.scan_p]
    original = batching.batch_jaxpr

    def rule(*args, jaxpr, **kwargs):
        if len(jaxpr.jaxpr.eqns) > 100:
            bodies.add(id(jaxpr.jaxpr))
        return scan_rule(*args, jaxpr=jaxpr, **kwargs)

    def counting(closed_jaxpr, *args, **kwargs):
        if id(closed_jaxpr.jaxpr) in bodies:
            seen[id(closed_jaxpr.jaxpr)] = seen.get(id(closed_jaxpr.jaxpr), 0) + 1
        return original(closed_jaxpr, *args, **kwargs)

    monkeypatch.setitem(batching.fancy_primitive_batchers, loops.scan_p, rule)
    monkeypatch.setattr(batching, "batch_jaxpr", counting)
    env = vkenv.VkHexEnv(_config(0.5))
    keys = jax.random.split(jax.random.PRNGKey(0), 3)
    states = jax.eval_shape(jax.vmap(env.reset), keys)
    actions = jax.ShapeDtypeStruct((3, env.action_size), jp.float32)
    jax.jit(jax.vmap(env.step)).trace(states, actions)
    assert len(seen) >= 2 and max(seen.values()) == 1, seen  # tick and substep bodies
    seen.clear()
    run = rollout.make_rollout(env, None, 2)
    run.jitted.trace(keys, jp.zeros((3, 3)), jp.zeros((3, env.action_size)), None)
    assert len(seen) >= 3 and max(seen.values()) == 1, seen  # + the decision body
