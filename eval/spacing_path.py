"""Held returns along the duty when the offsets are spaced for it: a landscape probe.

    python -m eval.spacing_path RUN_DIR --starts TRACK_JSON [--random 2] [--speeds 0.1 0.3 0.5]
        [--duties 0.15 0.2 ... 0.5] [--mapping push|spaced] [--match-speed N] [--seeds 2]
        [--seconds 8] [--json PATH]

Why: from the gaits learners reach (two triples, short swings), raising the duty
alone is flat or downhill at every speed, also with ``gait.duty_basis = "neighbour"``
(``eval.gait_path --modes duty_only``), because the triples' separation, worth nothing at
short swings, stays where it is. This probes an action design before building it: at each
duty P the start's offsets are first pushed apart (``space_offsets``) until no two
neighbouring legs (``vkhex.layout.NEIGHBOUR_PAIRS``) are closer than P on the phase circle,
the standard no-two-neighbours-swing-together rule, so that raising P itself moves the
offsets. Each (start, P) is held for a whole rollout (nominal model, or with ``--randomize``
one Table 3 model, noise and pushes per seed, the same for every (start, P) of the seed; +x
command), the step length set so that the planner's speed is the command (clipped to
``step_length_max``; with ``--match-speed N``, then N times rescaled by command / measured
speed, so that points that slip or overshoot compare at the speed they walk), and
scored as ``eval.gait_path`` does: the return per decision over the rollout's second half.

``--mapping spaced`` probes the mapping built from this (``gait.offset_basis = "spaced"``,
the default now) instead of the pushes: each start's offsets are read as that mapping's
offset entries at the start's own duty (the track row's; duty_min for random starts), and
those entries are held while the duty entry moves, the learner's one-entry move.

Starts: the policy's phase offsets in an ``eval.track`` JSON's rows (``--starts``, rows at
the probed speeds) and ``--random`` uniform offset sets. The spacing is a fixed-point
iteration of pairwise pushes, not a projection, and it may stall below P where the start's
offsets wind round the circle along a cycle of neighbours (a winding 4-cycle allows at most
1/4): from 200 uniform random starts it reached 0.2 and 0.5 from all, 0.3 from 55 %, 0.4
from 82 %. The JSON says which P each start reached (``bound``).
"""

from __future__ import annotations

import argparse
import json
import pathlib
from typing import Any

import numpy as np

from eval import gait_path
from vkhex import layout
from vkhex.constants import NUM_LEGS

_PAIRS = np.asarray(layout.NEIGHBOUR_PAIRS)


def space_offsets(offsets: np.ndarray, duty: float, sweeps: int = 200) -> tuple[np.ndarray, float]:
    """Offsets of legs 2..6 [5] pushed apart until every neighbouring pair is at least
    ``duty`` apart on the circle (each violating pair moves apart symmetrically by its
    shortfall, pairs in turn, up to ``sweeps`` sweeps). Returns the offsets (relative to
    leg 1 again, in [0, 1)) and their neighbour bound (below ``duty`` where it stalled)."""
    from vkhex.robot import gait

    phi = np.concatenate([[0.0], np.asarray(offsets, np.float64)])
    for _ in range(sweeps):
        moved = 0.0
        for i, j in _PAIRS:
            d = (phi[j] - phi[i] + 0.5) % 1.0 - 0.5
            gap = duty - abs(d)
            if gap > 1e-12:
                push = 0.5 * gap * (1.0 if d >= 0 else -1.0)
                phi[j] += push
                phi[i] -= push
                moved += gap
        if moved < 1e-12:
            break
    out = (phi[1:] - phi[0]) % 1.0
    return out, float(gait.neighbour_bound(out))


def held_entries_offsets(
    offsets: list[float], start_duty: float, duty: float, gp: Any
) -> np.ndarray:
    """``gait.offset_basis = "spaced"``: the offsets [5] that the action's offset entries of
    ``offsets`` at ``start_duty`` (read through the mapping's inverse, off-arc lags to the
    arc's nearest end) give at ``duty``, the entries held: the learner's one-entry move."""
    from vkhex.robot import gait

    heading = np.array([1.0, 0.0])
    start = gait.GaitCommand(
        duty=np.float64(start_duty), offsets=np.asarray(offsets, np.float64),
        step_length=np.float64(0.0), heading=heading,
    )  # fmt: skip
    a = np.asarray(gait.command_to_action(start, gp), np.float64)
    a[0] = 2.0 * (duty - gp.duty_min) / (gp.duty_max - gp.duty_min) - 1.0
    return np.asarray(gait.action_to_command(a, heading, gp).offsets, np.float64)


def rescaled_steps(steps: np.ndarray, command: float, speed: np.ndarray) -> np.ndarray:
    """``--match-speed``'s pass: steps [n] m scaled by command / measured speed [n] m/s (a
    point that walked 10 % slow gets a 1/0.9 longer step), a speed below 5 % of the
    command counted as 5 % (standing points get 20x, not infinity). The caller clips the
    result to step_length_max."""
    return np.asarray(steps) * command / np.maximum(np.asarray(speed), 0.05 * command)


