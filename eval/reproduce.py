"""One report of a trained policy against the paper's claims.

    python -m eval.reproduce RUN_DIR [RUN_DIR ...] --out DIR [--quick] [--curves RUN_DIR ...]
    python -m eval.reproduce --out DIR --rerender   # criteria again, from DIR/results.json

Writes DIR/results.json first, then DIR/report.md rendered from that file alone (every
number in the report is read from results.json), and the figures ramp_phase.png (Figs.
9-10), duty_speed.png, cot_nominal.png / cot_randomized.png (Fig. 11, mean +- S.D.) and
learning_curves.png (Fig. 8). ``--quick`` shrinks every size (2 speeds, 1 repeat, 1
measured gait cycle, a short ramp, the nominal and randomized conditions only) for
tests: its numbers say nothing about the policy.

The first RUN_DIR is the policy evaluated (its newest good checkpoint), on its run's own
env config (planner, controller, decision clock: ``vkhex.sim.rollout.eval_config(base=
...)``), starting in the gait its first action asks for (``initial_gait`` "action").
Every RUN_DIR and every ``--curves`` RUN_DIR is a learning curve of Fig. 8.

- Conditions (``CONDITIONS``): nominal (nominal model, no noise, no pushes),
  randomized (Table 3 model, Table 4 noise and §4.1 pushes, as in training) and, for
  robustness, each of the three alone and a stronger push. In each, the policy runs
  every speed of ``Settings.speeds`` (+x, constant command) ``repeats`` times; under
  nominal and randomized the three rhythmic gaits run beside it in the same batch (one
  compilation per condition; rollout (speed, seed) meets the same Table 3 model for
  every gait). A rollout is a warm-up of ``warmup_seconds`` (stretched to whole
  decisions) and ``periods`` gait cycles, the window that speed, CoT and duty are
  measured over (``eval.cot_compare.window_steps``). A rhythmic gait is its fixed
  action (``vkhex.sim.rollout.rhythmic_action``); under initial_gait "action" that
  starts the robot in the gait itself: measured against initial_gait = the gait's name
  (all three gaits, nominal and randomized), qpos, power, speed and falls are
  bit-identical; only the duty the planner holds before each leg's first lift-off and
  the first decision's action-rate reward differ.
- Tracking: per speed, the mean speed along the command within
  ``tolerance`` of it and no fall in any repeat (``vkhex.sim.rollout.tracks``).
- Ramp (Figs. 9-10): the command ramps ``ramp_start`` -> ``ramp_top`` m/s over
  ``ramp_seconds`` on the nominal model (``eval.gait_transition``); per gait cycle the
  duty, offsets and nearest rhythmic gait (``vkhex.sim.rollout.gait_cycles``).
- CoT (Fig. 11): per speed of ``cot_speeds``, the policy is counted
  when it tracks and its mean CoT is at or below that of every rhythmic gait that
  can walk the policy's measured speed (it tracks at that command, or its speeds at
  other commands bracket it), each gait's CoT taken at that speed (matched speed:
  log-log between the gait's measured points, ``eval.cot_compare.policy_vs_gaits``); the
  claim needs ``cot_fraction`` of the speeds (4 of 5), nominal and randomized. The count
  at the same command (each gait at its own speed) is reported beside it.
- Learning curves (Fig. 8): evaluation return, mean +- S.D. over seeds per algorithm,
  vs env steps and vs training wall seconds (``eval.learning_curves``); the report
  names the algorithms and seeds missing from 4 x ``num_seeds``. An algorithm learns
  when every one of its runs walks: its newest checkpoint tracks ``walk_speeds`` (on and
  between the grid points) on randomized models, ``repeats`` seeds each, no fall
  (``eval.track.track_runs``, the README's test of learning to walk; runs that differ only
  in their seed share one compilation). A rising return alone is reported, not counted.

``derive`` computes every table and verdict from the measured numbers in results.json
(rows, cycles, curves); ``render`` writes report.md from results.json.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import dataclasses
import functools
import json
import math
import os
import pathlib
import platform
import shlex
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from eval import cot_compare, gait_transition, learning_curves
from vkhex.learn import experiment
from vkhex.robot import gait
from vkhex.sim import rollout

SCHEMA = "vkhex.reproduce/1"
POLICY = cot_compare.POLICY
GAITS = tuple(gait.RHYTHMIC_GAITS)
FIGURES = {
    "ramp_phase": "ramp_phase.png",
    "duty_speed": "duty_speed.png",
    "cot_nominal": "cot_nominal.png",
    "cot_randomized": "cot_randomized.png",
    "learning_curves": "learning_curves.png",
}
# Conditions the CoT comparison and the tracking table use (the rhythmic gaits run there).
COMPARED = ("nominal", "randomized")


@dataclasses.dataclass(frozen=True)
class Condition:
    """An evaluation condition: which of Table 3 / Table 4 / §4.1 are on."""

    description: str
    randomization: bool = False
    noise: bool = False
    push: bool = False
    push_scale: float = 1.0  # x the run's push.max_force


CONDITIONS: dict[str, Condition] = {
    "nominal": Condition("nominal model, no sensor noise, no pushes"),
    "randomized": Condition(
        "Table 3 model, Table 4 noise and §4.1 pushes (training conditions)", True, True, True
    ),
    "model": Condition("Table 3 model only", randomization=True),
    "noise": Condition("Table 4 sensor noise only (nominal model)", noise=True),
    "pushes": Condition("§4.1 pushes only (nominal model)", push=True),
    "strong_pushes": Condition(
        "Table 3 model, Table 4 noise, pushes 3 x stronger", True, True, True, 3.0
    ),
}


@dataclasses.dataclass(frozen=True)
class Settings:
    """Sizes of a report (``QUICK``: a test's)."""

    speeds: tuple[float, ...] = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6)  # tracking, m/s
    cot_speeds: tuple[float, ...] = (0.1, 0.2, 0.3, 0.4, 0.5)  # CoT criterion, m/s
    repeats: int = 3  # seeds 0 .. repeats - 1 per speed
    periods: int = 10  # gait cycles measured (paper §4.4)
    warmup_seconds: float = 2.0
    tolerance: float = 0.15  # relative speed error that still tracks
    cot_fraction: float = 0.8  # of cot_speeds (issue 12 item 4: 4 of 5)
    conditions: tuple[str, ...] = tuple(CONDITIONS)
    ramp_start: float = 0.0  # m/s
    ramp_top: float = 0.6  # m/s (paper §4.3)
    ramp_seconds: float = 6.0
    ramp_total_seconds: float = 8.0
    num_seeds: int = 3  # learning-curve seeds wanted per algorithm
    percent: float = 90.0  # learning_curves.summarize_curve
    final_window: int = 3
    # Fig. 8's "learns" is the README's walking test on each curve run's newest checkpoint:
    # walks (tracks within ``tolerance``, no fall) on randomized models at every one of
    # these speeds, on and between the grid points, ``repeats`` seeds each (eval.track).
    walk_speeds: tuple[float, ...] = tuple(round(0.1 + 0.05 * k, 2) for k in range(11))
    walk_seconds: float = 8.0  # eval.track's default rollout ...
    walk_warmup_seconds: float = 2.0  # ... measured after its default warm-up


