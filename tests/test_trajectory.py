"""Foot trajectories: profiles, continuity, a plain-Python reference (both backends),
exact velocities, random-action continuity."""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jp
import numpy as np
import pytest

from vkhex.constants import NUM_LEGS
from vkhex.robot import gait
from vkhex.robot import trajectory as tr

DT = 0.002  # physics substep, s
SUBSTEPS = 5  # a new command every 10 ms
TICKS = 300  # 3 s of policy ticks
BATCH = 64


@pytest.fixture(scope="module")
def gp() -> gait.GaitParams:
    # The planner as it walks: legs take the command from the first substep. The standing
    # start (the default) has tests of its own (test_standing_start_*).
    cfg = gait.default_config()
    cfg.standing_start = False
    return gait.GaitParams.from_config(cfg)


@pytest.fixture(scope="module")
def tp() -> tr.TrajectoryParams:
    return tr.TrajectoryParams.from_config(tr.default_config())


@pytest.fixture(scope="module")
def foot_fn(tp):
    """jit(vmap(foot_offset)) over legs/samples."""
    return jax.jit(jax.vmap(lambda p, lo, td, sup: tr.foot_offset(p, lo, td, sup, tp)))


def _np_foot(phi, liftoff, touchdown, support, tp: tr.TrajectoryParams) -> np.ndarray:
    """Plain NumPy, sample by sample, with eq. 4's literal sgn form (float64)."""
    out = np.zeros((len(phi), 3))
    for k, (p, lo, td, sup) in enumerate(zip(phi, liftoff, touchdown, support, strict=True)):
        if p < 1.0:
            t = p
            fx = t - math.sin(2 * math.pi * t) / (2 * math.pi)
            fz = np.sign(0.5 - t) * (2 * (t - math.sin(4 * math.pi * t) / (4 * math.pi)) - 1) + 1
            out[k, :2] = lo + (td - lo) * fx
            out[k, 2] = tp.step_height * fz
        else:
            t = p - 1.0
            out[k, :2] = sup
            out[k, 2] = -tp.delta * math.sin(math.pi * t) - tp.eta * tp.delta * math.sin(
                2 * math.pi * t
            )
    return out


def test_profile_values(tp):
    tau = jp.array([0.0, 0.25, 0.5, 0.75, 1.0])
    horizontal, vertical = (np.asarray(a) for a in tr.swing_profile(tau))
    np.testing.assert_allclose(horizontal[[0, 2, 4]], [0.0, 0.5, 1.0], atol=1e-7)
    np.testing.assert_allclose(vertical[[0, 2, 4]], [0.0, 1.0, 0.0], atol=1e-7)
    np.testing.assert_allclose(vertical[1], vertical[3], atol=1e-7)  # symmetric about the apex
    grid = jp.linspace(0.0, 1.0, 1001)
    _, v = tr.swing_profile(grid)
    assert float(jp.max(v)) == pytest.approx(1.0) and float(jp.min(v)) >= 0.0
    z = np.asarray(tr.support_profile(grid, tp))
    np.testing.assert_allclose(z[[0, -1]], 0.0, atol=1e-8)
    np.testing.assert_allclose(z[500], -tp.delta, atol=1e-8)
    assert np.all(z[1:-1] < 0.0)  # presses into the ground over the whole support


