"""Speed-adaptive gait of a policy: command ramped to the top speed (paper Figs. 9-10).

    python -m eval.gait_transition RUN_DIR [--top-speed 0.6] [--ramp-seconds 6] \
        [--seconds 8] --phase-plot phase.png --json transition.json [--randomize]

The env is the run's own env config with the command section replaced: mode
"ramp", vx from ``--start-speed`` (~0) to ``--top-speed`` over ``--ramp-seconds``,
then held (the policy decides on its run's decision clock; ``--seconds`` is rounded up
to whole decisions). Without ``--randomize`` the model is nominal and noise and pushes
are off; with it, a Table 3 model, Table 4 noise and pushes.

Each whole gait cycle (leg 1 lifts off at its start, every ``cycle_time`` s) is
labelled by its nearest rhythmic gait (wave-, quadruped- or tripod-like) under
``vkhex.sim.rollout.gait_distance``: a weighted RMS, in cycles, of the difference in
duty factor P_swing (weight 1/2) and in the five phase offsets taken on the
circle (weight 1/2 on their mean square). Between the rhythmic gaits themselves
this distance is 0.18 to 0.32; a cycle is "close" to its nearest gait within
half the smallest of these (``vkhex.sim.rollout.gait_match_radius``, 0.091), and
farther out it is a gait of its own that merely lies nearest to one. The JSON
lists per cycle: time, commanded and measured speed, duty, offsets, per-leg
swing fraction, nearest gait, the distances and "close", and whether the robot
had fallen; the phase plot shows support (black) / swing (grey) bars with each
cycle's nearest gait on top (in parentheses where not close).
"""

from __future__ import annotations

import argparse
import json
import pathlib
from collections.abc import Sequence
from typing import Any

import jax
import jax.numpy as jp
import ml_collections
import numpy as np

from vkhex.learn import experiment
from vkhex.sim import rollout
from vkhex.sim.env import VkHexEnv

# Rank of each gait along the paper's speed order (Fig. 10: wave -> quadruped -> tripod).
GAIT_ORDER = ("wave", "quadruped", "tripod")


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="python -m eval.gait_transition", description=__doc__.split("\n")[0]
    )
    p.add_argument("run_dir", metavar="RUN_DIR")
    p.add_argument("--start-speed", type=float, default=0.05, help="ramp start, m/s")
    p.add_argument("--top-speed", type=float, default=0.6, help="ramp end, m/s (paper: 0.6)")
    p.add_argument("--ramp-seconds", type=float, default=6.0)
    p.add_argument("--seconds", type=float, default=8.0, help="rollout length, s")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--randomize", action="store_true", help="Table 3 model, noise, pushes")
    p.add_argument(
        "--duty-weight",
        type=float,
        default=rollout.GAIT_DISTANCE_DUTY_WEIGHT,
        help="weight of the duty term in the gait distance",
    )
    p.add_argument("--json", metavar="PATH")
    p.add_argument("--phase-plot", metavar="PATH.png")
    args = p.parse_args(argv)
    if args.seconds <= 0 or args.ramp_seconds <= 0:
        p.error("--seconds and --ramp-seconds must be > 0")
    if not 0.0 <= args.duty_weight <= 1.0:
        p.error("--duty-weight must be in [0, 1]")
    return args


def ramp_config(
    env_config: dict[str, Any] | ml_collections.ConfigDict,
    start: float,
    top: float,
    ramp_seconds: float,
    randomize: bool,
    initial_gait: str | None = None,
) -> ml_collections.ConfigDict:
    """A run's env config with a vx ramp start -> top m/s over ramp_seconds, vy = 0
    (initial_gait: see ``vkhex.sim.rollout.eval_config``; default the run's)."""
    if isinstance(env_config, ml_collections.ConfigDict):
        env_config = env_config.to_dict()
    base = ml_collections.ConfigDict(env_config)
    cfg = rollout.eval_config(randomize, initial_gait=initial_gait, base=base)
    cfg.command.mode = "ramp"
    cfg.command.vx_range = type(cfg.command.vx_range)((start, top))
    cfg.command.vy_range = type(cfg.command.vy_range)((0.0, 0.0))
    cfg.command.ramp_seconds = float(ramp_seconds)
    return cfg


