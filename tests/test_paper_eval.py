"""Paper-results scripts: eval.learning_curves (Fig. 8), eval.cot_compare (Fig. 11),
eval.gait_transition (Figs. 9-10) and the nearest-rhythmic-gait classifier.

Two rollouts are compiled for the module: a short tripod CoT sweep and a 2 s
speed ramp of a randomly initialized policy (vkhex.learn.export.write_random_run);
learning curves use synthetic metrics.jsonl files.
"""

from __future__ import annotations

import json
import pathlib
import subprocess
import sys

import numpy as np
import pytest

from eval import cot_compare, cot_paired, gait_transition, learning_curves
from vkhex.learn import export
from vkhex.robot import gait
from vkhex.sim import env as env_lib
from vkhex.sim import rollout

RAMP = {"start": 0.05, "top": 0.4, "ramp_seconds": 1.5, "seconds": 2.0}


# ---------------------------------------------------------------- classifier
def _wrap_half(x: np.ndarray) -> np.ndarray:
    return (x + 0.5) % 1.0 - 0.5


def _reference_distance(duty: float, offsets, name: str, w: float) -> float:
    duty_g, offsets_g = gait.RHYTHMIC_GAITS[name]
    sq = [_wrap_half(a - b) ** 2 for a, b in zip(offsets, offsets_g, strict=True)]
    return float(np.sqrt(w * (duty - duty_g) ** 2 + (1 - w) * sum(sq) / len(sq)))


@pytest.mark.parametrize("name", list(gait.RHYTHMIC_GAITS))
def test_nearest_gait_recognises_rhythmic_gaits(name):
    duty, offsets = gait.RHYTHMIC_GAITS[name]
    got, dist, dists = rollout.nearest_gait(duty, offsets)
    assert got == name and dist == pytest.approx(0.0, abs=1e-12)
    assert set(dists) == set(gait.RHYTHMIC_GAITS)
    assert min(d for n, d in dists.items() if n != name) > 0.15
    rng = np.random.default_rng(list(gait.RHYTHMIC_GAITS).index(name))
    for _ in range(20):
        # Offsets perturbed across the wrap point too (tripod/quadruped have 0 offsets).
        p_duty = duty + rng.uniform(-0.04, 0.04)
        p_off = (np.asarray(offsets) + rng.uniform(-0.06, 0.06, 5)) % 1.0
        got, dist, dists = rollout.nearest_gait(p_duty, p_off)
        assert got == name, (p_duty, p_off, dists)
        assert dist <= rollout.gait_match_radius()
        for n, d in dists.items():
            assert d == pytest.approx(_reference_distance(p_duty, p_off, n, 0.5), abs=1e-12)


def test_match_radius():
    names = list(gait.RHYTHMIC_GAITS)
    pair = [
        _reference_distance(*gait.RHYTHMIC_GAITS[a], b, 0.5) for a in names for b in names if a != b
    ]
    assert rollout.gait_match_radius() == pytest.approx(0.5 * min(pair))
    assert rollout.gait_match_radius() == pytest.approx(0.0913, abs=1e-4)


def test_gait_distance_weights():
    duty, offsets = gait.RHYTHMIC_GAITS["tripod"]
    # Duty-only and offsets-only distances.
    assert rollout.gait_distance(duty + 0.1, offsets, "tripod", 1.0) == pytest.approx(0.1)
    assert rollout.gait_distance(duty + 0.1, offsets, "tripod", 0.0) == pytest.approx(0.0)
    shifted = (np.asarray(offsets) - 0.2) % 1.0
    assert rollout.gait_distance(duty, shifted, "tripod", 0.0) == pytest.approx(0.2)


