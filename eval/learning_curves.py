"""Learning curves of training runs (paper Fig. 8): return and episode length vs env steps.

    python -m eval.learning_curves runs/sac-1 runs/ppo-1 --plot curves.png --json curves.json
    python -m eval.learning_curves --train sac,ppo,td3,ddpg --num_timesteps 2000000 \
        --out runs/fig8 --plot curves.png --json curves.json [--env.KEY=VALUE ...]

The first form reads each run directory's ``metrics.jsonl`` and ``config.json``;
the second first trains each algorithm (``python -m train.<algo>``, one after the
other, same env overrides, run directories ``OUT/<algo>``), recording each
trainer's wall time, then plots those runs and any RUN_DIRs given.

Env steps are policy decisions, whose length in robot time the run's env config sets
(``decision``: one 100 Hz tick in the paper's MDP, a gait cycle by default); episode
lengths are plotted in seconds where every run's config.json holds its env config, else
in decisions.

Summary per run (JSON): the final return (mean of the last ``--final-window``
evaluations), and the env steps and training wall time at which the evaluation
return first reaches ``--percent`` % of the way from the first evaluation to the
final return (returns can be negative, so "X % of the final return" is measured
on the improvement). Training wall time comes from the metrics: Brax PPO logs
``training/walltime``; the off-policy runner logs ``charts/sps`` per chunk, which
is integrated (steps between reports / sps). Both leave out evaluation but
include the compilation inside the first training chunk (minutes on CPU for a
tiny run); the whole trainer process time is under ``train.wall_seconds`` in the
``--train`` form.
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import subprocess
import sys
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from vkhex.learn import experiment
from vkhex.sim import env as env_lib
from vkhex.sim.rollout import json_safe

_PASSTHROUGH = ("--env.", "--agent.")

# Key fallbacks: the off-policy runner's names first, then Brax PPO's.
RETURN_KEYS = ("eval/episode_reward",)
RETURN_STD_KEYS = ("eval/episode_reward_std",)
LENGTH_KEYS = ("eval/episode_length", "eval/avg_episode_length")


read_metrics = experiment.read_metrics


def _first(row: dict[str, Any], keys: Sequence[str]) -> float | None:
    for k in keys:
        v = row.get(k)
        if isinstance(v, int | float) and math.isfinite(v):
            return float(v)
    return None


def training_seconds(rows: Sequence[dict[str, Any]]) -> list[float | None]:
    """Cumulative training wall time (s) at each row; None where it cannot be told.

    ``training/walltime`` where logged (Brax PPO), else the integral of
    ``charts/sps`` over the steps since the previous row (off-policy runner).
    """
    out: list[float | None] = []
    total, prev_step, known = 0.0, None, True
    for row in rows:
        if "training/walltime" in row:
            out.append(float(row["training/walltime"]))
            prev_step = row["step"]
            continue
        sps = row.get("charts/sps")
        step = row["step"]
        if prev_step is None:
            prev_step = 0
        if step > prev_step:
            if isinstance(sps, int | float) and sps > 0:
                total += (step - prev_step) / sps
            else:
                known = False
        prev_step = step
        out.append(total if known else None)
    return out


def curve(rows: Sequence[dict[str, Any]]) -> dict[str, list]:
    """Evaluation points of a run: steps, returns, return S.D., lengths, training wall time.

    Only rows that hold an evaluation return count; for each step the last such row
    wins (a resumed run logs its first step again).
    """
    wall = training_seconds(rows)
    by_step: dict[int, tuple[dict[str, Any], float | None]] = {}
    for row, w in zip(rows, wall, strict=True):
        if _first(row, RETURN_KEYS) is not None:
            by_step[int(row["step"])] = (row, w)
    out: dict[str, list] = {
        "steps": [],
        "episode_reward": [],
        "episode_reward_std": [],
        "episode_length": [],
        "wall_seconds": [],
        "env_steps": [],
        "speed_error": [],
    }
    for step in sorted(by_step):
        row, w = by_step[step]
        out["steps"].append(step)
        out["episode_reward"].append(_first(row, RETURN_KEYS))
        out["episode_reward_std"].append(_first(row, RETURN_STD_KEYS))
        out["episode_length"].append(_first(row, LENGTH_KEYS))
        out["wall_seconds"].append(w)
        out["env_steps"].append(_first(row, ("charts/env_steps",)))
        # Mean |v_cmd - v| per decision (the env's window means), m/s: the episode sum
        # over the episode length.
        err, length = _first(row, ("eval/episode_speed_error",)), out["episode_length"][-1]
        out["speed_error"].append(err / length if err is not None and length else None)
    return out


def summarize_curve(c: dict[str, list], percent: float = 90.0, final_window: int = 3) -> dict:
    """Final return and the first step / wall time reaching ``percent`` % of the improvement.

    final_return: mean of the last ``final_window`` returns; threshold: first +
    percent/100 (final - first). steps_to_percent and seconds_to_percent are None
    when the curve never improved (final <= first) or has fewer than 2 points.
    """
    r = np.asarray(c["episode_reward"], np.float64)
    out: dict[str, Any] = {
        "num_evals": int(r.size),
        "final_step": c["steps"][-1] if c["steps"] else None,
        "first_return": float(r[0]) if r.size else None,
        "final_return": float(np.mean(r[-final_window:])) if r.size else None,
        "best_return": float(np.max(r)) if r.size else None,
        "percent": percent,
        "threshold": None,
        "steps_to_percent": None,
        "seconds_to_percent": None,
        "final_wall_seconds": c["wall_seconds"][-1] if c["wall_seconds"] else None,
    }
    if r.size < 2 or out["final_return"] <= out["first_return"]:
        return out
    threshold = out["first_return"] + percent / 100.0 * (out["final_return"] - out["first_return"])
    i = int(np.argmax(r >= threshold))
    out["threshold"] = threshold
    out["steps_to_percent"] = c["steps"][i]
    out["seconds_to_percent"] = c["wall_seconds"][i]
    return out


def decision_seconds(record: dict[str, Any]) -> float | None:
    """Robot seconds per env step (policy decision) of a run's config record (None when
    it holds no env config)."""
    env = record.get("env")
    if not env:
        return None
    return env_lib.decision_ticks(env) * float(env["ctrl_dt"])


def priors(record: dict[str, Any]) -> list[str]:
    """The hand-gait priors a run's config record uses (empty: learned from scratch):
    ``env.gait.offset_prior``, ``env.gait.step_residual``, ``agent.actor_prior_weight``."""
    gait_cfg = (record.get("env") or {}).get("gait") or {}
    agent = record.get("agent") or {}
    out = [f"gait.{k}" for k in ("offset_prior", "step_residual") if gait_cfg.get(k) is not None]
    if (agent.get("actor_prior_weight") or 0.0) > 0.0:
        out.append("agent.actor_prior_weight")
    return out


def load_run(run_dir: str | pathlib.Path, percent: float, final_window: int) -> dict[str, Any]:
    """Curve and summary of one run directory, labelled "algorithm (preset)"; with the
    run's env config, episode lengths also in seconds (``curve["episode_seconds"]``)."""
    record = experiment.read_config(run_dir)
    c = curve(read_metrics(run_dir))
    step_s = decision_seconds(record)
    if step_s is not None:
        c["episode_seconds"] = [None if n is None else n * step_s for n in c["episode_length"]]
    return {
        "run_dir": str(run_dir),
        "algorithm": record.get("algorithm"),
        "preset": record.get("preset"),
        "seed": (record.get("agent") or {}).get("seed"),
        "priors": priors(record),
        "decision_seconds": step_s,
        "label": f"{record.get('algorithm', '?')} ({record.get('preset', '?')})",
        "curve": c,
        "summary": summarize_curve(c, percent, final_window),
    }


