"""eval.rollout CLI, vkhex.sim.rollout (tick trajectories, summaries), phase plot and
video rendering.

One short tripod rollout is compiled once for the module and shared; the tick trajectory
is checked against a plain loop over ``env.step_trace`` (one more rollout and one step
compile) and, for the placement of per-decision rewards around a fall, on a toy env.
"""

from __future__ import annotations

import json
import math
import os
import pathlib
import shutil
import subprocess
import sys

import jax
import jax.numpy as jp
import numpy as np
import pytest
from brax.envs.base import State

from eval import rollout as cli
from vkhex.constants import LEGS
from vkhex.sim import rollout
from vkhex.viz import phase_plot

REPO = pathlib.Path(__file__).resolve().parent.parent
# Per-tick fields of env.step_trace that must agree exactly (flags, the command).
DISCRETE = ("done", "swing", "command")
REQUIRED_KEYS = {
    "mean_speed",
    "fell",
    "cot",
    "duty_factor",
    "phase_offsets",
    "command",
    "gait",
    "seconds",
    "seed",
    "rollouts",
}


@pytest.fixture(scope="module")
def tripod(tmp_path_factory):
    out = tmp_path_factory.mktemp("rollout")
    argv = ["--gait", "tripod", "--speed", "0.3", "--seconds", "1", "--warmup", "0.5"]
    argv += ["--num-rollouts", "2", "--json", str(out / "r.json")]
    argv += ["--phase-plot", str(out / "phase.png")]
    args = cli.parse_args(argv)
    report, traj, env = cli.run(args)
    cli.write_outputs(args, report, traj, env)
    return args, report, traj, env, out


@pytest.mark.parametrize("module", ["eval.rollout", "eval.gait_sweep"])
def test_help(module):
    res = subprocess.run(
        [sys.executable, "-m", module, "--help"], cwd=REPO, capture_output=True, text=True
    )
    assert res.returncode == 0, res.stderr
    assert "--json" in res.stdout


def test_json_report(tripod):
    args, report, traj, env, out = tripod
    data = json.loads((out / "r.json").read_text())
    assert REQUIRED_KEYS <= set(data)
    assert data["command"] == [0.3, 0.0, 0.0]
    assert data["gait"] == "tripod"
    # Whole decisions: 1 s rounded up to the next decision (3 x 0.35 s by default).
    decisions = math.ceil(1.0 / env.dt - 1e-9)
    assert data["decisions"] == decisions and data["decision_seconds"] == pytest.approx(env.dt)
    assert data["seconds"] == pytest.approx(decisions * env.dt)
    assert len(data["rollouts"]) == 2
    assert data["fell"] is False
    # Moving forward (still accelerating 0.5 s after a standing start), with the
    # tripod's duty and offsets.
    assert 0.03 < data["mean_speed"] < 0.45
    assert data["world_speed_x"] > 0.03
    assert data["mean_speed"] == pytest.approx(np.mean([r["mean_speed"] for r in data["rollouts"]]))
    assert data["duty_factor"] == pytest.approx(0.5)
    np.testing.assert_allclose(data["phase_offsets"], [0.5, 0.0, 0.5, 0.0, 0.5], atol=1e-5)
    assert math.isfinite(data["cot"]) and data["cot"] > 0
    assert traj["qpos"].shape == (decisions * env.ticks_per_step, 2, env.mj_model.nq)


def test_tripod_groups_swing_together(tripod):
    env = tripod[3]
    # Every leg stands until its first lift-off (standing start): both groups have lifted
    # off once a whole cycle has passed.
    start = int(round(env.config.gait.cycle_time / env.tick_dt))
    swing = tripod[2]["swing"][start:, 0]  # [T, 6]
    assert len(swing) > 0
    odd, even = swing[:, [0, 2, 4]], swing[:, [1, 3, 5]]
    assert np.all(odd == odd[:, :1]) and np.all(even == even[:, :1])
    assert np.all(odd[:, 0] != even[:, 0])