def _synthetic_traj(dt: float, cycle_time: float, params: list[tuple[float, tuple]]):
    """[T, 1, ...] traj holding constant gait parameters per cycle."""
    per = int(round(cycle_time / dt))
    duty, offsets = [], []
    for d, off in params:
        duty.append(np.full((per, 6), d))
        offsets.append(np.tile(np.concatenate([[0.0], off])[None], (per, 1)))
    duty = np.concatenate(duty)[:, None]
    offsets = np.concatenate(offsets)[:, None]
    # Leg 1's clock restarts each cycle: swing while clock < duty.
    clock = (np.arange(len(duty)) % per) / per
    swing = np.tile((clock < duty[:, 0, 0])[:, None, None], (1, 1, 6))
    t = len(duty) + per // 2  # a trailing partial cycle
    pad = lambda x: np.concatenate([x, np.repeat(x[-1:], t - len(x), axis=0)])  # noqa: E731
    done = np.zeros((t, 1))
    done[-3:] = 1.0
    return {
        "duty": pad(duty),
        "offsets": pad(offsets),
        "swing": pad(swing),
        "speed": np.linspace(0.0, 1.0, t)[:, None],
        "command": np.tile([[[0.3, 0.4, 0.0]]], (t, 1, 1)),
        "done": done,
    }


def test_gait_cycles_and_transition_report():
    dt, cycle_time = 0.01, 0.8
    seq = [gait.RHYTHMIC_GAITS[n] for n in ("wave", "wave", "quadruped", "tripod")]
    traj = _synthetic_traj(dt, cycle_time, seq)
    cycles = rollout.gait_cycles(traj, dt, cycle_time)
    assert [c["nearest_gait"] for c in cycles] == ["wave", "wave", "quadruped", "tripod"]
    for k, (c, (duty, off)) in enumerate(zip(cycles, seq, strict=True)):
        assert c["t_start"] == pytest.approx(0.8 * k) and c["t_end"] == pytest.approx(0.8 * k + 0.8)
        assert c["duty"] == pytest.approx(duty)
        np.testing.assert_allclose(_wrap_half(np.asarray(c["offsets"]) - off), 0.0, atol=1e-9)
        np.testing.assert_allclose(c["swing_fraction"], duty, atol=0.011)
        assert c["command"] == pytest.approx(0.5)
        assert c["speed"] == pytest.approx(np.mean(traj["speed"][80 * k : 80 * (k + 1), 0]))
        assert c["close"] is True
        assert c["fell"] is False  # the fall is in the dropped partial cycle
    report = gait_transition.transition_report(traj, dt, cycle_time)
    assert report["fell"] and report["monotone"]
    assert [g["gait"] for g in report["gait_sequence"]] == ["wave", "quadruped", "tripod"]
    assert report["gait_sequence"][0]["num_cycles"] == 2
    back = _synthetic_traj(dt, cycle_time, [seq[3], seq[0]])
    assert gait_transition.transition_report(back, dt, cycle_time)["monotone"] is False


# ---------------------------------------------------------------- learning curves
def _write_run(d: pathlib.Path, algorithm: str, rows: list[dict], torn: bool = False) -> None:
    d.mkdir(parents=True, exist_ok=True)
    (d / "config.json").write_text(json.dumps({"algorithm": algorithm, "preset": "cpu"}))
    text = "".join(json.dumps(r) + "\n" for r in rows)
    (d / "metrics.jsonl").write_text(text + ('{"step": 99' if torn else ""))


OFFPOLICY_ROWS = [
    {"step": 0, "eval/episode_reward": -50.0, "eval/episode_length": 20.0},
    {"step": 1000, "charts/sps": 500.0, "charts/env_steps": 1000.0,
     "eval/episode_reward": -10.0, "eval/episode_reward_std": 2.0, "eval/episode_length": 50.0},
    {"step": 1500, "charts/sps": 250.0},  # a report without an evaluation
    {"step": 2000, "charts/sps": 1000.0, "charts/env_steps": 2000.0,
     "eval/episode_reward": 30.0, "eval/episode_reward_std": 2.0, "eval/episode_length": 90.0},
    {"step": 3000, "charts/sps": 1000.0, "charts/env_steps": 3000.0,
     "eval/episode_reward": 40.0, "eval/episode_reward_std": 2.0, "eval/episode_length": 100.0},
    {"step": 4000, "charts/sps": 500.0, "charts/env_steps": 4000.0,
     "eval/episode_reward": 44.0, "eval/episode_reward_std": 2.0, "eval/episode_length": 100.0},
]  # fmt: skip
PPO_ROWS = [
    {"step": 0, "eval/episode_reward": 5.0, "eval/avg_episode_length": 10.0,
     "training/walltime": 0.0},
    {"step": 10_000, "eval/episode_reward": 4.0, "eval/avg_episode_length": 12.0,
     "training/walltime": 7.5},
]  # fmt: skip


