"""Everything a training entry point does besides the algorithm itself.

Command line (one parser for all four trainers), env-config overrides, the run
directory (``config.json``, TensorBoard events, checkpoints), the live progress
line, evaluation cadence, resume and Ctrl-C. ``train/*.py`` only call
``run(algorithm, argv)``.

Run directory::

    RUN_DIR/config.json     everything that defined the run (algorithm, agent, env, versions)
    RUN_DIR/tb/             TensorBoard scalars: eval/..., reward/<term>, losses/..., charts/sps
    RUN_DIR/checkpoints/    orbax: <env_step>/{state, policy} (see vkhex.learn.checkpoint)
    RUN_DIR/metrics.jsonl   the same scalars as JSON lines (one per report)
    RUN_DIR/.lock           held by the one trainer that owns the run (vkhex.learn.rundir)

Order of ``run`` (what fails where): parse and check every flag and config key
(``vkhex.learn.validate``; a bad one exits 2 with one line, before JAX is imported where it
can be, and always before any compile or write); check the run directory (fresh,
``--resume`` or ``--overwrite``; resume differences, ``vkhex.learn.rundir``); lock it; write
config.json; build, restore, train. Ctrl-C: ``vkhex.learn.interrupt`` (exit 130). JAX, Brax
and MJX are imported only after the flags parse, so ``--help`` needs none of them.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import datetime
import json
import math
import os
import pathlib
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from types import ModuleType
from typing import TYPE_CHECKING, Any

import vkhex
from vkhex import compile_cache
from vkhex.learn import compiles, interrupt, rundir, validate
from vkhex.learn.progress import Progress
from vkhex.learn.validate import UsageError

if TYPE_CHECKING:
    import ml_collections

    from vkhex.learn import checkpoint as ckpt

ALGORITHMS = ("sac", "td3", "ddpg", "ppo")
# The trainers' preset names (vkhex.learn.agents.PRESETS and vkhex.learn.ppo.PRESETS, tested equal),
# here so that --help needs no JAX import.
PRESET_NAMES = ("paper", "fast", "cpu")


# --------------------------------------------------------------------- command line
@dataclasses.dataclass(frozen=True)
class RunArgs:
    """The flags every trainer takes (``python -m train.<algo> --help``)."""

    algorithm: str
    preset: str = "auto"
    num_envs: int | None = None
    num_timesteps: int | None = None
    seed: int | None = None  # None: 0 for a new run, the run's own on resume
    out: str | None = None
    resume: str | None = None
    overwrite: bool = False
    print_config: bool = False
    eval_every: int | None = None
    checkpoint_buffer: bool = True
    keep_checkpoints: int = 3
    distributed: bool = False
    compile_cache: bool = True
    env_overrides: tuple[tuple[str, Any], ...] = ()
    agent_overrides: tuple[tuple[str, Any], ...] = ()


def _literal(text: str) -> Any:
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError):
        return text


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (no usage block), exit status 2."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def _int_at_least(low: int):
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"must be >= {low} (got {value})")
        return value

    parse.__name__ = f"integer >= {low}"
    return parse


def parse_args(
    algorithm: str, argv: Sequence[str] | None, presets: Sequence[str] = PRESET_NAMES
) -> RunArgs:
    """The flags; a bad one exits 2 with one line on stderr (argparse's ``error``)."""
    p = _Parser(
        prog=f"python -m train.{algorithm}",
        description=f"Train the VkHex gait policy with {algorithm.upper()}.",
        epilog=(
            "Overrides: --env.KEY=VALUE sets a key of vkhex.sim.env.default_config() "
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
    positive, non_negative = _int_at_least(1), _int_at_least(0)
    p.add_argument("--num_envs", "--num-envs", type=positive, help="parallel environments")
    p.add_argument("--num_timesteps", "--num-timesteps", type=positive, help="env transitions")
    p.add_argument("--seed", type=non_negative, help="default 0 (on resume: the run's)")
    p.add_argument(
        "--out",
        help="run directory (default runs/<algo>-<time>); refused if it holds anything, "
        "unless --overwrite",
    )
    p.add_argument(
        "--resume",
        metavar="RUN_DIR",
        help="continue a run from its newest good checkpoint (afresh if it has none)",
    )
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="with --out: delete the run already there (config, metrics, checkpoints) first",
    )
    p.add_argument(
        "--print-config",
        "--print_config",
        dest="print_config",
        action="store_true",
        help="print the resolved config (every key: algorithm, agent, env) as JSON and exit",
    )
    p.add_argument("--eval_every", "--eval-every", type=positive, help="env transitions")
    p.add_argument(
        "--no-checkpoint-buffer",
        dest="checkpoint_buffer",
        action="store_false",
        help="leave the replay buffer out of checkpoints (resume refills it)",
    )
    p.add_argument(
        "--keep_checkpoints",
        "--keep-checkpoints",
        type=positive,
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
    p.add_argument(
        "--no_compile_cache",
        "--no-compile-cache",
        dest="compile_cache",
        action="store_false",
        help="compile everything afresh: no persistent JAX compilation cache for this run "
        "(default: on, in $VKHEX_COMPILE_CACHE or ~/.cache/vkhex/jax; see vkhex.compile_cache)",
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
        if not path:
            p.error(f"{flag}: a key is missing (e.g. --{group}.KEY=VALUE)")
        (env_ov if group == "env" else agent_ov).append((path, _literal(value)))
        i += 1
    if args.resume and args.out and pathlib.Path(args.out) != pathlib.Path(args.resume):
        p.error("--out and --resume name different directories (a resume writes to its run)")
    if args.resume and args.overwrite:
        p.error("--overwrite and --resume contradict each other")
    return RunArgs(
        algorithm=algorithm,
        preset=args.preset,
        num_envs=args.num_envs,
        num_timesteps=args.num_timesteps,
        seed=args.seed,
        out=args.out,
        resume=args.resume,
        overwrite=args.overwrite,
        print_config=args.print_config,
        eval_every=args.eval_every,
        checkpoint_buffer=args.checkpoint_buffer,
        keep_checkpoints=args.keep_checkpoints,
        distributed=args.distributed,
        compile_cache=args.compile_cache,
        env_overrides=tuple(env_ov),
        agent_overrides=tuple(agent_ov),
    )


def resolve_preset(preset: str) -> str:
    if preset != "auto":
        return preset
    import jax

    return "cpu" if jax.default_backend() == "cpu" else "fast"


# Env keys whose None is a setting, not a missing value (their defaults are numbers):
# decision.cycles None = a decision every tick (the paper's MDP), command.resample_seconds
# None = one command per episode.
NULLABLE_ENV_KEYS = ("decision.cycles", "command.resample_seconds")


def apply_overrides(
    cfg: ml_collections.ConfigDict, overrides: Sequence[tuple[str, Any]]
) -> ml_collections.ConfigDict:
    """Sets dotted keys. An unknown key (with a did-you-mean), a section set as a value or
    a value of the wrong type raises UsageError: a typo must not pass silently."""
    import ml_collections

    cfg = ml_collections.ConfigDict(cfg.to_dict())
    for path, value in overrides:
        flag = f"--env.{path}"
        node = cfg
        *parents, leaf = path.split(".")
        for depth, name in enumerate([*parents, leaf]):
            if not isinstance(node, ml_collections.ConfigDict):
                section = ".".join(parents[:depth])
                raise UsageError(f"{flag}: {section} is a value, not a section")
            if name not in node:
                where = ".".join(parents[:depth]) or "the env config"
                hint = validate.did_you_mean(name, node.keys())
                raise UsageError(f"{flag}: no key {name!r} in {where}{hint}")
            if depth < len(parents):
                node = node[name]
        old = node[leaf]
        if isinstance(old, ml_collections.ConfigDict):
            raise UsageError(f"{flag}: is a section, not a value (set one of its keys)")
        value = validate.coerce_like(value, old, flag, nullable=path in NULLABLE_ENV_KEYS)
        try:
            node[leaf] = value
        except (TypeError, ValueError) as e:
            raise UsageError(f"{flag}: {e}") from None
    return cfg


# --------------------------------------------------------------------- run directory
def git_commit() -> str | None:
    """HEAD of the source tree's git checkout (None outside one)."""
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


def versions() -> dict[str, str]:
    """Library versions, Python and the first JAX device's kind."""
    import brax
    import flax
    import jax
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
    """RUN_DIR/config.json (written atomically) with the library versions and git commit."""
    run_dir.mkdir(parents=True, exist_ok=True)
    record = {**record, "versions": versions(), "git_commit": git_commit()}
    rundir.write_json_atomic(run_dir / "config.json", record)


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
    """TensorBoard + metrics.jsonl; scalars only.

    wall_offset: the run's wall seconds before this process (0 for a new run; on resume,
    those at the restored checkpoint). purge_step: TensorBoard drops the earlier events
    from this step on (a resume's rows replace those past its checkpoint).
    """

    def __init__(
        self, run_dir: pathlib.Path, wall_offset: float = 0.0, purge_step: int | None = None
    ):
        from tensorboardX import SummaryWriter

        self.wall_offset = wall_offset
        self._tb = SummaryWriter(str(run_dir / "tb"), purge_step=purge_step)
        self._jsonl = open(run_dir / "metrics.jsonl", "a")  # noqa: SIM115

    def wall_seconds(self) -> float:
        """The run's wall seconds: those of earlier processes plus this one's since it
        imported vkhex (compile, evaluation and checkpointing included, so "time to a
        walking policy" reads off it)."""
        return self.wall_offset + time.time() - vkhex.IMPORTED_AT

    def log(self, step: int, metrics: dict[str, float]) -> None:
        metrics = {**metrics, "wall/seconds": self.wall_seconds()}
        for k, v in metrics.items():
            if isinstance(v, int | float) and math.isfinite(v):
                self._tb.add_scalar(k, v, step)
        self._tb.flush()
        self._jsonl.write(json.dumps({"step": step, **metrics}) + "\n")
        self._jsonl.flush()

    def close(self) -> None:
        self._tb.close()
        self._jsonl.close()


# --------------------------------------------------------------------- running
@dataclasses.dataclass
class RunContext:
    """What a trainer backend gets from ``run``: the checked config (``record`` is what
    config.json holds, ``agent_config`` the backend's dataclass) and the run's services.
    The backend restores, then calls ``begin`` before its first report."""

    args: RunArgs
    preset: str
    run_dir: pathlib.Path
    env_config: ml_collections.ConfigDict
    checkpointer: ckpt.Checkpointer
    resume_dir: pathlib.Path | None
    record: dict[str, Any]
    agent_config: Any
    interrupt: interrupt.Interrupt
    lock: rundir.RunLock | None = None
    logger: Logger | None = None
    progress: Progress | None = None
    compiles: compiles.CompileWatch | None = None

    def begin(self, total: int, start: int | None) -> None:
        """Opens the logs at the restored env step ``start`` (None: a fresh start): drops
        metrics rows past it, continues ``wall/seconds`` from the run's time at it, and
        starts the live progress display (stage "compiling ...")."""
        wall = 0.0
        if start is not None:
            wall = self.checkpointer.wall_seconds(start)
            if wall is None:
                wall = rundir.logged_wall_seconds(self.run_dir, start) or 0.0
        dropped = rundir.truncate_metrics(self.run_dir, start)
        if dropped:
            print(f"metrics.jsonl: dropped {dropped} rows past env step {start or 0:,}")
        purge = (start or 0) + 1 if (self.run_dir / "tb").exists() else None
        self.logger = Logger(self.run_dir, wall_offset=wall, purge_step=purge)
        self.progress = Progress(total, self.args.algorithm, start or 0)
        self.progress.stage("compiling ...")
        if self.compiles is not None:
            self.compiles.on_change = self.progress.detail
            self.compiles.on_done = self._compiled

    def _compiled(self, c: compiles.Compile) -> None:
        """A line for each function whose compile took a second or more."""
        if self.progress is not None and c.seconds >= 1.0:
            self.progress.note(f"compiled {compiles.describe(c)}")

    def tick(self, step: Any) -> None:
        """In-chunk progress (between the parts of an off-policy chunk): training has moved on."""
        self.interrupt.lossless = False
        if self.progress is not None:
            self.progress.tick(step)

    def report(self, step: int, metrics: dict[str, float]) -> None:
        self.logger.log(step, metrics)
        self.progress.update(step, metrics)

    def save(self, step: int, state: Any, policy: Any, must_be_finite: Any = None) -> None:
        """A checkpoint (refused if non-finite, see vkhex.learn.checkpoint) with the run's wall
        time; then stops the run if Ctrl-C asked for it (``interrupt.Stopped``)."""
        self.checkpointer.save(
            step, state, policy, self.logger.wall_seconds(), must_be_finite=must_be_finite
        )
        self.interrupt.lossless = False


# Env-config changes that a training preset makes on top of vkhex.sim.env.default_config().
# The default env is vkhex's task (issue 12): decisions every half gait cycle, reward and
# measured observation on the decision window's means, the planner's state in the
# observation, a random initial gait, the reward deviations of vkhex.sim.rewards; the
# cpu/fast presets train on it from scratch (no gait prior: the action maps onto the
# paper's ranges, offsets centred on the seam, no step residual). "paper" restores the
# printed MDP: one decision per 100 Hz tick, the last reading, the 17-D observation,
# eq. 15's reward (rewards.PAPER_OVERRIDES), one command per episode, a tripod start, and
# the planner's first latching (each leg takes the command of its lift-off tick) and the
# paper's five free offsets (gait.offset_basis "legs").
# The gait prior of earlier versions stays available as an option, off by default:
# --env.gait.offset_basis=legs --env.gait.step_residual=0.05 --env.gait.offset_prior=tripod
# (README, "gait prior").
def preset_env_overrides(preset: str) -> tuple[tuple[str, Any], ...]:
    """The env-config overrides of a preset (see above); imports the reward module (JAX),
    so it is called only after the flags parse."""
    if preset != "paper":
        return ()
    from vkhex.sim import rewards

    return (
        ("decision.cycles", None),
        ("obs.window_mean", False),
        ("obs.planner_state", False),
        ("initial_gait", "tripod"),
        ("command.resample_seconds", None),
        ("gait.latch", "instant"),
        ("gait.offset_basis", "legs"),
        *((f"reward.{key}", value) for key, value in rewards.PAPER_OVERRIDES),
    )


def env_config_for(
    args: RunArgs, resume_cfg: dict[str, Any] | None, preset: str
) -> ml_collections.ConfigDict:
    import ml_collections

    from vkhex.sim import env as vkenv

    if resume_cfg is not None:
        return apply_overrides(ml_collections.ConfigDict(resume_cfg["env"]), args.env_overrides)
    base = apply_overrides(vkenv.default_config(), preset_env_overrides(preset))
    return apply_overrides(base, args.env_overrides)


def checkpoint_steps(run_dir: pathlib.Path) -> list[int]:
    """Step directories under RUN_DIR/checkpoints (a plain listing: safe in a signal
    handler, unlike orbax's manager)."""
    d = run_dir / "checkpoints"
    return sorted(int(p.name) for p in d.iterdir() if p.name.isdigit()) if d.is_dir() else []


@dataclasses.dataclass
class _Status:
    """What the run directory holds so far (for the Ctrl-C and error messages)."""

    algorithm: str
    run_dir: pathlib.Path | None = None
    written: bool = False

    def kept(self) -> str:
        if self.run_dir is None or not self.written:
            return "nothing was written"
        steps = checkpoint_steps(self.run_dir)
        again = f"python -m train.{self.algorithm} --resume {self.run_dir}"
        if not steps:
            return f"{self.run_dir}: config.json, no checkpoint yet ({again} starts it afresh)"
        return f"{self.run_dir}: checkpoints up to env step {steps[-1]:,} ({again} continues)"


def _check_resume_target(algorithm: str, resume: str) -> dict[str, Any]:
    path = pathlib.Path(resume)
    if not path.is_dir():
        raise UsageError(f"--resume {resume}: no such directory")
    if not (path / "config.json").exists():
        raise UsageError(f"--resume {resume}: no config.json, not a vkhex run directory")
    try:
        saved = read_config(path)
    except ValueError as e:
        raise UsageError(f"--resume {resume}: config.json is unreadable ({e})") from None
    if saved.get("algorithm") != algorithm:
        raise UsageError(
            f"--resume {resume}: the run was trained with {saved.get('algorithm')}, not "
            f"{algorithm} (python -m train.{saved.get('algorithm')} --resume {resume})"
        )
    return saved


def _prepare(
    algorithm: str,
    argv: Sequence[str] | None,
    status: _Status,
    guard: interrupt.Interrupt,
    backend_for: Callable[[str], ModuleType],
) -> RunContext | None:
    """Everything up to the first write: returns the context, or None for --print-config."""
    args = parse_args(algorithm, argv)
    saved = _check_resume_target(algorithm, args.resume) if args.resume else None
    run_dir = pathlib.Path(args.resume or args.out or default_run_dir(algorithm))
    if saved is None and not args.print_config:
        rundir.check_fresh(run_dir, args.overwrite)
    if saved is not None and args.preset not in ("auto", saved["preset"]):
        raise UsageError(f"--preset {args.preset}: the run was trained with {saved['preset']!r}")

    # After the checks that need no JAX, before anything compiles.
    compile_cache.configure(compile_cache.resolve() if args.compile_cache else None)
    backend = backend_for(algorithm)
    if args.distributed:  # before anything asks JAX for its backend
        from vkhex.learn.agents import parallel

        parallel.initialize_distributed()
    preset = saved["preset"] if saved else resolve_preset(args.preset)
    env_cfg = env_config_for(args, saved, preset)
    record, agent_cfg = backend.make_record(args, preset, env_cfg, saved)
    if args.print_config:
        print(json.dumps(record, indent=2, default=str))
        return None
    if saved is not None:
        changes = rundir.resume_changes(saved, record, backend.FIXED_ON_RESUME)
        for key, old, new in changes:
            print(f"resume changes {key}: {old!r} -> {new!r}")

    # The run directory: from here on this process owns it.
    lock = rundir.RunLock(run_dir)
    status.run_dir = run_dir
    if saved is None:
        rundir.check_fresh(run_dir, args.overwrite)  # again, now that it is ours
        rundir.clear_run(run_dir)
    write_config(run_dir, record)
    status.written = True
    from vkhex.learn import checkpoint as ckpt

    ctx = RunContext(
        args=args,
        preset=preset,
        run_dir=run_dir,
        env_config=env_cfg,
        checkpointer=ckpt.Checkpointer(run_dir, max_to_keep=args.keep_checkpoints),
        resume_dir=run_dir if saved is not None else None,
        record=record,
        agent_config=agent_cfg,
        interrupt=guard,
        lock=lock,
    )
    return ctx


def _fail(algorithm: str, message: str, code: int) -> None:
    sys.stdout.flush()
    print(f"python -m train.{algorithm}: error: {message}", file=sys.stderr, flush=True)
    raise SystemExit(code)


def run(
    algorithm: str, argv: Sequence[str] | None, backend_for: Callable[[str], ModuleType]
) -> pathlib.Path | None:
    """The trainer CLI: check, set up the run directory, train, save. Returns the run
    directory (None after --print-config). Exits 2 on a bad flag, config key or run
    directory (one line on stderr, nothing written), 1 when training diverged or no
    checkpoint restores, 130 after Ctrl-C (saying what the run directory kept).

    backend_for(algorithm): the algorithm's trainer module (``make_record``, ``train``),
    supplied by ``vkhex.learn.cli`` so that this module imports no backend (they import
    it); it is called only after the flags parse, so ``--help`` imports no JAX."""
    status = _Status(algorithm)
    guard = interrupt.Interrupt(status.kept).install()
    ctx = None
    try:
        try:
            ctx = _prepare(algorithm, argv, status, guard, backend_for)
        except UsageError as e:
            _fail(algorithm, str(e), 2)
        if ctx is None:
            return None
        import jax

        from vkhex.learn import checkpoint as ckpt

        cache = compile_cache.current()
        print(
            f"vkhex {algorithm}: preset {ctx.preset!r} on {jax.devices()[0].device_kind}, "
            f"run dir {ctx.run_dir}, compile cache {cache or 'off'}",
            flush=True,
        )
        ctx.compiles = compiles.CompileWatch(
            log_path=os.environ.get(compiles.LOG_ENV) or None
        ).start()
        backend = backend_for(algorithm)
        try:
            backend.train(ctx)
        except interrupt.Stopped:
            _close(ctx)
            print(f"interrupted: {status.kept()}", file=sys.stderr, flush=True)
            raise SystemExit(interrupt.EXIT_CODE) from None
        except ckpt.NonFiniteError as e:
            _close(ctx)
            _fail(algorithm, f"training diverged: {e}; kept {status.kept()}", 1)
        except ckpt.CheckpointError as e:
            _close(ctx)
            _fail(algorithm, str(e), 1)
        _close(ctx)
        print(f"done: {ctx.run_dir}", flush=True)
        return ctx.run_dir
    finally:
        if ctx is not None:
            _close(ctx)
            ctx.lock.release()
        guard.uninstall()


def _close(ctx: RunContext) -> None:
    """Closes the compile watch, progress display, logs and checkpointer (idempotent)."""
    if ctx.compiles is not None:
        ctx.compiles.stop()
        ctx.compiles = None
    if ctx.progress is not None:
        ctx.progress.close()
        ctx.progress = None
    if ctx.logger is not None:
        ctx.logger.close()
        ctx.logger = None
    if ctx.checkpointer is not None:
        ctx.checkpointer.close()
        ctx.checkpointer = None