def test_summarize_hand_computed():
    dt, mass, g = 0.5, 2.0, 9.81
    traj = {
        "done": np.array([[0, 0], [0, 1], [0, 1], [0, 0]], np.float32),
        "speed": np.array([[0.1, 0.0], [0.2, 0.0], [0.3, 0.0], [0.4, 0.0]]),
        "power": np.array([[1.0, 5.0], [2.0, 5.0], [3.0, 5.0], [4.0, 5.0]]),
        "duty": np.full((4, 2, 6), 0.5),
        "offsets": np.zeros((4, 2, 6)),
        "x": np.zeros((4, 2, 3)),
    }
    # Rollout 0: offsets of leg 2 straddle the wrap (0.95, 0.05): circular mean 0.
    traj["offsets"][2:, 0, 1] = [0.95, 0.05]
    traj["offsets"][2:, 0, 2] = [0.25, 0.35]
    traj["x"][:, 0, 0] = [0.0, 0.1, 0.3, 0.6]
    # Rewards: rollout 1 falls at step 1, so its return stops there (the fall's
    # penalty in); the terms sum to the reward.
    traj["reward/vel"] = np.array([[1.0, 2.0], [1.0, -30.0], [1.0, 7.0], [1.0, 7.0]])
    traj["reward/energy"] = np.array([[0.5, 0.0], [0.5, 0.0], [0.5, 0.0], [-2.0, 9.0]])
    traj["reward"] = traj["reward/vel"] + traj["reward/energy"]
    # Clearance: rollout 0's smallest gap is in the warm-up (not counted), rollout 1's
    # after its fall (not counted); its fall row counts.
    traj["clearance"] = np.array([[0.05, 0.04], [0.01, -0.01], [0.02, 0.5], [0.06, -0.2]])
    rows = rollout.summarize(traj, mass, dt, warmup_steps=2)
    assert rows[0]["clearance_min"] == pytest.approx(0.02)
    assert rows[1]["clearance_min"] == pytest.approx(-0.01)
    assert rollout.aggregate(rows)["clearance_worst"] == pytest.approx(-0.01)
    assert rows[0]["return"] == pytest.approx(4.0 + 1.5 - 2.0)
    assert rows[0]["return/vel"] == pytest.approx(4.0)
    assert rows[0]["return/energy"] == pytest.approx(-0.5)
    assert rows[1]["return"] == pytest.approx(2.0 - 30.0)
    assert rollout.aggregate(rows)["return/vel"] == pytest.approx((4.0 - 28.0) / 2)
    r0, r1 = rows
    assert r0["mean_speed"] == pytest.approx(0.35)
    assert r0["distance"] == pytest.approx((0.3 + 0.4) * dt)
    assert r0["cot"] == pytest.approx((3.0 + 4.0) * dt / (mass * g * 0.35))
    assert r0["fell"] is False and r0["fall_time"] is None
    assert abs((r0["phase_offsets"][0] + 0.5) % 1.0 - 0.5) < 1e-9
    assert r0["phase_offsets"][1] == pytest.approx(0.3)
    assert r0["world_speed_x"] == pytest.approx((0.6 - 0.1) / (2 * dt))
    assert r1["fell"] is True and r1["fall_time"] == pytest.approx(2 * dt)
    assert r1["cot"] == math.inf
    agg = rollout.aggregate(rows)
    assert agg["fell"] is True and agg["fell_fraction"] == 0.5
    assert agg["mean_speed"] == pytest.approx(0.175)
    assert agg["mean_speed_sd"] == pytest.approx(np.std([0.35, 0.0], ddof=1))
    assert agg["cot"] is None
    assert json.loads(json.dumps(rollout.json_safe(agg)))["cot"] is None


