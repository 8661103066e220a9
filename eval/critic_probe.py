"""What an off-policy run's critic ranks best, beside what the env returns.

    python -m eval.critic_probe RUN_DIR [--speeds 0.1 0.3 0.5] [--seeds 4] [--json PATH]

Why a learner stays in its gait has three possible answers, and this tells them apart.
From states the trained policy reaches at each commanded speed (nominal model, after
``--warmup`` decisions of its own), every candidate action (the policy's own, and the
three rhythmic gaits at the command) is scored four ways:

- ``q``: the run's critic, min over its critics (what the actor climbs); ``q_mean``: their
  mean (does the min's pessimism, not the critics themselves, rank unvisited gaits low?);
- ``once``: the Monte Carlo return of taking the candidate for one decision and then
  following the policy, discounted with the run's per-decision discount over
  ``--horizon`` decisions (what ``q`` estimates; ``q - once`` is the critic's error);
- ``commitK`` (``--commits``): the candidate for K decisions, then the policy (a gait
  change completes over a cycle: two half-cycle decisions, one of the default cycle);
- ``hold``: the return of holding the candidate for all of them (what switching to that
  gait is worth at the run's horizon; the transient of the switch included);
- ``per_decision``: ``hold``'s undiscounted reward per decision (the gait's worth once
  settled, as ``eval.gait_landscape`` ranks gaits).

Then: if ``hold`` ranks a rhythmic gait above the policy, the reward at the run's discount
prefers switching; if ``q`` does not see it, the critic is the bottleneck; if ``q`` ranks it
higher and the actor still does not move, the actor's optimisation is. Also printed: the
critic's gradient at the policy's action, per action entry (the direction the actor is
pushed), and the duty entry's pre-tanh mean (how saturated it is).
Falls end a return (no reward after the first fall).
"""

from __future__ import annotations

import argparse
import json
import pathlib

import jax
import jax.numpy as jp
import ml_collections
import numpy as np

from vkhex import layout
from vkhex.learn import agents, experiment, offpolicy_runner
from vkhex.learn import checkpoint as ckpt
from vkhex.learn.agents import offpolicy
from vkhex.learn.agents.wrappers import decision_discount
from vkhex.robot import gait
from vkhex.sim import env as env_lib
from vkhex.sim import rollout
from vkhex.sim.env import VkHexEnv

GAITS = tuple(gait.RHYTHMIC_GAITS)


def restore_agent(run_dir: str, step: int | None = None):
    """(record, agent config, networks, TrainState without its buffer, step)."""
    record = experiment.read_config(run_dir)
    if record["algorithm"] not in agents.ALGORITHMS:
        raise SystemExit(f"{run_dir}: {record['algorithm']} has no Q critic (off-policy only)")
    cfg = offpolicy_runner.agent_config_from_json(record["agent"])
    train_env = VkHexEnv(ml_collections.ConfigDict(record["env"]))
    init_fn, _ = offpolicy.make_train(train_env, cfg, train_env.randomization_fn)
    like = jax.eval_shape(init_fn, jax.random.PRNGKey(cfg.seed))
    if not record.get("checkpoint_buffer", True):
        like = like.replace(buffer=None)
    checkpointer = ckpt.Checkpointer(run_dir)
    try:
        step, state = checkpointer.restore("state", like, step)
    finally:
        checkpointer.close()
    obs_size = layout.size(layout.obs_layout_for(record["env"]))
    nets = agents.networks_from_config(cfg, obs_size, layout.ACTION_SIZE)
    return record, cfg, nets, state.replace(buffer=None), step


