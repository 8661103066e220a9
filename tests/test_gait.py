"""Gait planner: phase clock, duty factor, rhythmic gait tables, latching, NumPy reference."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jp
import numpy as np
import pytest

from vkhex.constants import LEGS, NUM_LEGS
from vkhex.robot import gait
from vkhex.robot import trajectory as tr

DT = 0.002  # physics substep, s
SUBSTEPS = 5  # 100 Hz policy over 500 Hz physics
GRID = 240  # samples per cycle for the rhythmic gait tables

# Neighbouring legs: consecutive on a side, and across the body.
NEIGHBOURS = [
    ("RF", "RM"),
    ("RM", "RR"),
    ("LF", "LM"),
    ("LM", "LR"),
    ("RF", "LF"),
    ("RM", "LM"),
    ("RR", "LR"),
]
IDX = {name: i for i, name in enumerate(LEGS)}


def _legs_config():
    """The planner config with the paper's five free offsets (gait.offset_basis "legs"): the
    action mapping most tests here check; the default "spaced" basis has tests of its own."""
    cfg = gait.default_config()
    cfg.offset_basis = "legs"
    return cfg


@pytest.fixture(scope="module")
def gp() -> gait.GaitParams:
    # The planner as it walks: legs take the command from the first substep. The standing
    # start (the default) has tests of its own (test_standing_start_*).
    cfg = _legs_config()
    cfg.standing_start = False
    return gait.GaitParams.from_config(cfg)


@pytest.fixture(scope="module")
def run_constant(gp):
    """jit(vmap) over commands: states after each of n steps at a constant command."""

    def run(cmd: gait.GaitCommand, n: int) -> gait.GaitState:
        def body(state, _):
            state = gait.step(state, cmd, gp, DT)
            return state, state

        return jax.lax.scan(body, gait.init_state(cmd, gp), None, length=n)[1]

    return jax.jit(jax.vmap(run, in_axes=(0, None)), static_argnums=1)


@pytest.fixture(scope="module")
def run_actions(gp):
    """jit(vmap) over sequences: actions [T, 7] and headings [T, 2] held for SUBSTEPS each.

    Returns (states before each substep, commands of each substep), leaves [T*SUBSTEPS, ...].
    """
    return _make_run_actions(gp)


def _make_run_actions(gp):

    def run(actions: jax.Array, headings: jax.Array):
        cmds = jax.vmap(gait.action_to_command, in_axes=(0, 0, None))(actions, headings, gp)
        cmds = jax.tree.map(lambda x: jp.repeat(x, SUBSTEPS, axis=0), cmds)
        first = jax.tree.map(lambda x: x[0], cmds)

        def body(state, cmd):
            return gait.step(state, cmd, gp, DT), state

        return jax.lax.scan(body, gait.init_state(first, gp), cmds)[1], cmds

    return jax.jit(jax.vmap(run))


def _random_actions(rng: np.random.Generator, batch: int, ticks: int):
    """Uniform actions in [-1, 1]^7 (half the batch bang-bang at ±1) and unit headings."""
    actions = rng.uniform(-1.0, 1.0, (batch, ticks, gait.ACTION_SIZE))
    actions[: batch // 2] = np.sign(actions[: batch // 2])
    angle = rng.uniform(-np.pi, np.pi, (batch, ticks))
    headings = np.stack([np.cos(angle), np.sin(angle)], axis=-1)
    return jp.asarray(actions, jp.float32), jp.asarray(headings, jp.float32)


def _stack_commands(cmds: list[gait.GaitCommand]) -> gait.GaitCommand:
    return jax.tree.map(lambda *x: jp.stack(x), *cmds)


def test_from_config_validates():
    cfg = gait.default_config()
    gait.GaitParams.from_config(cfg)
    bad = gait.default_config()
    bad.offset_slew_rate = 1.0 / bad.cycle_time
    with pytest.raises(ValueError, match="backwards"):
        gait.GaitParams.from_config(bad)
    bad = gait.default_config()
    bad.duty_min, bad.duty_max = 0.6, 0.4
    with pytest.raises(ValueError):
        gait.GaitParams.from_config(bad)
    # The rhythmic gaits must be expressible as actions inside the range.
    for duty, _ in gait.RHYTHMIC_GAITS.values():
        assert cfg.duty_min <= duty <= cfg.duty_max


def test_wrap01_never_returns_one():
    x = jp.array([-1e-9, -1e-30, 0.0, 1.0, 2.0 - 1e-9, 3.5, -0.25], jp.float32)
    r = np.asarray(gait.wrap01(x))
    assert np.all((r >= 0.0) & (r < 1.0))
    np.testing.assert_allclose(r[[2, 3, 5, 6]], [0.0, 0.0, 0.5, 0.75])


def test_action_command_roundtrip(gp):
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1.0, 1.0, (32, gait.ACTION_SIZE)).astype(np.float32)
    heading = jp.array([1.0, 0.0])
    to_cmd = jax.vmap(gait.action_to_command, in_axes=(0, None, None))
    back = jax.vmap(gait.command_to_action, in_axes=(0, None))(to_cmd(actions, heading, gp), gp)
    np.testing.assert_allclose(np.asarray(back), actions, atol=1e-6)

    lo = gait.action_to_command(-jp.ones(gait.ACTION_SIZE), heading, gp)
    hi = gait.action_to_command(jp.ones(gait.ACTION_SIZE), heading, gp)
    np.testing.assert_allclose([lo.duty, hi.duty], [gp.duty_min, gp.duty_max], rtol=1e-6)
    np.testing.assert_allclose([lo.step_length, hi.step_length], [0.0, gp.step_length_max])
    # Both ends of the offset interval are the seam, which no rhythmic gait uses.
    np.testing.assert_allclose(np.asarray(hi.offsets), gp.offset_seam, atol=1e-6)
    np.testing.assert_allclose(np.asarray(lo.offsets), gp.offset_seam, atol=1e-6)

    for name, (duty, offsets) in gait.RHYTHMIC_GAITS.items():
        cmd = gait.rhythmic_command(name, 0.1, heading)
        again = gait.action_to_command(gait.command_to_action(cmd, gp), heading, gp)
        np.testing.assert_allclose(again.duty, duty, atol=1e-6)
        np.testing.assert_allclose(np.asarray(again.offsets), offsets, atol=1e-6)
        np.testing.assert_allclose(again.step_length, 0.1, atol=1e-6)
        # Offsets inside the tanh range: a policy expresses them without saturating.
        offsets_a = np.asarray(gait.command_to_action(cmd, gp))[1 : gait.NUM_LEGS]
        assert np.max(np.abs(offsets_a)) <= 5.0 / 6.0 + 1e-6


def test_step_residual_is_a_correction_on_the_speed_matched_step():
    """gait.step_residual r: s = |v| (1 - P) T + a r, a = 0 walks at the command."""
    cfg = _legs_config()
    cfg.step_residual = 0.05
    gp = gait.GaitParams.from_config(cfg)
    heading = jp.array([1.0, 0.0])
    rng = np.random.default_rng(1)
    for _ in range(20):
        a = rng.uniform(-1.0, 1.0, gait.ACTION_SIZE).astype(np.float32)
        v = float(rng.uniform(0.0, 0.6))
        cmd = gait.action_to_command(jp.asarray(a), heading, gp, v)
        want = v * (1.0 - float(cmd.duty)) * gp.cycle_time + a[-1] * 0.05
        np.testing.assert_allclose(float(cmd.step_length), want, rtol=1e-5, atol=1e-7)
        # The inverse at the same speed gives the action back while the step is in
        # [0, step_length_max] (it is clipped there when latched).
        if 0.0 <= want <= gp.step_length_max:
            back = gait.command_to_action(cmd, gp, v)
            np.testing.assert_allclose(np.asarray(back), a, atol=2e-5)
    for name, (duty, _) in gait.RHYTHMIC_GAITS.items():
        for v in (0.1, 0.3):
            cmd = gait.rhythmic_command(name, v * (1.0 - duty) * gp.cycle_time, heading)
            assert float(gait.command_to_action(cmd, gp, v)[-1]) == pytest.approx(0.0, abs=1e-6)
    with pytest.raises(ValueError, match="step_residual"):
        cfg.step_residual = 0.0
        gait.GaitParams.from_config(cfg)


def test_planned_speed_maps_the_last_entry_onto_a_body_speed():
    """gait.planned_speed_max v_max: a -> v in [0, v_max], s = v (1 - P) T for the action's
    duty (clipped to step_length_max); the inverse gives the action back; the command
    plays no part."""
    cfg = _legs_config()
    cfg.planned_speed_max = 0.8
    gp = gait.GaitParams.from_config(cfg)
    heading = jp.array([1.0, 0.0])
    rng = np.random.default_rng(3)
    for _ in range(20):
        a = rng.uniform(-1.0, 1.0, gait.ACTION_SIZE).astype(np.float32)
        cmd = gait.action_to_command(jp.asarray(a), heading, gp, float(rng.uniform(0, 0.6)))
        v = 0.5 * (a[-1] + 1.0) * 0.8
        want = v * (1.0 - float(cmd.duty)) * gp.cycle_time
        np.testing.assert_allclose(
            float(cmd.step_length), min(want, gp.step_length_max), rtol=1e-5, atol=1e-7
        )
        if want <= gp.step_length_max:
            np.testing.assert_allclose(np.asarray(gait.command_to_action(cmd, gp)), a, atol=2e-5)
    # A duty change at a fixed action keeps the planned speed: the step follows the duty.
    a = np.zeros(gait.ACTION_SIZE, np.float32)
    lo, hi = a.copy(), a.copy()
    lo[0], hi[0] = -0.9, 0.75
    lo[-1] = hi[-1] = 2.0 * 0.3 / 0.8 - 1.0  # 0.3 m/s: both steps within step_length_max
    s_lo = float(gait.action_to_command(jp.asarray(lo), heading, gp).step_length)
    s_hi = float(gait.action_to_command(jp.asarray(hi), heading, gp).step_length)
    d_lo, d_hi = (gp.duty_min + 0.5 * (x + 1) * (gp.duty_max - gp.duty_min) for x in (-0.9, 0.75))
    assert max(s_lo, s_hi) < gp.step_length_max
    assert s_lo / ((1 - d_lo) * gp.cycle_time) == pytest.approx(0.3, rel=1e-5)
    assert s_hi / ((1 - d_hi) * gp.cycle_time) == pytest.approx(0.3, rel=1e-5)
    for name in gait.RHYTHMIC_GAITS:
        act = gait.rhythmic_action(name, 0.2, gp, np)
        assert act[-1] == pytest.approx(2.0 * 0.2 / 0.8 - 1.0, abs=1e-9)
    with pytest.raises(ValueError, match="exclusive"):
        cfg.step_residual = 0.05
        gait.GaitParams.from_config(cfg)
    with pytest.raises(ValueError, match="planned_speed_max"):
        cfg.step_residual = None
        cfg.planned_speed_max = 0.0
        gait.GaitParams.from_config(cfg)


def test_offset_prior_centres_the_action_on_a_rhythmic_gait():
    """gait.offset_prior: a = 0 is the gait's offsets; a in [-1, 1) still covers the circle."""
    cfg = _legs_config()
    cfg.offset_prior = "tripod"
    gp = gait.GaitParams.from_config(cfg)
    heading = jp.array([1.0, 0.0])
    _, tripod = gait.RHYTHMIC_GAITS["tripod"]
    zero = gait.action_to_command(jp.zeros(gait.ACTION_SIZE), heading, gp)
    np.testing.assert_allclose(np.asarray(zero.offsets), tripod, atol=1e-7)
    rng = np.random.default_rng(2)
    actions = rng.uniform(-1.0, 1.0, (64, gait.ACTION_SIZE)).astype(np.float32)
    to_cmd = jax.vmap(gait.action_to_command, in_axes=(0, None, None))
    cmds = to_cmd(actions, heading, gp)
    # Offset i moves by a / 2 cycles around the tripod's, the long way never taken.
    moved = np.asarray(gait._wrap_half(cmds.offsets - jp.asarray(tripod), jp))
    np.testing.assert_allclose(moved, actions[:, 1 : gait.NUM_LEGS] / 2, atol=1e-6)
    back = jax.vmap(gait.command_to_action, in_axes=(0, None))(cmds, gp)
    np.testing.assert_allclose(np.asarray(back), actions, atol=1e-6)
    # Every rhythmic gait is reachable: the mapping's inverse lands on its offsets.
    for name, (_, offsets) in gait.RHYTHMIC_GAITS.items():
        a = gait.command_to_action(gait.rhythmic_command(name, 0.1, heading), gp)
        again = gait.action_to_command(a, heading, gp)
        err = np.asarray(gait._wrap_half(again.offsets - jp.asarray(offsets), jp))
        np.testing.assert_allclose(err, 0.0, atol=1e-6)
    with pytest.raises(ValueError, match="offset_prior"):
        cfg.offset_prior = "gallop"
        gait.GaitParams.from_config(cfg)


