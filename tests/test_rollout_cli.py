"""eval.rollout CLI, vkhex.sim.rollout summaries, phase plot and video rendering.

One short tripod rollout is compiled once for the module and shared.
"""

from __future__ import annotations

import json
import math
import os
import pathlib
import shutil
import subprocess
import sys

import numpy as np
import pytest

from eval import rollout as cli
from vkhex.constants import LEGS
from vkhex.sim import rollout
from vkhex.viz import phase_plot

REPO = pathlib.Path(__file__).resolve().parent.parent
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
    assert data["seconds"] == pytest.approx(1.0)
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
    assert traj["qpos"].shape == (100, 2, env.mj_model.nq)


def test_tripod_groups_swing_together(tripod):
    swing = tripod[2]["swing"][:, 0]  # [T, 6]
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
    rows = rollout.summarize(traj, mass, dt, warmup_steps=2)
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
    run = rollout.make_rollout(env, None, 5, randomize=True)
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