def mean_band(
    xs: Sequence[Sequence[float]], ys: Sequence[Sequence[float]]
) -> dict[str, list[float]]:
    """Mean and S.D. over runs of curves y(x) sampled at different x.

    The grid is every run's x inside the range all runs cover, [max of the first x, min
    of the last x]; each curve is linearly interpolated onto it. S.D. is the sample one
    (ddof = 1; 0 for a single run). Returns {x, mean, sd} (empty lists when the ranges do
    not overlap or a run has no point).
    """
    pairs = zip(xs, ys, strict=True)
    curves = [(np.asarray(x, np.float64), np.asarray(y, np.float64)) for x, y in pairs]
    if not curves or any(x.size == 0 for x, _ in curves):
        return {"x": [], "mean": [], "sd": []}
    lo, hi = max(x[0] for x, _ in curves), min(x[-1] for x, _ in curves)
    grid = np.unique(np.concatenate([x[(x >= lo) & (x <= hi)] for x, _ in curves]))
    if grid.size == 0:
        return {"x": [], "mean": [], "sd": []}
    at = np.stack([np.interp(grid, x, y) for x, y in curves])
    sd = np.std(at, axis=0, ddof=1) if len(curves) > 1 else np.zeros(grid.size)
    return {"x": grid.tolist(), "mean": np.mean(at, axis=0).tolist(), "sd": sd.tolist()}