def test_phase_wraps_and_stays_in_range(gp, run_constant):
    cycles = 3.3
    n = int(round(cycles * gp.cycle_time / DT))
    cmds = _stack_commands(
        [gait.rhythmic_command(name, 0.1, jp.array([1.0, 0.0])) for name in gait.RHYTHMIC_GAITS]
    )
    states = run_constant(cmds, n)
    clock = np.asarray(states.clock)  # [G, n, 6]
    phi = np.asarray(jax.vmap(jax.vmap(gait.leg_phase))(states))
    assert np.all((clock >= 0.0) & (clock < 1.0))
    assert np.all((phi >= 0.0) & (phi < 2.0))

    dphi = np.diff(phi, axis=1)
    wraps = dphi < 0.0
    # Each wrap goes from the end of support (φ near 2) to the start of swing.
    assert np.all(phi[:, :-1][wraps] > 1.9) and np.all(phi[:, 1:][wraps] < 0.1)
    # Otherwise φ only moves forward, by the clock increment over P or 1 - P.
    assert np.all(dphi[~wraps] > 0.0)
    # Sample k is the clock after step k + 1, o + (k + 1) dt / T (mod 1): count the
    # whole cycles passed between the first and the last sample.
    offsets = np.asarray(jax.vmap(lambda c: gait.init_state(c, gp).offsets)(cmds))
    rate = DT / gp.cycle_time
    expected = np.floor(offsets + n * rate) - np.floor(offsets + rate)
    np.testing.assert_array_equal(wraps.sum(axis=1), expected)