def test_summarize_decision_steadiness_hand_computed():
    """decision_speed_sd and action_change over the whole decisions after the warm-up and
    before the first fall, the periodic entries' change the short way round."""
    ticks, n_dec = 2, 5
    rows = ticks * n_dec
    traj = {
        "done": np.zeros((rows, 2), np.float32),
        "speed": np.zeros((rows, 2)),
        "power": np.ones((rows, 2)),
        "duty": np.full((rows, 2, 6), 0.5),
        "offsets": np.zeros((rows, 2, 6)),
        "action": np.zeros((rows, 2, 3)),
    }
    # Per decision (2 ticks each): mean speeds 0.1, 0.2, 0.4, 0.3, 0.5 (rollout 0).
    traj["speed"][:, 0] = np.repeat([0.1, 0.2, 0.4, 0.3, 0.5], ticks) + np.tile([-0.01, 0.01], 5)
    a = np.array(
        [[0.0, 0.9, 0.1], [0.2, -0.9, 0.1], [0.1, -0.7, 0.4], [0.1, 0.9, 0.4], [0.5, 0.9, 0.0]]
    )
    traj["action"][:, 0] = np.repeat(a, ticks, axis=0)
    traj["action"][:, 1] = np.repeat(a, ticks, axis=0)
    # Rollout 1 falls in decision 3 (rows 6-7): decisions 3 and 4 are left out.
    traj["done"][7:, 1] = 1.0
    # A warm-up of 3 rows: decision 1 starts at row 2 (inside it), so decisions 2-4 count.
    r0, r1 = rollout.summarize(
        traj, 1.0, 0.1, warmup_steps=3, ticks_per_decision=ticks, periodic=(1,)
    )
    assert r0["decision_speed_sd"] == pytest.approx(np.std([0.4, 0.3, 0.5]))
    # Entry 1 is an angle: -0.7 -> 0.9 is 0.4 the short way round, 0.9 -> 0.9 is 0.
    assert r0["action_change"] == pytest.approx([(0.0 + 0.4) / 2, (0.4 + 0.0) / 2, (0.0 + 0.4) / 2])
    # Rollout 1: only decision 2 lies between the warm-up and the fall: too few.
    assert np.isnan(r1["decision_speed_sd"]) and all(np.isnan(r1["action_change"]))
    # Without periodic entries the same change is 1.6 the long way.
    (r0,) = rollout.summarize(
        {k: v[:, :1] for k, v in traj.items()}, 1.0, 0.1, 3, ticks_per_decision=ticks
    )
    assert r0["action_change"][1] == pytest.approx((1.6 + 0.0) / 2)
    agg = rollout.aggregate([r0, r0])
    assert agg["decision_speed_sd"] == pytest.approx(np.std([0.4, 0.3, 0.5]))
    assert agg["action_change"] == pytest.approx(r0["action_change"])
    # A fall inside the warm-up: no decision counts.
    early = {k: v[:, 1:].copy() for k, v in traj.items()}
    early["done"][1:] = 1.0
    (r,) = rollout.summarize(early, 1.0, 0.1, 3, ticks_per_decision=ticks, periodic=(1,))
    assert np.isnan(r["decision_speed_sd"]) and all(np.isnan(r["action_change"]))
    # Without ticks_per_decision summarize leaves them out.
    assert "action_change" not in rollout.summarize(traj, 1.0, 0.1, 3)[0]


def test_tracking_range():
    rows = [
        {"cmd": 0.1, "mean_speed": 0.05, "fell": False},
        {"cmd": 0.2, "mean_speed": 0.18, "fell": False},
        {"cmd": 0.3, "mean_speed": 0.29, "fell": True},
        {"cmd": 0.4, "mean_speed": 0.43, "fell": False},
        {"cmd": 0.5, "skipped": "step too long"},
    ]
    r = rollout.tracking_range(rows, 0.15)
    assert r == {"min": 0.2, "max": 0.4, "speeds": [0.2, 0.4], "contiguous": False}


def test_randomize_needs_enabled_config(tripod):
    env = tripod[3]
    with pytest.raises(ValueError, match="randomization"):
        rollout.make_rollout(env, None, 10, randomize=True)