def run(args: argparse.Namespace) -> dict[str, Any]:
    import jax.numpy as jp
    import ml_collections

    from vkhex.learn import experiment
    from vkhex.robot import gait
    from vkhex.sim import rollout
    from vkhex.sim.env import VkHexEnv

    record = experiment.read_config(args.run_dir)
    cfg = rollout.eval_config(
        randomize=args.randomize, base=ml_collections.ConfigDict(record["env"])
    )
    cfg.gait.duty_basis = "range"  # the probe sets the duty itself
    # push: the probe sets the offsets itself (the free "legs" mapping expresses any);
    # spaced: the env's spaced mapping with the start's entries held.
    cfg.gait.offset_basis = "spaced" if args.mapping == "spaced" else "legs"
    env = VkHexEnv(cfg)
    gp = gait.GaitParams.from_config(cfg.gait)
    starts: dict[str, list[float]] = {}
    start_duty: dict[str, float] = {}  # "spaced": the duty at which a start's entries are read
    if args.starts:
        for row in json.loads(pathlib.Path(args.starts).read_text())["rows"]:
            if row["cmd"] in args.speeds:
                starts[f"policy@{row['cmd']}"] = row["phase_offsets"]
                start_duty[f"policy@{row['cmd']}"] = row["duty_factor"]
    rng = np.random.default_rng(args.seed)
    for k in range(args.random):
        starts[f"random{k}"] = rng.uniform(0.0, 1.0, NUM_LEGS - 1).tolist()
    decisions = rollout.num_decisions(env, args.seconds)
    fixed = rollout.make_rollout(env, None, decisions, randomize=args.randomize)
    seeds = list(range(args.seed, args.seed + args.seeds))
    out: dict[str, Any] = {
        "run_dir": str(args.run_dir),
        "duties": args.duties,
        "starts": starts,
        "seconds": decisions * env.dt,
        "randomize": args.randomize,
        "mapping": args.mapping,
        "match_speed": args.match_speed,
        "seeds": seeds,
        "speeds": {},
    }
    for v in args.speeds:
        meta = []
        for name, off in starts.items():
            for duty in args.duties:
                if args.mapping == "push":
                    spaced, bound = space_offsets(np.asarray(off), duty)
                else:
                    spaced = held_entries_offsets(off, start_duty.get(name, gp.duty_min), duty, gp)
                    bound = float(gait.neighbour_bound(spaced))
                step = float(gait.feedforward_step(v, duty, gp))
                meta.append((name, duty, bound, spaced, step))
        steps = np.array([m[4] for m in meta])
        command = jp.array([[v, 0.0, 0.0]], jp.float32)
        for _ in range(1 + args.match_speed):  # then rescale each step by command / speed
            steps = np.minimum(steps, gp.step_length_max)
            acts = [
                np.asarray(gait.command_to_action(gait.GaitCommand(
                    duty=np.float64(duty), offsets=spaced, step_length=np.float64(s),
                    heading=np.array([1.0, 0.0]),
                ), gp, v))
                for (_, duty, _, spaced, _), s in zip(meta, steps, strict=True)
            ]  # fmt: skip
            ret, speed, fell = gait_path.held_returns(
                fixed, command, np.stack(acts), seeds, decisions, paired=args.randomize
            )
            steps = rescaled_steps(steps, v, speed)
        out["speeds"][str(v)] = [
            {
                "start": name,
                "duty": duty,
                "bound": bound,
                "offsets": spaced.tolist(),
                "step_length": float(np.asarray(gait.action_to_command(
                    acts[i], np.array([1.0, 0.0]), gp, v).step_length)),
                "return_per_decision": float(ret[:, i].mean()),
                "return_sd": float(ret[:, i].std()),
                "speed": float(speed[i]),
                "fell": bool(fell[i]),
            }
            for i, (name, duty, bound, spaced, _) in enumerate(meta)
        ]  # fmt: skip
    return out


def main(argv: list[str] | None = None) -> dict[str, Any]:
    p = argparse.ArgumentParser(prog="python -m eval.spacing_path", description=__doc__)
    p.add_argument("run_dir", help="run whose env config is probed")
    p.add_argument("--starts", help="eval.track JSON whose rows' phase offsets start paths")
    p.add_argument("--random", type=int, default=2, help="uniform random starts")
    p.add_argument("--speeds", type=float, nargs="+", default=[0.1, 0.3, 0.5])
    p.add_argument(
        "--duties", type=float, nargs="+", default=[0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.45, 0.5]
    )
    p.add_argument("--randomize", action="store_true", help="Table 3 models, noise, pushes")
    p.add_argument(
        "--match-speed",
        type=int,
        default=0,
        help="passes that rescale each point's step by command / measured speed (0: the "
        "planner's step s = v (1 - P) T), so points compare at the speed they walk",
    )
    p.add_argument(
        "--mapping",
        choices=("push", "spaced"),
        default="push",
        help="push: offsets pushed apart per duty (the probe); spaced: the env's "
        "gait.offset_basis 'spaced' with the start's offset entries held",
    )
    gait_path.add_held_options(p)
    args = p.parse_args(argv)
    out = gait_path.run_and_write(run, args)
    for v, rows in out["speeds"].items():
        for name in out["starts"]:
            cells = " ".join(
                f"{r['return_per_decision']:.2f}{'F' if r['fell'] else ''}"
                for r in rows
                if r["start"] == name
            )
            print(
                f"{float(v):.2f} m/s {name:12s} duty {args.duties[0]}..{args.duties[-1]}: {cells}"
            )
    return out


if __name__ == "__main__":
    main()