def label_runs(cycles: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Consecutive cycles of one nearest gait merged: [{gait, first_cycle, num_cycles, t_start}]."""
    out: list[dict[str, Any]] = []
    for c in cycles:
        if out and out[-1]["gait"] == c["nearest_gait"]:
            out[-1]["num_cycles"] += 1
        else:
            out.append(
                {
                    "gait": c["nearest_gait"],
                    "first_cycle": c["cycle"],
                    "num_cycles": 1,
                    "t_start": c["t_start"],
                }
            )
    return out


def transition_report(
    traj: dict[str, np.ndarray],
    dt: float,
    cycle_time: float,
    duty_weight: float = rollout.GAIT_DISTANCE_DUTY_WEIGHT,
) -> dict[str, Any]:
    """Per-cycle classification and the time series of rollout 0 of ``make_rollout`` output
    (rows dt s apart: the env's 100 Hz ticks).

    monotone: the nearest gaits of the cycles before any fall never step back in
    ``GAIT_ORDER`` (wave -> quadruped -> tripod).
    """
    traj = {k: np.asarray(v) for k, v in traj.items()}
    cycles = rollout.gait_cycles(traj, dt, cycle_time, 0, duty_weight)
    done = traj["done"][:, 0] > 0
    fell = bool(done.any())
    upright = [c for c in cycles if not c["fell"]]
    ranks = [GAIT_ORDER.index(c["nearest_gait"]) for c in upright]
    t = np.arange(1, done.size + 1) * dt
    return {
        "fell": fell,
        "fall_time": float(t[np.argmax(done)]) if fell else None,
        "cycles": cycles,
        "gait_sequence": label_runs(upright),
        "monotone": bool(all(b >= a for a, b in zip(ranks, ranks[1:], strict=False))),
        "series": {
            "t": [float(x) for x in t],
            "command": [float(x) for x in np.linalg.norm(traj["command"][:, 0, :2], axis=-1)],
            "speed": [float(x) for x in traj["speed"][:, 0]],
            "duty": [float(x) for x in np.mean(traj["duty"][:, 0], axis=-1)],
            "offsets": np.round(traj["offsets"][:, 0, 1:], 5).tolist(),
        },
    }


def plot(
    traj: dict[str, np.ndarray],
    report: dict[str, Any],
    dt: float,
    path: str | pathlib.Path,
    title: str,
) -> None:
    """Support/swing diagram (``vkhex.phase_plot``) with cycle bounds and labels."""
    from vkhex import constants
    from vkhex.viz import phase_plot

    fig = phase_plot.plot_phases(np.asarray(traj["swing"])[:, 0], dt, None, title=title)
    ax = fig.axes[0]
    top = len(constants.LEGS) - 0.4
    for c in report["cycles"]:
        ax.axvline(c["t_start"], color="tab:red", lw=0.6, alpha=0.6)
        ax.text(
            0.5 * (c["t_start"] + c["t_end"]),
            top + 0.05,
            (c["nearest_gait"] if c["close"] else f"({c['nearest_gait']})")
            + f"\n{c['command']:.2f} m/s",
            ha="center",
            va="bottom",
            fontsize=7,
            color="tab:red" if c["fell"] else "black",
        )
    ax.set_ylim(-0.6, top + 1.0)
    fig.savefig(path)
    import matplotlib.pyplot as plt

    plt.close(fig)


def run(args: argparse.Namespace) -> tuple[dict[str, Any], dict[str, np.ndarray], VkHexEnv]:
    """Builds the ramp env from the run, rolls the policy out once; (report, traj, env)."""
    from vkhex.learn.policy import load_policy

    record = experiment.read_config(args.run_dir)
    cfg = ramp_config(
        record["env"], args.start_speed, args.top_speed, args.ramp_seconds, args.randomize
    )
    env = VkHexEnv(cfg)
    num_steps = rollout.num_decisions(env, args.seconds)
    fn = rollout.make_rollout(env, load_policy(args.run_dir), num_steps, randomize=args.randomize)
    keys = rollout.rollout_keys(args.seed, 1)
    traj = jax.tree.map(np.asarray, fn(keys, jp.array([[args.top_speed, 0.0, 0.0]], jp.float32)))
    report = transition_report(traj, env.tick_dt, float(cfg.gait.cycle_time), args.duty_weight)
    report = {
        "run_dir": str(args.run_dir),
        "algorithm": record.get("algorithm"),
        "start_speed": args.start_speed,
        "top_speed": args.top_speed,
        "ramp_seconds": args.ramp_seconds,
        "seconds": num_steps * env.dt,
        "decisions": num_steps,
        "decision_seconds": env.dt,
        "seed": args.seed,
        "randomize": bool(args.randomize),
        "cycle_time": float(cfg.gait.cycle_time),
        "duty_weight": args.duty_weight,
        "match_radius": rollout.gait_match_radius(args.duty_weight),
        "distance": "sqrt(w (P - P_g)^2 + (1 - w) mean_i wrap(dphi_i - dphi_g,i)^2), cycles",
        **report,
    }
    return report, traj, env


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    args = parse_args(argv)
    report, traj, env = run(args)
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(rollout.json_safe(report), indent=2))
    if args.phase_plot:
        title = (
            f"{report['algorithm']} policy, command {args.start_speed:.2f} -> "
            f"{args.top_speed:.2f} m/s over {args.ramp_seconds:g} s"
            + (f", fell at {report['fall_time']:.2f} s" if report["fell"] else "")
        )
        plot(traj, report, env.tick_dt, args.phase_plot, title)
    for c in report["cycles"]:
        print(
            f"cycle {c['cycle']:2d} t {c['t_start']:5.2f}-{c['t_end']:5.2f} s  cmd "
            f"{c['command']:.3f}  speed {c['speed']:.3f}  duty {c['duty']:.3f}  "
            f"{c['nearest_gait']:9s} d {c['distance']:.3f}{'' if c['close'] else ' (far)'}"
            f"{'  FELL' if c['fell'] else ''}"
        )
    print(f"fell: {report['fell']}  sequence: {[g['gait'] for g in report['gait_sequence']]}")
    return report


if __name__ == "__main__":
    main()