def test_runs():
    assert phase_plot.runs(np.array([1, 1, 0, 1], bool)) == [
        (0, 2, True),
        (2, 1, False),
        (3, 1, True),
    ]
    assert phase_plot.runs(np.zeros(0, bool)) == []


def test_phase_plot_png(tripod):
    import matplotlib.image

    path = tripod[4] / "phase.png"
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    img = matplotlib.image.imread(path)[..., :3]
    black = np.all(img < 0.05, axis=-1).mean()
    grey = np.all(np.abs(img - 0.75) < 0.03, axis=-1).mean()
    # Tripod: half the time in support, half in swing, so both colours fill a
    # sizeable share of the figure.
    assert black > 0.1 and grey > 0.1
    with pytest.raises(ValueError):
        phase_plot.plot_phases(np.zeros((5, len(LEGS) - 1), bool), 0.01)


def _renderer_or_skip(mj_model):
    import mujoco

    from vkhex.viz import render

    try:
        mujoco.Renderer(mj_model, height=8, width=8).close()
    except Exception as e:  # noqa: BLE001 - any GL failure means "no backend here"
        why = f"no OpenGL backend for MuJoCo (MUJOCO_GL={os.environ.get('MUJOCO_GL')}): {e}"
        # A missing backend fails (the README and .ci/run install Mesa's EGL) unless the
        # user opts out explicitly.
        if os.environ.get("VKHEX_SKIP_VIDEO") == "1":
            pytest.skip(why)
        raise AssertionError(f"{why}; set VKHEX_SKIP_VIDEO=1 to skip") from e
    return render


def test_video_10_frames(tripod):
    args, report, traj, env, out = tripod
    _renderer_or_skip(env.mj_model)
    assert shutil.which("ffmpeg"), "--video needs ffmpeg on PATH (apt-get install ffmpeg)"
    import mediapy

    args.video, args.max_frames, args.json, args.phase_plot = str(out / "v.mp4"), 10, None, None
    cli.write_outputs(args, report, traj, env)
    video = mediapy.read_video(args.video)
    assert video.shape[0] == 10 and video.shape[-1] == 3
    assert video.metadata.fps == pytest.approx(50.0)
    # Not a blank frame, and the scene changes as the robot walks.
    assert video[0].std() > 10
    assert np.abs(video[0].astype(int) - video[-1].astype(int)).mean() > 1


def test_randomized_rollouts_get_their_own_models():
    from vkhex.sim.env import VkHexEnv

    env = VkHexEnv(rollout.eval_config(randomize=True))
    run = rollout.make_rollout(env, None, 2, randomize=True)
    action = rollout.rhythmic_action(env, "tripod", 0.2)
    keys = rollout.rollout_keys(0, 3)
    keys = keys.at[2].set(keys[0])
    traj = run(keys, np.tile([0.2, 0.0, 0.0], (3, 1)), np.tile(np.asarray(action), (3, 1)))
    mass = np.asarray(traj["mass"][0])
    nominal = float(np.sum(env.mj_model.body_mass))
    # Table 3 moves 18 link masses by U(-0.01, 0.01) kg each.
    assert np.all(np.abs(mass - nominal) < 18 * 0.01)
    assert mass[0] != mass[1] and mass[0] != nominal
    # Same key, same model and the same noise: identical rollouts.
    assert mass[2] == mass[0]
    np.testing.assert_array_equal(np.asarray(traj["qpos"][:, 2]), np.asarray(traj["qpos"][:, 0]))


def test_fall_reason_names_exploded_physics():
    """A done tick with none of the four conditions is exploded physics."""
    traj = {
        "done": np.array([[0.0], [1.0]]),
        "term/height": np.array([[0.0], [0.0]]),
        "term/roll_pitch": np.array([[0.0], [0.0]]),
    }
    assert rollout._fall_reason(traj, 0, 1) == "nan"
    traj["term/height"][1, 0] = 1.0
    assert rollout._fall_reason(traj, 0, 1) == "height"
    assert rollout._fall_reason({"done": traj["done"]}, 0, 1) is None