QUICK = Settings(
    speeds=(0.2, 0.4),
    cot_speeds=(0.2, 0.4),
    repeats=1,
    periods=1,
    warmup_seconds=0.35,
    conditions=COMPARED,
    ramp_seconds=1.0,
    ramp_total_seconds=1.4,
    walk_speeds=(0.3,),
    walk_seconds=1.0,
    walk_warmup_seconds=0.35,
)


# ------------------------------------------------------------------ measuring
def condition_config(env_config: dict[str, Any], name: str) -> Any:
    """The run's env config under condition ``name``, constant command, initial gait "action"."""
    import ml_collections

    from vkhex.sim import env as env_lib

    c = CONDITIONS[name]
    base = env_lib.complete_config(ml_collections.ConfigDict(env_config))
    base.command.mode = "constant"
    cfg = rollout.eval_config(False, initial_gait="action", base=base)
    cfg.randomization.enabled = c.randomization
    cfg.noise.enabled = c.noise
    cfg.push.enabled = c.push
    cfg.push.max_force = float(cfg.push.max_force) * c.push_scale
    return cfg


def _policy(run_dir: str) -> tuple[dict[str, Any], Any, Any, int]:
    """(config record, apply(params, obs), params, checkpoint step) of a run."""
    from vkhex.learn import policy

    record = experiment.read_config(run_dir)
    nets, like = policy.policy_networks(record)
    step, params = policy.restore_policy_step(run_dir, like)
    return record, policy.policy_apply(record, nets), params, int(step)


