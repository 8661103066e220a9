"""eval.gait_landscape's grid and per-speed summary (no physics: synthetic returns), and
eval.step_stress's action source."""

import numpy as np
import pytest

from eval import gait_landscape as gl
from vkhex.robot import gait


def _params():
    return gait.GaitParams.from_config(gait.default_config())


def test_grid_has_the_rhythmic_gaits_under_speed():
    args = gl.parse_args(["--speeds", "0.3", "--random_patterns", "1"])
    rows = gl.grid(args, _params())
    tracking = [r for r in rows if r["step_factor"] >= 1.0]
    slower = [r for r in rows if r["step_factor"] < 1.0]
    # 4 patterns x the (duty, factor) pairs whose step fits the bound at 0.3 m/s (at 0.19 m
    # the 1.15 factor of the two shortest swings does not), 3 gaits x 2 slow.
    bound = _params().step_length_max
    fits = [
        (p, f)
        for p in gl.DUTIES
        for f in gl.STEP_FACTORS
        if f * 0.3 * (1 - p) * 0.7 <= bound + 1e-9
    ]
    assert len(fits) == len(gl.DUTIES) * 2 - 2
    assert len(tracking) == 4 * len(fits)
    assert all(r["step"] <= bound + 1e-9 for r in rows)
    assert sorted((r["pattern"], r["step_factor"]) for r in slower) == sorted(
        (name, f) for name in gait.RHYTHMIC_GAITS for f in gl.SLOW_FACTORS
    )
    for r in slower:
        duty, offsets = gait.RHYTHMIC_GAITS[r["pattern"]]
        assert r["duty"] == pytest.approx(duty)
        assert r["step"] == pytest.approx(r["step_factor"] * 0.3 * (1 - duty) * 0.7)
    none = gl.grid(gl.parse_args(["--speeds", "0.3", "--slow_factors"]), _params())
    assert all(r["step_factor"] >= 1.0 for r in none)


def test_summary_ranks_walking_against_walking_slower():
    def row(pattern, duty, f, per_seed):
        return dict(
            speed=0.3,
            duty=duty,
            pattern=pattern,
            step_factor=f,
            step=0.1,
            mean_speed=0.3 * f,
            cot=2.0,
            fell_fraction=0.0,
            terms_per_decision={},
            per_seed=per_seed,
            return_per_decision=float(np.mean(per_seed)),
            se=0.0,
            family="tripod" if pattern == "tripod" else "wave",
        )

    rows = [
        row("tripod", 0.5, 1.0, [5.0, 5.2, 5.1]),
        row("wave", 1 / 6, 1.0, [4.5, 4.6, 4.4]),
        row("tripod", 0.5, 0.5, [4.0, 4.3, 4.1]),
        row("tripod", 0.5, 0.0, [3.0, 3.1, 2.9]),
    ]
    s = gl.summarize_speed(rows, 0.3)
    assert s["best_family"] == "tripod" and s["best"]["step_factor"] == 1.0
    under = s["over_slower"]
    assert under["best_slower"]["step_factor"] == 0.5
    assert under["margin"] == pytest.approx(np.mean([1.0, 0.9, 1.0]))
    assert under["margin_se"] == pytest.approx(np.std([1.0, 0.9, 1.0], ddof=1) / np.sqrt(3))
    # A slower action that scores best is the best: nothing is filtered out.
    rows[2]["per_seed"] = [6.0, 6.0, 6.0]
    rows[2]["return_per_decision"] = 6.0
    s = gl.summarize_speed(rows, 0.3)
    assert s["best"]["step_factor"] == 0.5 and s["over_slower"]["margin"] < 0


def test_switch_value_variants_parse():
    from eval import switch_value

    assert switch_value.parse_variant("default:") == ("default", ())
    name, pairs = switch_value.parse_variant("fast:gait.offset_slew_rate=1.2,decision.cycles=1.0")
    assert name == "fast" and pairs == (("gait.offset_slew_rate", 1.2), ("decision.cycles", 1.0))
    assert switch_value.parse_variant("g:gait.latch=mean")[1] == (("gait.latch", "mean"),)


