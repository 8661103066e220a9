"""Does coordinating the phase offsets pay at the duty a policy holds? Held returns along it.

    python -m eval.coordination_path [--run RUN_DIR] [--gait tripod] [--speeds 0.1 0.3 0.5]
        [--starts 3] [--points 6] [--seeds 2] [--seconds 8] [--json PATH]

A learner whose duty sits at ``duty_min`` improves its phase offsets only if better
coordinated offsets earn more *at that duty*. Per commanded speed (+x, nominal model)
this holds, for a whole rollout, the gait whose offsets lie on the straight path (the
short way round each circle) from a start to the rhythmic gait's offsets, with the step
speed-matched (s = v (1 - P) T, the planner walks at the command), at two duties:

- ``duty_min``: the duty every SAC run from scratch drove its duty to (``gait.duty_basis
  = "range"`` at a = -1);
- ``neighbour``: the longest swing with no two neighbouring legs in the air together,
  ``gait.neighbour_bound`` of the offsets clipped to [duty_min, duty_max]: what a = +1
  means under ``gait.duty_basis = "neighbour"`` (the rhythmic gait's own duty at t = 1).

Starts: ``--starts`` random offset patterns (uniform, seeded) and, with ``--run``, the
run's policy gait (its offsets' circular mean over the second half of a rollout of the
deterministic policy at each speed). Reported per point: the return per decision over the
rollout's second half (the env's reward), its S.D. over seeds, the speed, the duty and
whether it fell.
"""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np

from eval import gait_path

DUTIES = ("duty_min", "neighbour")


def offset_path(start: np.ndarray, end: np.ndarray, ts: np.ndarray) -> np.ndarray:
    """[len(ts), 5] offsets (cycles, [0, 1)) from start to end, the short way round."""
    d = np.mod(np.asarray(end) - np.asarray(start) + 0.5, 1.0) - 0.5
    return np.mod(np.asarray(start)[None] + np.asarray(ts)[:, None] * d[None], 1.0)


def _policy_offsets(run_dir: str, speeds: list[float], seconds: float, seed: int):
    """{speed: [5] realized offsets of legs 2..6}, the run's policy on its own env config."""
    import jax
    import jax.numpy as jp
    import ml_collections

    from vkhex.learn import experiment, policy
    from vkhex.sim import rollout
    from vkhex.sim.env import VkHexEnv

    record = experiment.read_config(run_dir)
    base = ml_collections.ConfigDict(record["env"])
    env = VkHexEnv(rollout.eval_config(randomize=False, base=base))
    nets, like = policy.policy_networks(record)
    decisions = rollout.num_decisions(env, seconds)
    learned = rollout.make_rollout(env, policy.policy_apply(record, nets), decisions)
    params = policy.restore_policy_params(run_dir, like, None)
    out = {}
    for v in speeds:
        cmd = jp.array([[v, 0.0, 0.0]], jp.float32)
        traj = jax.tree.map(np.asarray, learned(rollout.rollout_keys(seed, 1), cmd, None, params))
        offs = traj["offsets"][:, 0, 1:]  # [T, 5] realized offsets of legs 2..6
        out[v] = rollout._circular_mean(offs[len(offs) // 2 :])
    return out


def run(args: argparse.Namespace) -> dict[str, Any]:
    import jax.numpy as jp

    from vkhex import layout
    from vkhex.robot import gait
    from vkhex.sim import rollout
    from vkhex.sim.env import VkHexEnv

    cfg = rollout.eval_config(randomize=False)
    cfg.gait.offset_basis = "legs"  # the path sets the offsets itself (any, not only spaced)
    env = VkHexEnv(cfg)
    gp = gait.GaitParams.from_config(cfg.gait)
    decisions = rollout.num_decisions(env, args.seconds)
    fixed = rollout.make_rollout(env, None, decisions)
    ts = np.linspace(0.0, 1.0, args.points)
    end = np.asarray(layout.RHYTHMIC_GAITS[args.gait][1])
    rng = np.random.default_rng(args.seed)
    starts = {f"random{i}": rng.uniform(size=5) for i in range(args.starts)}
    policy_offsets = (
        _policy_offsets(args.run, args.speeds, args.seconds, args.seed) if args.run else {}
    )
    seeds = list(range(args.seed, args.seed + args.seeds))
    out: dict[str, Any] = {
        "gait": args.gait, "run": args.run, "seconds": decisions * env.dt,
        "decisions": decisions, "seeds": seeds, "speeds": {},
    }  # fmt: skip
    for v in args.speeds:
        named = dict(starts)
        if v in policy_offsets:
            named["policy"] = policy_offsets[v]
        acts, rows = [], []
        for name, start in named.items():
            for t, offs in zip(ts, offset_path(start, end, ts), strict=True):
                bound = float(gait.neighbour_bound(offs))
                for which in DUTIES:
                    p = (
                        gp.duty_min
                        if which == "duty_min"
                        else float(np.clip(bound, gp.duty_min, gp.duty_max))
                    )
                    step = min(float(gait.feedforward_step(v, p, gp)), gp.step_length_max)
                    cmd = gait.GaitCommand(
                        duty=np.float64(p), offsets=offs, step_length=np.float64(step),
                        heading=np.array([1.0, 0.0]),
                    )  # fmt: skip
                    acts.append(gait.command_to_action(cmd, gp))
                    rows.append(
                        {"start": name, "t": float(t), "duty": which, "P": p,
                         "neighbour_bound": bound, "offsets": offs.tolist()}
                    )  # fmt: skip
        cmd = jp.array([[v, 0.0, 0.0]], jp.float32)
        ret, speed, fell = gait_path.held_returns(fixed, cmd, np.stack(acts), seeds, decisions)
        for i, row in enumerate(rows):
            row.update(
                return_per_decision=float(ret[:, i].mean()), return_sd=float(ret[:, i].std()),
                speed=float(speed[i]), fell=bool(fell[i]),
            )  # fmt: skip
        out["speeds"][str(v)] = rows
    return out


def main(argv: list[str] | None = None) -> dict[str, Any]:
    p = argparse.ArgumentParser(prog="python -m eval.coordination_path", description=__doc__)
    p.add_argument("--run", help="also start from this run's policy gait")
    p.add_argument("--gait", default="tripod", help="rhythmic gait at the path's end")
    p.add_argument("--speeds", type=float, nargs="+", default=[0.1, 0.3, 0.5])
    p.add_argument("--starts", type=int, default=3, help="random offset patterns")
    p.add_argument("--points", type=int, default=6)
    gait_path.add_held_options(p)
    args = p.parse_args(argv)
    out = gait_path.run_and_write(run, args)
    for v, rows in out["speeds"].items():
        for start in dict.fromkeys(r["start"] for r in rows):
            for which in DUTIES:
                cells = " ".join(
                    f"{r['return_per_decision']:.2f}{'F' if r['fell'] else ''}@{r['P']:.2f}"
                    for r in rows
                    if r["start"] == start and r["duty"] == which
                )
                print(f"{float(v):.2f} m/s {start:8s} {which:9s} t=0..1: {cells}", flush=True)
    return out


if __name__ == "__main__":
    main()
