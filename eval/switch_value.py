"""Can a one-decision change of gait show its worth? The switch test of a planner design.

    python -m eval.switch_value [--from_probe PROBE.json] [--speeds 0.3 0.5]
        [--variant NAME:KEY=VALUE,KEY=VALUE ...] [--seeds 4] [--json PATH]

A critic-based learner improves its policy one decision at a time: it moves toward an
action b where Q(s, b), the return of b for one decision and then its own policy, beats
its own action's. If a gait is better only when held (the switch costs before it pays, or
one decision of it barely changes what the legs do), that test never passes and the
learner stays in its gait (``eval.critic_probe`` measures this on trained runs).

Here the "policy" is a fixed action A held (``--from_probe``: the trained policy's mean
action at each speed from an ``eval.critic_probe`` JSON; default: duty 0.15 in the wave's
pattern), and each rhythmic gait B at the command is tried, from a state settled in A
(``--warmup`` decisions), as

- ``once``: B for one decision, then A again (the one-step test);
- ``commitK``: B for K decisions, then A;
- ``hold``: B from then on,

each as the return discounted with the env's per-decision discount (``--gamma`` per
100 Hz tick, Table 2's 0.99 by default) over ``--seconds``, minus A held (``stay``).
Falls end a return. Each ``--variant`` (env-config overrides of the planner or decision
structure) builds its own env, so one run compares designs: a design in which ``once`` >
0 wherever ``hold`` > 0 lets one-step improvement find the better gait. Nominal model
(no randomization, noise or pushes), the robot starting in A's gait.
"""

from __future__ import annotations

import argparse
import ast
import json
import pathlib

import jax
import jax.numpy as jp
import numpy as np

from vkhex.learn import experiment
from vkhex.learn.agents.wrappers import decision_discount
from vkhex.robot import gait
from vkhex.sim import env as env_lib
from vkhex.sim import rollout
from vkhex.sim.env import VkHexEnv

GAITS = tuple(gait.RHYTHMIC_GAITS)
COMMITS = (2, 3)


def parse_variant(text: str) -> tuple[str, tuple[tuple[str, object], ...]]:
    """'name:key=value,key=value' -> (name, overrides); 'name:' is the default env."""
    name, _, rest = text.partition(":")
    pairs = []
    for item in filter(None, rest.split(",")):
        key, _, value = item.partition("=")
        try:
            pairs.append((key, ast.literal_eval(value)))
        except (ValueError, SyntaxError):
            pairs.append((key, value))
    return name, tuple(pairs)


def make_env(overrides) -> VkHexEnv:
    cfg = rollout.eval_config(randomize=False, initial_gait="action")
    cfg.command.resample_seconds = None
    return VkHexEnv(experiment.apply_overrides(cfg, overrides))


def make_switch(env: VkHexEnv, warmup: int, horizon: int, gamma_tick: float = 0.99):
    """Jitted run(keys [S, 2], command [3], a [7], b [C, 7], k [K]) -> [S, C, K] returns
    and [S, C, horizon] per-decision rewards of holding b (k = horizon); returns
    discounted by ``gamma_tick`` per 100 Hz tick (Table 2's 0.99 by default)."""
    gamma = decision_discount(gamma_tick, env)

    def one(key, command, a, b, k):
        state = env.set_command(env.reset(key), command)

        def body(carry, t):
            state, alive, total = carry
            use_b = (t >= warmup) & (t < warmup + k)
            nxt = env.step(state, jp.where(use_b, b, a))
            counted = (t >= warmup).astype(jp.float32)
            r = alive * nxt.reward * counted
            total = total + gamma ** jp.maximum(t - warmup, 0) * r
            alive = alive * (1.0 - nxt.done * counted)
            return (nxt.replace(done=jp.zeros_like(nxt.done)), alive, total), r

        init = env_lib.batched_like((state, jp.ones(()), jp.zeros(())), key)  # one trace
        (_, _, total), rewards = jax.lax.scan(body, init, jp.arange(warmup + horizon))
        return total, rewards[warmup:]

    over_k = jax.vmap(one, in_axes=(None, None, None, None, 0))
    over_b = jax.vmap(over_k, in_axes=(None, None, None, 0, None))
    over_seeds = jax.vmap(over_b, in_axes=(0, None, None, None, None))
    return jax.jit(over_seeds), gamma