def test_learning_curves_synthetic(tmp_path):
    _write_run(tmp_path / "a", "sac", OFFPOLICY_ROWS, torn=True)
    _write_run(tmp_path / "b", "ppo", PPO_ROWS)
    _write_run(tmp_path / "c", "sac", OFFPOLICY_ROWS[:1])
    out = learning_curves.main(
        [str(tmp_path / d) for d in "abc"]
        + ["--plot", str(tmp_path / "c.png"), "--json", str(tmp_path / "c.json")]
    )
    data = json.loads((tmp_path / "c.json").read_text())
    assert data == json.loads(json.dumps(out))
    a, b, c = data["runs"]
    assert (tmp_path / "c.png").stat().st_size > 10_000
    # Both runs labelled "sac (cpu)" get their directory name added.
    assert [a["label"], b["label"], c["label"]] == ["sac (cpu) a", "ppo (cpu)", "sac (cpu) c"]
    assert a["curve"]["steps"] == [0, 1000, 2000, 3000, 4000]
    assert a["curve"]["episode_length"] == [20.0, 50.0, 90.0, 100.0, 100.0]
    assert a["curve"]["env_steps"] == [None, 1000.0, 2000.0, 3000.0, 4000.0]
    # Wall time: sum of steps since the previous report / sps.
    wall = np.cumsum([0.0, 1000 / 500, 500 / 250 + 500 / 1000, 1000 / 1000, 1000 / 500])
    np.testing.assert_allclose(a["curve"]["wall_seconds"], wall)
    r = np.array([-50.0, -10.0, 30.0, 40.0, 44.0])
    final = r[-3:].mean()
    threshold = r[0] + 0.9 * (final - r[0])
    s = a["summary"]
    assert s["final_return"] == pytest.approx(final) and s["threshold"] == pytest.approx(threshold)
    first = int(np.flatnonzero(r >= threshold)[0])
    assert s["steps_to_percent"] == a["curve"]["steps"][first] == 2000
    assert s["seconds_to_percent"] == pytest.approx(wall[first])
    # PPO: Brax's length key and walltime; the return fell, so no time to 90 %.
    assert b["curve"]["episode_length"] == [10.0, 12.0]
    assert b["curve"]["wall_seconds"] == [0.0, 7.5]
    assert b["summary"]["steps_to_percent"] is None and b["summary"]["final_return"] == 4.5
    assert c["summary"]["num_evals"] == 1 and c["summary"]["steps_to_percent"] is None


def test_mean_band_and_groups(tmp_path):
    band = learning_curves.mean_band([[0, 10, 20], [5, 15, 30]], [[0, 10, 20], [1, 2, 3]])
    # The range both runs cover, at every x of either run inside it.
    assert band["x"] == [5, 10, 15, 20]
    a, b = np.array([5, 10, 15, 20.0]), np.interp([5, 10, 15, 20], [5, 15, 30], [1, 2, 3])
    np.testing.assert_allclose(band["mean"], (a + b) / 2)
    np.testing.assert_allclose(band["sd"], np.std([a, b], axis=0, ddof=1))
    assert learning_curves.mean_band([[0, 1]], [[2, 4]])["sd"] == [0.0, 0.0]
    assert learning_curves.mean_band([[0, 1], [2, 3]], [[0, 0], [0, 0]])["x"] == []
    for seed in (0, 1):
        d = tmp_path / f"sac{seed}"
        _write_run(d, "sac", OFFPOLICY_ROWS)
        record = json.loads((d / "config.json").read_text())
        record["agent"] = {"seed": seed, "actor_prior_weight": 0.5 * seed}
        (d / "config.json").write_text(json.dumps(record))
    runs = [learning_curves.load_run(tmp_path / f"sac{s}", 90.0, 3) for s in (0, 1)]
    assert [r["seed"] for r in runs] == [0, 1]
    assert runs[0]["priors"] == [] and runs[1]["priors"] == ["agent.actor_prior_weight"]
    g = learning_curves.group_by_algorithm(runs, ("sac", "ppo"), num_seeds=3)
    sac = g["algorithms"]["sac"]
    assert sac["seeds"] == [0, 1] and sac["priors"] == ["agent.actor_prior_weight"]
    assert sac["by_steps"]["x"] == [0, 1000, 2000, 3000, 4000]
    assert sac["by_steps"]["sd"] == [0.0] * 5 and sac["improved"]
    assert sac["final_return"]["mean"] == pytest.approx(np.mean([30.0, 40.0, 44.0]))
    assert sac["num_timed"] == 2 and sac["by_wall"]["x"][-1] == pytest.approx(7.5)
    assert g["missing"] == {"algorithms": ["ppo"], "seeds": {"sac": 1, "ppo": 3}}
    learning_curves.plot_groups(g, tmp_path / "g.png")
    assert (tmp_path / "g.png").stat().st_size > 10_000


