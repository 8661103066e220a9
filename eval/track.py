"""Does a trained policy walk? Speed tracking at several commands, one jitted call.

    python -m eval.track RUN_DIR [--speeds 0.1,0.2,0.3,0.4] [--seconds 8] [--randomize]
                                 [--seeds 0,1] [--all-steps] [--zero-action] [--json PATH]

"Walks" = at every commanded speed, no rollout fell and the mean
speed along the command is within --tolerance (default 15 %) of it, measured per
100 Hz tick after a 2 s warm-up over --seconds rounded up to whole policy decisions.
The newest checkpoint's rows also say how steady its gait is from one decision to the
next (``rollout.summarize``): the S.D. of the decisions' mean speeds and, per action
entry, the mean change of the action between consecutive decisions.

--all-steps evaluates every checkpoint the run kept (train with --keep_checkpoints N),
one compilation for all, and reports the first that walks with its training wall
time (``wall/seconds`` of the run's metrics, compile included): time to gait.

--zero-action also rolls out the zero action on the run's planner: under the cpu/fast
presets' gait prior (``gait.offset_prior``, ``gait.step_residual``) that is a tripod
walking at the command, the baseline a trained policy has to beat.

``track_runs`` (``eval.reproduce``'s Fig. 8 test) tracks the newest checkpoint of many runs,
one compilation for the runs that differ only in their seed.
"""

from __future__ import annotations

import argparse
import json
import pathlib
from collections.abc import Sequence
from typing import Any

import jax.numpy as jp
import ml_collections

from vkhex.learn import checkpoint as ckpt
from vkhex.learn import experiment, policy
from vkhex.sim import rollout
from vkhex.sim.env import VkHexEnv


def _wall_seconds(run_dir: str) -> dict[int, float]:
    """env step -> ``wall/seconds`` of the run's metrics rows (runs since 2026-12)."""
    try:
        rows = experiment.read_metrics(run_dir)
    except FileNotFoundError:
        return {}
    return {int(r["step"]): float(r["wall/seconds"]) for r in rows if "wall/seconds" in r}


def _scored(rows: list[dict], tolerance: float) -> tuple[bool, list[dict]]:
    """(walks at every speed, rows with their "tracks" flag)."""
    for row in rows:
        row["tracks"] = rollout.tracks(row, tolerance)
    return all(r["tracks"] for r in rows), rows


def _compiled(record: dict, randomize: bool, seconds: float) -> tuple[VkHexEnv, Any, Any, int]:
    """(env, rollout, policy-params template, decisions) for a run's record: its env
    config under ``rollout.eval_config(randomize)``, its policy network."""
    cfg = rollout.eval_config(randomize=randomize, base=ml_collections.ConfigDict(record["env"]))
    env = VkHexEnv(cfg)
    nets, like = policy.policy_networks(record)
    decisions = rollout.num_decisions(env, seconds)
    run = rollout.make_rollout(
        env, policy.policy_apply(record, nets), decisions, randomize=randomize
    )
    return env, run, like, decisions


def _shared_key(record: dict) -> str:
    """Runs with equal keys share one compiled rollout: the same algorithm, env config and
    agent config but for the seed (the network and the planner it drives)."""
    agent = {k: v for k, v in (record.get("agent") or {}).items() if k != "seed"}
    return json.dumps([record.get("algorithm"), record.get("env"), agent], sort_keys=True)


def track_runs(
    run_dirs: Sequence[str],
    speeds: Sequence[float],
    seconds: float,
    randomize: bool,
    seeds: Sequence[int],
    tolerance: float,
    warmup_seconds: float = 2.0,
) -> list[dict]:
    """``track`` of each run's newest good checkpoint, one compilation per group of runs
    that differ only in their seed (``_shared_key``). One dict per run, in order:
    run_dir, step, walks, rows; or run_dir and ``why`` when its policy can't be read."""
    compiled: dict[str, tuple] = {}
    out = []
    for run_dir in run_dirs:
        try:
            record = experiment.read_config(run_dir)
            key = _shared_key(record)
            if key not in compiled:
                compiled[key] = _compiled(record, randomize, seconds)
            env, run, like, decisions = compiled[key]
            step, params = policy.restore_policy_step(run_dir, like)
        except (FileNotFoundError, ckpt.CheckpointError, ValueError) as e:
            out.append({"run_dir": str(run_dir), "why": str(e).splitlines()[0]})
            continue
        walks, rows = _scored(
            rollout.sweep_policy(
                env, run, speeds, seeds=tuple(seeds), warmup_seconds=warmup_seconds, params=params
            ),
            tolerance,
        )
        out.append(
            {
                "run_dir": str(run_dir),
                "step": int(step),
                "seconds": decisions * env.dt,
                "randomize": randomize,
                "walks": walks,
                "rows": rows,
            }
        )
    return out