def test_rhythmic_action_within_reach_caps_only_the_too_slow_gait():
    from vkhex.sim import rollout
    from vkhex.sim.env import VkHexEnv

    env = VkHexEnv()
    tripod = rollout.rhythmic_action_within_reach(env, "tripod", 0.3)
    np.testing.assert_array_equal(tripod, rollout.rhythmic_action(env, "tripod", 0.3))
    with pytest.raises(ValueError, match="step_length_max"):
        rollout.rhythmic_action(env, "wave", 0.6)
    wave = rollout.rhythmic_action_within_reach(env, "wave", 0.6)
    assert float(wave[-1]) == pytest.approx(1.0, abs=0.01)  # the longest step


def test_gait_search_recombines_the_best_quarter():
    """eval.gait_search's (mu, lambda) step: the mean of the best quarter of the children,
    the parent not kept (a worse child can be the next mean)."""
    from eval.gait_search import recombine

    children = np.arange(16, dtype=float).reshape(8, 2)  # 8 children, 2-D
    scores = np.array([0.0, 5.0, 1.0, 7.0, 2.0, 3.0, 4.0, 6.0])  # best two: 3 and 7
    expected = (children[3] + children[7]) / 2
    assert np.allclose(recombine(children, scores), expected)
    assert np.allclose(recombine(children[:2], scores[:2]), children[1])  # mu >= 1


def test_gait_path_runs_the_short_way_round_and_matches_the_speed():
    """eval.gait_path's straight path: both ends exact, offsets (period 2 in action units)
    cross the seam the short way and stay in [-1, 1), and "speed_matched" sets each point's
    step to s = v (1 - P) T of its own duty (the planner's speed at the command)."""
    from eval import gait_path

    a = np.array([-0.9, 0.9, -0.2, 0.0, 0.5, -0.95, 0.1])
    b = np.array([0.5, -0.9, 0.2, 0.0, -0.5, 0.95, -0.3])
    ts = np.linspace(0.0, 1.0, 5)
    kw = dict(speed=0.4, duty_min=0.15, duty_max=0.55, cycle_time=0.7, step_length_max=0.25)
    raw = gait_path.path_actions(a, b, ts, "raw", **kw)
    np.testing.assert_allclose(raw[0], a, atol=1e-12)
    np.testing.assert_allclose(raw[-1], b, atol=1e-12)
    assert np.all(raw[:, 1:6] >= -1.0) and np.all(raw[:, 1:6] < 1.0)
    # 0.9 -> -0.9 goes up through the seam (+0.2 in all), not down through 0 (-1.8)
    np.testing.assert_allclose(raw[2, 1], -1.0, atol=1e-12)
    np.testing.assert_allclose(raw[2, 5], -1.0, atol=1e-12)  # -0.95 -> 0.95 via -1 = +1
    np.testing.assert_allclose(raw[2, 4], 0.0, atol=1e-12)  # 0.5 -> -0.5: half a circle
    np.testing.assert_allclose(raw[2, [0, 6]], 0.5 * (a + b)[[0, 6]], atol=1e-12)
    matched = gait_path.path_actions(a, b, ts, "speed_matched", **kw)
    np.testing.assert_allclose(matched[:, :6], raw[:, :6], atol=1e-12)
    duty = 0.15 + 0.5 * (matched[:, 0] + 1.0) * 0.4
    step = 0.5 * (matched[:, 6] + 1.0) * 0.25
    np.testing.assert_allclose(step, np.minimum(0.4 * (1.0 - duty) * 0.7, 0.25), atol=1e-12)
    # duty_only: only the duty moves, to b's; the rest stays a's
    only = gait_path.path_actions(a, b, ts, "duty_only", **kw)
    np.testing.assert_allclose(only[:, 1:], np.tile(a[1:], (5, 1)), atol=1e-12)
    np.testing.assert_allclose(only[:, 0], np.linspace(a[0], b[0], 5), atol=1e-12)
    # duty_only_speed_matched: the step keeps a's planned speed s_a / ((1 - P_a) T)
    held = gait_path.path_actions(a, b, ts, "duty_only_speed_matched", **kw)
    np.testing.assert_allclose(held[:, :6], only[:, :6], atol=1e-12)
    np.testing.assert_allclose(held[0], a, atol=1e-12)
    duty = 0.15 + 0.5 * (held[:, 0] + 1.0) * 0.4
    planned = 0.5 * (held[:, 6] + 1.0) * 0.25 / ((1.0 - duty) * 0.7)
    np.testing.assert_allclose(planned, planned[0], atol=1e-12)
    with pytest.raises(ValueError, match="mode"):
        gait_path.path_actions(a, b, ts, "curved", **kw)


