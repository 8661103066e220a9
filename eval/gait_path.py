"""Is there an uphill path from a trained policy's gait to a rhythmic gait? Held returns along it.

    python -m eval.gait_path RUN_DIR [--gait tripod] [--speeds 0.3 0.5 0.6] [--points 11]
        [--seeds 2] [--seconds 8] [--modes raw ...] [--json PATH]

A learner that improves its action a little at a time reaches a better gait only if the
return rises on the way there. Per commanded speed (+x, nominal model, no noise or
pushes) this takes the run's policy action A (its mean over the second half of an
``--seconds`` rollout of the deterministic policy; the phase-offset entries as circular
means) and the rhythmic gait's fixed action B at that speed, and holds, for the whole
rollout, each action of the straight path A -> B (``path_actions``):

- ``raw``: every entry linear in t, the offsets the short way round the circle;
- ``speed_matched``: the same duty and offsets, the step length set so that the
  planner's speed s / ((1 - P) T) is the command (clipped to ``step_length_max``): a
  duty change that does not also change the speed.
- ``duty_only``: only the duty entry moves (from A's to B's), every other entry is A's:
  the one-entry direction a learner explores under the step-length action (a duty change
  at a held step also changes the planner's speed);
- ``duty_only_speed_matched``: the same duty, A's offsets, the step set so that the
  planner's speed stays A's own: the one-entry direction under ``gait.planned_speed_max``,
  where a duty change keeps the planned speed.

Reported per point: the return per decision over the rollout's second half (the
env's reward, summed and divided by the decisions), the mean speed there, and whether
it fell; with the seeds ``--seed`` .. ``--seed + seeds - 1`` (the nominal simulation is
deterministic, so seeds differ only in the env's own draws). A held action is an
open-loop gait, not the policy, so t = 0 is the policy's gait held, which is what an
improvement from it starts from.
"""

from __future__ import annotations

import argparse
import json
import pathlib
from typing import Any

import numpy as np

MODES = ("raw", "speed_matched", "duty_only", "duty_only_speed_matched")


def path_actions(
    a: np.ndarray,
    b: np.ndarray,
    ts: np.ndarray,
    mode: str,
    *,
    speed: float,
    duty_min: float,
    duty_max: float,
    cycle_time: float,
    step_length_max: float,
    periodic: tuple[int, ...] = (1, 2, 3, 4, 5),
) -> np.ndarray:
    """[len(ts), 7] actions from a (t = 0) to b (t = 1): linear, ``periodic`` entries
    (angles, period 2 in action units) the short way round and wrapped onto [-1, 1); in
    the "duty_only" modes b is a with b's duty; in the "speed_matched" ones the last entry
    (the step, onto [0, step_length_max]) is the step s = v (1 - P) T of each point's duty
    P (onto [duty_min, duty_max]), with v = ``speed``, or in "duty_only_speed_matched"
    a's own planned speed s_a / ((1 - P_a) T) (so t = 0 is a)."""
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if mode.startswith("duty_only"):
        b = np.concatenate([b[:1], a[1:]])  # B's duty, A's offsets and step entries
    idx = list(periodic)
    d = b - a
    d[idx] = np.mod(d[idx] + 1.0, 2.0) - 1.0
    out = a[None] + np.asarray(ts, np.float64)[:, None] * d[None]
    out[:, idx] = np.mod(out[:, idx] + 1.0, 2.0) - 1.0
    if mode.endswith("speed_matched"):
        duty = duty_min + 0.5 * (out[:, 0] + 1.0) * (duty_max - duty_min)
        if mode == "duty_only_speed_matched":
            duty_a = duty_min + 0.5 * (a[0] + 1.0) * (duty_max - duty_min)
            speed = 0.5 * (a[-1] + 1.0) * step_length_max / ((1.0 - duty_a) * cycle_time)
        step = np.minimum(speed * (1.0 - duty) * cycle_time, step_length_max)
        out[:, -1] = 2.0 * step / step_length_max - 1.0
    return out


def _policy_action(actions: np.ndarray, periodic: tuple[int, ...]) -> np.ndarray:
    """[7] mean of [T, 7] actions, ``periodic`` entries (period 2) as circular means
    (``vkhex.sim.rollout``'s, in cycles), wrapped onto [-1, 1)."""
    from vkhex.sim.rollout import _circular_mean

    a = actions.mean(0)
    idx = list(periodic)
    a[idx] = np.mod(2.0 * _circular_mean(0.5 * actions[:, idx]) + 1.0, 2.0) - 1.0
    return a


def held_keys(seeds: list[int], n: int, paired: bool) -> Any:
    """[len(seeds) * n, 2] rollout keys of ``held_returns``, seed-major: each seed's ``n``
    keys of ``rollout.rollout_keys``, or with ``paired`` its first key n times."""
    import jax.numpy as jp

    from vkhex.sim import rollout

    if paired:
        return jp.concatenate([jp.tile(rollout.rollout_keys(s, 1), (n, 1)) for s in seeds])
    return jp.concatenate([rollout.rollout_keys(s, n) for s in seeds])