@pytest.mark.parametrize("seed", [0, 1])
def test_duty_fraction_over_one_cycle(gp, run_constant, seed):
    duties = [gp.duty_min, 1 / 6, 0.25, 1 / 3, 0.41, 1 / 2, gp.duty_max]
    rng = np.random.default_rng(seed)
    cmds = _stack_commands(
        [
            gait.GaitCommand(
                duty=jp.float32(d),
                offsets=jp.asarray(rng.uniform(0.0, 1.0, NUM_LEGS - 1), jp.float32),
                step_length=jp.float32(0.1),
                heading=jp.array([1.0, 0.0]),
            )
            for d in duties
        ]
    )
    n = int(round(gp.cycle_time / DT))
    states = run_constant(cmds, n)
    frac = np.asarray(jax.vmap(jax.vmap(gait.in_swing))(states)).mean(axis=1)  # [P, 6]
    err = np.abs(frac - np.asarray(duties)[:, None])
    assert err.max() <= DT / gp.cycle_time + 1e-9, err.max()


def _cycle_masks(name: str, gp: gait.GaitParams) -> np.ndarray:
    """[GRID, 6] swing masks of a rhythmic gait (``_command_masks``)."""
    return _command_masks(gait.rhythmic_command(name, 0.1, jp.array([1.0, 0.0])), gp)


