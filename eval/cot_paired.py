"""The policy's CoT against each rhythmic gait's, paired per model and at matched speed.

    python -m eval.cot_paired RUN_DIR [--speeds 0.3,0.4,0.5] [--seeds 16]
        [--condition randomized] [--gaits tripod quadruped wave]
        [--factors 0.9,0.95,1.0,1.05,1.1] [--periods 10] [--json PATH]

Why: ``eval.reproduce`` counts a speed when the policy's mean CoT over 3 repeats is at or
below every rhythmic gait's. Where the learned gait is the tripod (0.3-0.5 m/s) the two
differ by a few %, about the spread of a 3-repeat mean on randomized models, so that
count is decided by the draw. This tool measures the difference itself with its error.

Per commanded speed v and seed s (``--seeds`` of them; with a randomized condition each
seed is its own Table 3 model, noise and pushes, met alike by the policy and every gait,
``vkhex.sim.rollout.sweep_many``), the policy walks v and each rhythmic gait walks its
fixed action at ``--factors`` x v; the gait's CoT at the policy's measured speed in that
seed is log-log between its points that bracket it (``eval.cot_compare.cot_at_speed``,
no extrapolation: a seed whose gait points do not bracket, or where the policy or a
bracketing point fell, is left out and counted). The paired ratio policy / gait per seed
gives mean ± standard error over seeds; ``below`` / ``above`` say whether the mean is
more than two standard errors under / over 1. The ratio at the same command (factor 1)
is reported beside it. Measured over a warm-up and ``--periods`` gait cycles, as the
report's CoT (``eval.cot_compare.window_steps``).
"""

from __future__ import annotations

import argparse
import json
import pathlib
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from eval import cot_compare, reproduce
from vkhex.robot import gait
from vkhex.sim import rollout

POLICY = cot_compare.POLICY


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="python -m eval.cot_paired", description=__doc__.split("\n")[0]
    )
    p.add_argument("run_dir")
    p.add_argument("--speeds", default="0.3,0.4,0.5", help="comma list or lo:hi:step, m/s")
    p.add_argument("--seeds", type=int, default=16, help="paired models (seeds 0 .. N-1)")
    p.add_argument("--condition", default="randomized", choices=sorted(reproduce.CONDITIONS))
    p.add_argument("--gaits", nargs="+", default=list(gait.RHYTHMIC_GAITS))
    p.add_argument("--factors", default="0.9,0.95,1.0,1.05,1.1", help="gait speeds / command")
    p.add_argument("--periods", type=int, default=10, help="gait cycles measured")
    p.add_argument("--warmup", type=float, default=2.0, help="s before the measured cycles")
    p.add_argument("--json", metavar="PATH")
    args = p.parse_args(argv)
    args.speeds = cot_compare.parse_speeds(args.speeds)
    args.factors = sorted(float(f) for f in args.factors.split(","))
    if 1.0 not in args.factors:
        p.error("--factors must include 1.0 (the same-command ratio)")
    if args.seeds < 2:
        p.error("--seeds must be >= 2 (a standard error)")
    unknown = sorted(set(args.gaits) - set(gait.RHYTHMIC_GAITS))
    if unknown:
        p.error(f"--gaits: unknown {unknown}")
    return args


def entry_name(g: str, factor: float) -> str:
    return f"{g}@{factor:g}"