def test_learning_curves_train_mode(tmp_path, monkeypatch):
    calls = []

    def fake_run(cmd, stdout, stderr):
        calls.append(cmd)
        out = pathlib.Path(cmd[cmd.index("--out") + 1])
        _write_run(out, cmd[2].removeprefix("train."), OFFPOLICY_ROWS)
        return subprocess.CompletedProcess(cmd, 0)

    monkeypatch.setattr(learning_curves.subprocess, "run", fake_run)
    out = learning_curves.main(
        ["--train", "sac,td3", "--num_timesteps", "640", "--num_envs", "8"]
        + ["--out", str(tmp_path / "runs"), "--json", str(tmp_path / "c.json")]
        + ["--env.reward.vel_k=4", "--agent.batch_size", "32", "--eval_every", "160"]
    )
    assert [c[2] for c in calls] == ["train.sac", "train.td3"]
    for algo, cmd in zip(("sac", "td3"), calls, strict=True):
        assert cmd[:3] == [sys.executable, "-m", f"train.{algo}"]
        flags = dict(zip(cmd[3::2], cmd[4::2], strict=False))
        assert flags["--out"] == str(tmp_path / "runs" / algo)
        assert flags["--num_timesteps"] == "640" and flags["--num_envs"] == "8"
        assert flags["--eval_every"] == "160"
        assert "--env.reward.vel_k=4" in cmd
        assert cmd[cmd.index("--agent.batch_size") + 1] == "32"
    assert [r["label"] for r in out["runs"]] == ["sac (cpu)", "td3 (cpu)"]
    assert all(
        r["train"]["returncode"] == 0 and r["train"]["wall_seconds"] >= 0 for r in out["runs"]
    )
    assert len(json.loads((tmp_path / "runs" / "train_runs.json").read_text())) == 2


def test_learning_curves_arg_errors():
    for argv in ([], ["--train", "sac"], ["--train", "a2c", "--num_timesteps", "1"],
                 ["runs/x", "--env.a=1"], ["runs/x", "--bogus"]):  # fmt: skip
        with pytest.raises(SystemExit):
            learning_curves.parse_args(argv)


# ---------------------------------------------------------------- cot_compare
def test_parse_speeds_and_lowest():
    assert cot_compare.parse_speeds("0.1:0.5:0.1") == [0.1, 0.2, 0.3, 0.4, 0.5]
    assert cot_compare.parse_speeds("0.2,0.4") == [0.2, 0.4]
    assert len(cot_compare.parse_speeds(cot_compare.DEFAULT_SPEEDS)) == 11
    results = {
        "rl": [{"status": "ok", "cot": 1.0}, {"status": "fell", "cot": 0.1}],
        "tripod": [{"status": "ok", "cot": 2.0}, {"status": "ok", "cot": 3.0}],
    }
    best = cot_compare.lowest_cot(results, [0.1, 0.2])
    assert [(b["gait"], b["cot"]) for b in best] == [("rl", 1.0), ("tripod", 3.0)]