def test_swing_ends_have_zero_vertical_velocity_and_acceleration(tp):
    """Numerical derivatives at τ = 0 and 1 against a profile that does not have them."""
    eps = 1e-3
    _, z = tr.swing_profile(jp.array([0.0, eps, 2 * eps, 1 - 2 * eps, 1 - eps, 1.0], jp.float32))
    z = np.asarray(z, np.float64)
    vel = np.array([(z[1] - z[0]) / eps, (z[5] - z[4]) / eps])
    acc = np.array([z[2] - 2 * z[1] + z[0], z[5] - 2 * z[4] + z[3]]) / eps**2
    # z ~ (16π²/3) τ³ near the ends: velocity ~ 5e-5, acceleration ~ 0.1 at ε = 1e-3,
    # where the plain cycloid (1 - cos 2πτ)/2 has acceleration 2π² ≈ 20 and sin(πτ)
    # has velocity π.
    assert np.all(np.abs(vel) < 1e-3), vel
    assert np.all(np.abs(acc) < 0.5), acc
    # Exact derivatives by autodiff agree.
    d1 = jax.vmap(jax.grad(lambda t: tr.swing_profile(t)[1]))
    d2 = jax.vmap(jax.grad(jax.grad(lambda t: tr.swing_profile(t)[1])))
    ends = jp.array([0.0, 1.0])
    np.testing.assert_allclose(np.asarray(d1(ends)), 0.0, atol=1e-5)
    np.testing.assert_allclose(np.asarray(d2(ends)), 0.0, atol=1e-3)
    # The horizontal swing also starts and ends at rest relative to the body.
    h1 = jax.vmap(jax.grad(lambda t: tr.swing_profile(t)[0]))
    np.testing.assert_allclose(np.asarray(h1(ends)), 0.0, atol=1e-6)


def test_foot_offset_continuous_at_touchdown_and_liftoff(foot_fn):
    rng = np.random.default_rng(0)
    td = rng.uniform(-0.1, 0.1, (16, 2)).astype(np.float32)
    lo = rng.uniform(-0.1, 0.1, (16, 2)).astype(np.float32)
    eps = 1e-5
    ones = np.ones(16, np.float32)
    # The planner starts the support at the touchdown point.
    before_td = foot_fn(ones - eps, lo, td, td)
    at_td = foot_fn(ones, lo, td, td)
    np.testing.assert_allclose(at_td, before_td, atol=1e-5)
    np.testing.assert_allclose(np.asarray(at_td)[:, :2], td, atol=1e-7)
    np.testing.assert_allclose(np.asarray(at_td)[:, 2], 0.0, atol=1e-7)
    # The next swing starts (liftoff) where the support foot is at its end.
    end = rng.uniform(-0.1, 0.1, (16, 2)).astype(np.float32)
    end_support = foot_fn(2 * ones - eps, lo, td, end)
    start_swing = foot_fn(0 * ones, end, lo, td)
    np.testing.assert_allclose(end_support, start_swing, atol=1e-5)
    np.testing.assert_allclose(np.asarray(start_swing)[:, :2], end, atol=1e-7)


def test_matches_numpy_reference(tp, foot_fn):
    """The one foot_offset, jitted float32 and on float64 NumPy, against the reference."""
    rng = np.random.default_rng(1)
    n = 256
    phi = rng.uniform(0.0, 2.0, n)
    phi[:6] = [0.0, 0.25, 0.5, 1.0, 1.5, 1.75]
    lo, td, sup = (rng.uniform(-0.1, 0.1, (n, 2)) for _ in range(3))
    want = _np_foot(phi, lo, td, sup, tp)
    got = np.asarray(foot_fn(*(jp.asarray(a, jp.float32) for a in (phi, lo, td, sup))))
    np.testing.assert_allclose(got, want, atol=2e-6)
    got64 = tr.foot_offset(phi, lo, td, sup, tp)
    assert isinstance(got64, np.ndarray) and got64.dtype == np.float64
    np.testing.assert_allclose(got64, want, atol=1e-14)


def test_foot_velocity_is_the_derivative_of_the_offset(tp):
    """The analytic foot_velocity against forward-mode autodiff of foot_offset (float32)
    and against a central difference of the float64 NumPy foot_offset."""
    rng = np.random.default_rng(2)
    n = 64
    # Stay away from φ = 1 and 0/2, where the horizontal velocity changes at touchdown.
    phi = np.concatenate([rng.uniform(0.02, 0.98, n), rng.uniform(1.02, 1.98, n)])
    lo, td, sup, sv = (rng.uniform(-0.1, 0.1, (2 * n, 2)) for _ in range(4))
    rate = rng.uniform(1.0, 10.0, 2 * n)
    f32 = [jp.asarray(a, jp.float32) for a in (phi, rate, lo, td, sup, sv)]
    vel = np.asarray(tr.foot_velocity(f32[0], f32[1], f32[2], f32[3], f32[5], tp))
    _, jvp = jax.jvp(lambda p: tr.foot_offset(p, f32[2], f32[3], f32[4], tp), (f32[0],), (f32[1],))
    # In support the foot also moves with the planner's support velocity.
    want = np.array(jvp)
    want[n:, :2] += sv[n:]
    np.testing.assert_allclose(vel, want, atol=1e-5, rtol=1e-5)

    h = 1e-6
    fd = (
        rate[:, None]
        * (tr.foot_offset(phi + h, lo, td, sup, tp) - tr.foot_offset(phi - h, lo, td, sup, tp))
        / (2 * h)
    )
    fd[n:, :2] += sv[n:]
    vel64 = tr.foot_velocity(phi, rate, lo, td, sv, tp)
    np.testing.assert_allclose(vel64, fd, atol=1e-7, rtol=1e-7)