def condition_rollout(
    record: dict[str, Any], name: str, apply: Any, periods: int, warmup_seconds: float
) -> tuple[Any, Any, int, int]:
    """(env, its batched policy rollout, warm-up ticks, total ticks) of a run's env under
    condition ``name``, sized for a warm-up and ``periods`` whole gait cycles
    (``eval.cot_compare.window_steps``)."""
    from vkhex.sim.env import VkHexEnv

    cfg = condition_config(record["env"], name)
    env = VkHexEnv(cfg)
    warmup, ticks = cot_compare.window_steps(env, periods, warmup_seconds)
    randomize = bool(cfg.randomization.enabled)
    run = rollout.make_rollout(env, apply, ticks // env.ticks_per_step, randomize=randomize)
    return env, run, warmup, ticks


def measure_condition(
    name: str, record: dict[str, Any], apply: Any, params: Any, s: Settings
) -> dict[str, Any]:
    """The policy (and under ``COMPARED`` the rhythmic gaits) at every speed, one call."""
    t0 = time.perf_counter()
    env, run, warmup, ticks = condition_rollout(record, name, apply, s.periods, s.warmup_seconds)
    entries: dict[str, Any] = {POLICY: None}
    if name in COMPARED:
        entries.update({g: (lambda v, g=g: rollout.rhythmic_action(env, g, v)) for g in GAITS})
    rows = rollout.sweep_many(
        env,
        run,
        s.speeds,
        entries,
        seeds=tuple(range(s.repeats)),
        warmup_seconds=warmup * env.tick_dt,
        params=params,
    )
    c = CONDITIONS[name]
    return {
        "description": c.description,
        "randomization": c.randomization,
        "noise": c.noise,
        "push": c.push,
        "push_max_force": float(env.config.push.max_force),
        "warmup_seconds": warmup * env.tick_dt,
        "window_seconds": (ticks - warmup) * env.tick_dt,
        "cycle_time": float(env.config.gait.cycle_time),
        "decision_seconds": env.dt,
        "rows": rows,
        "wall_seconds": time.perf_counter() - t0,
    }


def measure_ramp(
    record: dict[str, Any], apply: Any, params: Any, s: Settings
) -> tuple[dict[str, Any], Callable[[pathlib.Path], None]]:
    """The speed ramp on the nominal model (``eval.gait_transition``): (its report, a
    function drawing its phase figure to a path)."""
    import jax
    import jax.numpy as jp

    from vkhex.sim.env import VkHexEnv

    t0 = time.perf_counter()
    cfg = gait_transition.ramp_config(
        record["env"], s.ramp_start, s.ramp_top, s.ramp_seconds, False, initial_gait="action"
    )
    env = VkHexEnv(cfg)
    decisions = rollout.num_decisions(env, s.ramp_total_seconds)
    run = rollout.make_rollout(env, apply, decisions)
    command = jp.array([[s.ramp_top, 0.0, 0.0]], jp.float32)
    traj = jax.tree.map(np.asarray, run(rollout.rollout_keys(0, 1), command, params=params))
    cycle = float(cfg.gait.cycle_time)
    report = gait_transition.transition_report(traj, env.tick_dt, cycle)
    title = (
        f"{record.get('algorithm')} policy, command {s.ramp_start:.2f} -> {s.ramp_top:.2f} m/s"
        f" over {s.ramp_seconds:g} s"
        + (f", fell at {report['fall_time']:.2f} s" if report["fell"] else "")
    )
    report.pop("series")

    def draw(path: pathlib.Path) -> None:
        gait_transition.plot(traj, report, env.tick_dt, path, title)

    return {
        "start": s.ramp_start,
        "top": s.ramp_top,
        "ramp_seconds": s.ramp_seconds,
        "seconds": decisions * env.dt,
        "decisions": decisions,
        "cycle_time": cycle,
        "match_radius": rollout.gait_match_radius(),
        **report,
        "wall_seconds": time.perf_counter() - t0,
    }, draw


def measure_walking(run_dirs: Sequence[str], s: Settings) -> dict[str, Any]:
    """The walking test of each run (``eval.track.track_runs``, randomized, seeds 0 ..
    repeats - 1 at ``walk_speeds``): run_dir -> {step, walks, rows (cmd, mean_speed,
    fell_fraction, tracks)} or {why} when its policy can't be read."""
    from eval import track

    found = track.track_runs(
        run_dirs,
        s.walk_speeds,
        s.walk_seconds,
        True,
        range(s.repeats),
        s.tolerance,
        s.walk_warmup_seconds,
    )
    keep = ("cmd", "mean_speed", "fell_fraction", "tracks")
    out = {}
    for f in found:
        if "rows" in f:
            f["rows"] = [{k: row.get(k) for k in keep} for row in f["rows"]]
        out[f.pop("run_dir")] = f
    return out


def load_curves(run_dirs: Sequence[str], s: Settings) -> dict[str, Any]:
    """Each run's evaluation curve (``eval.learning_curves.load_run``); unreadable runs
    are listed with the reason."""
    runs, unreadable = [], []
    for d in run_dirs:
        try:
            r = learning_curves.load_run(d, s.percent, s.final_window)
        except (FileNotFoundError, KeyError, ValueError) as e:
            unreadable.append({"run_dir": str(d), "why": str(e)})
            continue
        c = r["curve"]
        r["curve"] = {k: c[k] for k in ("steps", "episode_reward", "wall_seconds")}
        if not c["steps"]:
            why = "metrics.jsonl holds no evaluation"
            if r.get("algorithm") == "ppo":
                why += " (PPO with run_evals=False, the fast preset's: --agent.run_evals=True)"
            unreadable.append({"run_dir": str(d), "why": why})
            continue
        runs.append(r)
    return {"runs": runs, "unreadable": unreadable}


def _timed(fn: Callable[..., Any], *args: Any) -> tuple[Any, float]:
    """(fn(*args), its wall seconds)."""
    t0 = time.perf_counter()
    return fn(*args), time.perf_counter() - t0


def machine() -> dict[str, Any]:
    """Where this report ran: the JAX backend and device kind (the card), CPUs, versions."""
    import jax

    return {
        "backend": jax.default_backend(),
        "device_kind": jax.devices()[0].device_kind,
        "num_devices": jax.device_count(),
        "cpu_count": os.cpu_count(),
        "platform": platform.platform(),
        "versions": experiment.versions(),
        "git_commit": experiment.git_commit(),
    }


def run_info(run_dir: str, record: dict[str, Any], step: int) -> dict[str, Any]:
    """What the policy's run was: algorithm, preset, seed, priors, checkpoint, its card."""
    agent = record.get("agent") or {}
    return {
        "run_dir": str(run_dir),
        "algorithm": record.get("algorithm"),
        "preset": record.get("preset"),
        "seed": agent.get("seed"),
        "num_envs": agent.get("num_envs"),
        "num_timesteps": agent.get("num_timesteps"),
        "priors": learning_curves.priors(record),
        "checkpoint_step": step,
        "trained_on": (record.get("versions") or {}).get("device"),
        "git_commit": record.get("git_commit"),
    }


def measure(
    run_dirs: Sequence[str],
    curves: Sequence[str],
    out: pathlib.Path,
    s: Settings,
    quick: bool,
    command: str,
    jobs: int = 1,
) -> dict[str, Any]:
    """Every measurement of the report (no derived table or verdict: see ``derive``).

    The conditions and the ramp are independent compilations: ``jobs`` threads run them
    side by side (XLA compiles and runs outside Python's lock, so compilations overlap),
    and each one's wall time then includes waiting for the others' share of the CPU.
    """
    t0 = time.perf_counter()
    record, apply, params, step = _policy(run_dirs[0])
    t_curves = time.perf_counter()
    curve_runs = load_curves(list(dict.fromkeys([*run_dirs, *curves])), s)
    wall = {"curves": time.perf_counter() - t_curves}
    tasks: dict[str, Callable[[], Any]] = {
        name: functools.partial(measure_condition, name, record, apply, params, s)
        for name in s.conditions
    }
    # The comparisons (the biggest batches) and the ramp first.
    order = [n for n in s.conditions if n in COMPARED] + ["ramp"]
    tasks["ramp"] = functools.partial(measure_ramp, record, apply, params, s)
    if curve_runs["runs"]:
        order.append("walking")
        tasks["walking"] = functools.partial(
            _timed, measure_walking, [r["run_dir"] for r in curve_runs["runs"]], s
        )
    order += [n for n in s.conditions if n not in order]
    done: dict[str, Any] = {}
    with concurrent.futures.ThreadPoolExecutor(max(1, jobs)) as pool:
        futures = {pool.submit(tasks[n]): n for n in order}
        for fut in concurrent.futures.as_completed(futures):
            done[futures[fut]] = fut.result()
            print(f"{futures[fut]}: done at {time.perf_counter() - t0:.0f} s", flush=True)
    ramp, draw = done.pop("ramp")
    draw(out / FIGURES["ramp_phase"])
    conditions = {n: done[n] for n in s.conditions}
    wall.update({n: c["wall_seconds"] for n, c in conditions.items()}, ramp=ramp["wall_seconds"])
    if "walking" in done:
        walking, wall["walking"] = done.pop("walking")
        for r in curve_runs["runs"]:
            r["walking"] = walking[r["run_dir"]]
    first = next(iter(conditions.values()))
    return {
        "schema": SCHEMA,
        "command": command,
        "quick": quick,
        "settings": {
            **dataclasses.asdict(s),
            "seeds": list(range(s.repeats)),
            "gaits": list(GAITS),
            "rhythmic_duty": {g: gait.RHYTHMIC_GAITS[g][0] for g in GAITS},
            "cycle_time": first["cycle_time"],
            "decision_seconds": first["decision_seconds"],
            "warmup_seconds_actual": first["warmup_seconds"],
            "window_seconds": first["window_seconds"],
        },
        "machine": machine(),
        "run": run_info(run_dirs[0], record, step),
        "conditions": conditions,
        "ramp": ramp,
        "learning_curves": curve_runs,
        "wall_seconds": {**wall, "total": time.perf_counter() - t0},
        "jobs": jobs,
        "figures": {},
    }


# ------------------------------------------------------------------ deriving
def _slope(x: Sequence[float], y: Sequence[float]) -> float | None:
    """Least-squares slope dy/dx (None with fewer than 2 distinct x)."""
    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    if x.size < 2 or np.ptp(x) == 0:
        return None
    return float(np.polyfit(x, y, 1)[0])


def tracking_table(rows: Sequence[dict[str, Any]], tolerance: float) -> dict[str, Any]:
    """The policy's per-speed tracking: speed, its error, falls, duty, CoT, tracks."""
    table = []
    for r in rows:
        speed = r.get("mean_speed")
        table.append(
            {
                "cmd": r["cmd"],
                "mean_speed": speed,
                "mean_speed_sd": r.get("mean_speed_sd"),
                "error": None if speed is None else (speed - r["cmd"]) / r["cmd"],
                "fell_fraction": r.get("fell_fraction"),
                "fall_reasons": r.get("fall_reasons", []),
                "duty_factor": r.get("duty_factor"),
                "cot": r.get("cot"),
                "tracks": rollout.tracks(r, tolerance),
            }
        )
    return {
        "rows": table,
        "num_tracked": sum(t["tracks"] for t in table),
        "num_fell": sum(bool(t["fell_fraction"]) for t in table),
        "num_speeds": len(table),
        "walks": bool(table) and all(t["tracks"] for t in table),
    }


def cot_section(rows: dict[str, list[dict[str, Any]]], s: Settings) -> dict[str, Any]:
    """CoT of the policy and the rhythmic gaits at ``cot_speeds`` (statuses from numbers)."""
    results = {
        n: [{**r, "status": rollout.speed_status(r, s.tolerance)} for r in rs]
        for n, rs in rows.items()
    }
    comparison = cot_compare.policy_vs_gaits(results, s.cot_speeds)
    needed = math.ceil(s.cot_fraction * len(s.cot_speeds) - 1e-9)
    count = sum(bool(c["at_or_below_matched"]) for c in comparison)
    return {
        "comparison": comparison,
        "count": count,  # at matched speed: the criterion
        "count_command": sum(bool(c["at_or_below"]) for c in comparison),
        "num_speeds": len(comparison),
        "needed": needed,
        "pass": count >= needed,
    }


def ramp_section(ramp: dict[str, Any]) -> dict[str, Any]:
    """The ramp's gait sequence, from each cycle's duty and offsets: the nearest rhythmic
    gait (recomputed), whether it never steps back wave -> quadruped -> tripod, where it
    starts and ends, and the duty-vs-command slope, over the cycles before any fall."""
    cycles = []
    for c in ramp["cycles"]:
        name, dist, _ = rollout.nearest_gait(c["duty"], c["offsets"])
        cycles.append({**c, "nearest_gait": name, "distance": dist})
    upright = [c for c in cycles if not c["fell"]]
    ranks = [gait_transition.GAIT_ORDER.index(c["nearest_gait"]) for c in upright]
    sequence = gait_transition.label_runs(upright)
    names = [g["gait"] for g in sequence]
    return {
        "cycles": cycles,
        "num_cycles": len(cycles),
        "num_upright": len(upright),
        "fell": bool(ramp["fell"]),
        "fall_time": ramp.get("fall_time"),
        "sequence": sequence,
        "monotone": all(b >= a for a, b in zip(ranks, ranks[1:], strict=False)),
        "num_gaits": len(set(names)),
        "first_gait": names[0] if names else None,
        "last_gait": names[-1] if names else None,
        "duty_slope": _slope([c["command"] for c in upright], [c["duty"] for c in upright]),
    }


def learning_section(curves: dict[str, Any], s: Settings) -> dict[str, Any]:
    """Fig. 8's groups (``eval.learning_curves.group_by_algorithm``), what is missing, and
    per algorithm how many runs' newest checkpoints walk (``measure_walking``): num_walking
    of num_tested; walks when every run of it was tested and walks."""
    grouped = learning_curves.group_by_algorithm(curves["runs"], num_seeds=s.num_seeds)
    groups = grouped["algorithms"]
    for algo, g in groups.items():
        mine = [r for r in curves["runs"] if r["algorithm"] == algo]
        tested = [r["walking"] for r in mine if "walks" in r.get("walking", {})]
        g["num_tested"] = len(tested)
        g["num_walking"] = sum(bool(w["walks"]) for w in tested)
        g["walks"] = bool(mine) and g["num_walking"] == len(mine)
    return {
        **grouped,
        "complete": not grouped["missing"]["algorithms"] and not grouped["missing"]["seeds"],
        "from_scratch": all(not g["priors"] for g in groups.values()),
        "all_improved": bool(groups) and all(g["improved"] for g in groups.values()),
        "all_walk": bool(groups) and all(g["walks"] for g in groups.values()),
    }


def settings_from(saved: dict[str, Any]) -> Settings:
    """The ``Settings`` recorded in results.json's settings (a field a report from before
    it existed lacks takes its default)."""
    fields = {f.name: saved[f.name] for f in dataclasses.fields(Settings) if f.name in saved}
    for k in ("speeds", "cot_speeds", "conditions", "walk_speeds"):
        if k in fields:
            fields[k] = tuple(fields[k])
    return Settings(**fields)


def derive(results: dict[str, Any]) -> dict[str, Any]:
    """Every table and verdict of the report, computed from the measured numbers of
    ``measure``'s results (condition rows, ramp cycles, learning curves) alone."""
    s = settings_from(results["settings"])
    conds = results["conditions"]
    tracking = {
        m: tracking_table(conds[m]["rows"][POLICY], s.tolerance) for m in COMPARED if m in conds
    }
    robustness = {
        n: {"description": c["description"], **tracking_table(c["rows"][POLICY], s.tolerance)}
        for n, c in conds.items()
    }
    for r in robustness.values():
        r.pop("rows")
    cot = {m: cot_section(conds[m]["rows"], s) for m in COMPARED if m in conds}
    ramp = ramp_section(results["ramp"])
    duty = {
        "constant": [
            {"cmd": r["cmd"], "duty": r["duty_factor"]}
            for r in tracking.get("nominal", {}).get("rows", [])
        ],
        "ramp": [
            {"command": c["command"], "duty": c["duty"], "nearest_gait": c["nearest_gait"]}
            for c in ramp["cycles"]
            if not c["fell"]
        ],
    }
    const = [d for d in duty["constant"] if d["duty"] is not None]
    duty["slope_constant"] = _slope([d["cmd"] for d in const], [d["duty"] for d in const])
    duty["slope_ramp"] = ramp["duty_slope"]
    learning = learning_section(results["learning_curves"], s)
    verdicts = {
        "gait_transition": {
            "claim": "the gait moves from wave-like to tripod-like as the speed rises (Figs. 9-10)",
            "reproduces": bool(
                not ramp["fell"]
                and ramp["monotone"]
                and ramp["first_gait"] == "wave"
                and ramp["last_gait"] == "tripod"
            ),
            "changes_with_speed": bool(ramp["monotone"] and ramp["num_gaits"] >= 2),
        },
        "cot": {
            "claim": "CoT at or below every rhythmic gait that can walk its speed (Fig. 11)",
            "reproduces": bool(cot) and all(c["pass"] for c in cot.values()),
        },
        "tracking": {
            "claim": "walks every speed within the tolerance, no falls",
            "reproduces": bool(tracking) and all(t["walks"] for t in tracking.values()),
        },
        "learning_curves": {
            "claim": "all four algorithms learn to walk from scratch (Fig. 8)",
            "reproduces": bool(
                learning["complete"] and learning["from_scratch"] and learning["all_walk"]
            ),
        },
        "robustness": {
            "claim": "walks under randomization, noise and pushes",
            "reproduces": bool(robustness) and all(r["walks"] for r in robustness.values()),
        },
    }
    return {
        "tracking": tracking,
        "ramp_summary": ramp,
        "duty_vs_speed": duty,
        "cot": cot,
        "robustness": robustness,
        "learning": learning,
        "verdicts": verdicts,
    }


DERIVED = ("tracking", "ramp_summary", "duty_vs_speed", "cot", "robustness", "learning", "verdicts")


# ------------------------------------------------------------------ figures
def plot_duty(results: dict[str, Any], path: pathlib.Path) -> None:
    """Duty factor P_swing vs commanded speed: the constant-speed sweep (nominal), the
    ramp's cycles (coloured by nearest rhythmic gait) and the rhythmic gaits' duties."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    duty = results["duty_vs_speed"]
    fig, ax = plt.subplots(figsize=(6.5, 4.0), dpi=100)
    colors = {"wave": "tab:blue", "quadruped": "tab:orange", "tripod": "tab:green"}
    for g, p in results["settings"]["rhythmic_duty"].items():
        ax.axhline(p, color=colors.get(g, "grey"), ls="--", lw=0.8, label=f"{g} ({p:.2f})")
    const = [d for d in duty["constant"] if d["duty"] is not None]
    if const:
        x, y = [d["cmd"] for d in const], [d["duty"] for d in const]
        ax.plot(x, y, "ko-", label="constant command, nominal")
    for g in GAITS:
        mine = [d for d in duty["ramp"] if d["nearest_gait"] == g]
        if mine:
            ax.scatter(
                [d["command"] for d in mine],
                [d["duty"] for d in mine],
                color=colors.get(g),
                marker="s",
                label=f"ramp cycle, {g}-like",
            )
    ax.set_xlabel("commanded speed (m/s)")
    ax.set_ylabel("duty factor P_swing")
    ax.legend(fontsize="x-small")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def write_figures(results: dict[str, Any], out: pathlib.Path) -> dict[str, str]:
    """The figures drawn from results (the ramp's phase plot is drawn while measuring)."""
    figures = {}
    if (out / FIGURES["ramp_phase"]).exists():
        figures["ramp_phase"] = FIGURES["ramp_phase"]
    plot_duty(results, out / FIGURES["duty_speed"])
    figures["duty_speed"] = FIGURES["duty_speed"]
    s = results["settings"]
    for mode in results["cot"]:
        rows = results["conditions"][mode]["rows"]
        with_status = {
            n: [{**r, "status": rollout.speed_status(r, s["tolerance"])} for r in rs]
            for n, rs in rows.items()
        }
        key = f"cot_{mode}"
        title = f"CoT over {s['periods']} cycles, {s['repeats']} repeats, {mode}"
        cot_compare.plot(with_status, out / FIGURES[key], title)
        figures[key] = FIGURES[key]
    if results["learning"]["algorithms"]:
        path = out / FIGURES["learning_curves"]
        learning_curves.plot_groups(results["learning"], path, "Fig. 8, vs env steps")
        figures["learning_curves"] = FIGURES["learning_curves"]
    return figures


# ------------------------------------------------------------------ report.md
def _f(x: Any, fmt: str = ".3f") -> str:
    """A number for the report ("–" for None)."""
    if x is None:
        return "–"
    if isinstance(x, bool):
        return "yes" if x else "no"
    return format(x, fmt)


def _pm(mean: Any, sd: Any, fmt: str = ".3f") -> str:
    return "–" if mean is None else f"{_f(mean, fmt)} ± {_f(sd, fmt)}"


def _speeds(v: Sequence[float]) -> str:
    return ", ".join(_f(x, "g") for x in v)


def _walk_speeds(s: dict[str, Any]) -> str:
    if "walk_speeds" not in s:  # a report measured before the walking test existed
        return "(not tested in this report)"
    return _speeds(s["walk_speeds"])


def _claims(r: dict[str, Any]) -> list[str]:
    s, v = r["settings"], r["verdicts"]
    ramp, learn = r["ramp_summary"], r["learning"]
    seq = " -> ".join(f"{g['gait']} x{g['num_cycles']}" for g in ramp["sequence"]) or "none"
    cot = ", ".join(
        f"{m} {c['count']} of {c['num_speeds']} (needs {c['needed']}; at the same command "
        f"{c.get('count_command', '–')})"
        for m, c in r["cot"].items()
    )
    track = ", ".join(
        f"{m} {t['num_tracked']} of {t['num_speeds']}" for m, t in r["tracking"].items()
    )
    miss = learn["missing"]
    missing = (
        "; ".join(
            [f"no run of {', '.join(miss['algorithms'])}"] * bool(miss["algorithms"])
            + [
                f"{a}: {n} of {learn['num_seeds']} seeds missing"
                for a, n in miss["seeds"].items()
                if a not in miss["algorithms"]
            ]
        )
        or "none missing"
    )
    priors = sorted({p for g in learn["algorithms"].values() for p in g["priors"]})
    improved = [a for a, g in learn["algorithms"].items() if g["improved"]]
    walking = ", ".join(
        f"{a} {g['num_walking']} of {len(g['run_dirs'])}" for a, g in learn["algorithms"].items()
    )
    robust = r["robustness"]
    rows = [
        (
            "Gait transition with speed (Figs. 9-10)",
            f"ramp {_f(s['ramp_start'], 'g')} -> {_f(s['ramp_top'], 'g')} m/s without a fall; "
            "the nearest rhythmic gait never steps back wave -> quadruped -> tripod, starts "
            "wave-like and ends tripod-like",
            f"{seq}; fell: {_f(ramp['fell'])}; monotone: {_f(ramp['monotone'])}",
            v["gait_transition"]["reproduces"],
        ),
        (
            "CoT below the rhythmic gaits (Fig. 11)",
            "at or below every rhythmic gait that can walk the policy's speed, at that "
            "speed, at >= "
            f"{_f(s['cot_fraction'] * 100, 'g')} % of {_speeds(s['cot_speeds'])} m/s, nominal "
            "and randomized",
            cot,
            v["cot"]["reproduces"],
        ),
        (
            "Walks at every commanded speed",
            f"{_speeds(s['speeds'])} m/s within {_f(s['tolerance'] * 100, 'g')} %, no fall, "
            "nominal and randomized",
            f"speeds tracked: {track}",
            v["tracking"]["reproduces"],
        ),
        (
            "All four algorithms learn to walk from scratch (Fig. 8)",
            f"{', '.join(experiment.ALGORITHMS)} x {learn['num_seeds']} seeds, no hand-gait "
            f"prior; every run's newest checkpoint walks {_walk_speeds(s)} m/s "
            f"within {_f(s['tolerance'] * 100, 'g')} %, no fall, randomized, "
            f"{s['repeats']} seed(s) each",
            f"{missing}; priors: {', '.join(priors) or 'none'}; runs walking: "
            f"{walking or 'none'}; return rose: {', '.join(improved) or 'none'}",
            v["learning_curves"]["reproduces"],
        ),
        (
            "Robust to randomization, noise and pushes",
            "walks at every speed in every condition",
            f"{sum(c['walks'] for c in robust.values())} of {len(robust)} conditions",
            v["robustness"]["reproduces"],
        ),
    ]
    out = ["| claim | criterion | measured | reproduces |", "|---|---|---|---|"]
    out += [f"| {a} | {b} | {c} | **{_f(d)}** |" for a, b, c, d in rows]
    return out


def _tracking(r: dict[str, Any]) -> list[str]:
    s = r["settings"]
    out = [
        f"Policy at a constant command (+x), {s['repeats']} repeat(s) per speed (seeds "
        f"{_speeds(s['seeds'])}); speed, duty and CoT over {_f(s['window_seconds'], '.2f')} s "
        f"({s['periods']} gait cycles) after a {_f(s['warmup_seconds_actual'], '.2f')} s "
        f"warm-up; the policy decides every {_f(s['decision_seconds'], 'g')} s. Tracks: mean "
        f"speed within {_f(s['tolerance'] * 100, 'g')} % of the command and no repeat fell.",
    ]
    for mode, t in r["tracking"].items():
        out += [
            "",
            f"**{mode}** ({r['conditions'][mode]['description']}): {t['num_tracked']} of "
            f"{t['num_speeds']} speeds tracked, walks: **{_f(t['walks'])}**",
            "",
            "| cmd (m/s) | speed (m/s) | error | fell | duty | CoT | tracks |",
            "|---|---|---|---|---|---|---|",
        ]
        for row in t["rows"]:
            err = None if row["error"] is None else 100 * row["error"]
            out.append(
                f"| {_f(row['cmd'], '.2f')} | {_pm(row['mean_speed'], row['mean_speed_sd'])} | "
                f"{_f(err, '+.1f')} % | {_f(row['fell_fraction'], '.2f')} | "
                f"{_f(row['duty_factor'])} | {_f(row['cot'], '.2f')} | {_f(row['tracks'])} |"
            )
    return out


def _ramp(r: dict[str, Any]) -> list[str]:
    ramp, raw = r["ramp_summary"], r["ramp"]
    seq = " -> ".join(
        f"{g['gait']} ({g['num_cycles']} cycles from {_f(g['t_start'], '.2f')} s)"
        for g in ramp["sequence"]
    )
    out = [
        f"Command ramped {_f(raw['start'], 'g')} -> {_f(raw['top'], 'g')} m/s over "
        f"{_f(raw['ramp_seconds'], 'g')} s, then held; {_f(raw['seconds'], '.2f')} s "
        f"({raw['decisions']} decisions), nominal model, gait cycle "
        f"{_f(raw['cycle_time'], 'g')} s. Fell: **{_f(ramp['fell'])}**"
        + (f" at {_f(ramp['fall_time'], '.2f')} s" if ramp["fell"] else "")
        + f". Gait sequence (cycles before any fall): {seq or 'none'}; never steps back "
        f"wave -> quadruped -> tripod: **{_f(ramp['monotone'])}**.",
        "",
    ]
    if "ramp_phase" in r["figures"]:
        out += [f"![ramp phase diagram]({r['figures']['ramp_phase']})", ""]
    out += [
        "Per gait cycle: duty = mean latched P_swing; offsets of legs 2-6 (cycles, circular "
        "mean); nearest rhythmic gait by `vkhex.sim.rollout.gait_distance` (close: within "
        f"{_f(raw['match_radius'])}).",
        "",
        "| cycle | t (s) | command (m/s) | speed (m/s) | duty | offsets | nearest | "
        "distance | close | fell |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for c in ramp["cycles"]:
        off = " ".join(_f(o, ".2f") for o in c["offsets"])
        out.append(
            f"| {c['cycle']} | {_f(c['t_start'], '.2f')}-{_f(c['t_end'], '.2f')} | "
            f"{_f(c['command'])} | {_f(c['speed'])} | {_f(c['duty'])} | {off} | "
            f"{c['nearest_gait']} | {_f(c['distance'])} | {_f(c['close'])} | {_f(c['fell'])} |"
        )
    return out


def _duty(r: dict[str, Any]) -> list[str]:
    d, s = r["duty_vs_speed"], r["settings"]
    gaits = ", ".join(f"{g} {_f(p, '.2f')}" for g, p in s["rhythmic_duty"].items())
    out = []
    if "duty_speed" in r["figures"]:
        out += [f"![duty vs speed]({r['figures']['duty_speed']})", ""]
    out += [
        f"Rhythmic gaits' duty P_swing: {gaits}. Slope of duty vs commanded speed: constant "
        f"commands {_f(d['slope_constant'], '.3f')} per m/s, ramp cycles "
        f"{_f(d['slope_ramp'], '.3f')} per m/s.",
        "",
        "| cmd (m/s) | duty (constant command, nominal) |",
        "|---|---|",
    ]
    out += [f"| {_f(x['cmd'], '.2f')} | {_f(x['duty'])} |" for x in d["constant"]]
    return out


def _cot(r: dict[str, Any]) -> list[str]:
    s = r["settings"]
    out = [
        f"CoT = sum |tau w| dt / (m g distance) over {s['periods']} gait cycles after the "
        f"warm-up, mean ± S.D. over {s['repeats']} repeat(s) (each repeat's own Table 3 mass "
        "when randomized). A rhythmic gait's entry is marked where it cannot track that "
        "speed (`vkhex.sim.rollout.speed_status`: step_too_long, fell, speed_error); only "
        "gaits that track count against the policy. The criterion compares at matched "
        "speed: the CoT of every gait that can walk the policy's measured speed (it tracks "
        "at that command, or its speeds at other commands bracket the policy's without a "
        "fall) at that speed, log-log between the gait's measured points (a gait's CoT "
        "falls with its speed, so at the same command a policy walking a few % slower "
        "than the gait would be charged for its tracking); the same-command comparison "
        "is shown beside.",
    ]
    names = [POLICY, *GAITS]
    for mode, c in r["cot"].items():
        out += [
            "",
            f"**{mode}**: the policy is at or below every rhythmic gait that can walk its "
            f"speed, at matched speed, at {c['count']} of {c['num_speeds']} speeds (needs "
            f"{c['needed']}): **{_f(c['pass'])}** (at the same command: "
            f"{c.get('count_command', '–')} of {c['num_speeds']})",
            "",
        ]
        key = f"cot_{mode}"
        if key in r["figures"]:
            out += [f"![CoT {mode}]({r['figures'][key]})", ""]
        out += [
            "| cmd (m/s) | "
            + " | ".join("policy" if n == POLICY else n for n in names)
            + " | lowest tracking gait | policy / lowest | at or below | policy speed (m/s)"
            " | lowest at matched speed | policy / it | at or below (matched) |",
            "|---" * (len(names) + 8) + "|",
        ]
        for row in c["comparison"]:
            cells = []
            for n in names:
                e = row["entries"].get(n)
                if e is None:
                    cells.append("–")
                elif e["status"] == "step_too_long":
                    cells.append("(step_too_long)")
                else:
                    mark = "" if e["status"] == "ok" else f" ({e['status']})"
                    cells.append(_pm(e["cot"], e["cot_sd"], ".2f") + mark)
            out.append(
                f"| {_f(row['cmd'], '.2f')} | " + " | ".join(cells) + f" | "
                f"{row['best_gait'] or '–'} | {_f(row['ratio'], '.2f')} | "
                f"{_f(row['at_or_below'])} | {_f(row['entries'].get(POLICY, {}).get('mean_speed'))}"
                f" | {_matched_cell(row)} | {_f(row.get('matched_ratio'), '.3f')} | "
                f"{_f(row.get('at_or_below_matched'))} |"
            )
    return out


def _matched_cell(row: dict[str, Any]) -> str:
    best = row.get("matched_best_gait")
    return f"{best} {_f(row['matched'][best], '.3f')}" if best else "–"


def _robustness(r: dict[str, Any]) -> list[str]:
    s = r["settings"]
    out = [
        f"The policy at {_speeds(s['speeds'])} m/s, {s['repeats']} repeat(s), per condition.",
        "",
        "| condition | what | push max (N) | speeds tracked | speeds with a fall | walks |",
        "|---|---|---|---|---|---|",
    ]
    for n, c in r["robustness"].items():
        cond = r["conditions"][n]
        push = _f(cond["push_max_force"], "g") if cond["push"] else "off"
        out.append(
            f"| {n} | {c['description']} | {push} | {c['num_tracked']} of {c['num_speeds']} | "
            f"{c['num_fell']} | **{_f(c['walks'])}** |"
        )
    skipped = [n for n in CONDITIONS if n not in r["conditions"]]
    if skipped:
        out += ["", f"Not run here: {', '.join(skipped)}."]
    return out


def _learning(r: dict[str, Any]) -> list[str]:
    learn, runs = r["learning"], r["learning_curves"]
    out = []
    if "learning_curves" in r["figures"]:
        out += [f"![learning curves]({r['figures']['learning_curves']})", ""]
    out += [
        f"Evaluation return, mean ± S.D. over seeds, per algorithm; wanted "
        f"{', '.join(experiment.ALGORITHMS)} x {learn['num_seeds']} seeds. Walks: the runs "
        f"whose newest checkpoint walks {_walk_speeds(r['settings'])} m/s on "
        f"randomized models ({r['settings']['repeats']} seed(s), "
        f"{_f(r['settings'].get('walk_seconds'), 'g')} s rollouts; eval.track).",
        "",
        "| algorithm | seeds | presets | priors | first return | final return | final step "
        "| training wall (s) | return rose | walks |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for a, g in learn["algorithms"].items():
        seeds = ", ".join(str(x) for x in g["seeds"]) or f"{len(g['run_dirs'])} runs"
        out.append(
            f"| {a} | {seeds} | {', '.join(g['presets'])} | {', '.join(g['priors']) or 'none'} "
            f"| {_pm(g['first_return']['mean'], g['first_return']['sd'], '.1f')} "
            f"| {_pm(g['final_return']['mean'], g['final_return']['sd'], '.1f')} "
            f"| {_f(g['final_step']['mean'], '.0f')} "
            f"| {_pm(g['final_wall_seconds']['mean'], g['final_wall_seconds']['sd'], '.0f')} "
            f"| {_f(g['improved'])} | {g['num_walking']} of {len(g['run_dirs'])} |"
        )
    miss = learn["missing"]
    out.append("")
    if miss["algorithms"]:
        out.append(f"**Missing algorithms** (no run): {', '.join(miss['algorithms'])}.")
    short = {a: n for a, n in miss["seeds"].items() if a not in miss["algorithms"]}
    if short:
        out.append(
            "**Missing seeds**: "
            + ", ".join(f"{a} {n} of {learn['num_seeds']}" for a, n in short.items())
            + "."
        )
    if not miss["algorithms"] and not short:
        out.append("No algorithm or seed is missing.")
    if runs["unreadable"]:
        out += ["", "Runs without a learning curve:"]
        out += [f"- `{u['run_dir']}`: {u['why']}" for u in runs["unreadable"]]
    if runs["runs"]:
        out += [
            "",
            "| run | algorithm | preset | seed | evaluations | final step | final return "
            "| walks (checkpoint): speeds m/s |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for x in runs["runs"]:
            sm = x["summary"]
            out.append(
                f"| `{x['run_dir']}` | {x['algorithm']} | {x['preset']} | {x['seed']} | "
                f"{sm['num_evals']} | {sm['final_step']} | {_f(sm['final_return'], '.1f')} "
                f"| {_walking(x.get('walking'))} |"
            )
    return out


def _walking(w: dict[str, Any] | None) -> str:
    """A curve run's walking test in a table cell."""
    if not w:
        return "not tested"
    if "why" in w:
        return f"not tested: {w['why']}"
    speeds = " ".join(
        ("fell" if x["fell_fraction"] else _f(x["mean_speed"], ".3f")) for x in w["rows"]
    )
    return f"**{_f(w['walks'])}** ({w['step']}): {speeds}"


def render(results: dict[str, Any]) -> str:
    """report.md from results.json's content (no other source of numbers)."""
    run, m, w = results["run"], results["machine"], results["wall_seconds"]
    curves = results["learning_curves"]["runs"]
    trained = next((x["summary"] for x in curves if x["run_dir"] == run["run_dir"]), None)
    lines = [
        "# vkhex reproduction report",
        "",
        f"Policy `{run['run_dir']}`: {run['algorithm']}, preset {run['preset']}, seed "
        f"{run['seed']}, {run['num_envs']} envs, checkpoint step {run['checkpoint_step']}, "
        f"hand-gait priors: {', '.join(run['priors']) or 'none'}; trained on "
        f"{run['trained_on'] or 'unknown'}"
        + (
            f" (metrics: {trained['final_step']} env steps in "
            f"{_f(trained['final_wall_seconds'], '.0f')} s of training)."
            if trained
            else "."
        ),
    ]
    if results["quick"]:
        lines += [
            "",
            "**--quick**: test sizes (few speeds, one repeat, one measured cycle, a short "
            "ramp); these numbers say nothing about the policy.",
        ]
    lines += ["", "## Which paper claims reproduce", "", *_claims(results)]
    lines += [
        "",
        "## Commands, machine, wall times",
        "",
        f"- report: `{results['command']}`",
        f"- machine: JAX backend {m['backend']}, device kind **{m['device_kind']}** "
        f"({m['num_devices']} device(s)), {m['cpu_count']} CPUs, {m['platform']}; jax "
        f"{m['versions']['jax']}, mujoco {m['versions']['mujoco']}; source "
        f"{m['git_commit'] or 'unknown'}",
        f"- wall times (s, compilation included; {results['jobs']} section(s) at a time, so "
        "they overlap): " + ", ".join(f"{k} {_f(v, '.0f')}" for k, v in w.items()),
    ]
    sections = (
        ("Tracking", _tracking),
        ("Speed ramp (Figs. 9-10)", _ramp),
        ("Duty factor vs speed", _duty),
        ("Cost of transport vs the rhythmic gaits (Fig. 11)", _cot),
        ("Robustness: randomization, noise, pushes", _robustness),
        ("Learning curves (Fig. 8)", _learning),
    )
    for title, fn in sections:
        lines += ["", f"## {title}", "", *fn(results)]
    return "\n".join(lines) + "\n"


# ------------------------------------------------------------------ command line
def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m eval.reproduce", description=__doc__.split("\n")[0])
    p.add_argument("run_dirs", nargs="*", metavar="RUN_DIR", help="the first is evaluated")
    p.add_argument("--out", required=True, metavar="DIR", help="report.md, results.json, figures")
    p.add_argument(
        "--rerender",
        action="store_true",
        help="measure nothing: derive the tables, verdicts and figures again from the "
        "measurements in --out's results.json (after a change of the criteria or the report)",
    )
    p.add_argument("--quick", action="store_true", help="test sizes (numbers mean nothing)")
    p.add_argument("--curves", nargs="*", default=[], metavar="RUN_DIR", help="Fig. 8 runs")
    p.add_argument(
        "--jobs",
        type=int,
        default=os.cpu_count() or 1,
        help="compilations side by side (default: the CPU count)",
    )
    args = p.parse_args(argv)
    if args.jobs < 1:
        p.error("--jobs must be >= 1")
    if args.rerender and (args.run_dirs or args.curves or args.quick):
        p.error("--rerender reads --out's results.json: no RUN_DIR, --curves or --quick")
    if not args.rerender and not args.run_dirs:
        p.error("a RUN_DIR to evaluate is needed (or --rerender)")
    return args


def rerender(out: pathlib.Path) -> dict[str, Any]:
    """The report of ``out/results.json`` written again from its measurements alone."""
    saved = json.loads((out / "results.json").read_text())
    measured = {k: v for k, v in saved.items() if k not in (*DERIVED, "figures")}
    return write_report(measured, out)


def write_report(results: dict[str, Any], out: pathlib.Path) -> dict[str, Any]:
    """Derives tables and verdicts, draws the figures, writes results.json, then report.md
    rendered from the written file."""
    results = json.loads(json.dumps(rollout.json_safe(results)))  # as results.json holds it
    results = {**results, **derive(results)}
    results["figures"] = write_figures(results, out)
    (out / "results.json").write_text(json.dumps(rollout.json_safe(results), indent=1))
    saved = json.loads((out / "results.json").read_text())
    (out / "report.md").write_text(render(saved))
    return saved


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    args = parse_args(argv)
    argv = list(sys.argv[1:] if argv is None else argv)
    out = pathlib.Path(args.out)
    if args.rerender:
        saved = rerender(out)
        print(f"wrote {out / 'report.md'} and {out / 'results.json'} (re-rendered)")
        return saved
    out.mkdir(parents=True, exist_ok=True)
    s = QUICK if args.quick else Settings()
    command = shlex.join(["python", "-m", "eval.reproduce", *argv])
    import jax

    # --quick: XLA's optimizations off compile about twice as fast, and its tiny
    # rollouts run in seconds either way.
    optimize = jax.config.read("jax_disable_most_optimizations")
    jax.config.update("jax_disable_most_optimizations", optimize or args.quick)
    try:
        results = measure(args.run_dirs, args.curves, out, s, args.quick, command, args.jobs)
    finally:
        jax.config.update("jax_disable_most_optimizations", optimize)
    saved = write_report(results, out)
    for name, v in saved["verdicts"].items():
        print(f"{name}: reproduces {v['reproduces']}")
    print(f"wrote {out / 'report.md'} and {out / 'results.json'}")
    return saved


if __name__ == "__main__":
    main()