def _command_masks(cmd: gait.GaitCommand, gp: gait.GaitParams) -> np.ndarray:
    """[GRID, 6] swing masks of a constant command at reference clocks (k + 1/2) / GRID,
    away from every boundary."""
    state = gait.init_state(cmd, gp)
    ref = (jp.arange(GRID) + 0.5) / GRID

    def at(c1):
        return gait.in_swing(state.replace(clock=gait.wrap01(c1 + state.offsets)))

    return np.asarray(jax.vmap(at)(ref))


def _onsets(masks: np.ndarray) -> np.ndarray:
    """[6] fraction of the cycle at which each leg lifts off."""
    rise = masks & ~np.roll(masks, 1, axis=0)
    assert np.all(rise.sum(axis=0) == 1), "each leg swings exactly once per cycle"
    return np.argmax(rise, axis=0) / GRID


@pytest.mark.parametrize(("name", "n_swing"), [("tripod", 3), ("quadruped", 2), ("wave", 1)])
def test_rhythmic_gait_tables(gp, name, n_swing):
    masks = _cycle_masks(name, gp)
    duty, _ = gait.RHYTHMIC_GAITS[name]
    assert n_swing == round(NUM_LEGS * duty)
    np.testing.assert_array_equal(masks.sum(axis=1), n_swing)
    np.testing.assert_array_equal((~masks).sum(axis=1), NUM_LEGS - n_swing)
    np.testing.assert_allclose(masks.mean(axis=0), duty, atol=1.0 / GRID)
    for a, b in NEIGHBOURS:
        assert not np.any(masks[:, IDX[a]] & masks[:, IDX[b]]), (name, a, b)


def test_tripod_groups(gp):
    m = _cycle_masks("tripod", gp)
    odd, even = [IDX[n] for n in ("RF", "RR", "LM")], [IDX[n] for n in ("RM", "LR", "LF")]
    for group in (odd, even):
        assert np.all(m[:, group] == m[:, group[:1]])
    np.testing.assert_array_equal(m[:, odd[0]], ~m[:, even[0]])


def test_quadruped_pairs(gp):
    m = _cycle_masks("quadruped", gp)
    for a, b in [("RF", "LR"), ("RR", "LM"), ("RM", "LF")]:
        np.testing.assert_array_equal(m[:, IDX[a]], m[:, IDX[b]])


@pytest.mark.parametrize("name", ["quadruped", "wave"])
def test_back_to_front_wave_on_each_side(gp, name):
    on = _onsets(_cycle_masks(name, gp))
    for rear, mid, front in (("RR", "RM", "RF"), ("LR", "LM", "LF")):
        # After the rear leg lifts off, the middle one follows before the front one.
        to_mid = (on[IDX[mid]] - on[IDX[rear]]) % 1.0
        to_front = (on[IDX[front]] - on[IDX[rear]]) % 1.0
        assert 0.0 < to_mid < to_front, (name, rear, mid, front)


# Lift-off time of each leg as a fraction of the cycle after leg 1 (RF).
LIFTOFF_TIMES = {
    "tripod": {"RF": 0, "RR": 0, "LM": 0, "RM": 1 / 2, "LR": 1 / 2, "LF": 1 / 2},
    "quadruped": {"RF": 0, "LR": 0, "RR": 1 / 3, "LM": 1 / 3, "RM": 2 / 3, "LF": 2 / 3},
    "wave": {"RF": 0, "LR": 1 / 6, "LM": 2 / 6, "LF": 3 / 6, "RR": 4 / 6, "RM": 5 / 6},
}


@pytest.mark.parametrize("name", list(LIFTOFF_TIMES))
def test_liftoff_schedule(gp, name):
    on = _onsets(_cycle_masks(name, gp))
    # Sample k (onset k / GRID) is taken at (k + 1/2) / GRID, after the exact time.
    want = np.array([LIFTOFF_TIMES[name][leg] for leg in LEGS])
    np.testing.assert_allclose((on - want + 0.5) % 1.0 - 0.5, 0.0, atol=0.5 / GRID + 1e-9)


def _np_step(state: dict, cmd: dict, gp: gait.GaitParams, dt: float) -> dict:
    """Plain NumPy, leg by leg, of the documented gait rule (float64)."""
    new = {k: np.array(v, np.float64) for k, v in state.items()}
    ref = (state["clock"][0] + dt / gp.cycle_time) % 1.0
    s = min(max(cmd["step_length"], 0.0), gp.step_length_max)
    heading = np.asarray(cmd["heading"], np.float64)
    touchdown = 0.5 * s * heading / max(1.0, float(np.linalg.norm(heading)))
    duty = min(max(cmd["duty"], gp.duty_min), gp.duty_max)
    for i in range(NUM_LEGS):
        target = 0.0 if i == 0 else cmd["offsets"][i - 1] % 1.0
        diff = (target - state["offsets"][i] + 0.5) % 1.0 - 0.5
        limit = gp.offset_slew_rate * dt
        new["offsets"][i] = (state["offsets"][i] + min(max(diff, -limit), limit)) % 1.0
        new["clock"][i] = c = (ref + new["offsets"][i]) % 1.0
        c_old, T = state["clock"][i], gp.cycle_time
        lifted = c < c_old
        summed = np.asarray(state["command_sum"][i], np.float64) + [duty, *touchdown, 1.0]
        new["command_sum"][i] = 0.0 if lifted else summed
        if lifted:
            end = state["support"][i] + state["support_velocity"][i] * (1.0 - c_old) * T
            new["liftoff"][i] = _np_hold(end, gp)
            if gp.latch_mean:
                new["touchdown"][i] = summed[1:3] / summed[3]
                new["duty"][i] = summed[0] / summed[3]
            else:
                new["touchdown"][i] = touchdown
                new["duty"][i] = duty
        p = new["duty"][i]
        rate_td = touchdown if gp.live_support_speed else new["touchdown"][i]
        v = -2.0 * rate_td / ((1.0 - p) * T)
        new["support_velocity"][i] = v
        if c >= p:  # in support after this step
            if c_old < state["duty"][i] and not lifted:  # touched down during it
                pos = new["touchdown"][i] + v * (c - p) * T
            else:
                pos = state["support"][i] + v * ((c - c_old) % 1.0) * T
            new["support"][i] = _np_hold(pos, gp)
    return new


