"""What does the reward prefer? Episode returns of fixed gaits and of a policy.

    python -m eval.gait_returns [--preset cpu | --run RUN_DIR] [--speeds 0.1,...,0.6]
                                [--seeds 4] [--nominal] [--json PATH]

RL can only improve on what its reward ranks higher. This rolls out, at each
commanded speed (+x) and under the training conditions of a preset or of a run
(Table 3 randomization, Table 4 noise, pushes; ``--nominal`` turns them off), one
training episode from reset (the env's ``episode_steps`` policy decisions, its
``initial_gait`` start included) of

- the zero action: under the cpu/fast presets' gait prior (``gait.offset_prior``,
  ``gait.step_residual``) a tripod at the speed-matched step;
- each rhythmic gait (tripod, quadruped, wave) at its speed-matched step;
- with ``--run``, that run's newest deterministic policy, on the run's own planner;

and reports the return as training counts it (eq. 15 summed up to and including a
fall) with its terms, speed, CoT and falls. The same speed and seed meet the same
randomized model in every candidate. The summary gives, per speed, the best fixed
gait and how far the zero action and the policy are from it.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import time
from typing import Any

import jax.numpy as jp
import ml_collections

from vkhex.learn import experiment, policy
from vkhex.robot import gait
from vkhex.sim import env as env_lib
from vkhex.sim import rollout
from vkhex.sim.env import VkHexEnv

FIXED = ("zero", *gait.RHYTHMIC_GAITS)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m eval.gait_returns", description=__doc__)
    src = p.add_mutually_exclusive_group()
    src.add_argument(
        "--preset",
        default="cpu",
        choices=sorted(experiment.PRESET_NAMES),
        help="env config of this training preset (default cpu)",
    )
    src.add_argument("--run", metavar="RUN_DIR", help="a run: its env config and its policy")
    p.add_argument("--speeds", default="0.1,0.2,0.3,0.4,0.5,0.6")
    p.add_argument("--seeds", type=int, default=4, help="rollouts per speed")
    p.add_argument("--nominal", action="store_true", help="no randomization, noise, pushes")
    p.add_argument("--json", metavar="PATH")
    return p.parse_args(argv)


def env_config(args: argparse.Namespace) -> tuple[ml_collections.ConfigDict, dict | None]:
    """(base env config, the run's config record or None)."""
    if args.run:
        record = experiment.read_config(args.run)
        return ml_collections.ConfigDict(record["env"]), record
    base = experiment.apply_overrides(
        env_lib.default_config(), experiment.preset_env_overrides(args.preset)
    )
    return base, None


def _action_for(env: VkHexEnv, name: str):
    if name == "zero":
        return lambda v: jp.zeros(env.action_size)
    return lambda v: rollout.rhythmic_action(env, name, v)


def summary(results: dict[str, list[dict[str, Any]]]) -> list[dict[str, Any]]:
    """Per speed: each candidate's mean return, the best fixed gait, and the gaps."""
    out = []
    for i, cmd in enumerate(r["cmd"] for r in results["zero"]):
        ret = {k: rows[i].get("return") for k, rows in results.items()}
        fixed = {k: v for k, v in ret.items() if k in FIXED and v is not None}
        best = max(fixed, key=fixed.get)
        row = {"cmd": cmd, "return": ret, "best_fixed": best}
        row["zero_minus_best"] = ret["zero"] - fixed[best]
        if ret.get("policy") is not None:
            row["policy_minus_zero"] = ret["policy"] - ret["zero"]
            row["policy_minus_best"] = ret["policy"] - fixed[best]
        out.append(row)
    return out


def _table(results: dict[str, list[dict[str, Any]]], rows: list[dict[str, Any]]) -> str:
    names = list(results)
    head = "  cmd  " + "".join(f"{n:>18s}" for n in names) + "   best fixed"
    lines = ["episode return (speed m/s, falls)", head]
    for i, r in enumerate(rows):
        cells = []
        for n in names:
            x = results[n][i]
            if "skipped" in x:
                cells.append(f"{'skipped':>18s}")
            else:
                cells.append(f"{x['return']:7.0f} ({x['mean_speed']:.3f},{x['fell_fraction']:.1f})")
        lines.append(
            f"  {r['cmd']:.2f} " + "".join(f"{c:>18s}" for c in cells) + f"   {r['best_fixed']}"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    args = parse_args(argv)
    base, record = env_config(args)
    randomize = not args.nominal
    cfg = rollout.eval_config(randomize=randomize, base=base)
    env = VkHexEnv(cfg)
    speeds = [float(v) for v in args.speeds.split(",")]
    seeds = tuple(range(args.seeds))
    num_steps = env.episode_steps
    t0 = time.time()
    entries: dict[str, Any] = {name: _action_for(env, name) for name in FIXED}
    # The fixed gaits and the run's policy in one batch: one compiled rollout.
    params, act = None, None
    if record is not None:
        nets, like = policy.policy_networks(record)
        params = policy.restore_policy_params(args.run, like, None)
        act = policy.policy_apply(record, nets)
        entries["policy"] = None
    run = rollout.make_rollout(env, act, num_steps, randomize=randomize)
    results = rollout.sweep_many(env, run, speeds, entries, seeds=seeds, params=params)
    rows = summary(results)
    print(_table(results, rows))
    print(f"({time.time() - t0:.0f} s)")
    out = {
        "source": args.run or f"preset {args.preset}",
        "randomize": randomize,
        "episode_steps": num_steps,
        "decision_seconds": env.dt,
        "episode_seconds": num_steps * env.dt,
        "seeds": len(seeds),
        "summary": rows,
        "results": results,
    }
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(rollout.json_safe(out), indent=2))
    return out


if __name__ == "__main__":
    main()