def test_coordination_path_runs_the_short_way_round_each_circle():
    """eval.coordination_path's offsets: both ends exact, each leg's offset moves the short
    way round (0.9 -> 0.1 through 1, not back through 0.5), everything in [0, 1)."""
    from eval import coordination_path

    start = np.array([0.9, 0.2, 0.5, 0.0, 0.75])
    end = np.array([0.1, 0.4, 0.5, 0.5, 0.25])
    ts = np.linspace(0.0, 1.0, 5)
    path = coordination_path.offset_path(start, end, ts)
    np.testing.assert_allclose(path[0], start, atol=1e-12)
    np.testing.assert_allclose(np.mod(path[-1] - end + 0.5, 1.0) - 0.5, 0.0, atol=1e-12)
    assert np.all((path >= 0.0) & (path < 1.0))
    np.testing.assert_allclose(path[2, :3], [0.0, 0.3, 0.5], atol=1e-12)  # 0.9 -> 0.1 via 1
    steps = np.mod(np.diff(path, axis=0) + 0.5, 1.0) - 0.5
    assert np.all(np.abs(steps) <= 0.5 / 4 + 1e-12)  # never more than half a circle in all


def test_spacing_pushes_neighbours_apart_and_reports_where_it_stalls():
    """eval.spacing_path.space_offsets: offsets already spaced stay as they are; two triples
    0.35 cycle apart (an H100 SAC gait) reach each asked duty up to the tripod's 1/2, where
    they become the tripod; from random starts it sometimes stalls, and says so (its
    returned bound)."""
    from eval import spacing_path

    tripod = np.asarray(gait.RHYTHMIC_GAITS["tripod"][1], np.float64)
    same, bound = spacing_path.space_offsets(tripod, 0.5)
    np.testing.assert_allclose(same, tripod, atol=1e-12)
    assert bound == pytest.approx(0.5)
    triples = np.array([0.31, 0.98, 0.34, 0.90, 0.29])  # RM RR LR LM LF; RF = 0
    for duty in (0.2, 0.3, 0.4, 0.45, 0.5):
        spaced, bound = spacing_path.space_offsets(triples, duty)
        assert bound >= duty - 1e-9 and bound == pytest.approx(float(gait.neighbour_bound(spaced)))
        assert np.all((spaced >= 0.0) & (spaced < 1.0))
    full = np.concatenate([[0.0], spaced])
    assert np.allclose(np.mod(full - full[0] + 0.25, 1.0) - 0.25, [0, 0.5, 0, 0.5, 0, 0.5])
    # From random starts it may stall below the duty (pushes round a cycle of neighbours
    # that winds round the circle); the bound it returns is then the one it reached.
    rng = np.random.default_rng(5)
    bounds = [spacing_path.space_offsets(rng.uniform(0, 1, 5), 0.3) for _ in range(40)]
    assert all(b == pytest.approx(float(gait.neighbour_bound(o))) for o, b in bounds)
    reached = [b >= 0.3 - 1e-9 for _, b in bounds]
    assert any(reached) and not all(reached)