def _mean_sd(values: Sequence[float]) -> dict[str, float | None]:
    v = np.asarray([x for x in values if x is not None], np.float64)
    if v.size == 0:
        return {"mean": None, "sd": None, "n": 0}
    sd = float(np.std(v, ddof=1)) if v.size > 1 else 0.0
    return {"mean": float(np.mean(v)), "sd": sd, "n": int(v.size)}


def group_by_algorithm(
    runs: Sequence[dict[str, Any]],
    algorithms: Sequence[str] = experiment.ALGORITHMS,
    num_seeds: int = 3,
) -> dict[str, Any]:
    """``load_run`` results grouped by algorithm: Fig. 8 as mean +- S.D. over seeds.

    Per algorithm: run_dirs, seeds (distinct, from each run's agent config), presets,
    priors (``priors``, union over its runs), by_steps and by_wall (``mean_band`` of the
    evaluation return vs env steps and vs training wall seconds; by_wall over the runs
    whose wall time is known), first_return / final_return / final_step /
    final_wall_seconds as {mean, sd, n} over runs, improved (mean final return above
    mean first return). missing: the wanted ``algorithms`` with no run, and
    {algorithm: seeds short of ``num_seeds``}.
    """
    groups: dict[str, Any] = {}
    for algo in dict.fromkeys(r["algorithm"] for r in runs):
        mine = [r for r in runs if r["algorithm"] == algo]
        steps = [r["curve"]["steps"] for r in mine]
        ret = [r["curve"]["episode_reward"] for r in mine]
        timed = [r for r in mine if r["curve"]["steps"] and None not in r["curve"]["wall_seconds"]]
        summaries = [r["summary"] for r in mine]
        first = _mean_sd([s["first_return"] for s in summaries])
        final = _mean_sd([s["final_return"] for s in summaries])
        groups[algo] = {
            "run_dirs": [r["run_dir"] for r in mine],
            "seeds": sorted({r.get("seed") for r in mine if r.get("seed") is not None}),
            "presets": sorted({str(r.get("preset")) for r in mine}),
            "priors": sorted({p for r in mine for p in r.get("priors", [])}),
            "by_steps": mean_band(steps, ret),
            "by_wall": mean_band(
                [r["curve"]["wall_seconds"] for r in timed],
                [r["curve"]["episode_reward"] for r in timed],
            ),
            "num_timed": len(timed),
            "first_return": first,
            "final_return": final,
            "final_step": _mean_sd([s["final_step"] for s in summaries]),
            "final_wall_seconds": _mean_sd([s["final_wall_seconds"] for s in summaries]),
            "improved": bool(
                first["mean"] is not None
                and final["mean"] is not None
                and final["mean"] > first["mean"]
            ),
        }
    short = {
        a: num_seeds - len(g["seeds"] or g["run_dirs"])
        for a, g in groups.items()
        if len(g["seeds"] or g["run_dirs"]) < num_seeds
    }
    short.update({a: num_seeds for a in algorithms if a not in groups})
    return {
        "num_seeds": num_seeds,
        "algorithms": groups,
        "missing": {
            "algorithms": [a for a in algorithms if a not in groups],
            "seeds": short,
        },
    }