def test_policy_vs_gaits():
    def row(cmd, cot, status, speed=None):
        v = cmd if speed is None else speed
        return {"cmd": cmd, "cot": cot, "cot_sd": 0.1, "mean_speed": v, "status": status}

    results = {
        "rl": [row(0.1, 2.0, "ok"), row(0.2, 2.0, "ok"), row(0.3, 1.0, "fell")],
        "tripod": [row(0.1, 3.0, "ok"), row(0.2, 1.5, "ok"), row(0.3, 2.0, "ok")],
        "wave": [row(0.1, 1.0, "speed_error", 0.05), row(0.2, 2.5, "ok"), row(0.3, 3.0, "ok")],
        "quadruped": [row(0.1, None, "step_too_long"), row(0.2, 1.0, "fell")],
    }
    got = cot_compare.policy_vs_gaits(results, [0.1, 0.2, 0.3, 0.4])
    assert [g["at_or_below"] for g in got] == [True, False, False, False]
    assert [g["best_gait"] for g in got] == ["tripod", "tripod", "tripod", None]
    assert got[0]["tracking"] == ["tripod"] and got[1]["tracking"] == ["tripod", "wave"]
    assert got[0]["ratio"] == pytest.approx(2.0 / 3.0) and got[2]["ratio"] is None
    assert got[3]["entries"] == {} and got[0]["entries"]["wave"]["status"] == "speed_error"
    # At matched speed: at 0.1 m/s the wave does not track its command (0.05 m/s) but its
    # speeds at 0.1 / 0.2 bracket the policy's, so it counts, at its CoT there (log-log
    # between 0.05 and 0.2 m/s: sqrt(1.0 * 2.5)), and the policy is above it.
    assert got[0]["matched"] == {"tripod": pytest.approx(3.0), "wave": pytest.approx(2.5**0.5)}
    assert got[0]["matched_best_gait"] == "wave" and not got[0]["at_or_below_matched"]
    assert got[1]["matched_best_gait"] == "tripod" and got[1]["matched_ratio"] == pytest.approx(
        2.0 / 1.5
    )
    assert got[2]["matched"] == {} and got[2]["at_or_below_matched"] is False
    # The policy alone tracks: at or below every rhythmic gait that tracks (none).
    alone = cot_compare.policy_vs_gaits({"rl": [row(0.1, 9.0, "ok")]}, [0.1])
    assert alone[0]["at_or_below"] is True and alone[0]["best_gait"] is None


def test_cot_at_speed_is_log_log_between_measured_points():
    def row(v, cot, status="ok"):
        return {"mean_speed": v, "cot": cot, "status": status}

    rows = [row(0.3, 2.0), row(0.1, 4.0), row(0.2, 3.0), row(0.25, 0.5, "fell")]
    # Between 0.1 and 0.2 (the fallen row is no point): a power law through both.
    slope = np.log(3.0 / 4.0) / np.log(2.0)
    assert cot_compare.cot_at_speed(rows, 0.15) == pytest.approx(4.0 * 1.5**slope)
    assert cot_compare.cot_at_speed(rows, 0.2) == pytest.approx(3.0)
    # Beyond the fastest point: the line through the two fastest.
    hi = np.log(2.0 / 3.0) / np.log(1.5)
    assert cot_compare.cot_at_speed(rows, 0.33) == pytest.approx(2.0 * 1.1**hi)
    assert cot_compare.cot_at_speed([row(0.1, 4.0)], 0.1) is None
    assert cot_compare.cot_at_speed(rows, 0.0) is None