def track(
    run_dir: str,
    speeds: list[float],
    seconds: float,
    randomize: bool,
    seeds: list[int],
    tolerance: float,
    all_steps: bool = False,
    zero_action: bool = False,
) -> dict:
    """The newest checkpoint's tracking (``all_steps``: every checkpoint's, oldest first)."""
    record = experiment.read_config(run_dir)
    env, run, like, decisions = _compiled(record, randomize, seconds)
    if all_steps:
        checkpointer = ckpt.Checkpointer(run_dir)
        steps = checkpointer.steps()
        checkpointer.close()
    else:
        steps = [None]
    wall = _wall_seconds(run_dir)
    results = []
    for step in steps:
        params = policy.restore_policy_params(run_dir, like, step)
        # With zero_action the policy's sweeps pass NaN action rows, so that the zero
        # action's sweep below reuses their compiled rollout instead of compiling its own.
        sweep = rollout.sweep_policy(
            env, run, speeds, seeds=seeds, params=params, pass_actions=zero_action
        )
        walks, rows = _scored(sweep, tolerance)
        results.append(
            {
                "step": step,
                "wall_seconds": wall.get(step) if step is not None else None,
                "walks": walks,
                "rows": rows,
            }
        )
    out = {
        "run_dir": str(run_dir),
        "algorithm": record["algorithm"],
        "randomize": randomize,
        "seconds": decisions * env.dt,
        "decisions": decisions,
        "tolerance": tolerance,
        "walks": results[-1]["walks"],
        "rows": results[-1]["rows"],
    }
    if zero_action:
        zeros = rollout.sweep_many(
            env,
            run,
            speeds,
            {"zero": lambda v: jp.zeros(env.action_size)},
            seeds=seeds,
            params=params,
        )["zero"]
        walks, rows = _scored(zeros, tolerance)
        out["zero_action"] = {"walks": walks, "rows": rows}
    if all_steps:
        first = next((r for r in results if r["walks"]), None)
        out["checkpoints"] = results
        out["first_walking"] = first and {k: first[k] for k in ("step", "wall_seconds")}
    return out


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m eval.track", description=__doc__)
    p.add_argument("run_dir")
    p.add_argument("--speeds", default="0.1,0.2,0.3,0.4")
    p.add_argument("--seconds", type=float, default=8.0)
    p.add_argument("--randomize", action="store_true")
    p.add_argument("--seeds", default="0")
    p.add_argument("--tolerance", type=float, default=0.15)
    p.add_argument("--all-steps", action="store_true", help="every kept checkpoint")
    p.add_argument("--zero-action", action="store_true", help="also the zero action (prior)")
    p.add_argument("--json")
    a = p.parse_args(argv)
    out = track(
        a.run_dir,
        [float(v) for v in a.speeds.split(",")],
        a.seconds,
        a.randomize,
        [int(s) for s in a.seeds.split(",")],
        a.tolerance,
        a.all_steps,
        a.zero_action,
    )
    for c in out.get("checkpoints", []):
        speeds = " ".join(f"{r['mean_speed']:.3f}" for r in c["rows"])
        falls = sum(bool(r.get("fell")) for r in c["rows"])
        print(
            f"step {c['step']:>12,}  wall {c['wall_seconds'] or float('nan'):7.0f} s  "
            f"speeds {speeds}  fell at {falls} speeds  walks {c['walks']}"
        )
    for r in out["rows"]:
        change = " ".join(f"{x:.2f}" for x in r.get("action_change") or ())
        print(
            f"cmd {r['cmd']:.2f} m/s  speed {r['mean_speed']:.3f}  fell {r.get('fell_fraction')}  "
            f"cot {r.get('cot')}  duty {r.get('duty_factor')}  tracks {r['tracks']}  "
            f"speed S.D. over decisions {r.get('decision_speed_sd')}  |action change| {change}"
        )
    print(f"walks: {out['walks']}")
    if "zero_action" in out:
        for r in out["zero_action"]["rows"]:
            print(
                f"zero action: cmd {r['cmd']:.2f} m/s  speed {r['mean_speed']:.3f}  "
                f"fell {r.get('fell_fraction')}  cot {r.get('cot')}  tracks {r['tracks']}"
            )
    if "first_walking" in out:
        print(f"first walking checkpoint: {out['first_walking']}")
    if a.json:
        pathlib.Path(a.json).write_text(json.dumps(rollout.json_safe(out), indent=2))


if __name__ == "__main__":
    main()