def held_returns(
    fixed: Any,
    command: Any,
    actions: np.ndarray,
    seeds: list[int],
    decisions: int,
    paired: bool = False,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each of ``actions`` [n, 7] held for a whole rollout of ``fixed`` (a
    ``rollout.make_rollout(env, None, decisions)``) at ``command`` [1, 3], once per seed.
    ``paired``: every action of a seed gets the seed's one rollout key (with a randomized
    ``fixed``, the same model, noise and pushes), so actions compare within a seed;
    otherwise each its own.

    Returns the return per decision over the rollout's second half [len(seeds), n], the
    mean speed there [n] (over seeds) and whether any seed fell [n]."""
    import jax
    import jax.numpy as jp

    n = len(actions)
    keys = held_keys(seeds, n, paired)
    acts = jp.tile(jp.asarray(actions, jp.float32), (len(seeds), 1))
    tr = jax.tree.map(np.asarray, fixed(keys, jp.tile(command, (n * len(seeds), 1)), acts))
    half = tr["reward"].shape[0] // 2
    per_decision = tr["reward"][half:].sum(0) / (decisions - decisions // 2)
    speed = tr["speed"][half:].mean(0).reshape(len(seeds), n).mean(0)
    fell = tr["done"].max(0).reshape(len(seeds), n).max(0) > 0
    return per_decision.reshape(len(seeds), n), speed, fell


def run(args: argparse.Namespace) -> dict[str, Any]:
    import jax
    import jax.numpy as jp
    import ml_collections

    from vkhex.learn import experiment, policy
    from vkhex.robot import gait
    from vkhex.sim import rollout
    from vkhex.sim.env import VkHexEnv

    record = experiment.read_config(args.run_dir)
    cfg = rollout.eval_config(randomize=False, base=ml_collections.ConfigDict(record["env"]))
    env = VkHexEnv(cfg)
    nets, like = policy.policy_networks(record)
    decisions = rollout.num_decisions(env, args.seconds)
    learned = rollout.make_rollout(env, policy.policy_apply(record, nets), decisions)
    params = policy.restore_policy_params(args.run_dir, like, None)
    fixed = rollout.make_rollout(env, None, decisions)
    gp = gait.GaitParams.from_config(cfg.gait)
    periodic = tuple(gait.periodic_entries(gp))
    ts = np.linspace(0.0, 1.0, args.points)
    out: dict[str, Any] = {
        "run_dir": str(args.run_dir),
        "gait": args.gait,
        "seconds": decisions * env.dt,
        "decisions": decisions,
        "seeds": list(range(args.seed, args.seed + args.seeds)),
        "speeds": {},
    }
    for v in args.speeds:
        cmd = jp.array([[v, 0.0, 0.0]], jp.float32)
        traj = jax.tree.map(
            np.asarray, learned(rollout.rollout_keys(args.seed, 1), cmd, None, params)
        )
        acts = traj["action"][:, 0]
        a = _policy_action(acts[len(acts) // 2 :], periodic)
        b = np.asarray(rollout.rhythmic_action(env, args.gait, v), np.float64)
        entry: dict[str, Any] = {"policy_action": a.tolist(), "gait_action": b.tolist()}
        for mode in args.modes:
            A = path_actions(
                a, b, ts, mode, speed=v, duty_min=gp.duty_min, duty_max=gp.duty_max,
                cycle_time=gp.cycle_time, step_length_max=gp.step_length_max, periodic=periodic,
            )  # fmt: skip
            ret, speed, fell = held_returns(fixed, cmd, A, out["seeds"], decisions)
            entry[mode] = [
                {
                    "t": float(t),
                    "return_per_decision": float(ret[:, i].mean()),
                    "return_sd": float(ret[:, i].std()),
                    "speed": float(speed[i]),
                    "fell": bool(fell[i]),
                    "action": A[i].tolist(),
                }
                for i, t in enumerate(ts)
            ]
        out["speeds"][str(v)] = entry
    return out


def add_held_options(p: argparse.ArgumentParser) -> None:
    """The held-rollout options of the landscape probes (this module, coordination_path,
    spacing_path): seeds, first seed, rollout seconds, JSON path."""
    p.add_argument("--seeds", type=int, default=2)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--seconds", type=float, default=8.0)
    p.add_argument("--json")


def run_and_write(run: Any, args: argparse.Namespace) -> dict[str, Any]:
    """``run(args)``, written to ``args.json`` when given."""
    out = run(args)
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(out, indent=1))
    return out


def main(argv: list[str] | None = None) -> dict[str, Any]:
    p = argparse.ArgumentParser(prog="python -m eval.gait_path", description=__doc__)
    p.add_argument("run_dir")
    p.add_argument("--gait", default="tripod", help="rhythmic gait at the path's end")
    p.add_argument("--speeds", type=float, nargs="+", default=[0.3, 0.5, 0.6])
    p.add_argument("--points", type=int, default=11)
    p.add_argument("--modes", nargs="+", choices=MODES, default=list(MODES))
    add_held_options(p)
    args = p.parse_args(argv)
    out = run_and_write(run, args)
    for v, entry in out["speeds"].items():
        for mode in args.modes:
            cells = " ".join(
                f"{r['return_per_decision']:.2f}{'F' if r['fell'] else ''}" for r in entry[mode]
            )
            print(f"{float(v):.2f} m/s {mode:13s} return/decision t=0..1: {cells}", flush=True)
    return out


if __name__ == "__main__":
    main()