def _np_hold(xy: np.ndarray, gp: gait.GaitParams) -> np.ndarray:
    n = float(np.linalg.norm(xy))
    reach = 0.5 * gp.step_length_max
    return xy * min(1.0, reach / max(n, 1e-12))


def _np_phase(clock: np.ndarray, duty: np.ndarray) -> np.ndarray:
    return np.where(clock < duty, clock / duty, 1.0 + (clock - duty) / (1.0 - duty))


def _variant(gp: gait.GaitParams, variant: str) -> gait.GaitParams:
    """The planner of a test variant: "instant" latching (the paper preset's), live support
    speed (with instant latching), or "latch_mean" (the default config's latching)."""
    if variant == "latch_mean":
        return dataclasses.replace(gp, latch_mean=True)
    gp = dataclasses.replace(gp, latch_mean=False)
    return gp if variant == "instant" else dataclasses.replace(gp, **{variant: True})


@pytest.mark.parametrize(
    "variant", ["instant", "live_support_speed", "latch_mean"], ids=lambda v: v
)
def test_matches_numpy_reference(gp, run_actions, variant):
    """One-step comparison along jitted, vmapped random-action rollouts."""
    varied = _variant(gp, variant)
    if varied != gp:  # another planner: its own jitted rollout
        gp, run_actions = varied, _make_run_actions(varied)
    actions, headings = _random_actions(np.random.default_rng(3), batch=4, ticks=100)
    states, cmds = run_actions(actions, headings)
    states = jax.tree.map(np.asarray, states)
    cmds = jax.tree.map(np.asarray, cmds)
    fields = (
        "clock",
        "offsets",
        "duty",
        "touchdown",
        "liftoff",
        "support",
        "support_velocity",
        "command_sum",
    )
    n_lift = 0
    for b in range(actions.shape[0]):
        for k in range(states.clock.shape[1] - 1):
            prev = {f: getattr(states, f)[b, k] for f in fields}
            cmd = {f: getattr(cmds, f)[b, k] for f in ("duty", "offsets", "step_length", "heading")}
            want = _np_step(prev, cmd, gp, DT)
            for f in fields:
                np.testing.assert_allclose(
                    getattr(states, f)[b, k + 1], want[f], atol=2e-6, err_msg=f"{f} b={b} k={k}"
                )
            n_lift += int(np.sum(want["clock"] < prev["clock"]))
    assert n_lift > 20  # the comparison covered many latch events
    phi = np.asarray(jax.jit(jax.vmap(jax.vmap(gait.leg_phase)))(states))
    np.testing.assert_allclose(phi, _np_phase(states.clock, states.duty), atol=1e-5)
    # Offsets were actually slewed (not just copied), and clocks never ran backwards.
    assert np.any(np.abs(states.offsets[:, 1:, 1:] - states.offsets[:, :-1, 1:]) > 1e-7)


@pytest.mark.parametrize(
    "variant", ["instant", "live_support_speed", "latch_mean"], ids=lambda v: v
)
def test_numpy_backend_matches_numpy_reference(gp, variant):
    """The same gait.step on float64 NumPy (the robot's backend), step by step against the
    plain-Python reference, over random actions with latches and slews."""
    gp = _variant(gp, variant)
    actions, headings = (
        np.asarray(x, np.float64) for x in _random_actions(np.random.default_rng(4), 2, 200)
    )
    fields = gait.GaitState._fields
    n_lift = 0
    for b in range(actions.shape[0]):
        state = gait.init_state(gait.action_to_command(actions[b, 0], headings[b, 0], gp), gp)
        for t in range(actions.shape[1]):
            cmd = gait.action_to_command(actions[b, t], headings[b, t], gp)
            assert isinstance(cmd.offsets, np.ndarray) and cmd.offsets.dtype == np.float64
            for _ in range(SUBSTEPS):
                prev = state._asdict()
                want = _np_step(prev, cmd._asdict(), gp, DT)
                state = gait.step(state, cmd, gp, DT)
                for f in fields:
                    np.testing.assert_allclose(getattr(state, f), want[f], atol=1e-12, err_msg=f)
                n_lift += int(np.sum(state.clock < prev["clock"]))
    assert n_lift > 20
    assert isinstance(gait.leg_phase(state), np.ndarray)
    np.testing.assert_allclose(
        gait.leg_phase(state), _np_phase(state.clock, state.duty), atol=1e-12
    )


