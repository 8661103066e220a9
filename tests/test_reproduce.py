"""eval.reproduce end to end: ``python -m eval.reproduce RUN --quick`` on a random policy
(``vkhex.learn.export.write_random_run``; it does not walk) with synthetic learning
curves, then the report's derivation on the written results.json: the files, the JSON
schema, report.md rendered from the JSON alone, verdicts computed from its numbers.

One subprocess, three compilations (nominal, randomized, ramp) side by side with XLA's
optimizations off: about 1.5 min on 2 shared CPU cores. Every other test here reuses
its results.json.
"""

from __future__ import annotations

import copy
import json
import pathlib
import shutil
import subprocess
import sys

import pytest

from eval import reproduce
from vkhex.learn import export
from vkhex.robot import gait
from vkhex.sim import env as env_lib

REPO = pathlib.Path(__file__).resolve().parent.parent


def _curve_rows(first: float, last: float) -> list[dict]:
    """Four evaluations rising first -> last, off-policy runner keys (sps 1000)."""
    rows = []
    for k in range(4):
        rows.append(
            {
                "step": 1000 * k,
                "charts/sps": 1000.0,
                "eval/episode_reward": first + (last - first) * k / 3,
                "eval/episode_length": 10.0,
            }
        )
    return rows


def _curve_run(
    d: pathlib.Path, algorithm: str, seed: int, first: float, last: float, policy: bool = False
) -> str:
    """A run with a rising (or falling) curve; ``policy``: with a random policy's
    checkpoint (``export.write_random_run``), so that the report's walking test runs it."""
    if policy:
        export.write_random_run(d, algorithm, seed=seed)
        record = json.loads((d / "config.json").read_text())
        record["agent"]["seed"] = seed
    else:
        d.mkdir(parents=True)
        record = {
            "algorithm": algorithm,
            "preset": "cpu",
            "agent": {"seed": seed},
            "env": env_lib.default_config().to_dict(),
        }
    (d / "config.json").write_text(json.dumps(record))
    (d / "metrics.jsonl").write_text(
        "".join(json.dumps(r) + "\n" for r in _curve_rows(first, last))
    )
    return str(d)


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("reproduce")
    run = export.write_random_run(tmp / "run", "sac")
    curves = [
        _curve_run(tmp / "sac0", "sac", 0, -10.0, 20.0, policy=True),
        _curve_run(tmp / "sac1", "sac", 1, -12.0, 26.0, policy=True),
        _curve_run(tmp / "ppo0", "ppo", 0, 5.0, 3.0),
    ]
    out = tmp / "out"
    cmd = [sys.executable, "-m", "eval.reproduce", str(run), "--out", str(out), "--quick"]
    proc = subprocess.run(
        [*cmd, "--curves", *curves], cwd=REPO, capture_output=True, text=True, timeout=600
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out, json.loads((out / "results.json").read_text()), str(run)


def test_files_and_schema(report):
    out, r, run = report
    assert r["schema"] == reproduce.SCHEMA and r["quick"] is True
    assert set(r["figures"]) == set(reproduce.FIGURES)
    for name in r["figures"].values():
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert (out / name).stat().st_size > 10_000
    s = r["settings"]
    quick = reproduce.QUICK
    assert s["speeds"] == list(quick.speeds) and s["repeats"] == quick.repeats == 1
    assert r["command"].startswith("python -m eval.reproduce ") and "--quick" in r["command"]
    assert r["machine"]["device_kind"] and r["machine"]["backend"] == "cpu"
    assert r["run"]["run_dir"] == run and r["run"]["algorithm"] == "sac"
    assert set(r["wall_seconds"]) == {*quick.conditions, "ramp", "curves", "walking", "total"}
    # The policy and the three rhythmic gaits at every speed, in both compared conditions.
    assert set(r["conditions"]) == set(quick.conditions) == set(reproduce.COMPARED)
    for c in r["conditions"].values():
        assert set(c["rows"]) == {reproduce.POLICY, *gait.RHYTHMIC_GAITS}
        for rows in c["rows"].values():
            assert [x["cmd"] for x in rows] == list(quick.speeds)
            for x in rows:
                assert "skipped" in x or (x["num_rollouts"] == 1 and "mean_speed" in x)
    assert r["conditions"]["randomized"]["randomization"] is True
    assert r["conditions"]["nominal"]["push"] is False
    # Ramp: whole gait cycles of the quick ramp, each labelled.
    ramp = r["ramp_summary"]
    assert ramp["num_cycles"] == len(r["ramp"]["cycles"]) >= 1
    assert all(c["nearest_gait"] in gait.RHYTHMIC_GAITS for c in ramp["cycles"])
    # Learning curves: sac 2 of 3 seeds, ppo 1, td3 and ddpg missing; the random run
    # has no metrics.
    learn = r["learning"]
    assert set(learn["algorithms"]) == {"sac", "ppo"}
    assert learn["algorithms"]["sac"]["seeds"] == [0, 1]
    assert learn["missing"]["algorithms"] == ["td3", "ddpg"]
    assert learn["missing"]["seeds"] == {"sac": 1, "ppo": 2, "td3": 3, "ddpg": 3}
    assert [u["run_dir"] for u in r["learning_curves"]["unreadable"]] == [run]
    assert learn["algorithms"]["sac"]["improved"] and not learn["algorithms"]["ppo"]["improved"]
    # The walking test: both sac runs' checkpoints rolled out on randomized models at the
    # quick speeds; the ppo run has no checkpoint and says so.
    runs = {x["run_dir"]: x for x in r["learning_curves"]["runs"]}
    for k in ("sac0", "sac1"):
        w = next(x["walking"] for d, x in runs.items() if d.endswith(k))
        assert w["step"] >= 0 and [x["cmd"] for x in w["rows"]] == list(quick.walk_speeds)
        assert w["walks"] == all(x["tracks"] for x in w["rows"])
        assert all(x["mean_speed"] is not None for x in w["rows"])
    ppo = next(x["walking"] for d, x in runs.items() if d.endswith("ppo0"))
    assert "walks" not in ppo and "checkpoint" in ppo["why"]
    assert learn["algorithms"]["ppo"]["num_tested"] == 0 and not learn["algorithms"]["ppo"]["walks"]
    assert learn["algorithms"]["sac"]["num_tested"] == 2
    band = learn["algorithms"]["sac"]["by_steps"]
    assert band["x"] == [0.0, 1000.0, 2000.0, 3000.0]
    assert band["mean"][-1] == pytest.approx(23.0) and band["sd"][0] == pytest.approx(2**0.5)
    assert set(r["verdicts"]) == {
        "gait_transition", "cot", "tracking", "learning_curves", "robustness",
    }  # fmt: skip
    assert r["verdicts"]["learning_curves"]["reproduces"] is False


def _measured(r: dict) -> dict:
    return {k: v for k, v in r.items() if k not in reproduce.DERIVED}


def _derived(r: dict) -> dict:
    """derive() of the measured part, through JSON as write_report stores it."""
    derived = reproduce.derive(copy.deepcopy(_measured(r)))
    return json.loads(json.dumps(reproduce.rollout.json_safe(derived)))


def test_report_is_rendered_from_results(report):
    out, r, _ = report
    assert (out / "report.md").read_text() == reproduce.render(r)
    # Every derived table and verdict follows from the measured numbers.
    assert _derived(r) == {k: r[k] for k in reproduce.DERIVED}
    text = (out / "report.md").read_text()
    headings = ["Which paper claims reproduce", "Tracking", "Speed ramp", "Duty factor"]
    headings += ["Cost of transport", "Robustness", "Learning curves", "wall times"]
    assert all(h in text for h in headings)
    assert "--quick" in text and r["machine"]["device_kind"] in text
    assert "**Missing algorithms** (no run): td3, ddpg." in text
    # A number changed in results.json changes the report.
    row = r["conditions"]["nominal"]["rows"][reproduce.POLICY][0]
    changed = copy.deepcopy(r)
    changed["conditions"]["nominal"]["rows"][reproduce.POLICY][0]["mean_speed"] = 0.123456
    changed.update(_derived(changed))
    assert "0.123 ±" in reproduce.render(changed) and "0.123 ±" not in text
    assert f"{row['mean_speed']:.3f} ±" in text


def _walking(r: dict, policy_cot: float, tripod_cot: float) -> dict:
    """The measured results with the policy and the tripod tracking every speed."""
    r = copy.deepcopy(_measured(r))
    for c in r["conditions"].values():
        for name, rows in c["rows"].items():
            for x in rows:
                if name in (reproduce.POLICY, "tripod"):
                    cot = policy_cot if name == reproduce.POLICY else tripod_cot
                    x.update(mean_speed=x["cmd"], fell=False, fell_fraction=0.0, cot=cot)
                else:
                    x.update(fell=True, fell_fraction=1.0)
    return r


def test_verdicts_are_computed(report):
    _, r, _ = report
    assert r["verdicts"]["tracking"]["reproduces"] is False  # a random policy
    better = reproduce.derive(_walking(r, 1.0, 2.0))
    assert better["verdicts"]["tracking"]["reproduces"] is True
    assert better["verdicts"]["robustness"]["reproduces"] is True
    assert better["verdicts"]["cot"]["reproduces"] is True
    assert all(c["count"] == c["num_speeds"] for c in better["cot"].values())
    worse = reproduce.derive(_walking(r, 3.0, 2.0))
    assert worse["verdicts"]["cot"]["reproduces"] is False
    assert worse["cot"]["nominal"]["comparison"][0]["best_gait"] == "tripod"
    assert worse["cot"]["nominal"]["comparison"][0]["ratio"] == pytest.approx(1.5)
    # One speed of two below: under 4 of 5.
    mixed = _walking(r, 1.0, 2.0)
    for c in mixed["conditions"].values():
        c["rows"][reproduce.POLICY][0]["cot"] = 3.0
    assert reproduce.derive(mixed)["verdicts"]["cot"]["reproduces"] is False


def test_cot_verdict_compares_at_matched_speed(report):
    """A policy 10 % slower than the tripod at every command, 2 % below the tripod's CoT at
    its own speed: above it at the same command, counted at matched speed."""
    _, r, _ = report
    r = _walking(r, 1.0, 2.0)
    for c in r["conditions"].values():
        for name in (reproduce.POLICY, "tripod"):
            for x in c["rows"][name]:
                slow = 0.9 if name == reproduce.POLICY else 1.0
                x.update(mean_speed=slow * x["cmd"])  # tripod: CoT = 1 / v, cmd 0.2 / 0.4
                x.update(cot=(0.98 if slow < 1 else 1.0) / x["mean_speed"])
    d = reproduce.derive(r)
    for c in d["cot"].values():
        assert c["count_command"] == 0 and c["count"] == c["num_speeds"] == 2
        row = c["comparison"][0]
        assert row["ratio"] == pytest.approx(0.98 / 0.9)
        assert row["matched"]["tripod"] == pytest.approx(1.0 / (0.9 * row["cmd"]))
        assert row["matched_ratio"] == pytest.approx(0.98)
    assert d["verdicts"]["cot"]["reproduces"] is True
    text = reproduce.render({**r, **d, "figures": {}})
    assert "at the same command: 0 of 2" in text and "| tripod 5.556 | 0.980 | yes |" in text


def test_rerender_reproduces_the_report(report, tmp_path):
    out, r, _ = report
    copy_dir = tmp_path / "again"  # the report folder (the ramp's figure is drawn measuring)
    shutil.copytree(out, copy_dir)
    (copy_dir / "report.md").unlink()
    again = reproduce.main(["--out", str(copy_dir), "--rerender"])
    assert {k: again[k] for k in reproduce.DERIVED} == {k: r[k] for k in reproduce.DERIVED}
    assert (copy_dir / "report.md").read_text() == (out / "report.md").read_text()
    assert set(again["figures"]) == set(r["figures"])


def test_transition_verdict_from_cycle_gaits(report):
    _, r, _ = report
    r = copy.deepcopy(_measured(r))
    template = r["ramp"]["cycles"][0]

    def cycles(names):
        out = []
        for k, n in enumerate(names):
            duty, offsets = gait.RHYTHMIC_GAITS[n]
            # nearest_gait is recomputed from duty and offsets: the stored label is ignored.
            out.append(
                {**template, "cycle": k, "command": 0.1 * k, "duty": duty}
                | {"offsets": list(offsets), "nearest_gait": "tripod", "fell": False}
            )
        return out

    r["ramp"]["fell"] = False
    r["ramp"]["cycles"] = cycles(["wave", "quadruped", "quadruped", "tripod"])
    d = reproduce.derive(r)
    assert d["verdicts"]["gait_transition"]["reproduces"] is True
    assert [g["gait"] for g in d["ramp_summary"]["sequence"]] == ["wave", "quadruped", "tripod"]
    assert d["duty_vs_speed"]["slope_ramp"] > 0
    r["ramp"]["cycles"] = cycles(["tripod", "quadruped", "wave"])
    d = reproduce.derive(r)
    assert d["verdicts"]["gait_transition"]["reproduces"] is False
    assert d["verdicts"]["gait_transition"]["changes_with_speed"] is False
    r["ramp"]["cycles"] = cycles(["wave", "tripod"])
    r["ramp"]["fell"] = True
    assert reproduce.derive(r)["verdicts"]["gait_transition"]["reproduces"] is False


def test_learning_verdict_needs_four_algorithms_three_seeds_walking(report):
    _, r, _ = report
    r = copy.deepcopy(_measured(r))
    run = r["learning_curves"]["runs"][0]
    walks = {
        "step": 10,
        "walks": True,
        "rows": [{"cmd": 0.3, "mean_speed": 0.3, "fell_fraction": 0.0, "tracks": True}],
    }
    runs = []
    for algo in ("sac", "td3", "ddpg", "ppo"):
        for seed in range(3):
            runs.append(
                {**copy.deepcopy(run), "algorithm": algo, "seed": seed, "priors": [],
                 "run_dir": f"{algo}{seed}", "walking": copy.deepcopy(walks)}
            )  # fmt: skip
    r["learning_curves"]["runs"] = runs
    d = reproduce.derive(r)
    assert d["verdicts"]["learning_curves"]["reproduces"] is True
    assert d["learning"]["algorithms"]["td3"]["num_walking"] == 3
    # A rising return is not learning: one seed that does not walk (or was not tested)
    # fails the claim.
    runs[4]["walking"]["walks"] = False
    d = reproduce.derive(r)
    assert d["verdicts"]["learning_curves"]["reproduces"] is False
    assert d["learning"]["algorithms"]["td3"]["num_walking"] == 2
    assert "td3 2 of 3" in reproduce.render({**r, **d, "figures": {}})
    runs[4]["walking"] = {"why": "no checkpoint"}
    assert reproduce.derive(r)["verdicts"]["learning_curves"]["reproduces"] is False
    runs[4]["walking"] = copy.deepcopy(walks)
    assert reproduce.derive(r)["verdicts"]["learning_curves"]["reproduces"] is True
    runs[0]["priors"] = ["gait.offset_prior"]
    assert reproduce.derive(r)["verdicts"]["learning_curves"]["reproduces"] is False
    r["learning_curves"]["runs"] = runs[1:]
    runs[1]["priors"] = []
    d = reproduce.derive(r)
    assert d["learning"]["missing"]["seeds"] == {"sac": 1}
    assert d["verdicts"]["learning_curves"]["reproduces"] is False


def test_args():
    args = reproduce.parse_args(["a", "b", "--out", "o", "--curves", "c", "--quick"])
    assert args.run_dirs == ["a", "b"] and args.curves == ["c"] and args.quick
    assert reproduce.parse_args(["--out", "o", "--rerender"]).rerender
    for argv in (
        ["a"],
        ["--out", "o"],
        ["a", "--out", "o", "--jobs", "0"],
        ["a", "--out", "o", "--rerender"],
        ["--out", "o", "--rerender", "--quick"],
    ):
        with pytest.raises(SystemExit):
            reproduce.parse_args(argv)


def test_condition_config_keeps_run_config():
    run_cfg = env_lib.default_config()
    run_cfg.gait.cycle_time = 0.9
    run_cfg.command.mode = "ramp"
    for name, c in reproduce.CONDITIONS.items():
        cfg = reproduce.condition_config(run_cfg.to_dict(), name)
        assert cfg.gait.cycle_time == 0.9 and cfg.command.mode == "constant"
        assert cfg.initial_gait == "action" and not cfg.privileged_critic
        assert (cfg.randomization.enabled, cfg.noise.enabled, cfg.push.enabled) == (
            c.randomization, c.noise, c.push,
        )  # fmt: skip
        assert cfg.push.max_force == pytest.approx(run_cfg.push.max_force * c.push_scale)
    assert run_cfg.command.mode == "ramp"  # the run's config is not modified


def test_walking_test_shares_a_compilation_across_seeds_only():
    from eval import track

    env = env_lib.default_config().to_dict()
    a = {"algorithm": "sac", "env": env, "agent": {"seed": 0, "num_envs": 2}}
    b = copy.deepcopy(a)
    b["agent"]["seed"] = 4
    assert track._shared_key(a) == track._shared_key(b)
    b["agent"]["num_envs"] = 3
    assert track._shared_key(a) != track._shared_key(b)
    c = copy.deepcopy(a)
    c["env"]["gait"]["cycle_time"] = 1.5 * float(c["env"]["gait"]["cycle_time"])
    assert track._shared_key(a) != track._shared_key(c)
    assert track._shared_key({**a, "algorithm": "td3"}) != track._shared_key(a)
