"""Flags, config keys and the run directory: everything a trainer checks before it compiles.

All in-process through ``vkhex.learn.experiment.run`` with inputs that must fail before any
compile or write, so each test takes well under a second (after JAX is imported once).
"""

from __future__ import annotations

import json
import os
import pathlib
import re
import signal
import subprocess
import sys

import pytest

from vkhex.learn import cli, experiment, interrupt, rundir, validate


@pytest.fixture(autouse=True)
def _no_training(monkeypatch):
    """A case that wrongly passes the checks fails here instead of training for minutes."""
    from vkhex.learn import offpolicy_runner, ppo

    def refuse(ctx):
        raise AssertionError(f"training started in {ctx.run_dir}")

    monkeypatch.setattr(offpolicy_runner, "train", refuse)
    monkeypatch.setattr(ppo, "train", refuse)


TINY = ["--preset", "paper", "--num_envs", "4", "--num_timesteps", "200", "--eval_every", "100"]


def _run_fails(algorithm: str, argv: list[str], capsys) -> str:
    """Runs the trainer CLI, expects exit 2 with one stderr line; returns that line."""
    with pytest.raises(SystemExit) as e:
        cli.run(algorithm, argv)
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith(f"python -m train.{algorithm}: error: "), err
    return err[0]


BAD = [
    (["--num_envs", "0"], "--num_envs.*must be >= 1 \\(got 0\\)"),
    (["--num_envs", "-3"], "must be >= 1 \\(got -3\\)"),
    (["--num_envs", "abc"], "expected an integer, got 'abc'"),
    (["--num_timesteps", "-1"], "--num_timesteps.*must be >= 1"),
    (["--eval_every", "0"], "--eval_every.*must be >= 1"),
    (["--keep_checkpoints", "0"], "--keep_checkpoints.*must be >= 1"),
    (["--seed", "-1"], "--seed.*must be >= 0"),
    (["--agent.batch_size=0"], "--agent.batch_size must be >= 1 \\(got 0\\)"),
    (["--agent.discount=1.5"], "--agent.discount must be in \\(0, 1\\]"),
    (["--agent.actor_learning_rate=-1e-3"], "must be > 0"),
    (["--agent.batch_size=abc"], "--agent.batch_size: expected an integer, got 'abc'"),
    (["--agent.batch_size=1.5"], "expected an integer"),
    (["--agent.actor_hidden_sizes=5"], "expected a list"),
    (["--agent.actor_hidden_sizes=[0]"], "every layer size must be >= 1"),
    (["--agent.nosuch=1"], "--agent.nosuch: no such agent key"),
    (["--agent.batch_sise=8"], "did you mean 'batch_size'"),
    (["--agent.algorithm=td3"], "set by the trainer"),
    (["--agent.buffer_size=2"], "buffer_size must hold"),
    (["--env.nosuch=1"], "--env.nosuch: no key 'nosuch' in the env config"),
    (["--env.reward.vel_kk=3"], "did you mean 'vel_k'"),
    (["--env.reward.vel_k=abc"], "expected a number, got 'abc'"),
    (["--env.reward=3"], "is a section"),
    (["--env.reward.vel_k.x=3"], "is a value, not a section"),
    (["--env.noise.enabled=1"], "expected True or False"),
    (["--env.=3"], "a key is missing"),
    (["--preset", "nosuch"], "invalid choice"),
    (["--bogus"], "unrecognized argument '--bogus'"),
]


@pytest.mark.parametrize("argv,message", BAD, ids=[" ".join(a) for a, _ in BAD])
def test_bad_flags_exit_2_with_one_line_and_write_nothing(argv, message, tmp_path, capsys):
    out = tmp_path / "run"
    line = _run_fails("sac", [*argv, "--out", str(out)], capsys)
    assert re.search(message, line), line
    assert not out.exists()


PPO_BAD = [
    (["--agent.num_minibatches=3", "--num_envs", "7"], "multiple of num_envs"),
    (["--agent.num_evals=1"], "num_evals must be >= 2"),
    (["--eval_every", "100"], "PPO evaluates"),
    (["--agent.policy_hidden_size=[8]"], "did you mean 'policy_hidden_sizes'"),
    (["--agent.learning_rate_schedule='ADAPTIVE'"], "must be one of NONE, ADAPTIVE_KL"),
    (["--agent.desired_kl=0"], "--agent.desired_kl must be > 0"),
]