def test_standing_start_holds_every_foot_until_its_first_liftoff():
    """With standing_start each leg keeps its foot on the foothold (offset 0, in support)
    until its clock first wraps, then walks the command; rephase moves a standing state
    to other offsets without moving any foot, and does nothing once a leg has started."""
    gps = gait.GaitParams.from_config(gait.default_config())
    assert gps.standing_start
    tp = tr.TrajectoryParams.from_config(tr.default_config())
    offsets = np.array([0.9, 0.1, 0.3, 0.5, 0.7])
    wave = gait.rhythmic_command("wave", 0.1, np.array([1.0, 0.0]))
    state = gait.init_state(wave, gps)
    moved = gait.rephase(state, offsets)
    # The command asks for the offsets the start now has, so no clock slews.
    cmd = wave._replace(offsets=offsets)
    np.testing.assert_allclose(moved.offsets[1:], [0.9, 0.1, 0.3, 0.5, 0.7])
    np.testing.assert_allclose(tr.foot_offsets(moved, tp), 0.0)
    state = moved
    first_lift = np.full(NUM_LEGS, -1)
    n = int(round(gps.cycle_time / DT)) + 5
    for k in range(n):
        before = np.asarray(state.started)
        state = gait.step(state, cmd, gps, DT)
        feet = np.asarray(tr.foot_offsets(state, tp))
        new = np.asarray(state.started) & ~before
        first_lift[new] = k
        still = ~np.asarray(state.started)
        np.testing.assert_array_equal(feet[still], 0.0)
        assert not np.any(np.asarray(gait.in_swing(state))[still])
    assert np.all(first_lift >= 0), "every leg lifts off within one cycle"
    # Each leg's first lift-off comes when its clock first wraps: (1 - offset) T.
    expected = (1.0 - np.asarray(moved.offsets)) % 1.0 * gps.cycle_time / DT
    expected[0] = gps.cycle_time / DT
    np.testing.assert_allclose(first_lift + 1, np.round(expected), atol=1)
    # Once a leg walks, rephase leaves the state alone.
    again = gait.rephase(state, np.zeros(5))
    np.testing.assert_array_equal(again.clock, state.clock)


def test_wave_offset_basis_puts_the_rhythmic_gaits_on_two_lags():
    """gait.offset_basis = "waves": the action's offset entries are the ipsilateral and
    contralateral lags (psi, chi) and three residuals. Each rhythmic gait is a metachronal
    wave, so its action has zero residuals, at psi / chi = 1/2, 1/2 (tripod), 1/3, 2/3
    (quadruped), 1/6, 1/2 (wave); every action maps to offsets and back (JAX, vmapped)
    and NumPy agrees; the zero action is none of the rhythmic gaits."""
    cfg = gait.default_config()
    cfg.offset_basis = "waves"
    gp = gait.GaitParams.from_config(cfg)
    heading = np.array([1.0, 0.0])
    lags = {"tripod": (0.5, 0.5), "quadruped": (1 / 3, 2 / 3), "wave": (1 / 6, 0.5)}
    for name, (_, offsets) in gait.RHYTHMIC_GAITS.items():
        a = np.asarray(gait.command_to_action(gait.rhythmic_command(name, 0.1, heading), gp))
        np.testing.assert_allclose(a[3:6], 0.0, atol=1e-9)  # residuals
        u = 0.5 * (a[1:3] + 1.0)  # the lags' entries, as the "legs" mapping reads one offset
        np.testing.assert_allclose((u + gp.offset_seam) % 1.0, lags[name], atol=1e-9)
        again = gait.action_to_command(a, heading, gp)
        np.testing.assert_allclose(np.asarray(again.offsets), offsets, atol=1e-9)
        assert np.max(np.abs(a[1:6])) <= 5.0 / 6.0 + 1e-9  # inside the tanh range
    rng = np.random.default_rng(1)
    actions = rng.uniform(-1.0, 1.0, (64, gait.ACTION_SIZE)).astype(np.float32)
    to_cmd = jax.vmap(gait.action_to_command, in_axes=(0, None, None))
    cmds = to_cmd(actions, jp.asarray(heading), gp)
    back = jax.vmap(gait.command_to_action, in_axes=(0, None))(cmds, gp)
    np.testing.assert_allclose(np.asarray(back), actions, atol=1e-5)
    for k in range(4):
        ref = gait.action_to_command(actions[k].astype(np.float64), heading, gp)
        np.testing.assert_allclose(np.asarray(cmds.offsets[k]), ref.offsets, atol=1e-5)
    zero = np.asarray(gait.action_to_command(np.zeros(gait.ACTION_SIZE), heading, gp).offsets)
    for _, offsets in gait.RHYTHMIC_GAITS.values():
        assert np.max(np.abs((zero - offsets + 0.5) % 1.0 - 0.5)) > 0.1
    for bad in ({"offset_basis": "ring"}, {"offset_basis": "waves", "offset_prior": "tripod"},
                {"offset_residual": 0.7}):  # fmt: skip
        c = gait.default_config()
        c.update(bad)
        with pytest.raises(ValueError):
            gait.GaitParams.from_config(c)