class _ToyEnv:
    """Decisions of 4 ticks without physics: decision k's ticks are 4k .. 4k + 3 and its
    reward is 10 (k + 1); rollout b (set by the command's vx) falls at tick 6 when b = 1."""

    ticks_per_step = 4
    tick_dt = 0.01
    dt = 0.04
    randomization_fn = None

    def __init__(self):
        self.sys = type("Sys", (), {"body_mass": jp.array([1.0, 2.5])})()

    def reset(self, key):
        metrics = {"reward/a": jp.zeros(()), "reward/b": jp.zeros(()), "speed": jp.zeros(())}
        return State(jp.zeros((), jp.int32), jp.zeros(2), jp.zeros(()), jp.zeros(()), metrics, {})

    def set_command(self, state, command):
        return state.replace(obs=command[:2])

    def step_trace(self, state, action):
        k = state.pipeline_state
        tick = 4 * k + jp.arange(4)
        done = ((tick >= 6) & (state.obs[0] > 0.5)).astype(jp.float32)
        reward = 10.0 * (k + 1)
        metrics = {"reward/a": reward - 1.0, "reward/b": jp.ones(()), "speed": jp.ones(())}
        per_tick = {
            "done": done,
            "speed": tick.astype(jp.float32),
            "power": jp.ones(4),
            "duty": jp.full((4, 6), 0.5),
            "offsets": jp.zeros((4, 6)),
            "qpos": jp.tile(tick[:, None].astype(jp.float32), (1, 5)),
        }
        out = state.replace(pipeline_state=k + 1, reward=reward, done=done[-1], metrics=metrics)
        return out, per_tick


def test_decision_rewards_sit_on_the_last_or_fall_tick():
    env = _ToyEnv()
    run = rollout.make_rollout(env, lambda obs: jp.full(7, 0.25) + obs[0], 3)
    commands = jp.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    traj = jax.tree.map(np.asarray, run(rollout.rollout_keys(0, 2), commands))
    assert set(traj) == {
        "done", "speed", "power", "duty", "offsets", "qpos", "x", "action", "mass",
        "reward", "reward/a", "reward/b",
    }  # fmt: skip
    assert traj["done"].shape == (12, 2) and traj["x"].shape == (12, 2, 3)
    np.testing.assert_array_equal(traj["speed"][:, 0], np.arange(12))
    np.testing.assert_array_equal(traj["x"][:, 1, 0], np.arange(12))
    np.testing.assert_array_equal(traj["mass"], 3.5)
    np.testing.assert_allclose(traj["action"][:, 1], 1.25)  # the policy's, before the env
    np.testing.assert_allclose(traj["action"][:, 0], 0.25)
    want = np.zeros((12, 2))
    want[[3, 7, 11], 0] = [10.0, 20.0, 30.0]
    # Rollout 1 falls at tick 6, in decision 1, and lies there: decision 2 is done from
    # its first tick, which then holds its reward.
    want[[3, 6, 8], 1] = [10.0, 20.0, 30.0]
    np.testing.assert_array_equal(traj["reward"], want)
    np.testing.assert_array_equal(traj["reward/b"], (want > 0).astype(float))
    np.testing.assert_array_equal(traj["reward/a"] + traj["reward/b"], want)
    rows = rollout.summarize(traj, 1.0, env.tick_dt, 0)
    assert rows[0]["return"] == pytest.approx(60.0) and not rows[0]["fell"]
    # Up to and including the first fall: the falling decision's reward counts.
    assert rows[1]["return"] == pytest.approx(30.0) and rows[1]["fell"]
    assert rows[1]["fall_time"] == pytest.approx(0.07)
    assert rows[1]["return/a"] + rows[1]["return/b"] == pytest.approx(30.0)