def test_spaced_probe_holds_the_offset_entries_and_moves_the_duty():
    """eval.spacing_path --mapping spaced: a start's offsets read at its own duty come back
    there (when on that duty's arcs); at every other duty the held entries give offsets
    whose neighbour bound is at least min(P, 1/2), and at P = 1/2 the tripod's."""
    from eval import spacing_path

    cfg = gait.default_config()
    cfg.offset_basis = "spaced"
    gp = gait.GaitParams.from_config(cfg)
    # RM RR LR LM LF: the wave (psi, chi) = (0.4, 0.5) with a residual of 0.02 on RR
    start = np.array([0.4, 0.82, 0.3, 0.9, 0.5])
    same = spacing_path.held_entries_offsets(start.tolist(), 0.15, 0.15, gp)
    d = (same - start + 0.5) % 1.0 - 0.5
    assert np.max(np.abs(d)) < 1e-9  # on the arcs, residual within the slack: unchanged
    for duty in (0.2, 0.3, 0.4, 0.5):
        got = spacing_path.held_entries_offsets(start.tolist(), 0.15, duty, gp)
        assert float(gait.neighbour_bound(got)) >= min(duty, 0.5) - 1e-9
    tripod = np.asarray(gait.RHYTHMIC_GAITS["tripod"][1])
    assert np.max(np.abs((got - tripod + 0.5) % 1.0 - 0.5)) < 1e-9


def test_match_speed_rescales_each_step_by_command_over_speed():
    from eval import spacing_path

    got = spacing_path.rescaled_steps(np.array([0.1, 0.2, 0.1]), 0.3, np.array([0.27, 0.3, 0.0]))
    np.testing.assert_allclose(got, [0.1 * 0.3 / 0.27, 0.2, 0.1 * 20.0])


def test_held_keys_pair_the_actions_of_a_seed_only_when_asked():
    """eval.gait_path.held_keys: seed-major; unpaired, each seed's rollout_keys; paired, the
    seed's first key for every action (one randomized model per seed for all of them)."""
    from eval import gait_path
    from vkhex.sim import rollout

    free = np.asarray(gait_path.held_keys([3, 4], 5, paired=False))
    want = np.concatenate([np.asarray(rollout.rollout_keys(s, 5)) for s in (3, 4)])
    np.testing.assert_array_equal(free, want)
    paired = np.asarray(gait_path.held_keys([3, 4], 5, paired=True)).reshape(2, 5, -1)
    for k, s in enumerate((3, 4)):
        assert (paired[k] == np.asarray(rollout.rollout_keys(s, 1))[0]).all()
    assert not (paired[0] == paired[1]).all()


def test_env_overrides_reach_the_config_and_typos_stop():
    """``--env`` (gait_landscape, velocity_error): the overrides reach the held-gait config,
    typed as the default's; an unknown key stops (no physics is built)."""
    from vkhex.learn import experiment

    # Values other than the defaults ("capped" became the default), so each assert can fail.
    args = gl.parse_args(["--env", "reward.energy_speed=command", "reward.vel_sigma=0.2"])
    cfg = gl.fixed_gait_config(None, True, args.env)
    assert gl.fixed_gait_config(None, True).reward.energy_speed != "command"
    assert cfg.reward.energy_speed == "command" and cfg.reward.vel_sigma == pytest.approx(0.2)
    assert cfg.gait.offset_basis == "legs" and cfg.randomization.enabled
    with pytest.raises(experiment.UsageError, match="energy_sped"):
        gl.fixed_gait_config(None, False, ["reward.energy_sped=capped"])


def test_step_stress_actions_change_every_decision_at_the_fixed_step():
    import jax
    import jax.numpy as jp

    from eval import step_stress

    policy = jax.jit(step_stress.hashed_policy(17, 1.0, seed=0))
    obs = jax.random.normal(jax.random.PRNGKey(1), (200, 17)) * 0.1
    actions = np.asarray(jax.vmap(policy)(obs))
    assert actions.shape == (200, gait.ACTION_SIZE)
    np.testing.assert_array_equal(actions[:, -1], 1.0)
    free = actions[:, :-1]
    assert np.all(np.abs(free) <= 1.0)
    # Every entry covers most of [-1, 1] and moves between neighbouring observations.
    assert np.all(free.min(axis=0) < -0.8) and np.all(free.max(axis=0) > 0.8)
    assert np.all(np.abs(np.diff(free, axis=0)).mean(axis=0) > 0.3)
    fixed = step_stress.hashed_policy(17, 0.0, seed=0, duty_entry=1.0)(jp.ones(17))
    assert float(fixed[0]) == 1.0 and float(fixed[-1]) == 0.0