def paired_ratios(
    rows: dict[str, list[dict[str, Any]]],
    speeds: Sequence[float],
    gaits: Sequence[str],
    factors: Sequence[float],
) -> list[dict[str, Any]]:
    """Per speed and gait, from ``sweep_many(..., keep_rollouts=True)`` rows of the policy
    (``POLICY``) and of every gait at every factor (``entry_name``): per-seed paired ratios
    at matched speed and at the same command, their mean ± standard error."""
    out = []
    for i, v in enumerate(speeds):
        mine = rows[POLICY][i].get("rollouts", [])
        per_gait = {}
        for g in gaits:
            matched, same, left_out = [], [], {"policy_fell": 0, "gait_fell": 0, "no_bracket": 0}
            for k, p in enumerate(mine):
                if p["fell"]:
                    left_out["policy_fell"] += 1
                    continue
                points = []
                for f in factors:
                    row = rows[entry_name(g, f)][i]
                    if "rollouts" not in row:  # skipped: step too long
                        continue
                    q = row["rollouts"][k]
                    points.append({**q, "status": "fell" if q["fell"] else "ok", "factor": f})
                at_one = next((q for q in points if q["factor"] == 1.0), None)
                if at_one is not None and at_one["status"] == "ok":
                    same.append(p["cot"] / at_one["cot"])
                ok = [q for q in points if q["status"] == "ok"]
                speeds_ok = [q["mean_speed"] for q in ok]
                if not ok or not min(speeds_ok) <= p["mean_speed"] <= max(speeds_ok):
                    left_out["no_bracket"] += 1
                    continue
                # A fall at a factor between the bracketing points' voids the pair (the
                # gait cannot be trusted to walk that speed in this model).
                lo = max((q for q in ok if q["mean_speed"] <= p["mean_speed"]), key=_speed)
                hi = min((q for q in ok if q["mean_speed"] >= p["mean_speed"]), key=_speed)
                f_lo, f_hi = sorted((lo["factor"], hi["factor"]))
                if any(q["status"] == "fell" and f_lo <= q["factor"] <= f_hi for q in points):
                    left_out["gait_fell"] += 1
                    continue
                c = cot_compare.cot_at_speed(ok, p["mean_speed"], extrapolate=False)
                matched.append(p["cot"] / c)
            per_gait[g] = {
                "matched": _stats(matched),
                "same_command": _stats(same),
                "left_out": left_out,
            }
        out.append(
            {
                "cmd": float(v),
                "policy_speed": _stats([p["mean_speed"] for p in mine if not p["fell"]]),
                "policy_cot": _stats([p["cot"] for p in mine if not p["fell"]]),
                "gaits": per_gait,
            }
        )
    return out


def _speed(q: dict[str, Any]) -> float:
    return q["mean_speed"]


def _stats(x: Sequence[float]) -> dict[str, Any]:
    x = np.asarray(x, dtype=np.float64)
    n = int(x.size)
    if n == 0:
        return {
            "n": 0, "mean": None, "se": None, "fraction_at_or_below_1": None,
            "below": False, "above": False,
        }  # fmt: skip
    mean = float(np.mean(x))
    se = float(np.std(x, ddof=1) / np.sqrt(n)) if n > 1 else None
    return {
        "n": n,
        "mean": mean,
        "se": se,
        "fraction_at_or_below_1": float(np.mean(x <= 1.0)),
        "below": se is not None and mean + 2 * se < 1.0,
        "above": se is not None and mean - 2 * se > 1.0,
    }


def run(args: argparse.Namespace) -> dict[str, Any]:
    t0 = time.perf_counter()
    record, apply, params, step = reproduce._policy(args.run_dir)
    env, make, warmup, _ = reproduce.condition_rollout(
        record, args.condition, apply, args.periods, args.warmup
    )
    entries: dict[str, Any] = {POLICY: None}
    for g in args.gaits:
        for f in args.factors:
            entries[entry_name(g, f)] = lambda v, g=g, f=f: rollout.rhythmic_action(env, g, f * v)
    rows = rollout.sweep_many(
        env,
        make,
        args.speeds,
        entries,
        seeds=tuple(range(args.seeds)),
        warmup_seconds=warmup * env.tick_dt,
        params=params,
        keep_rollouts=True,
    )
    return {
        "run_dir": args.run_dir,
        "checkpoint_step": step,
        "condition": args.condition,
        "seeds": args.seeds,
        "factors": args.factors,
        "periods": args.periods,
        "warmup_seconds": warmup * env.tick_dt,
        "speeds": paired_ratios(rows, args.speeds, args.gaits, args.factors),
        "wall_seconds": time.perf_counter() - t0,
    }


def table(result: dict[str, Any]) -> str:
    lines = [
        f"{result['run_dir']} (step {result['checkpoint_step']}), {result['condition']}, "
        f"{result['seeds']} paired seeds: policy CoT / gait CoT, mean ± s.e.",
        "  cmd   speed   gait       matched speed (n)       same command (n)   left out",
    ]
    for r in result["speeds"]:
        for g, e in r["gaits"].items():
            m, c = e["matched"], e["same_command"]
            mark = " below" if m["below"] else (" above" if m["above"] else "")
            lines.append(
                f"  {r['cmd']:.2f}  {_num(r['policy_speed']['mean'])}  {g:9s}  "
                f"{_num(m['mean'])} ± {_num(m['se'])} ({m['n']}){mark:6s}  "
                f"{_num(c['mean'])} ± {_num(c['se'])} ({c['n']})  "
                + ", ".join(f"{k} {n}" for k, n in e["left_out"].items() if n)
            )
    return "\n".join(lines)


def _num(x: float | None) -> str:
    return "  –  " if x is None else f"{x:.3f}"


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    args = parse_args(argv)
    result = run(args)
    print(table(result))
    print(f"({result['wall_seconds']:.0f} s)")
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(rollout.json_safe(result), indent=1))
    return result


if __name__ == "__main__":
    main()
