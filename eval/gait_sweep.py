"""Real speed range of each rhythmic gait: commanded vs measured speed, falls, CoT.

    python -m eval.gait_sweep --json sweep.json [--seconds 8] [--seeds 4] [--speeds 0.1,0.3]

For each gait a grid of commanded speeds (+x; ``--speeds`` replaces every gait's grid)
runs in one jitted call, once on the nominal model (noise and pushes off, one rollout per
speed) and once with Table 3 randomization, Table 4 noise and pushes (``--seeds``
rollouts per speed). Each gait starts in its own gait (the env's ``initial_gait``) and
holds its action for whole policy decisions (``--seconds`` rounded up to the next one);
the figures are per 100 Hz tick after ``--warmup``.
A speed "tracks" when no rollout fell and |mean speed - cmd| <= ``--tolerance`` * cmd.
Speeds whose step would exceed the gait config's ``step_length_max`` are listed
as skipped.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import time

import numpy as np

from vkhex.sim import rollout
from vkhex.sim.env import VkHexEnv


def _grid(lo: float, hi: float, step: float, edges: tuple[float, ...]) -> list[float]:
    core = np.arange(lo, hi + 1e-9, step)
    return sorted({round(float(v), 4) for v in (*core, *edges)})


# Commanded speeds, m/s: a regular grid plus finer points near both edges.
SPEED_GRIDS: dict[str, list[float]] = {
    "tripod": _grid(0.05, 0.7, 0.05, (0.025, 0.075, 0.56, 0.57, 0.58, 0.59, 0.61, 0.62)),
    "quadruped": _grid(0.05, 0.5, 0.05, (0.025, 0.075, 0.41, 0.42, 0.43, 0.44, 0.46)),
    "wave": _grid(0.02, 0.38, 0.02, (0.01, 0.03, 0.05, 0.23, 0.25, 0.37)),
}


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="python -m eval.gait_sweep", description=__doc__.split("\n")[0]
    )
    p.add_argument("--json", metavar="PATH", required=True)
    p.add_argument("--gaits", nargs="+", default=list(SPEED_GRIDS), choices=list(SPEED_GRIDS))
    p.add_argument(
        "--modes", nargs="+", default=["nominal", "randomized"], choices=["nominal", "randomized"]
    )
    p.add_argument("--seconds", type=float, default=8.0)
    p.add_argument("--warmup", type=float, default=2.0, help="s left out of the figures")
    p.add_argument("--seeds", type=int, default=4, help="rollouts per speed when randomized")
    p.add_argument("--tolerance", type=float, default=0.15)
    p.add_argument("--speeds", help="comma list of commanded speeds (m/s) for every gait")
    args = p.parse_args(argv)
    if args.speeds is not None:
        try:
            args.speeds = [float(v) for v in args.speeds.split(",") if v.strip()]
        except ValueError as e:
            p.error(f"--speeds: {e}")
        if not args.speeds or min(args.speeds) <= 0:
            p.error("--speeds must be positive")
    return args


def _table(name: str, mode: str, rows: list[dict]) -> str:
    lines = [f"{name} ({mode})", "  cmd    speed   sd      fell  CoT"]
    for r in rows:
        if "skipped" in r:
            lines.append(f"  {r['cmd']:.3f}  skipped (step > step_length_max)")
            continue
        cot = "  inf" if r["cot"] is None else f"{r['cot']:6.2f}"
        lines.append(
            f"  {r['cmd']:.3f}  {r['mean_speed']:.3f}  {r['mean_speed_sd']:.3f}  "
            f"{r['fell_fraction']:4.2f} {cot}  {' '.join(r['fall_reasons'])}"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict:
    args = parse_args(argv)
    out: dict = {
        "seconds": args.seconds,
        "decision_seconds": None,
        "warmup_seconds": args.warmup,
        "tolerance": args.tolerance,
        "seeds_randomized": args.seeds,
        "results": {},
        "ranges": {},
    }
    for mode in args.modes:
        randomize = mode == "randomized"
        seeds = tuple(range(args.seeds)) if randomize else (0,)
        for name in args.gaits:
            t0 = time.time()
            env = VkHexEnv(rollout.eval_config(randomize, initial_gait=name))
            num_steps = rollout.num_decisions(env, args.seconds)
            run = rollout.make_rollout(env, None, num_steps, randomize=randomize)
            speeds = args.speeds or SPEED_GRIDS[name]
            rows = rollout.sweep_speeds(
                env, run, name, speeds, seeds=seeds, warmup_seconds=args.warmup
            )
            rng = rollout.tracking_range(rows, args.tolerance)
            out["gait_config"] = env.config.gait.to_dict()
            out["decision_seconds"] = env.dt
            out["seconds"] = num_steps * env.dt
            out["results"].setdefault(mode, {})[name] = rows
            out["ranges"].setdefault(mode, {})[name] = rng
            print(_table(name, mode, rows))
            print(f"  tracks within {args.tolerance:.0%}: {rng}  ({time.time() - t0:.0f} s)")
            pathlib.Path(args.json).write_text(json.dumps(rollout.json_safe(out), indent=2))
    return out


if __name__ == "__main__":
    main()