def make_probe(
    env: VkHexEnv,
    nets,
    gamma: float,
    warmup: int,
    horizon: int,
    commits: tuple[int, ...],
    warm_with: int | None = None,
):
    """Jitted probe(params, key, command [3], candidates [C, 7]) -> dict of [C], [K, C] or
    [7] per key."""

    def pi(params, obs):
        normalizer, actor, _ = params
        return nets.mode(nets.actor_apply(normalizer, actor, obs))

    def returns(params, state, fixed, commit):
        def body(carry, t):
            state, alive, total, plain = carry
            action = jp.where(t < commit, fixed, pi(params, state.obs))
            nxt = env.step(state, action)
            r = alive * nxt.reward
            alive = alive * (1.0 - nxt.done)
            carry = (
                nxt.replace(done=jp.zeros_like(nxt.done)),
                alive,
                total + gamma**t * r,
                plain + r,
            )
            return carry, None

        zero = jp.zeros(())
        init = env_lib.batched_like((state, jp.ones(()), zero, zero), state.info["rng"])
        (_, alive, total, plain), _ = jax.lax.scan(body, init, jp.arange(horizon))
        return total, plain / horizon, 1.0 - alive

    def probe(params, key, command, candidates):
        normalizer, actor, critic = params
        state = env.set_command(env.reset(key), command)

        def warm(state, _):
            own = pi(params, state.obs)
            nxt = env.step(state, own if warm_with is None else candidates[warm_with])
            return nxt.replace(done=jp.zeros_like(nxt.done)), None

        state = env_lib.batched_like(state, key)  # one trace of the scan bodies
        state, _ = jax.lax.scan(warm, state, None, length=warmup)
        own = pi(params, state.obs)
        cands = jp.concatenate([own[None], candidates])
        obs = jp.broadcast_to(state.obs, (cands.shape[0], *state.obs.shape))
        q_each = nets.critic_apply(normalizer, critic, obs, cands)  # [C, critics]
        q = jp.min(q_each, axis=-1)
        # [K, C]: the candidate for k decisions, then the policy; k = 1, commits, horizon
        ks = jp.asarray([1, *commits, horizon])
        total, plain, fell = jax.vmap(
            lambda k: jax.vmap(lambda a: returns(params, state, a, k))(cands)
        )(ks)
        once, commit, hold = total[0], total[1:-1], total[-1]
        per_decision, fell_once, fell = plain[-1], fell[0], fell[-1]
        grad = jax.grad(lambda a: jp.min(nets.critic_apply(normalizer, critic, state.obs, a)))(own)
        out = nets.actor_apply(normalizer, actor, state.obs)
        pre_tanh = nets.gaussian(out)[0] if nets.stochastic else out
        return {
            "q": q,
            "q_mean": jp.mean(q_each, axis=-1),
            "once": once,
            "commit": commit,
            "hold": hold,
            "per_decision": per_decision,
            "fell_hold": fell,
            "fell_once": fell_once,
            "dq_da": grad,
            "pre_tanh": pre_tanh,
            "action": own,
        }

    return jax.jit(jax.vmap(probe, in_axes=(None, 0, None, None)))


