"""Everything a training entry point does besides the algorithm itself.

Command line (one parser for all four trainers), env-config overrides, the run
directory (``config.json``, TensorBoard events, checkpoints), the live progress
line, evaluation cadence, resume and Ctrl-C. ``train/*.py`` only call
``run(algorithm, argv)``.

Run directory::

    RUN_DIR/config.json     everything that defined the run (algorithm, agent, env, versions)
    RUN_DIR/tb/             TensorBoard scalars: eval/..., reward/<term>, losses/..., charts/sps
    RUN_DIR/checkpoints/    orbax: <env_step>/{state, policy} (see vkhex.checkpoint)
    RUN_DIR/metrics.jsonl   the same scalars as JSON lines (one per report)
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import datetime
import json
import math
import pathlib
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any

import jax
import ml_collections

import vkhex
from vkhex.learn import checkpoint as ckpt
from vkhex.sim import env as vkenv

ALGORITHMS = ("sac", "td3", "ddpg", "ppo")


# --------------------------------------------------------------------- command line
@dataclasses.dataclass(frozen=True)
class RunArgs:
    """The flags every trainer takes (``python -m train.<algo> --help``)."""

    algorithm: str
    preset: str = "auto"
    num_envs: int | None = None
    num_timesteps: int | None = None
    seed: int = 0
    out: str | None = None
    resume: str | None = None
    eval_every: int | None = None
    checkpoint_buffer: bool = True
    keep_checkpoints: int = 3
    distributed: bool = False
    env_overrides: tuple[tuple[str, Any], ...] = ()
    agent_overrides: tuple[tuple[str, Any], ...] = ()


def _literal(text: str) -> Any:
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError):
        return text


def parse_args(algorithm: str, argv: Sequence[str] | None, presets: Sequence[str]) -> RunArgs:
    p = argparse.ArgumentParser(
        prog=f"python -m train.{algorithm}",
        description=f"Train the VkHex gait policy with {algorithm.upper()}.",
        epilog=(
            "Overrides: --env.KEY=VALUE sets a key of vkhex.env.default_config() "
            "(e.g. --env.reward.vel_k=4 --env.randomization.enabled=False); "
            "--agent.KEY=VALUE sets a field of the algorithm's config "
            "(e.g. --agent.batch_size=512). VALUE is a Python literal."
        ),
    )
    p.add_argument(
        "--preset",
        default="auto",
        choices=("auto", *presets),
        help="named hyperparameters; auto = 'cpu' without a GPU, else 'fast'",
    )
    p.add_argument("--num_envs", "--num-envs", type=int, help="parallel environments")
    p.add_argument("--num_timesteps", "--num-timesteps", type=int, help="env transitions")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", help="run directory (default runs/<algo>-<time>)")
    p.add_argument("--resume", metavar="RUN_DIR", help="continue a run from its checkpoint")
    p.add_argument("--eval_every", "--eval-every", type=int, help="env transitions")
    p.add_argument(
        "--no-checkpoint-buffer",
        dest="checkpoint_buffer",
        action="store_false",
        help="leave the replay buffer out of checkpoints (resume refills it)",
    )
    p.add_argument(
        "--keep_checkpoints",
        "--keep-checkpoints",
        type=int,
        default=3,
        help="newest checkpoints kept (default 3); more keeps the policy of every evaluation, "
        "for time-to-gait studies",
    )
    p.add_argument(
        "--distributed",
        action="store_true",
        help="multi-host: jax.distributed.initialize() from VKHEX_*/JAX_* env vars or the "
        "cluster (docs/multi_gpu.md)",
    )
    args, rest = p.parse_known_args(argv)
    env_ov, agent_ov = [], []
    i = 0
    while i < len(rest):
        flag = rest[i]
        if not flag.startswith(("--env.", "--agent.")):
            p.error(f"unrecognized argument {flag!r}")
        if "=" in flag:
            key, value = flag[2:].split("=", 1)
        elif i + 1 < len(rest):
            key, value = flag[2:], rest[i + 1]
            i += 1
        else:
            p.error(f"{flag} needs a value")
        group, _, path = key.partition(".")
        (env_ov if group == "env" else agent_ov).append((path, _literal(value)))
        i += 1
    return RunArgs(
        algorithm=algorithm,
        preset=args.preset,
        num_envs=args.num_envs,
        num_timesteps=args.num_timesteps,
        seed=args.seed,
        out=args.out,
        resume=args.resume,
        eval_every=args.eval_every,
        checkpoint_buffer=args.checkpoint_buffer,
        keep_checkpoints=args.keep_checkpoints,
        distributed=args.distributed,
        env_overrides=tuple(env_ov),
        agent_overrides=tuple(agent_ov),
    )


def resolve_preset(preset: str) -> str:
    if preset != "auto":
        return preset
    return "cpu" if jax.default_backend() == "cpu" else "fast"


def apply_overrides(
    cfg: ml_collections.ConfigDict, overrides: Sequence[tuple[str, Any]]
) -> ml_collections.ConfigDict:
    """Sets dotted keys; unknown keys are an error (a typo must not pass silently)."""
    cfg = ml_collections.ConfigDict(cfg.to_dict())
    for path, value in overrides:
        node = cfg
        *parents, leaf = path.split(".")
        for name in parents:
            node = node[name]
        if leaf not in node:
            raise KeyError(f"--env.{path}: no such config key")
        old = node[leaf]
        if isinstance(old, tuple) and isinstance(value, list):
            value = tuple(value)
        if isinstance(old, float) and isinstance(value, int):
            value = float(value)
        node[leaf] = value
    return cfg


# --------------------------------------------------------------------- run directory
def _git_commit() -> str | None:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            cwd=pathlib.Path(__file__).parent,
            timeout=5,
        )
        return out.stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None


def _versions() -> dict[str, str]:
    import brax
    import flax
    import mujoco
    import optax

    return {
        "jax": jax.__version__,
        "mujoco": mujoco.__version__,
        "brax": brax.__version__,
        "flax": flax.__version__,
        "optax": optax.__version__,
        "python": sys.version.split()[0],
        "device": jax.devices()[0].device_kind,
    }


def default_run_dir(algorithm: str) -> pathlib.Path:
    stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
    return pathlib.Path("runs") / f"{algorithm}-{stamp}"


def write_config(run_dir: pathlib.Path, record: dict[str, Any]) -> None:
    run_dir.mkdir(parents=True, exist_ok=True)
    record = {**record, "versions": _versions(), "git_commit": _git_commit()}
    (run_dir / "config.json").write_text(json.dumps(record, indent=2, default=str))


def read_config(run_dir: str | pathlib.Path) -> dict[str, Any]:
    path = pathlib.Path(run_dir) / "config.json"
    if not path.exists():
        raise FileNotFoundError(f"{path} not found: is {run_dir} a vkhex run directory?")
    return json.loads(path.read_text())


def read_metrics(run_dir: str | pathlib.Path) -> list[dict[str, Any]]:
    """The JSON lines of RUN_DIR/metrics.jsonl (a torn last line is skipped)."""
    path = pathlib.Path(run_dir) / "metrics.jsonl"
    if not path.exists():
        raise FileNotFoundError(f"{path} not found: has {run_dir} logged anything yet?")
    rows = []
    for line in path.read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return rows


class Logger:
    """TensorBoard + metrics.jsonl; scalars only."""

    def __init__(self, run_dir: pathlib.Path):
        from tensorboardX import SummaryWriter

        self._tb = SummaryWriter(str(run_dir / "tb"))
        self._jsonl = open(run_dir / "metrics.jsonl", "a")  # noqa: SIM115

    def log(self, step: int, metrics: dict[str, float]) -> None:
        # Seconds since the trainer process imported vkhex: compile, evaluation
        # and checkpointing included, so "time to a walking policy" reads off it.
        metrics = {**metrics, "wall/seconds": time.time() - vkhex.IMPORTED_AT}
        for k, v in metrics.items():
            if isinstance(v, int | float) and math.isfinite(v):
                self._tb.add_scalar(k, v, step)
        self._tb.flush()
        self._jsonl.write(json.dumps({"step": step, **metrics}) + "\n")
        self._jsonl.flush()

    def close(self) -> None:
        self._tb.close()
        self._jsonl.close()


class Progress:
    """One live line: steps, %, steps/s, ETA, recent return. Plain lines when not a TTY."""

    def __init__(self, total: int, label: str, start: int = 0, stream=sys.stdout):
        self.total, self.label, self.start = total, label, start
        self.t0 = time.perf_counter()
        self.stream = stream
        self.tty = stream.isatty()

    def update(self, step: int, metrics: dict[str, float]) -> None:
        elapsed = time.perf_counter() - self.t0
        done = max(step - self.start, 0)
        sps = done / elapsed if elapsed > 0 else 0.0
        eta = max(self.total - step, 0) / sps if sps > 0 else float("inf")
        ret = metrics.get("eval/episode_reward", metrics.get("charts/episode_reward"))
        ep_len = metrics.get("eval/episode_length", metrics.get("charts/episode_length"))
        frac = min(step / max(self.total, 1), 1.0)
        bar = "#" * int(20 * frac) + "-" * (20 - int(20 * frac))
        parts = [
            f"[{self.label}] [{bar}] {step:,}/{self.total:,} ({100 * frac:.0f}%)",
            f"{sps:,.0f} steps/s",
            f"ETA {_fmt_seconds(eta)}",
        ]
        if ret is not None:
            parts.append(f"return {ret:.1f}")
        if ep_len is not None:
            parts.append(f"ep_len {ep_len:.0f}")
        line = "  ".join(parts)
        if self.tty:
            self.stream.write("\r" + line.ljust(120))
        else:
            self.stream.write(line + "\n")
        self.stream.flush()

    def close(self) -> None:
        if self.tty:
            self.stream.write("\n")
        self.stream.flush()


def _fmt_seconds(s: float) -> str:
    if not math.isfinite(s):
        return "?"
    s = int(s)
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"


# --------------------------------------------------------------------- running
@dataclasses.dataclass
class RunContext:
    """What a trainer backend gets from ``run``."""

    args: RunArgs
    preset: str
    run_dir: pathlib.Path
    env_config: ml_collections.ConfigDict
    logger: Logger
    progress_factory: Callable[[int, int], Progress]
    checkpointer: ckpt.Checkpointer
    resume_dir: pathlib.Path | None


# Env-config changes that a training preset makes on top of vkhex.env.default_config()
# (the paper's task). With the paper's eq. 11 (k = 1, w1 = -0.1) velocity tracking is
# worth at most ~0.03 per step, while the CoT term (eq. 12, divided by the ACTUAL
# speed) rewards walking faster: measured on the rhythmic tripod, -0.3 CoT goes
# from -1.44 at 0.1 m/s to -0.39 at 0.5 m/s. The paper's optimum is therefore "walk
# fast whatever the command". The time-to-gait presets sharpen and weight the
# tracking term so that the optimum sits at the command: with k = 25 (sigma 0.2 m/s)
# and w1 = -2 its slope near the command exceeds the CoT term's slope at every speed
# from 0.1 m/s up. They also give the action a gait prior (PMTG-style, Iscen et al.
# 2018): the step length is a residual on the step that walks at the command
# (gait.step_residual, +-5 cm) and the offsets are centred on the tripod's
# (gait.offset_prior), so a zero action is a tripod walking at the command and the
# policy learns departures from it (other gaits stay reachable: a in [-1, 1] covers
# every offset). Why: under the paper's mapping no algorithm learned to walk in the
# budgets of issue 4 (SAC/TD3/DDPG/PPO, 260k CPU steps each, 4-22M H100 steps); with
# the step residual alone SAC still had not found a coordinated gait after 260k CPU
# steps (0.05-0.13 m/s at commands 0.1-0.4). "paper" keeps the paper's mapping.
_TIME_TO_GAIT = (
    ("reward.vel_k", 25.0),
    ("reward.scales.vel", -2.0),
    ("gait.step_residual", 0.05),
    ("gait.offset_prior", "tripod"),
)
PRESET_ENV_OVERRIDES: dict[str, tuple[tuple[str, Any], ...]] = {
    "paper": (),
    "cpu": _TIME_TO_GAIT,
    "fast": _TIME_TO_GAIT,
}


def env_config_for(
    args: RunArgs, resume_cfg: dict[str, Any] | None, preset: str
) -> ml_collections.ConfigDict:
    if resume_cfg is not None:
        return apply_overrides(ml_collections.ConfigDict(resume_cfg["env"]), args.env_overrides)
    base = apply_overrides(vkenv.default_config(), PRESET_ENV_OVERRIDES.get(preset, ()))
    return apply_overrides(base, args.env_overrides)


def run(algorithm: str, argv: Sequence[str] | None, backend: Any) -> pathlib.Path:
    """Parse, set up the run directory, train, save. Returns the run directory.

    backend: the algorithm's trainer module (``preset_names()``, ``train(ctx)``), chosen by
    ``vkhex.learn.cli`` so that this module imports no backend (they import it)."""
    args = parse_args(algorithm, argv, backend.preset_names())
    if args.distributed:  # before anything asks JAX for its backend
        from vkhex.learn.agents import parallel

        parallel.initialize_distributed()
    resume_cfg = read_config(args.resume) if args.resume else None
    preset = resume_cfg["preset"] if resume_cfg else resolve_preset(args.preset)
    run_dir = pathlib.Path(args.resume or args.out or default_run_dir(algorithm))
    env_cfg = env_config_for(args, resume_cfg, preset)
    run_dir.mkdir(parents=True, exist_ok=True)
    logger = Logger(run_dir)
    ctx = RunContext(
        args=args,
        preset=preset,
        run_dir=run_dir,
        env_config=env_cfg,
        logger=logger,
        progress_factory=lambda total, start: Progress(total, algorithm, start),
        checkpointer=ckpt.Checkpointer(run_dir, max_to_keep=args.keep_checkpoints),
        resume_dir=pathlib.Path(args.resume) if args.resume else None,
    )
    print(
        f"vkhex {algorithm}: preset {preset!r} on {jax.devices()[0].device_kind}, "
        f"run dir {run_dir}",
        flush=True,
    )
    try:
        backend.train(ctx)
    finally:
        logger.close()
        ctx.checkpointer.close()
    print(f"done: {run_dir}", flush=True)
    return run_dir