def _cycle_rollout(gp, tp):
    """Foot offsets and velocities along one constant-command tripod cycle, jitted."""
    cmd = gait.rhythmic_command("tripod", 0.15, jp.array([0.6, 0.8]))

    def body(state, _):
        state = gait.step(state, cmd, gp, DT)
        return state, (tr.foot_offsets(state, tp), tr.foot_velocities(state, gp, tp))

    state = gait.init_state(cmd, gp)
    # Warm up over a cycle so every leg has latched the command.
    warmup = round(1.5 * gp.cycle_time / DT)
    state = jax.lax.scan(lambda s, _: (gait.step(s, cmd, gp, DT), None), state, None, warmup)[0]
    return jax.lax.scan(body, state, None, length=300)[1]


def test_foot_velocities_along_gait(gp, tp):
    pos, vel = (np.asarray(a) for a in jax.jit(lambda: _cycle_rollout(gp, tp))())
    fd = (pos[2:] - pos[:-2]) / (2 * DT)
    err = np.abs(fd - vel[1:-1]).max(axis=-1)  # [T, 6]
    # Exclude the samples straddling touchdown, where the horizontal velocity steps
    # from 0 (end of swing) to -s / T_st (support).
    speed_change = np.abs(vel[2:] - vel[:-2]).max(axis=-1)
    smooth = speed_change < 0.1
    assert smooth.mean() > 0.9
    assert err[smooth].max() < 2e-3, err[smooth].max()
    # Steady tripod support moves the foot backwards at s / T_st along the heading.
    support = pos[1:-1, :, 2] < -1e-4
    speed = np.linalg.norm(vel[1:-1][support][:, :2], axis=-1)
    np.testing.assert_allclose(speed, 0.15 / (0.5 * gp.cycle_time), rtol=1e-3)


def _step_unlatched(state, cmd, gp, dt):
    """Broken variant: the command takes effect on every tick instead of at lift-off."""
    state = gait.step(state, cmd, gp, dt)
    s = jp.clip(cmd.step_length, 0.0, gp.step_length_max)
    touchdown = jp.broadcast_to(0.5 * s * cmd.heading, (NUM_LEGS, 2))
    duty = jp.full((NUM_LEGS,), jp.clip(cmd.duty, gp.duty_min, gp.duty_max))
    return state.replace(touchdown=touchdown, duty=duty)


def _step_unslewed(state, cmd, gp, dt):
    """Broken variant: offsets jump to the command instead of being slewed."""
    state = gait.step(state, cmd, gp, dt)
    offsets = jp.concatenate([jp.zeros(1), gait.wrap01(cmd.offsets)])
    return state.replace(offsets=offsets, clock=gait.wrap01(state.clock[0] + offsets))


def _make_rollout(step_fn, gp, tp):
    """jit(vmap) over sequences: actions [TICKS, 7], headings [TICKS, 2] ->
    foot offsets [TICKS * SUBSTEPS + 1, 6, 3] and gait states after each substep."""

    def run(actions, headings):
        cmds = jax.vmap(gait.action_to_command, in_axes=(0, 0, None))(actions, headings, gp)
        cmds = jax.tree.map(lambda x: jp.repeat(x, SUBSTEPS, axis=0), cmds)
        state = gait.init_state(jax.tree.map(lambda x: x[0], cmds), gp)

        def body(state, cmd):
            state = step_fn(state, cmd, gp, DT)
            return state, (tr.foot_offsets(state, tp), state)

        feet, states = jax.lax.scan(body, state, cmds)[1]
        return jp.concatenate([tr.foot_offsets(state, tp)[None], feet]), states

    return jax.jit(jax.vmap(run))