def probe_run(
    run_dir: str,
    speeds: list[float],
    seeds: int,
    warmup: int,
    horizon: int,
    step: int | None,
    commits: tuple[int, ...] = (2, 3),
    warmup_gait: str | None = None,
) -> dict:
    """``warmup_gait``: settle in that rhythmic gait instead of the policy's (states the
    policy's own rollouts do not visit: does it, and does its critic, keep a better gait it
    finds itself in?)."""
    record, cfg, nets, state, step = restore_agent(run_dir, step)
    env_cfg = rollout.eval_config(randomize=False, base=ml_collections.ConfigDict(record["env"]))
    env = VkHexEnv(env_cfg)
    gamma = decision_discount(cfg.discount, env)
    warm_with = None if warmup_gait is None else GAITS.index(warmup_gait)
    run = make_probe(env, nets, gamma, warmup, horizon, commits, warm_with)
    params = (state.normalizer, state.actor_params, state.critic_params)
    names = ("policy", *GAITS)
    keys = jax.random.split(jax.random.PRNGKey(0), seeds)
    rows = []
    for v in speeds:
        candidates = jp.stack([rollout.rhythmic_action_within_reach(env, g, v) for g in GAITS])
        out = jax.device_get(run(params, keys, jp.array([v, 0.0, 0.0]), candidates))
        row = {"cmd": v}
        for k in ("q", "q_mean", "once", "hold", "per_decision", "fell_hold", "fell_once"):
            mean, se = out[k].mean(0), out[k].std(0) / np.sqrt(max(seeds - 1, 1))
            row[k] = {n: float(m) for n, m in zip(names, mean, strict=True)}
            row[k + "_se"] = {n: float(s) for n, s in zip(names, se, strict=True)}
        for i, k in enumerate(commits):
            mean = out["commit"][:, i].mean(0)
            se = out["commit"][:, i].std(0) / np.sqrt(max(seeds - 1, 1))
            row[f"commit{k}"] = {n: float(m) for n, m in zip(names, mean, strict=True)}
            row[f"commit{k}_se"] = {n: float(x) for n, x in zip(names, se, strict=True)}
        row["dq_da"] = [float(x) for x in out["dq_da"].mean(0)]
        row["pre_tanh"] = [float(x) for x in out["pre_tanh"].mean(0)]
        row["action"] = [float(x) for x in out["action"].mean(0)]
        scored = ("q", "q_mean", "once", *(f"commit{k}" for k in commits), "hold", "per_decision")
        row["best"] = {k: max(row[k], key=row[k].get) for k in scored}
        rows.append(row)
    return {
        "run_dir": str(run_dir),
        "step": int(step),
        "algorithm": record["algorithm"],
        "gamma_per_decision": gamma,
        "warmup": warmup,
        "warmup_gait": warmup_gait,
        "horizon": horizon,
        "commits": list(commits),
        "seeds": seeds,
        "candidates": list(names),
        "rows": rows,
    }


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(prog="python -m eval.critic_probe", description=__doc__)
    p.add_argument("run_dir")
    p.add_argument("--speeds", type=float, nargs="+", default=[0.1, 0.3, 0.5])
    p.add_argument("--seeds", type=int, default=4)
    p.add_argument("--warmup", type=int, default=6, help="policy decisions before the probe")
    p.add_argument("--horizon", type=int, default=20, help="decisions per Monte Carlo return")
    p.add_argument("--step", type=int, default=None, help="checkpoint (default: newest)")
    p.add_argument(
        "--commits",
        type=int,
        nargs="*",
        default=[2, 3],
        help="also hold each candidate for this many decisions, then follow the policy",
    )
    p.add_argument(
        "--warmup_gait", choices=GAITS, help="settle in this gait, not the policy's (default)"
    )
    p.add_argument("--json")
    a = p.parse_args(argv)
    out = probe_run(
        a.run_dir,
        a.speeds,
        a.seeds,
        a.warmup,
        a.horizon,
        a.step,
        tuple(a.commits),
        a.warmup_gait,
    )
    if a.json:
        pathlib.Path(a.json).write_text(json.dumps(rollout.json_safe(out), indent=2))
    print(f"{a.run_dir} step {out['step']:,}  gamma/decision {out['gamma_per_decision']:.3f}")
    for row in out["rows"]:
        print(f"cmd {row['cmd']:.2f} m/s  action {np.round(row['action'], 2)}")
        print(f"  pre-tanh {np.round(row['pre_tanh'], 2)}  dQ/da {np.round(row['dq_da'], 3)}")
        commits = (f"commit{c}" for c in out["commits"])
        for k in ("q", "q_mean", "once", *commits, "hold", "per_decision"):
            cells = "  ".join(
                f"{n} {row[k][n]:7.2f}±{row[k + '_se'][n]:.2f}" for n in out["candidates"]
            )
            print(f"  {k:12s} {cells}   best {row['best'][k]}")
        print(f"  fell (hold)  {row['fell_hold']}")
    return out


if __name__ == "__main__":
    main()