@pytest.mark.parametrize("argv,message", PPO_BAD, ids=[" ".join(a) for a, _ in PPO_BAD])
def test_bad_ppo_flags(argv, message, tmp_path, capsys):
    out = tmp_path / "run"
    assert message in _run_fails("ppo", [*argv, "--out", str(out)], capsys)
    assert not out.exists()


def test_preset_names_are_the_backends():
    from vkhex.learn import agents, ppo

    assert set(experiment.PRESET_NAMES) == set(agents.PRESETS) == set(ppo.PRESETS)


def test_print_config_lists_every_key_and_writes_nothing(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    argv = ["--print-config", "--preset", "cpu", "--agent.batch_size=64", "--env.reward.vel_k=3"]
    assert cli.run("sac", argv) is None
    record = json.loads(capsys.readouterr().out)
    assert record["algorithm"] == "sac" and record["preset"] == "cpu"
    assert record["agent"]["batch_size"] == 64 and record["agent"]["num_envs"] == 32
    assert record["env"]["reward"]["vel_k"] == 3.0 and "scales" in record["env"]["reward"]
    assert list(tmp_path.iterdir()) == []


def _fake_run(run: pathlib.Path, algorithm: str, capsys, extra=()) -> dict:
    """A run directory holding the config.json a tiny run would write (no checkpoint)."""
    cli.run(algorithm, [*TINY, *extra, "--print-config"])
    record = json.loads(capsys.readouterr().out)
    run.mkdir(parents=True)
    (run / "config.json").write_text(json.dumps(record))
    return record


def test_out_at_an_existing_run_is_refused_unless_resume_or_overwrite(tmp_path, capsys):
    run = tmp_path / "run"
    _fake_run(run, "sac", capsys)
    (run / "metrics.jsonl").write_text('{"step": 0}\n')
    before = {p.name: p.read_bytes() for p in run.iterdir()}
    line = _run_fails("sac", [*TINY, "--out", str(run)], capsys)
    assert "already holds a run" in line and "--resume" in line and "--overwrite" in line
    assert {p.name: p.read_bytes() for p in run.iterdir()} == before


def test_overwrite_never_deletes_a_directory_that_is_not_a_run(tmp_path):
    d = tmp_path / "notes"
    d.mkdir()
    (d / "thesis.tex").write_text("x")
    with pytest.raises(validate.UsageError, match="not a vkhex run"):
        rundir.check_fresh(d, overwrite=True)
    run = tmp_path / "run"
    run.mkdir()
    for name in ("config.json", "metrics.jsonl", "keep.txt"):
        (run / name).write_text("{}")
    (run / "checkpoints" / "5").mkdir(parents=True)
    rundir.check_fresh(run, overwrite=True)
    rundir.clear_run(run)
    assert sorted(p.name for p in run.iterdir()) == ["keep.txt"]


@pytest.mark.parametrize(
    "trainer,argv,message",
    [
        ("td3", [], "trained with sac, not td3 (python -m train.sac --resume"),
        ("ppo", [], "trained with sac, not ppo"),
        ("sac", ["--num_envs", "8"], "agent.num_envs: run has 4, asked 8"),
        ("sac", ["--agent.actor_hidden_sizes=[8]"], "agent.actor_hidden_sizes: run has"),
        ("sac", ["--seed", "3"], "agent.seed: run has 0, asked 3"),
        ("sac", ["--no-checkpoint-buffer"], "checkpoint_buffer: run has True, asked False"),
        ("sac", ["--preset", "cpu"], "--preset cpu: the run was trained with 'paper'"),
        ("sac", ["--agent.batch_size=0"], "--agent.batch_size must be >= 1"),
    ],
)
def test_resume_is_checked_before_anything_is_written(trainer, argv, message, tmp_path, capsys):
    run = tmp_path / "run"
    _fake_run(run, "sac", capsys)
    before = (run / "config.json").read_bytes()
    line = _run_fails(trainer, ["--resume", str(run), *argv], capsys)
    assert message in line, line
    assert (run / "config.json").read_bytes() == before
    assert sorted(p.name for p in run.iterdir()) == ["config.json"]


def test_resume_of_a_directory_that_is_not_a_run(tmp_path, capsys):
    assert "no such directory" in _run_fails("sac", ["--resume", str(tmp_path / "x")], capsys)
    assert "no config.json" in _run_fails("sac", ["--resume", str(tmp_path)], capsys)
    line = _run_fails("sac", ["--resume", str(tmp_path), "--out", str(tmp_path / "y")], capsys)
    assert "different directories" in line


def test_a_second_trainer_on_one_run_directory_is_refused(tmp_path, capsys):
    run = tmp_path / "run"
    lock = rundir.RunLock(run)
    try:
        line = _run_fails("sac", [*TINY, "--out", str(run)], capsys)
        assert f"in use by another trainer (pid {os.getpid()})" in line
        assert sorted(p.name for p in run.iterdir()) == [".lock"]
    finally:
        lock.release()
    rundir.RunLock(run).release()  # free again once released


def test_lock_is_released_when_its_process_is_killed(tmp_path):
    run = tmp_path / "run"
    code = (
        "from vkhex.learn import rundir; import pathlib, time; "
        f"rundir.RunLock(pathlib.Path({str(run)!r})); print('ok', flush=True); time.sleep(60)"
    )
    holder = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "ok"
        with pytest.raises(validate.UsageError, match=f"pid {holder.pid}"):
            rundir.RunLock(run)
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait()
    rundir.RunLock(run).release()


def test_resume_changes_lists_allowed_and_refuses_fixed_keys():
    saved = {"algorithm": "sac", "agent": {"num_envs": 4, "num_timesteps": 200}, "env": {}}
    new = {"algorithm": "sac", "agent": {"num_envs": 4, "num_timesteps": 400}, "env": {}}
    assert rundir.resume_changes(saved, new, ("agent.num_envs",)) == [
        ("agent.num_timesteps", 200, 400)
    ]
    new["agent"]["num_envs"] = 8
    with pytest.raises(validate.UsageError, match="agent.num_envs: run has 4, asked 8"):
        rundir.resume_changes(saved, new, ("agent.num_envs",))


def test_metrics_past_the_restored_step_are_dropped_and_wall_time_read(tmp_path):
    rows = [{"step": s, "wall/seconds": 10.0 * s} for s in (0, 100, 200, 300)]
    text = "".join(json.dumps(r) + "\n" for r in rows) + '{"step": 40'
    (tmp_path / "metrics.jsonl").write_text(text)
    assert rundir.truncate_metrics(tmp_path, 200) == 2
    assert [r["step"] for r in experiment.read_metrics(tmp_path)] == [0, 100, 200]
    assert rundir.logged_wall_seconds(tmp_path, 250) == 2000.0
    assert rundir.truncate_metrics(tmp_path, None) == 3
    assert experiment.read_metrics(tmp_path) == []


def test_logger_continues_wall_seconds_from_the_offset(tmp_path):
    logger = experiment.Logger(tmp_path, wall_offset=1000.0, purge_step=101)
    logger.log(200, {"x": 1.0})
    logger.close()
    (row,) = experiment.read_metrics(tmp_path)
    assert row["step"] == 200 and row["wall/seconds"] > 1000.0


# ------------------------------------------------------------------------ Ctrl-C
class _Exit(Exception):
    pass


def _interrupt(monkeypatch) -> tuple[interrupt.Interrupt, list[str]]:
    import io

    stream = io.StringIO()
    stream.isatty = lambda: False
    monkeypatch.setattr(os, "_exit", lambda code: (_ for _ in ()).throw(_Exit(code)))
    return interrupt.Interrupt(lambda: "RUN: checkpoints up to env step 7", stream), stream


def test_ctrl_c_before_training_exits_130_at_once(monkeypatch):
    guard, stream = _interrupt(monkeypatch)
    with pytest.raises(_Exit) as e:
        guard.handle()
    assert e.value.args == (130,)
    assert "interrupted: RUN: checkpoints up to env step 7" in stream.getvalue()


def test_ctrl_c_during_training_stops_at_the_next_checkpoint_and_twice_exits(monkeypatch):
    guard, stream = _interrupt(monkeypatch)
    guard.lossless = False
    guard.handle()
    assert "stopping at the next checkpoint" in stream.getvalue()
    with pytest.raises(interrupt.Stopped):
        guard.check()
    with pytest.raises(_Exit) as e:
        guard.handle()
    assert e.value.args == (130,)


def test_no_keyboard_interrupt_while_a_trainer_runs():
    """The handler is installed (so SIGINT never raises KeyboardInterrupt inside a compile)
    and uninstalling puts back the handler that was there (Python's default in a shell,
    SIG_IGN under ``nohup ... &``)."""
    before = signal.getsignal(signal.SIGINT)
    guard = interrupt.Interrupt(lambda: "").install()
    try:
        assert signal.getsignal(signal.SIGINT) == guard.handle != before
    finally:
        guard.uninstall()
    assert signal.getsignal(signal.SIGINT) == before