def test_cot_paired_ratios_per_seed_at_matched_speed():
    """Two seeds: the tripod's CoT is 1 / v in both; the policy walks 0.38 m/s at 0.98 /
    0.38 (seed 0: 2 % below the tripod at its speed) and falls in seed 1."""
    factors = (0.9, 1.0, 1.1)

    def q(v, cot, fell=False):
        return {"mean_speed": v, "cot": cot, "fell": fell}

    rows = {
        cot_paired.POLICY: [{"rollouts": [q(0.38, 0.98 / 0.38), q(0.1, 9.0, True)]}],
        **{
            cot_paired.entry_name("tripod", f): [
                {"rollouts": [q(f * 0.4, 1.0 / (f * 0.4)), q(f * 0.4, 1.0 / (f * 0.4))]}
            ]
            for f in factors
        },
    }
    (r,) = cot_paired.paired_ratios(rows, [0.4], ["tripod"], factors)
    g = r["gaits"]["tripod"]
    assert g["matched"]["n"] == 1 and g["matched"]["mean"] == pytest.approx(0.98)
    assert g["same_command"]["mean"] == pytest.approx(0.98 / 0.38 * 0.4)
    assert g["left_out"] == {"policy_fell": 1, "gait_fell": 0, "no_bracket": 0}
    # A fall of the gait at a bracketing factor voids the pair; a speed beyond the gait's
    # points is not extrapolated.
    rows[cot_paired.entry_name("tripod", 0.9)][0]["rollouts"][0]["fell"] = True
    (r,) = cot_paired.paired_ratios(rows, [0.4], ["tripod"], factors)
    assert r["gaits"]["tripod"]["left_out"]["no_bracket"] == 1
    rows[cot_paired.entry_name("tripod", 0.9)][0]["rollouts"][0]["fell"] = False
    rows[cot_paired.entry_name("tripod", 1.0)][0]["rollouts"][0]["fell"] = True
    (r,) = cot_paired.paired_ratios(rows, [0.4], ["tripod"], factors)
    assert r["gaits"]["tripod"]["left_out"]["gait_fell"] == 1
    # Statistics: two standard errors decide below / above.
    s = cot_paired._stats([0.9, 0.92, 0.91, 0.93])
    assert s["below"] and not s["above"] and s["n"] == 4 and s["fraction_at_or_below_1"] == 1.0
    assert not cot_paired._stats([0.9, 1.1])["below"]


def test_speed_status():
    base = {"cmd": 0.4, "fell": False, "mean_speed": 0.35}
    assert rollout.speed_status(base) == "ok"
    assert rollout.speed_status({**base, "mean_speed": 0.33}) == "speed_error"
    assert rollout.speed_status({**base, "fell": True}) == "fell"
    assert rollout.speed_status({"cmd": 0.9, "skipped": "step"}) == "step_too_long"


@pytest.fixture(scope="module")
def cot_tripod(tmp_path_factory):
    out = tmp_path_factory.mktemp("cot")
    argv = ["--gaits", "tripod", "--speeds", "0.2,0.3,0.9", "--periods", "1", "--repeats", "1"]
    argv += ["--warmup", "0.4", "--json", str(out / "cot.json"), "--plot", str(out / "cot.png")]
    return cot_compare.main(argv), out


def test_cot_compare_tripod(cot_tripod):
    report, out = cot_tripod
    data = json.loads((out / "cot.json").read_text())
    assert (out / "cot.png").stat().st_size > 10_000
    assert data["periods"] == 1 and data["repeats"] == 1 and data["seeds"] == [0]
    cfg = env_lib.default_config()
    cycle = cfg.gait.cycle_time
    assert data["window_seconds"] == pytest.approx(cycle)
    # The 0.4 s warm-up stretched so that warm-up + one cycle is whole decisions.
    decision = data["decision_seconds"]
    total = data["warmup_seconds"] + data["window_seconds"]
    assert total / decision == pytest.approx(round(total / decision), abs=1e-6)
    assert 0.4 - 1e-9 <= data["warmup_seconds"] < 0.4 + decision
    rows = data["results"]["tripod"]
    assert [r["cmd"] for r in rows] == [0.2, 0.3, 0.9]
    # 0.9 m/s needs a 0.9 x 0.5 x 0.7 = 0.315 m tripod step, over step_length_max
    # (0.25 m): not run.
    assert rows[2]["status"] == "step_too_long" and "cot" not in rows[2]
    for r in rows[:2]:
        assert r["num_rollouts"] == 1 and r["fell"] is False
        assert r["duty_factor"] == pytest.approx(0.5)
        assert 0.0 < r["cot"] < 50.0 and r["cot_sd"] == 0.0
        ok = abs(r["mean_speed"] - r["cmd"]) <= 0.15 * r["cmd"]
        assert r["status"] == ("ok" if ok else "speed_error")
    assert [b["cmd"] for b in data["lowest_cot"]] == [0.2, 0.3, 0.9]
    assert data["lowest_cot"][2]["gait"] is None