def test_spaced_offset_basis_keeps_every_neighbour_pair_apart_by_the_duty():
    """gait.offset_basis = "spaced": for every action, no two neighbouring legs (the seven
    pairs, named here, not read from vkhex.layout) are closer than min(P, 1/2) on the
    phase circle, P the action's own duty; NumPy float64 and vmapped JAX float32 agree;
    command -> action -> command is the identity on the rhythmic gaits (which sit at the
    ends of their arcs, both sides of the cut) and on random actions below P = 1/2; at
    P = 1/2 every action is the tripod; the zero action is none of the rhythmic gaits."""
    cfg = gait.default_config()
    cfg.offset_basis = "spaced"
    gp = gait.GaitParams.from_config(cfg)
    heading = np.array([1.0, 0.0])
    legs = ["RF", "RM", "RR", "LR", "LM", "LF"]  # constants.LEGS order
    pairs = [("RF", "RM"), ("RM", "RR"), ("LF", "LM"), ("LM", "LR"),
             ("RF", "LF"), ("RM", "LM"), ("RR", "LR")]  # fmt: skip
    ii, jj = (np.array([legs.index(p[k]) for p in pairs]) for k in (0, 1))

    def closest(offsets: np.ndarray) -> np.ndarray:  # [N, 5] -> [N]
        full = np.concatenate([np.zeros((len(offsets), 1)), offsets], axis=1)
        d = (full[:, ii] - full[:, jj]) % 1.0
        return np.minimum(d, 1.0 - d).min(axis=1)

    rng = np.random.default_rng(3)
    actions = rng.uniform(-1.0, 1.0, (512, gait.ACTION_SIZE))
    actions[:64, 1:6] = rng.choice([-1.0, 1.0, 5.0 / 6.0, 0.0], (64, 5))  # ends, the cut
    ref = [gait.action_to_command(a, heading, gp) for a in actions]
    offsets = np.stack([np.asarray(c.offsets) for c in ref])
    duty = np.array([float(c.duty) for c in ref])
    assert np.all(closest(offsets) >= np.minimum(duty, 0.5) - 1e-9)
    to_cmd = jax.vmap(gait.action_to_command, in_axes=(0, None, None))
    cmds = to_cmd(jp.asarray(actions, jp.float32), jp.asarray(heading, jp.float32), gp)
    d32 = (np.asarray(cmds.offsets, np.float64) - offsets + 0.5) % 1.0 - 0.5
    assert np.max(np.abs(d32)) < 1e-5
    assert np.all(closest(np.asarray(cmds.offsets, np.float64)) >= np.minimum(duty, 0.5) - 1e-5)
    # The mapping's inverse: commands of random actions below P = 1/2 come back.
    below = duty < 0.5 - 1e-3
    for c in [r for r, b in zip(ref, below, strict=True) if b][:64]:
        again = gait.action_to_command(gait.command_to_action(c, gp), heading, gp)
        d = (np.asarray(again.offsets) - np.asarray(c.offsets) + 0.5) % 1.0 - 0.5
        assert np.max(np.abs(d)) < 1e-6 and abs(float(again.duty) - float(c.duty)) < 1e-12
    for name, (p_swing, want) in gait.RHYTHMIC_GAITS.items():
        a = gait.command_to_action(gait.rhythmic_command(name, 0.1, heading), gp)
        back = gait.action_to_command(a, heading, gp)
        d = (np.asarray(back.offsets) - np.asarray(want) + 0.5) % 1.0 - 0.5
        assert np.max(np.abs(d)) < 1e-4, name
        assert float(back.duty) == pytest.approx(p_swing)
    top = actions.copy()
    top[:, 0] = 2.0 * (0.5 - gp.duty_min) / (gp.duty_max - gp.duty_min) - 1.0  # P = 1/2
    tripod = np.asarray(gait.RHYTHMIC_GAITS["tripod"][1])
    for a in top[:32]:
        got = np.asarray(gait.action_to_command(a, heading, gp).offsets)
        assert np.max(np.abs((got - tripod + 0.5) % 1.0 - 0.5)) < 1e-9
    for duty_entry in (-1.0, 0.0):
        zero = np.zeros(gait.ACTION_SIZE)
        zero[0] = duty_entry
        got = np.asarray(gait.action_to_command(zero, heading, gp).offsets)
        for _, want in gait.RHYTHMIC_GAITS.values():
            assert np.max(np.abs((got - np.asarray(want) + 0.5) % 1.0 - 0.5)) > 0.02
    for bad in ({"offset_basis": "spaced", "duty_basis": "neighbour"},
                {"offset_basis": "spaced", "offset_prior": "tripod"}):  # fmt: skip
        c = gait.default_config()
        c.update(bad)
        with pytest.raises(ValueError):
            gait.GaitParams.from_config(c)


@pytest.mark.parametrize(
    "basis, residual, prior",
    [
        ("legs", 0.5, None),
        ("legs", 0.5, "tripod"),
        ("waves", 0.5, None),
        ("waves", 0.1, None),
        ("spaced", 0.5, None),
    ],  # fmt: skip
)
def test_periodic_entries_are_the_entries_whose_ends_meet(basis, residual, prior):
    """gait.periodic_entries lists exactly the action entries where a = -1 and a = +1 give
    the same command (so a policy may wrap them, agents.networks.squash): checked on the
    mapping itself, entry by entry, from random actions."""
    cfg = gait.default_config()
    cfg.offset_basis, cfg.offset_residual, cfg.offset_prior = basis, residual, prior
    gp = gait.GaitParams.from_config(cfg)
    heading = np.array([1.0, 0.0])
    rng = np.random.default_rng(2)
    meets = []
    for i in range(gait.ACTION_SIZE):
        same = True
        for a in rng.uniform(-1.0, 1.0, (8, gait.ACTION_SIZE)):
            lo, hi = a.copy(), a.copy()
            lo[i], hi[i] = -1.0, 1.0
            c_lo = gait.action_to_command(lo, heading, gp, 0.3)
            c_hi = gait.action_to_command(hi, heading, gp, 0.3)
            d = (np.asarray(c_lo.offsets) - np.asarray(c_hi.offsets) + 0.5) % 1.0 - 0.5
            same &= bool(
                np.max(np.abs(d)) < 1e-9
                and abs(float(c_lo.duty) - float(c_hi.duty)) < 1e-12
                and abs(float(c_lo.step_length) - float(c_hi.step_length)) < 1e-12
            )
        meets.append(same)
    assert gait.periodic_entries(gp) == tuple(i for i, m in enumerate(meets) if m)


