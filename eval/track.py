"""Does a trained policy walk? Speed tracking at several commands, one jitted call.

    python -m eval.track RUN_DIR [--speeds 0.1,0.2,0.3,0.4] [--seconds 8] [--randomize]
                                 [--seeds 0,1] [--json PATH]

"Walks" (issue 4's criterion) = at every commanded speed, no rollout fell and the mean
speed along the command is within --tolerance (default 15 %) of it.
"""

from __future__ import annotations

import argparse
import json
import pathlib

import ml_collections

from vkhex import experiment, policy, rollout
from vkhex.env import VkHexEnv


def track(
    run_dir: str,
    speeds: list[float],
    seconds: float,
    randomize: bool,
    seeds: list[int],
    tolerance: float,
) -> dict:
    record = experiment.read_config(run_dir)
    cfg = rollout.eval_config(randomize=randomize, base=ml_collections.ConfigDict(record["env"]))
    env = VkHexEnv(cfg)
    pi = policy.load_policy(run_dir)
    run = rollout.make_rollout(env, pi, round(seconds / env.dt), randomize=randomize)
    rows = rollout.sweep_policy(env, run, speeds, seeds=seeds)
    for row in rows:
        row["tracks"] = rollout.tracks(row, tolerance)
    return {
        "run_dir": str(run_dir),
        "algorithm": record["algorithm"],
        "randomize": randomize,
        "seconds": seconds,
        "tolerance": tolerance,
        "walks": all(r["tracks"] for r in rows),
        "rows": rows,
    }


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m eval.track", description=__doc__)
    p.add_argument("run_dir")
    p.add_argument("--speeds", default="0.1,0.2,0.3,0.4")
    p.add_argument("--seconds", type=float, default=8.0)
    p.add_argument("--randomize", action="store_true")
    p.add_argument("--seeds", default="0")
    p.add_argument("--tolerance", type=float, default=0.15)
    p.add_argument("--json")
    a = p.parse_args(argv)
    out = track(
        a.run_dir,
        [float(v) for v in a.speeds.split(",")],
        a.seconds,
        a.randomize,
        [int(s) for s in a.seeds.split(",")],
        a.tolerance,
    )
    for r in out["rows"]:
        print(
            f"cmd {r['cmd']:.2f} m/s  speed {r['mean_speed']:.3f}  fell {r.get('fell_fraction')}  "
            f"cot {r.get('cot')}  duty {r.get('duty_factor')}  tracks {r['tracks']}"
        )
    print(f"walks: {out['walks']}")
    if a.json:
        pathlib.Path(a.json).write_text(json.dumps(rollout.json_safe(out), indent=2))


if __name__ == "__main__":
    main()