def plot_groups(grouped: dict[str, Any], path: str | pathlib.Path, title: str = "") -> None:
    """Fig. 8 per algorithm: mean evaluation return +- S.D. over seeds vs env steps (a) and
    vs training wall seconds (b)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_s, ax_w) = plt.subplots(1, 2, figsize=(11.0, 4.0), dpi=100)
    for algo, g in grouped["algorithms"].items():
        label = f"{algo} ({len(g['seeds'] or g['run_dirs'])} seeds)"
        color = None
        for ax, key in ((ax_s, "by_steps"), (ax_w, "by_wall")):
            band = g[key]
            if not band["x"]:
                continue
            x, m, sd = (np.asarray(band[k]) for k in ("x", "mean", "sd"))
            (line,) = ax.plot(x, m, "-", color=color, label=label)
            color = line.get_color()
            ax.fill_between(x, m - sd, m + sd, color=color, alpha=0.2)
    ax_s.set_xlabel("env steps")
    ax_w.set_xlabel("training wall time (s)")
    for ax in (ax_s, ax_w):
        ax.set_ylabel("evaluation return (mean +- S.D. over seeds)")
    ax_s.legend(fontsize="small")
    ax_s.set_title(("(a) " + title).strip(), fontsize="medium")
    ax_w.set_title("(b) vs wall time", fontsize="medium")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _unique_labels(runs: list[dict[str, Any]]) -> None:
    seen: dict[str, int] = {}
    for r in runs:
        seen[r["label"]] = seen.get(r["label"], 0) + 1
    for r in runs:
        if seen[r["label"]] > 1:
            r["label"] = f"{r['label']} {pathlib.Path(r['run_dir']).name}"


def plot(runs: Sequence[dict[str, Any]], path: str | pathlib.Path) -> None:
    """Fig. 8's two panels, mean episode length and return vs env steps, and a third:
    the mean speed-tracking error (does the policy follow its command?)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    # Env steps are decisions, whose length a run's env config sets: episode lengths are
    # comparable across runs in seconds, when every run's config gives them.
    in_seconds = all("episode_seconds" in r["curve"] for r in runs)
    fig, (ax_len, ax_ret, ax_err) = plt.subplots(1, 3, figsize=(15.0, 4.0), dpi=100)
    for r in runs:
        c = r["curve"]
        steps = np.asarray(c["steps"], np.float64)
        ret = np.asarray(c["episode_reward"], np.float64)
        (line,) = ax_ret.plot(steps, ret, ".-", markersize=3, label=r["label"])
        # A band of ± the evaluation episodes' S.D. where logged (NaN leaves a gap).
        std = np.asarray([np.nan if s is None else s for s in c["episode_reward_std"]], float)
        ax_ret.fill_between(steps, ret - std, ret + std, color=line.get_color(), alpha=0.15)
        key = "episode_seconds" if in_seconds else "episode_length"
        length = np.asarray([np.nan if v is None else v for v in c[key]], float)
        ax_len.plot(steps, length, ".-", markersize=3, color=line.get_color(), label=r["label"])
        err = np.asarray([np.nan if v is None else v for v in c["speed_error"]], float)
        ax_err.plot(steps, err, ".-", markersize=3, color=line.get_color(), label=r["label"])
    ax_err.set_xlabel("env steps")
    ax_err.set_ylabel("mean |v_cmd - v| (m/s)")
    ax_len.set_xlabel("env steps")
    ax_len.set_ylabel(
        "mean episode length (s)" if in_seconds else "mean episode length (policy decisions)"
    )
    ax_ret.set_xlabel("env steps")
    ax_ret.set_ylabel("mean episode return")
    ax_ret.legend(fontsize="small")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


# ------------------------------------------------------------------ training
def train_command(
    algorithm: str,
    out: pathlib.Path,
    num_timesteps: int,
    num_envs: int | None,
    seed: int,
    preset: str | None,
    passthrough: Sequence[str],
    eval_every: int | None = None,
) -> list[str]:
    """The ``python -m train.<algo>`` argv of one run (passthrough: --env.* / --agent.*)."""
    cmd = [sys.executable, "-m", f"train.{algorithm}", "--out", str(out)]
    cmd += ["--num_timesteps", str(num_timesteps), "--seed", str(seed)]
    if num_envs is not None:
        cmd += ["--num_envs", str(num_envs)]
    if eval_every is not None:
        cmd += ["--eval_every", str(eval_every)]
    if preset is not None:
        cmd += ["--preset", preset]
    return cmd + list(passthrough)


def train_all(args: argparse.Namespace, passthrough: Sequence[str]) -> list[dict[str, Any]]:
    """Runs each trainer in turn (log in OUT/<algo>.log); returns [{algorithm, run_dir,
    command, returncode, wall_seconds}]."""
    parent = pathlib.Path(args.out)
    parent.mkdir(parents=True, exist_ok=True)
    records = []
    for algorithm in args.train:
        run_dir = parent / algorithm
        cmd = train_command(
            algorithm,
            run_dir,
            args.num_timesteps,
            args.num_envs,
            args.seed,
            args.preset,
            passthrough,
            args.eval_every,
        )
        print(" ".join(cmd), flush=True)
        t0 = time.perf_counter()
        with open(parent / f"{algorithm}.log", "w") as log:
            rc = subprocess.run(cmd, stdout=log, stderr=subprocess.STDOUT).returncode
        wall = time.perf_counter() - t0
        print(f"  {algorithm}: exit {rc}, {wall:.0f} s (log {parent / algorithm}.log)", flush=True)
        records.append(
            {
                "algorithm": algorithm,
                "run_dir": str(run_dir),
                "command": cmd,
                "returncode": rc,
                "wall_seconds": wall,
            }
        )
    (parent / "train_runs.json").write_text(json.dumps(records, indent=2))
    return records


