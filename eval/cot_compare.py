"""Cost of transport vs commanded speed: RL policy and rhythmic gaits (paper Fig. 11).

    python -m eval.cot_compare [--policy RUN_DIR] --speeds 0.1:1.1:0.1 --periods 10 \
        --repeats 3 --json cot.json --plot cot.png [--randomize]

Each gait (and the policy, if given) runs every commanded speed (+x) ``--repeats``
times (seeds ``--seed`` .. ``--seed + repeats - 1``) in one jitted batched call.
A rollout is ``--warmup`` s (stretched by less than one policy decision so that the
rollout is whole decisions) followed by ``--periods`` gait cycles (``cycle_time``
of the env config); CoT is measured over the cycles only, per 100 Hz tick, as in
``vkhex.sim.rollout.summarize``: sum |tau w| dt / (m g distance) over the whole
window. The paper "added up the transportation cost of all periods"; a sum of
per-period CoTs is the per-period mean times the number of periods, so the ratio
over the whole window is reported (the same for every gait, no period count in it).

With ``--policy`` all gaits run on the run's env config (planner, controller,
cycle time), else on ``vkhex.sim.env.default_config()``. Without ``--randomize`` the
model is nominal and noise and pushes are off; with it each rollout gets its own
Table 3 model (the same one for every gait at a given speed and seed), Table 4
noise and pushes. The nominal simulation is deterministic, so there the repeats
agree and the S.D. is 0; a spread over repeats needs ``--randomize``.

A speed is reported as not reached, and not plotted, when its status is not "ok":
"step_too_long" (a rhythmic gait would need a step over ``step_length_max``; not
run), "fell" (any repeat terminated) or "speed_error" (|mean speed - cmd| over
``--tolerance`` x cmd). The same test applies to the policy.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import time
from collections.abc import Sequence
from typing import Any

import ml_collections
import numpy as np

from vkhex.learn import experiment
from vkhex.robot import gait
from vkhex.sim import rollout
from vkhex.sim.env import VkHexEnv

DEFAULT_SPEEDS = "0.1,0.2,0.3,0.4,0.5,0.6,0.7,0.8,0.9,1.0,1.1"  # m/s, paper §4.4
POLICY = "rl"


def parse_speeds(text: str) -> list[float]:
    """ "0.1,0.2,0.5" or "lo:hi:step" (hi included) -> speeds, m/s."""
    if ":" in text:
        lo, hi, step = (float(x) for x in text.split(":"))
        if step <= 0:
            raise ValueError(f"speed step must be > 0, got {step}")
        return [round(float(v), 6) for v in np.arange(lo, hi + 0.5 * step, step)]
    return [float(v) for v in text.split(",") if v.strip()]


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="python -m eval.cot_compare", description=__doc__.split("\n")[0]
    )
    p.add_argument("--policy", metavar="RUN_DIR", help="trained run, see vkhex.learn.policy")
    p.add_argument("--gaits", nargs="*", default=list(gait.RHYTHMIC_GAITS))
    p.add_argument("--speeds", default=DEFAULT_SPEEDS, help="comma list or lo:hi:step, m/s")
    p.add_argument("--periods", type=int, default=10, help="gait cycles measured")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--warmup", type=float, default=2.0, help="s before the measured cycles")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--randomize", action="store_true", help="Table 3 model, noise, pushes")
    p.add_argument("--tolerance", type=float, default=0.15, help="relative speed error")
    p.add_argument("--json", metavar="PATH")
    p.add_argument("--plot", metavar="PATH.png")
    args = p.parse_args(argv)
    try:
        args.speeds = parse_speeds(args.speeds)
    except ValueError as e:
        p.error(f"--speeds: {e}")
    if not args.speeds or min(args.speeds) <= 0:
        p.error("--speeds must be positive")
    unknown = sorted(set(args.gaits) - set(gait.RHYTHMIC_GAITS))
    if unknown:
        p.error(f"--gaits: unknown {unknown}")
    if args.periods < 1 or args.repeats < 1:
        p.error("--periods and --repeats must be >= 1")
    if not args.gaits and args.policy is None:
        p.error("nothing to run: no --gaits and no --policy")
    return args


def _load_policy(run_dir: str) -> rollout.Policy:
    from vkhex.learn.policy import load_policy

    return load_policy(run_dir)


def base_config(policy_dir: str | None) -> ml_collections.ConfigDict | None:
    """The run's env config (None: the default), command mode forced to constant."""
    if policy_dir is None:
        return None
    cfg = ml_collections.ConfigDict(experiment.read_config(policy_dir)["env"])
    cfg.command.mode = "constant"
    return cfg