def test_cot_compare_window_is_whole_decisions_and_rejects_long_warmup():
    env = env_lib.VkHexEnv(rollout.eval_config())
    per = round(env.config.gait.cycle_time / env.tick_dt)
    warmup, total = cot_compare.window_steps(env, 10, 2.0)
    assert total % env.ticks_per_step == 0 and total - warmup == 10 * per
    assert 200 <= warmup < 200 + env.ticks_per_step
    with pytest.raises(ValueError):
        cot_compare.window_steps(env, 1, 2.0)


# ---------------------------------------------------------------- gait_transition
@pytest.fixture(scope="module")
def transition(tmp_path_factory):
    out = tmp_path_factory.mktemp("transition")
    # A run of the paper's 17-D observation: write_random_run's networks take that layout.
    cfg = env_lib.default_config()
    cfg.obs.planner_state = False
    run_dir = export.write_random_run(out / "run", "sac", seed=3, env_config=cfg)
    argv = [str(run_dir), "--start-speed", str(RAMP["start"]), "--top-speed", str(RAMP["top"])]
    argv += ["--ramp-seconds", str(RAMP["ramp_seconds"]), "--seconds", str(RAMP["seconds"])]
    argv += ["--json", str(out / "t.json"), "--phase-plot", str(out / "t.png")]
    return gait_transition.main(argv), out