def _jump_bound(gp: gait.GaitParams, tp: tr.TrajectoryParams, dt: float) -> float:
    """Largest distance a foot target can move in one substep, m.

    Between lift-offs the target is a smooth function of the leg clock c (duty,
    touchdown and liftoff are latched; at lift-off the swing starts where the
    support ended), so |Δp| <= sup|dp/dc| · Δc with Δc <= dt (1/T + slew rate).
    Swing, τ = c / P: dp/dc = [(td - lo)(1 - cos 2πτ), ±2h(1 - cos 4πτ)] / P with
    |td - lo| <= s_max (both ends within s_max / 2 of the foothold).
    Support, τ = (c - P) / (1 - P): dp/dc = [-2 td, -πδ(cos πτ + 2η cos 2πτ)] / (1 - P)
    with |2 td| <= s_max.
    """
    tau = np.linspace(0.0, 1.0, 200001)
    s, h = gp.step_length_max, tp.step_height
    swing = np.hypot(s * (1 - np.cos(2 * np.pi * tau)), 2 * h * (1 - np.cos(4 * np.pi * tau)))
    vz = np.pi * tp.delta * (np.cos(np.pi * tau) + 2 * tp.eta * np.cos(2 * np.pi * tau))
    support = np.hypot(s, vz)
    per_cycle = max(swing.max() / gp.duty_min, support.max() / (1.0 - gp.duty_max))
    return per_cycle * gp.clock_rate_max * dt


@pytest.fixture(scope="module")
def random_actions():
    rng = np.random.default_rng(7)
    actions = rng.uniform(-1.0, 1.0, (BATCH, TICKS, gait.ACTION_SIZE))
    # Half the sequences bang-bang at ±1: extreme duty, step length and offsets.
    actions[: BATCH // 2] = np.sign(actions[: BATCH // 2])
    angle = rng.uniform(-np.pi, np.pi, (BATCH, TICKS))
    headings = np.stack([np.cos(angle), np.sin(angle)], axis=-1)
    return jp.asarray(actions, jp.float32), jp.asarray(headings, jp.float32)


def _max_jump(feet) -> float:
    return float(np.linalg.norm(np.diff(np.asarray(feet), axis=1), axis=-1).max())


@pytest.mark.parametrize("variant", ["instant", "live_support_speed", "latch_mean"])
def test_random_actions_keep_foot_targets_continuous(gp, tp, random_actions, variant):
    # "instant" latching in the first two (the default is "mean", the third)
    gp = dataclasses.replace(gp, latch_mean=False)
    if variant != "instant":
        gp = dataclasses.replace(gp, **{variant: True})
    feet, states = _make_rollout(gait.step, gp, tp)(*random_actions)
    bound = _jump_bound(gp, tp, DT)
    jump = _max_jump(feet)
    assert np.all(np.isfinite(np.asarray(feet)))
    assert jump <= bound + 1e-6, (jump, bound)
    # The bound is not lax: the rollouts get close to it (not with latch = "mean", which
    # averages the random steps and duties away from the extremes the bound allows).
    if variant != "latch_mean":
        assert jump > 0.5 * bound, (jump, bound)
    # The rollouts exercised the rules: legs latched new steps and duties, offsets slewed.
    assert np.unique(np.asarray(states.duty)).size > 100
    assert np.unique(np.asarray(states.touchdown)[..., 0]).size > 100
    phi = np.asarray(jax.vmap(jax.vmap(gait.leg_phase))(states))
    assert np.all((phi >= 0.0) & (phi < 2.0))


@pytest.mark.parametrize("broken", [_step_unlatched, _step_unslewed])
def test_continuity_check_catches_broken_rules(gp, tp, random_actions, broken):
    """Without latching or without slewing the same check fails."""
    feet, _ = _make_rollout(broken, gp, tp)(*random_actions)
    assert _max_jump(feet) > 3.0 * _jump_bound(gp, tp, DT)