def _swing_masks_of(offsets: np.ndarray, duty: float, gp: gait.GaitParams) -> np.ndarray:
    """[GRID, 6] swing masks of any offsets and duty (``_command_masks``)."""
    cmd = gait.GaitCommand(
        duty=jp.float32(duty), offsets=jp.asarray(offsets, jp.float32),
        step_length=jp.float32(0.05), heading=jp.array([1.0, 0.0]),
    )  # fmt: skip
    return _command_masks(cmd, gp)


def _neighbours_overlap(masks: np.ndarray) -> bool:
    return any(np.any(masks[:, IDX[a]] & masks[:, IDX[b]]) for a, b in NEIGHBOURS)


def test_neighbour_bound_is_the_longest_swing_without_two_neighbours_in_the_air(gp):
    """gait.neighbour_bound against the planner's own swing masks: at P = bound no two
    neighbouring legs (this file's NEIGHBOURS, by name) swing together, 2 grid cells above
    it some pair does; for the rhythmic gaits it is their own duty (NumPy and JAX)."""
    for duty, offsets in gait.RHYTHMIC_GAITS.values():
        np.testing.assert_allclose(gait.neighbour_bound(np.asarray(offsets)), duty, atol=1e-12)
        np.testing.assert_allclose(gait.neighbour_bound(jp.asarray(offsets)), duty, atol=1e-6)
    # The planner clips P_swing to [duty_min, duty_max]: widened here so that any bound
    # can be tried (uniform offsets mostly have bounds under the default duty_min, 0.15).
    wide = dataclasses.replace(gp, duty_min=0.01, duty_max=0.6)
    rng = np.random.default_rng(3)
    tested = 0
    for k in range(12):
        offsets = rng.uniform(size=5)
        if k % 2:  # near a rhythmic gait: bounds up to 1/2
            name = list(gait.RHYTHMIC_GAITS)[k % 3]
            offsets = np.mod(gait.RHYTHMIC_GAITS[name][1] + 0.03 * rng.normal(size=5), 1.0)
        bound = float(gait.neighbour_bound(offsets))
        if not 3.0 / GRID < bound < 0.5 - 3.0 / GRID:
            continue
        tested += 1
        assert not _neighbours_overlap(_swing_masks_of(offsets, bound - 1.0 / GRID, wide))
        assert _neighbours_overlap(_swing_masks_of(offsets, bound + 2.0 / GRID, wide))
    assert tested >= 8


def test_neighbour_duty_basis_maps_the_duty_entry_onto_the_offsets_bound():
    """duty_basis "neighbour": a = +1 is the offsets' neighbour bound (clipped to
    [duty_min, duty_max]), a = -1 duty_min, linear between; the inverse round-trips and
    each rhythmic gait is a = +1 at its own duty."""
    cfg = _legs_config()
    cfg.duty_basis = "neighbour"
    gp = gait.GaitParams.from_config(cfg)
    heading = jp.array([1.0, 0.0])
    rng = np.random.default_rng(1)
    actions = rng.uniform(-1.0, 1.0, (64, gait.ACTION_SIZE)).astype(np.float32)
    # Half near the rhythmic gaits (uniform offsets mostly have bounds under duty_min)
    near = [gait.rhythmic_action(n, 0.1, gp, np)[1:6] for n in gait.RHYTHMIC_GAITS]
    actions[::2, 1:6] = np.asarray(near)[np.arange(32) % 3] + 0.06 * rng.normal(size=(32, 5))
    actions[:, 1:6] = np.mod(actions[:, 1:6] + 1.0, 2.0) - 1.0
    to_cmd = jax.vmap(gait.action_to_command, in_axes=(0, None, None))
    cmds = to_cmd(actions, heading, gp)
    bounds = np.asarray(jax.vmap(gait.neighbour_bound)(cmds.offsets))
    hi = np.clip(bounds, gp.duty_min, gp.duty_max)
    u = 0.5 * (actions[:, 0] + 1.0)
    np.testing.assert_allclose(cmds.duty, gp.duty_min + u * (hi - gp.duty_min), atol=1e-6)
    back = np.asarray(jax.vmap(gait.command_to_action, in_axes=(0, None))(cmds, gp))
    free = hi > gp.duty_min + 1e-3  # where the duty entry moves the duty at all
    assert free.sum() >= 16
    np.testing.assert_allclose(back[free], actions[free], atol=2e-4)
    np.testing.assert_allclose(back[:, 1:], actions[:, 1:], atol=1e-5)
    for name, (duty, _) in gait.RHYTHMIC_GAITS.items():
        a = gait.command_to_action(gait.rhythmic_command(name, 0.1, np.array([1.0, 0.0])), gp)
        np.testing.assert_allclose(a[0], 1.0, atol=1e-9)
        np.testing.assert_allclose(gait.action_to_command(a, np.array([1.0, 0.0]), gp).duty, duty)
    with pytest.raises(ValueError, match="duty_basis"):
        gait.GaitParams.from_config({**gait.default_config().to_dict(), "duty_basis": "x"})