def test_gait_transition_random_policy(transition):
    report, out = transition
    data = json.loads((out / "t.json").read_text())
    assert (out / "t.png").stat().st_size > 10_000
    keys = {"fell", "fall_time", "cycles", "gait_sequence", "monotone", "series", "cycle_time"}
    assert keys <= set(data)
    gcfg = env_lib.default_config().gait
    # 2 s rounded up to whole decisions; the series is per 100 Hz tick.
    decisions = int(np.ceil(RAMP["seconds"] / data["decision_seconds"] - 1e-9))
    assert data["decisions"] == decisions
    assert data["seconds"] == pytest.approx(decisions * data["decision_seconds"])
    assert data["cycle_time"] == pytest.approx(gcfg.cycle_time)
    num_ticks = int(round(data["seconds"] / 0.01))
    per = int(round(gcfg.cycle_time / 0.01))
    cycles = data["cycles"]
    assert [c["cycle"] for c in cycles] == list(range(num_ticks // per))
    # The commanded speed is the env's linear ramp, held after ramp_seconds.
    t = np.arange(num_ticks) * 0.01
    want = RAMP["start"] + (RAMP["top"] - RAMP["start"]) * np.minimum(t / RAMP["ramp_seconds"], 1)
    np.testing.assert_allclose(data["series"]["command"], want, atol=1e-5)
    for k, c in enumerate(cycles):
        assert c["command"] == pytest.approx(np.mean(want[per * k : per * (k + 1)]), abs=1e-5)
        assert gcfg.duty_min - 1e-6 <= c["duty"] <= gcfg.duty_max + 1e-6
        assert len(c["offsets"]) == 5 and all(0.0 <= o < 1.0 for o in c["offsets"])
        assert all(0.0 <= f <= 1.0 for f in c["swing_fraction"])
        name, dist, _ = rollout.nearest_gait(c["duty"], c["offsets"])
        assert c["nearest_gait"] == name and c["distance"] == pytest.approx(dist)
        assert c["close"] == (dist <= data["match_radius"])
        assert {"t_start", "t_end", "speed", "distances", "fell"} <= set(c)
    assert data["fell"] == (data["fall_time"] is not None)


def test_ramp_config_keeps_run_config():
    run_cfg = env_lib.default_config()
    run_cfg.gait.cycle_time = 0.9
    cfg = gait_transition.ramp_config(run_cfg.to_dict(), 0.05, 0.6, 6.0, randomize=False)
    assert cfg.gait.cycle_time == 0.9
    assert cfg.command.mode == "ramp" and tuple(cfg.command.vx_range) == (0.05, 0.6)
    assert not cfg.noise.enabled and not cfg.push.enabled and not cfg.randomization.enabled
    assert run_cfg.command.mode == "constant"  # the run's config is not modified
    rand = gait_transition.ramp_config(run_cfg, 0.05, 0.6, 6.0, randomize=True)
    assert rand.noise.enabled and rand.push.enabled and rand.randomization.enabled
    assert rand.initial_gait == run_cfg.initial_gait
    acting = gait_transition.ramp_config(run_cfg, 0.0, 0.6, 6.0, False, initial_gait="action")
    assert acting.initial_gait == "action"


@pytest.mark.parametrize("cli", [learning_curves, cot_compare, gait_transition])
def test_help(cli, capsys):
    with pytest.raises(SystemExit) as e:
        cli.parse_args(["--help"])
    assert e.value.code == 0
    assert "--json" in capsys.readouterr().out


def test_cot_paired_end_to_end(tmp_path):
    """A random policy's run against the tripod, 2 nominal seeds, 1 cycle (XLA's
    optimizations off: the numbers say nothing)."""
    import jax

    from vkhex.learn import export

    run = export.write_random_run(tmp_path / "run", "sac")
    argv = [str(run), "--seeds", "2", "--speeds", "0.3", "--gaits", "tripod"]
    argv += ["--factors", "0.95,1.0,1.05", "--periods", "1", "--warmup", "0.35"]
    argv += ["--condition", "nominal", "--json", str(tmp_path / "p.json")]
    before = jax.config.read("jax_disable_most_optimizations")
    jax.config.update("jax_disable_most_optimizations", True)
    try:
        result = cot_paired.main(argv)
    finally:
        jax.config.update("jax_disable_most_optimizations", before)
    saved = json.loads((tmp_path / "p.json").read_text())
    (r,) = saved["speeds"]
    assert saved["seeds"] == 2 and saved["condition"] == "nominal" and r["cmd"] == 0.3
    left = r["gaits"]["tripod"]["left_out"]
    assert r["gaits"]["tripod"]["matched"]["n"] + sum(left.values()) == 2
    assert result["checkpoint_step"] == saved["checkpoint_step"]
    with pytest.raises(SystemExit):
        cot_paired.parse_args([str(run), "--factors", "0.9,1.1"])


def test_policy_shift_kl_is_braxs_and_periodic_changes_take_the_shorter_arc():
    """eval.policy_shift's two pieces of arithmetic against NumPy and Brax: the per-entry
    Gaussian KL sums to Brax's ``kl_divergence``, and a periodic entry's change is the
    shorter arc on [-1, 1) while a tanh entry's is the plain difference."""
    import jax.numpy as jp
    from brax.training import distribution

    from eval import policy_shift

    rng = np.random.default_rng(0)
    lo, ln = rng.normal(size=(2, 5, 7))
    so, sn = rng.uniform(0.2, 1.0, size=(2, 5, 7))
    kl = np.asarray(policy_shift.gaussian_kl(lo, so, ln, sn))
    want = np.log(sn / so) + (so**2 + (lo - ln) ** 2) / (2 * sn**2) - 0.5
    np.testing.assert_allclose(kl, want, rtol=1e-4, atol=1e-4)
    brax_kl = distribution._NormalDistribution(ln, sn).kl_divergence(
        distribution._NormalDistribution(lo, so)
    )
    np.testing.assert_allclose(kl.sum(-1), np.asarray(brax_kl), rtol=1e-5)
    mask = jp.array([False, True])
    a_old = jp.array([[0.9, 0.9], [-0.5, -0.95]])
    a_new = jp.array([[-0.9, -0.9], [0.5, 0.95]])
    change = np.asarray(policy_shift.action_change(a_old, a_new, mask))
    np.testing.assert_allclose(change, [[-1.8, 0.2], [1.0, -0.1]], atol=1e-6)
    # rows are env-major (env 0's decisions 0..3, then env 1's): the start split takes
    # each env's decision 0 only
    obs = np.arange(2 * 4 * 3, dtype=np.float32).reshape(8, 3)
    parts = policy_shift.split_start(jp.asarray(obs), decisions=4)
    np.testing.assert_array_equal(np.asarray(parts["start"]), obs[[0, 4]])
    np.testing.assert_array_equal(np.asarray(parts["running"]), obs[[1, 2, 3, 5, 6, 7]])