def test_nan_action_rows_are_policy_rollouts():
    """With a policy, a NaN row of ``actions`` runs the policy and a finite row its fixed
    action, in one batch."""
    env = _ToyEnv()
    run = rollout.make_rollout(env, lambda obs: jp.full(7, 0.25) + obs[0], 2)
    commands = jp.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    actions = jp.array([[jp.nan] * 7, [jp.nan] * 7, [-0.5] * 7])
    traj = jax.tree.map(np.asarray, run(rollout.rollout_keys(0, 3), commands, actions))
    np.testing.assert_allclose(traj["action"][:, 0], 0.25)
    np.testing.assert_allclose(traj["action"][:, 1], 1.25)
    np.testing.assert_allclose(traj["action"][:, 2], -0.5)
    fixed_only = rollout.make_rollout(env, None, 2)
    with pytest.raises(ValueError):
        fixed_only(rollout.rollout_keys(0, 3), commands)


def test_make_rollout_matches_a_loop_over_step_trace():
    """make_rollout's tick trajectory = a plain Python loop of the jitted env.step_trace from
    the same keys: the same keys, per-tick fields equal, each decision's reward on its
    last tick (nothing falls here), the action repeated on its ticks."""
    from vkhex.sim.env import VkHexEnv

    cfg = rollout.eval_config(initial_gait="tripod")
    # tests/test_decisions.py's env config (its wider clearance band, so r_clearance is not
    # 0 here either): the jitted step_trace and reset below are then its programs too, and
    # the one of the two modules that runs second loads them from the session's
    # compilation cache.
    cfg.reward.clearance_band = 0.5
    env = VkHexEnv(cfg)
    num, ticks = 3, env.ticks_per_step
    base = rollout.rhythmic_action(env, "tripod", 0.25)
    w = 0.05 * jax.random.normal(jax.random.PRNGKey(5), (7, env.observation_size))

    def policy(obs):
        return base + jp.tanh(w @ obs)

    keys = rollout.rollout_keys(3, 2)
    commands = jp.array([[0.25, 0.0, 0.0], [0.15, 0.05, 0.0]])
    traj = jax.tree.map(np.asarray, rollout.make_rollout(env, policy, num)(keys, commands))
    step = jax.jit(env.step_trace)
    act = jax.jit(policy)
    # Reset jitted, as make_rollout runs it: an eager reset compiles op by op (about a
    # minute on 2 cores) and places its arrays so that step_trace would compile twice.
    start = jax.jit(lambda key, command: env.set_command(env.reset(key), command))

    def close(got, want, key):
        # One compile vmaps and scans the step, the other does not: float32 rounding that
        # contacts amplify to ~1e-4 m/s and ~0.03 W (of tens) by the third decision,
        # measured; a tick out of place differs by ~0.05 m/s.
        np.testing.assert_allclose(got, want, rtol=5e-3, atol=1e-3, err_msg=key)

    for b in range(2):
        state = start(keys[b], commands[b])
        for d in range(num):
            action = act(state.obs)
            state, per_tick = step(state, action)
            rows = slice(d * ticks, (d + 1) * ticks)
            if b == 0 and d == 0:
                derived = {"x", "action", "mass", "reward"}
                derived |= {k for k in state.metrics if k.startswith("reward/")}
                assert set(traj) == set(per_tick) | derived
            for k, v in per_tick.items():
                if k in DISCRETE or k.startswith("term/"):
                    np.testing.assert_array_equal(traj[k][rows, b], v, err_msg=k)
                else:
                    close(traj[k][rows, b], v, k)
            np.testing.assert_array_equal(traj["x"][rows, b], traj["qpos"][rows, b, :3])
            close(traj["action"][rows, b], np.tile(action, (ticks, 1)), "action")
            assert not np.any(per_tick["done"])
            for k in ("reward", *(k for k in state.metrics if k.startswith("reward/"))):
                got = traj[k][rows, b]
                value = state.reward if k == "reward" else state.metrics[k]
                np.testing.assert_array_equal(got[:-1], 0.0, err_msg=k)
                close(got[-1], value, k)