def window_steps(env: VkHexEnv, periods: int, warmup_seconds: float) -> tuple[int, int]:
    """(warm-up ticks, total ticks): a warm-up, then ``periods`` whole gait cycles.

    A rollout is whole policy decisions (``env.ticks_per_step`` ticks each), so the
    warm-up is the requested one stretched by less than one decision to make the total a
    whole number of decisions; the measured window is always exactly the cycles.
    """
    per = int(round(env.config.gait.cycle_time / env.tick_dt))
    asked = int(round(warmup_seconds / env.tick_dt))
    if asked > periods * per:
        # vkhex.sim.rollout clips the warm-up to half the rollout; keep the window exact.
        raise ValueError(
            f"--warmup {warmup_seconds} s is longer than the {periods} measured cycles"
        )
    total = -(-(asked + periods * per) // env.ticks_per_step) * env.ticks_per_step
    warmup = total - periods * per
    if warmup > total // 2:
        raise ValueError(
            f"--warmup {warmup_seconds} s, stretched to whole decisions ({warmup * env.tick_dt:g}"
            f" s), is longer than the {periods} measured cycles"
        )
    return warmup, total


def run_one(
    name: str,
    args: argparse.Namespace,
    base: ml_collections.ConfigDict | None,
) -> tuple[list[dict[str, Any]], VkHexEnv, float]:
    """Rows (one per speed) of a rhythmic gait, or of the policy when name == POLICY."""
    t0 = time.perf_counter()
    seeds = tuple(range(args.seed, args.seed + args.repeats))
    initial = None if name == POLICY else name
    env = VkHexEnv(rollout.eval_config(args.randomize, initial_gait=initial, base=base))
    warmup, ticks = window_steps(env, args.periods, args.warmup)
    warmup_s = warmup * env.tick_dt
    steps = ticks // env.ticks_per_step
    if name == POLICY:
        run = rollout.make_rollout(env, _load_policy(args.policy), steps, randomize=args.randomize)
        rows = rollout.sweep_policy(env, run, args.speeds, seeds=seeds, warmup_seconds=warmup_s)
    else:
        run = rollout.make_rollout(env, None, steps, randomize=args.randomize)
        rows = rollout.sweep_speeds(
            env, run, name, args.speeds, seeds=seeds, warmup_seconds=warmup_s
        )
    for row in rows:
        row["status"] = rollout.speed_status(row, args.tolerance)
    return rows, env, time.perf_counter() - t0


def lowest_cot(results: dict[str, list[dict[str, Any]]], speeds: Sequence[float]) -> list:
    """Per speed: the gait of lowest mean CoT among those with status "ok" (None if none)."""
    out = []
    for i, v in enumerate(speeds):
        ok = {n: rows[i]["cot"] for n, rows in results.items() if rows[i]["status"] == "ok"}
        ok = {n: c for n, c in ok.items() if c is not None}
        best = min(ok, key=ok.get) if ok else None
        out.append({"cmd": float(v), "gait": best, "cot": ok.get(best)})
    return out


def _row_at(rows: Sequence[dict[str, Any]], v: float) -> dict[str, Any] | None:
    return next((r for r in rows if abs(r["cmd"] - v) < 1e-9), None)


def cot_at_speed(
    rows: Sequence[dict[str, Any]], speed: float, extrapolate: bool = True
) -> float | None:
    """A gait's CoT at a measured speed: its rows' (mean speed, mean CoT) points, log-log
    linear between the two that bracket ``speed`` (beyond its fastest or slowest point, from
    the two nearest; None there when not ``extrapolate``). Rows that fell, were not run or
    have no CoT are not points; None with fewer than two points or a speed <= 0.

    Why log-log: a gait's CoT falls roughly as a power of its speed (power rises slower
    than speed), so a straight line there bends least between commands 0.1 m/s apart."""
    pts = sorted(
        (float(r["mean_speed"]), float(r["cot"]))
        for r in rows
        if r.get("status") not in ("fell", "step_too_long", "not_run")
        and r.get("cot") is not None
        and r.get("mean_speed") is not None
        and r["mean_speed"] > 0
        and r["cot"] > 0
    )
    if len(pts) < 2 or speed <= 0:
        return None
    if not extrapolate and not pts[0][0] <= speed <= pts[-1][0]:
        return None
    i = int(np.searchsorted([v for v, _ in pts], speed))
    i = min(max(i, 1), len(pts) - 1)
    (v0, c0), (v1, c1) = pts[i - 1], pts[i]
    if v1 <= v0:
        return None
    t = (np.log(speed) - np.log(v0)) / (np.log(v1) - np.log(v0))
    return float(np.exp(np.log(c0) + t * (np.log(c1) - np.log(c0))))


def policy_vs_gaits(
    results: dict[str, list[dict[str, Any]]], speeds: Sequence[float], policy: str = POLICY
) -> list[dict[str, Any]]:
    """Per speed: the policy's CoT against every rhythmic gait's (the report's CoT criterion).

    results: {name: sweep rows with "status"} (``run_one``'s rows), ``policy`` among them.
    Per speed v: cmd; entries {name: {cot, cot_sd, mean_speed, status}}; tracking, the
    rhythmic gaits with status "ok" and a CoT at that command; best_gait and best_cot, the
    lowest of them (None if none tracks); ratio, the policy's mean CoT over best_cot;
    at_or_below: the policy tracks (status "ok") and its mean CoT is at or below the mean
    CoT of every rhythmic gait that tracks (True when it tracks and no rhythmic gait does).

    The same at matched speed (the report's CoT criterion): a command only matches
    speeds to within the tracking tolerance, and a gait's CoT falls with its speed, so a
    policy walking 5 % slower than a tripod at the same command would be charged for its
    tracking, not its energy. matched: {gait: its CoT at the policy's measured mean speed}
    (``cot_at_speed`` over that gait's rows at every command) for every gait that can walk
    that speed: those in tracking (a gait without two points keeps its CoT at the command)
    and those whose measured speeds at other commands bracket it without a fall (a wave
    that walks 0.085 m/s at a 0.1 command, 15 % slow, and 0.19 at 0.2 walks a policy's
    0.11 at some command between); matched_best_gait, matched_ratio (the policy's CoT over
    the lowest of them) and at_or_below_matched (the policy tracks and is at or below every
    one of them).
    """
    out = []
    for v in speeds:
        entries = {}
        for name, rows in results.items():
            r = _row_at(rows, v)
            if r is None:
                continue
            entries[name] = {
                "cot": r.get("cot"),
                "cot_sd": r.get("cot_sd"),
                "mean_speed": r.get("mean_speed"),
                "status": r["status"],
            }
        mine = entries.get(policy, {"cot": None, "status": "not_run"})
        tracking = {
            n: e["cot"]
            for n, e in entries.items()
            if n != policy and e["status"] == "ok" and e["cot"] is not None
        }
        best = min(tracking, key=tracking.get) if tracking else None
        ok = mine["status"] == "ok" and mine["cot"] is not None
        matched = {}
        if ok:
            for n in results:
                if n == policy:
                    continue
                c = cot_at_speed(results[n], mine["mean_speed"], extrapolate=n in tracking)
                if n in tracking:
                    matched[n] = tracking[n] if c is None else c
                elif c is not None:
                    matched[n] = c
        best_m = min(matched, key=matched.get) if matched else None
        out.append(
            {
                "cmd": float(v),
                "entries": entries,
                "tracking": sorted(tracking),
                "best_gait": best,
                "best_cot": tracking.get(best),
                "ratio": mine["cot"] / tracking[best] if ok and best else None,
                "at_or_below": ok and all(mine["cot"] <= c for c in tracking.values()),
                "matched": matched,
                "matched_best_gait": best_m,
                "matched_ratio": mine["cot"] / matched[best_m] if ok and best_m else None,
                "at_or_below_matched": ok and all(mine["cot"] <= c for c in matched.values()),
            }
        )
    return out


def plot(results: dict[str, list[dict[str, Any]]], path: str | pathlib.Path, title: str) -> None:
    """(a) mean CoT ± S.D. and (b) its S.D. vs commanded speed; "ok" speeds only."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_m, ax_s) = plt.subplots(1, 2, figsize=(11.0, 4.0), dpi=100)
    for name, rows in results.items():
        ok = [r for r in rows if r["status"] == "ok" and r["cot"] is not None]
        label = "RL policy" if name == POLICY else name
        if not ok:
            ax_m.plot([], [], "o-", label=f"{label} (no speed reached)")
            continue
        v = [r["cmd"] for r in ok]
        (line,) = ax_m.plot(v, [r["cot"] for r in ok], "o-", label=label)
        ax_m.errorbar(
            v,
            [r["cot"] for r in ok],
            yerr=[r["cot_sd"] for r in ok],
            fmt="none",
            ecolor=line.get_color(),
            capsize=3,
        )
        ax_s.plot(v, [r["cot_sd"] for r in ok], "o-", color=line.get_color(), label=label)
    for ax, what in ((ax_m, "mean CoT"), (ax_s, "S.D. of CoT")):
        ax.set_xlabel("commanded speed (m/s)")
        ax.set_ylabel(what)
    ax_m.legend(fontsize="small")
    ax_m.set_title("(a) " + title, fontsize="medium")
    ax_s.set_title("(b) S.D. over repeats", fontsize="medium")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _table(name: str, rows: list[dict[str, Any]]) -> str:
    lines = [f"{name}", "  cmd    speed   CoT     sd      status"]
    for r in rows:
        if r["status"] == "step_too_long":
            lines.append(f"  {r['cmd']:.3f}  -       -       -       step_too_long")
            continue
        cot = "   inf" if r["cot"] is None else f"{r['cot']:6.3f}"
        sd = "   -  " if r["cot_sd"] is None else f"{r['cot_sd']:6.3f}"
        lines.append(f"  {r['cmd']:.3f}  {r['mean_speed']:.3f}  {cot}  {sd}  {r['status']}")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    args = parse_args(argv)
    base = base_config(args.policy)
    names = ([POLICY] if args.policy else []) + list(args.gaits)
    out: dict[str, Any] = {
        "policy": args.policy,
        "speeds": args.speeds,
        "periods": args.periods,
        "repeats": args.repeats,
        "seeds": list(range(args.seed, args.seed + args.repeats)),
        "randomize": bool(args.randomize),
        "tolerance": args.tolerance,
        "results": {},
        "seconds": {},
    }
    for name in names:
        try:
            rows, env, seconds = run_one(name, args, base)
        except ValueError as e:
            raise SystemExit(str(e)) from e
        out["results"][name] = rows
        out["seconds"][name] = seconds
        out.update(
            cycle_time=float(env.config.gait.cycle_time),
            warmup_seconds=window_steps(env, args.periods, args.warmup)[0] * env.tick_dt,
            decision_seconds=env.dt,
            window_seconds=args.periods * float(env.config.gait.cycle_time),
            gait_config=env.config.gait.to_dict(),
        )
        print(_table(name, rows) + f"\n  ({seconds:.0f} s)", flush=True)
        if args.json:
            pathlib.Path(args.json).write_text(json.dumps(rollout.json_safe(out), indent=2))
    out["lowest_cot"] = lowest_cot(out["results"], args.speeds)
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(rollout.json_safe(out), indent=2))
    if args.plot:
        mode = "randomized" if args.randomize else "nominal"
        title = f"CoT over {args.periods} cycles, {args.repeats} repeats, {mode}"
        plot(out["results"], args.plot, title)
    return out


if __name__ == "__main__":
    main()