# ------------------------------------------------------------------ command line
def _split_passthrough(argv: Sequence[str] | None) -> tuple[list[str], list[str]]:
    """(own flags, --env.* / --agent.* flags with their values, "=" or separate)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    own, rest = [], []
    i = 0
    while i < len(argv):
        a = argv[i]
        if a.startswith(_PASSTHROUGH):
            rest.append(a)
            if "=" not in a and i + 1 < len(argv):
                rest.append(argv[i + 1])
                i += 1
        else:
            own.append(a)
        i += 1
    return own, rest


def parse_args(argv: Sequence[str] | None = None) -> tuple[argparse.Namespace, list[str]]:
    p = argparse.ArgumentParser(
        prog="python -m eval.learning_curves",
        description=__doc__.split("\n")[0],
        epilog="--train passes --env.KEY=VALUE and --agent.KEY=VALUE flags on to every "
        "trainer (an --agent key must exist in each algorithm's config).",
    )
    p.add_argument("run_dirs", nargs="*", metavar="RUN_DIR")
    p.add_argument("--plot", metavar="PATH.png")
    p.add_argument("--json", metavar="PATH")
    p.add_argument("--percent", type=float, default=90.0, help="of the improvement, see above")
    p.add_argument("--final-window", type=int, default=3, help="evals averaged as final return")
    t = p.add_argument_group("training (--train)")
    t.add_argument("--train", metavar="ALGO[,ALGO...]", help=f"from {experiment.ALGORITHMS}")
    t.add_argument("--num_timesteps", "--num-timesteps", type=int)
    t.add_argument("--num_envs", "--num-envs", type=int)
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--eval_every", "--eval-every", type=int, help="env steps between evals")
    t.add_argument("--preset", help="trainer preset (default: the trainer's auto)")
    t.add_argument("--out", default="runs/learning_curves", help="parent of the run dirs")
    own, rest = _split_passthrough(argv)
    args = p.parse_args(own)
    if args.train:
        args.train = [a.strip() for a in args.train.split(",") if a.strip()]
        unknown = sorted(set(args.train) - set(experiment.ALGORITHMS))
        if unknown:
            p.error(f"--train: unknown algorithms {unknown}")
        if args.num_timesteps is None:
            p.error("--train needs --num_timesteps")
    elif rest:
        p.error("--env.* / --agent.* flags only go with --train")
    elif not args.run_dirs:
        p.error("give RUN_DIRs or --train")
    if args.final_window < 1:
        p.error("--final-window must be >= 1")
    return args, rest


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    args, passthrough = parse_args(argv)
    trained = train_all(args, passthrough) if args.train else []
    run_dirs = [r["run_dir"] for r in trained] + list(args.run_dirs)
    runs = []
    for d in run_dirs:
        try:
            runs.append(load_run(d, args.percent, args.final_window))
        except FileNotFoundError as e:
            print(f"skipping {d}: {e}", file=sys.stderr)
    for r in runs:
        for t in trained:
            if t["run_dir"] == r["run_dir"]:
                r["train"] = {k: t[k] for k in ("command", "returncode", "wall_seconds")}
    _unique_labels(runs)
    out = {"percent": args.percent, "final_window": args.final_window, "runs": runs}
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(json_safe(out), indent=2))
    if args.plot and runs:
        plot(runs, args.plot)
    for r in runs:
        s = r["summary"]
        print(
            f"{r['label']}: {s['num_evals']} evals to step {s['final_step']}, final return "
            f"{s['final_return']}, {args.percent:g}% at step {s['steps_to_percent']} "
            f"({s['seconds_to_percent']} s training)"
        )
    if any(t["returncode"] != 0 for t in trained):
        failed = [t["algorithm"] for t in trained if t["returncode"] != 0]
        raise SystemExit(f"trainers failed: {failed} (see their logs under {args.out})")
    return out


if __name__ == "__main__":
    main()