def run(args: argparse.Namespace) -> dict:
    probe = json.loads(pathlib.Path(args.from_probe).read_text()) if args.from_probe else None
    keys = jax.random.split(jax.random.PRNGKey(args.seed), args.seeds)
    out = {
        "seeds": args.seeds,
        "warmup": args.warmup,
        "seconds": args.seconds,
        "gamma_tick": args.gamma,
        "variants": {},
    }
    for text in args.variant:
        name, overrides = parse_variant(text)
        env = make_env(overrides)
        horizon = rollout.num_decisions(env, args.seconds)
        switch, gamma = make_switch(env, args.warmup, horizon, args.gamma)
        commits = jp.asarray([1, *COMMITS, horizon])
        rows = []
        for v in args.speeds:
            if probe is not None:
                row = min(probe["rows"], key=lambda r: abs(r["cmd"] - v))
                a = jp.asarray(row["action"], jp.float32)
            else:
                wave = rollout.rhythmic_action(env, "wave", v)
                a = wave.at[0].set(-1.0)  # duty_min, the wave's pattern and step
            bs = jp.stack([a, *(rollout.rhythmic_action_within_reach(env, g, v) for g in GAITS)])
            ret, rewards = jax.device_get(
                switch(keys, jp.array([v, 0.0, 0.0]), a, bs, commits)
            )  # [S, C, K], [S, C, K, H]
            stay = ret[:, 0, -1]  # A "switched" to A
            res = {"cmd": v, "a": [float(x) for x in a], "stay": float(stay.mean())}
            for i, g in enumerate(GAITS, start=1):
                gain = ret[:, i, :] - stay[:, None]  # [S, K]
                mean = gain.mean(0)
                se = gain.std(0) / np.sqrt(max(args.seeds - 1, 1))
                labels = ["once", *(f"commit{k}" for k in COMMITS), "hold"]
                res[g] = {lab: float(m) for lab, m in zip(labels, mean, strict=True)}
                res[g].update({f"{lab}_se": float(s) for lab, s in zip(labels, se, strict=True)})
                res[g]["hold_rewards"] = [float(x) for x in rewards[:, i, -1].mean(0)]
            res["stay_rewards"] = [float(x) for x in rewards[:, 0, -1].mean(0)]
            rows.append(res)
        out["variants"][name] = {
            "overrides": [list(p) for p in overrides],
            "gamma_per_decision": gamma,
            "decisions": horizon,
            "rows": rows,
        }
    return out


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(prog="python -m eval.switch_value", description=__doc__)
    p.add_argument("--from_probe", metavar="PROBE.json")
    p.add_argument("--speeds", type=float, nargs="+", default=[0.3, 0.5])
    p.add_argument("--variant", nargs="+", default=["default:"])
    p.add_argument("--seeds", type=int, default=4)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--warmup", type=int, default=4, help="decisions of A before the switch")
    p.add_argument("--seconds", type=float, default=6.0, help="of each return")
    p.add_argument(
        "--gamma", type=float, default=0.99, help="discount per 100 Hz tick (Table 2: 0.99)"
    )
    p.add_argument("--json")
    a = p.parse_args(argv)
    out = run(a)
    if a.json:
        pathlib.Path(a.json).write_text(json.dumps(rollout.json_safe(out), indent=2))
    for name, var in out["variants"].items():
        print(
            f"{name}: gamma/decision {var['gamma_per_decision']:.3f}, {var['decisions']} decisions"
        )
        for row in var["rows"]:
            print(f"  cmd {row['cmd']:.2f}  stay {row['stay']:.2f}")
            for g in GAITS:
                r = row[g]
                cells = "  ".join(
                    f"{k} {r[k]:+6.2f}±{r[k + '_se']:.2f}"
                    for k in ("once", *(f"commit{c}" for c in COMMITS), "hold")
                )
                print(f"    {g:10s} {cells}")
    return out


if __name__ == "__main__":
    main()
