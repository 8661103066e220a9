"""Self-collisions under arbitrary gait actions at the longest step: the planner's step bound
(``gait.step_length_max``) measured against the neighbouring-leg termination.

    python -m eval.step_stress [--step_length_max 0.21 0.25] [--rollouts 32] [--seconds 8]
                               [--json eval/results/step_stress.json]

Per bound, ``--rollouts`` randomized models (Table 3 randomization, Table 4 noise, pushes, as
in training) each walk ``--seconds`` under a fresh action at every decision: duty and the
five offset entries uniform-like in [-1, 1] (a fixed hash of the observation, so every
decision differs: duty jumps, offsets slew, steps latch mid-transient), and the step entry at
``--step_entry`` (+1: the bound itself). The command is ``--speed`` m/s along +x (it sets the
heading only; the action sets the step). A sample of what a learner can do, short of
steering: no rollout self-colliding at a bound means no action sequence tried made the
neighbouring legs touch on these models (a measurement, not a proof). Reports per bound the
fraction of rollouts that fell and that fell on ``self_collision``, and the smallest
neighbouring-leg gap (``terminations.self_clearance``) per rollout up to its first fall.

The committed files: ``step_stress.json`` (the defaults), ``step_stress_low.json``
(``--step_length_max 0.19 0.20 --json ...``) and ``step_stress_duty055.json``
(``--step_length_max 0.19 0.2 0.21 --duty_entry 1.0 --json ...``).
"""

from __future__ import annotations

import argparse
import json
import pathlib
import time
from typing import Any

import jax
import jax.numpy as jp
import numpy as np

from vkhex.robot import gait
from vkhex.sim import env as env_lib
from vkhex.sim import rollout


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="python -m eval.step_stress", description=__doc__.split("\n")[0]
    )
    p.add_argument("--step_length_max", type=float, nargs="+", default=[0.21, 0.25])
    p.add_argument("--step_entry", type=float, default=1.0, help="the action's step entry")
    p.add_argument(
        "--duty_entry", type=float, default=None, help="fix the duty entry (default: hashed)"
    )
    p.add_argument("--speed", type=float, default=0.6, help="command along +x, m/s")
    p.add_argument("--rollouts", type=int, default=32, help="randomized models per bound")
    p.add_argument("--seconds", type=float, default=8.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", metavar="PATH", default="eval/results/step_stress.json")
    return p.parse_args(argv)


def hashed_policy(obs_size: int, step_entry: float, seed: int, duty_entry: float | None = None):
    """obs -> [7] action: duty and offsets sin(1e3 obs . w_j) (a fixed hash, new every
    decision), the step entry (and the duty entry, when given) fixed."""
    w = jax.random.normal(jax.random.PRNGKey(seed), (obs_size, gait.ACTION_SIZE - 1))

    def policy(obs: jax.Array) -> jax.Array:
        free = jp.sin(1e3 * (obs @ w))
        if duty_entry is not None:
            free = free.at[0].set(duty_entry)
        return jp.concatenate([free, jp.full((1,), step_entry, free.dtype)])

    return policy


def stress(bound: float, args: argparse.Namespace) -> dict[str, Any]:
    cfg = rollout.eval_config(randomize=True)
    cfg.gait.step_length_max = float(bound)
    env = env_lib.VkHexEnv(cfg)
    policy = hashed_policy(env.observation_size, args.step_entry, args.seed, args.duty_entry)
    run = rollout.make_rollout(
        env, policy, rollout.num_decisions(env, args.seconds), randomize=True
    )
    t0 = time.time()
    report, traj = rollout.evaluate(
        env,
        run,
        [args.speed, 0.0, 0.0],
        seed=args.seed,
        num_rollouts=args.rollouts,
        warmup_seconds=0.0,
    )
    rows = report["rollouts"]
    reasons = [r["fall_reason"] or "" for r in rows if r["fell"]]
    gaps = [r["clearance_min"] for r in rows]
    actions = np.asarray(traj["action"])  # [T, B, 7]
    return {
        "step_length_max": float(bound),
        "step": float(0.5 * (args.step_entry + 1.0) * bound),
        "rollouts": len(rows),
        "fell_fraction": float(np.mean([r["fell"] for r in rows])),
        "self_collision_fraction": float(
            np.mean([r["fell"] and "self_collision" in (r["fall_reason"] or "") for r in rows])
        ),
        "fall_reasons": sorted(set(reasons)),
        "clearance_min_per_rollout": gaps,
        "clearance_min": float(np.min(gaps)),
        "clearance_median": float(np.median(gaps)),
        "duty_entry_range": [float(actions[..., 0].min()), float(actions[..., 0].max())],
        "duty_entry_sd": float(actions[..., 0].std()),
        "mean_speed": report["mean_speed"],
        "seconds": time.time() - t0,
    }


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    out = {"config": vars(args), "device": jax.devices()[0].platform, "bounds": []}
    for bound in args.step_length_max:
        r = stress(bound, args)
        out["bounds"].append(r)
        print(
            f"step_length_max {bound:.3f}: fell {r['fell_fraction']:.2f} "
            f"(self-collision {r['self_collision_fraction']:.2f}), smallest gap "
            f"{100 * r['clearance_min']:.1f} cm (median {100 * r['clearance_median']:.1f}), "
            f"{r['seconds']:.0f} s",
            flush=True,
        )
    path = pathlib.Path(args.json)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(rollout.json_safe(out), indent=1))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
