"""What a new user meets first: --help speed, the progress display, quiet imports, eval
CLIs on the run's own env, tensorboard, help texts."""

from __future__ import annotations

import ast
import io
import pathlib
import subprocess
import sys

import pytest

from vkhex import quiet
from vkhex.learn import progress

ROOT = pathlib.Path(__file__).resolve().parents[1]


def test_trainer_help_imports_no_jax():
    """--help must not wait for JAX, Brax and MJX (3-5 s of imports before)."""
    code = (
        "import sys\nfrom train import sac\ntry:\n    sac.main(['--help'])\n"
        "except SystemExit:\n    pass\nprint(sorted(m for m in ('jax', 'brax', 'mujoco') "
        "if m in sys.modules))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=60
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "[]", out.stdout[-500:]


def test_missing_warp_notices_are_dropped_and_other_lines_kept():
    text = (
        "Failed to import warp: No module named 'warp'\n"
        "Failed to import mujoco_warp: No module named 'warp'\n"
        "Failed to import warp: CUDA driver too old\n"
        "something else\n"
    )
    assert quiet.drop_missing_warp_notices(text) == (
        "Failed to import warp: CUDA driver too old\nsomething else\n"
    )


def test_importing_the_env_prints_no_warp_notice():
    out = subprocess.run(
        [sys.executable, "-c", "import vkhex.sim.env"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    assert "warp" not in out.stdout + out.stderr


def test_progress_line_fits_the_terminal_width():
    extras = ("return 4082.1", "ep_len 1000")
    for width in (40, 60, 80, 120, 200):
        line = progress.format_line("sac", 12_345, 250_000, width, rate=1234.5, extras=extras)
        assert len(line) <= width, (width, line)
        assert "12,345/250,000" in line
    assert "[#" in progress.format_line("sac", 12_345, 250_000, 80, rate=1.0)
    wide = progress.format_line("sac", 12_345, 250_000, 120, rate=1234.5, extras=extras)
    assert "ETA 3m12s" in wide and "return 4082.1" in wide
    line = progress.format_line("sac", 0, 100, 80, stage="compiling ...", stage_seconds=23.4)
    assert "compiling ... 23 s" in line
    # A PPO run without evaluations (run_evals=False) shows its training batch instead.
    rows = {"training/rollout_reward": 5.0104, "training/rollout_fall": 0.0012}
    assert progress._extras(rows) == ("reward/decision 5.010", "falls 0.12%")
    assert progress._extras({**rows, "eval/episode_reward": 88.1}) == ("return 88.1",)


class _Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def test_progress_stage_ticks_and_eta_from_the_post_compile_rate(monkeypatch):
    clock = _Clock()
    monkeypatch.setattr(progress.time, "perf_counter", clock)
    stream = io.StringIO()
    p = progress.Progress(1000, "sac", stream=stream)
    p.stage("compiling ...")
    clock.t += 90.0  # the compile: must not count in the rate
    assert "compiling ... 90 s" in p.line(100)
    p.tick(100)  # first step after the compile: the rate's origin
    clock.t += 10.0
    p.tick(200)
    assert p.stage_text is None and p.rate() == pytest.approx(10.0)
    assert "10 steps/s" in p.line(100) and "ETA 1m20s" in p.line(100)
    clock.t += progress.PLAIN_EVERY
    p.tick(300)  # plain output: at most every PLAIN_EVERY s between reports
    p.update(400, {"eval/episode_reward": 12.5})
    p.close()
    lines = stream.getvalue().splitlines()
    assert "compiling" in lines[0] and "100/1,000" in lines[1]  # the first step after it
    assert "300/1,000" in lines[2] and "return 12.5" in lines[3] and len(lines) == 4


def test_rollout_of_a_policy_uses_the_runs_env_config(tmp_path):
    """eval.rollout --policy used to build the env from the eval defaults (a run trained
    with the gait prior walked 0.107 m/s there and 0.321 m/s in eval.track)."""
    from eval import rollout as rollout_cli
    from vkhex.learn import export
    from vkhex.sim import env as vkenv

    cfg = vkenv.default_config()
    cfg.gait.step_residual = 0.05
    cfg.gait.offset_prior = "tripod"
    cfg.gait.offset_basis = "legs"
    run = export.write_random_run(tmp_path / "run", "sac", env_config=cfg)
    got = rollout_cli.env_config(rollout_cli.parse_args(["--policy", str(run)]))
    assert got.gait.step_residual == 0.05 and got.gait.offset_prior == "tripod"
    assert not got.noise.enabled and not got.push.enabled
    plain = rollout_cli.env_config(rollout_cli.parse_args(["--gait", "wave"]))
    assert plain.gait.step_residual == vkenv.default_config().gait.step_residual


def test_eval_help_texts_name_no_internal_documents():
    for path in sorted((ROOT / "eval").glob("*.py")):
        doc = ast.get_docstring(ast.parse(path.read_text())) or ""
        for word in ("SPEC", "issue ", "issue's", "the notes"):
            assert word not in doc, (path.name, word)


def test_tensorboard_reads_a_runs_scalars(tmp_path):
    """The README's `tensorboard --logdir runs` needs the tensorboard package (a dependency
    now), not only tensorboardX."""
    from vkhex.learn import experiment

    run = tmp_path / "runs" / "sac-x"
    run.mkdir(parents=True)
    logger = experiment.Logger(run)
    logger.log(10, {"eval/episode_reward": 1.0})
    logger.close()
    exe = pathlib.Path(sys.executable).with_name("tensorboard")
    out = subprocess.run(
        [str(exe), "--inspect", "--logdir", str(tmp_path / "runs")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert "eval/episode_reward" in out.stdout
