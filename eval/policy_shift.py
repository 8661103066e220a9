"""How far a run's policy moves between checkpoints, per action entry, in the raw (pre-tanh)
Gaussian that PPO's KL and ratio see and in the action the robot gets.

    python -m eval.policy_shift RUN [--envs 64] [--decisions 4] [--json PATH]

For each pair of consecutive kept checkpoints (old, new): observations from rollouts of the
old policy (the nominal model with the training's sensor noise and pushes, commands uniform
in the env's training range), then per
action entry, averaged over those observations, Brax's KL(old || new) of the two raw
Gaussians (the quantity Brax's PPO logs as ``training/kl_mean``, summed over entries), the
mean |change| of the deterministic action (the shorter arc on a periodic entry), and the
share of observations at which the old action is saturated (|a| > 0.99; tanh entries
only). The KL needs PPO's checkpoint (it holds the distribution's parameters); for SAC, TD3
and DDPG runs only the action's change is given. It answers
whether a large ``training/kl_mean`` is the policy changing what the robot does or the raw
mean drifting where tanh is flat. The same sums are also given apart for the standing start
(each rollout's first decision, the state every episode begins in, where no leg has started)
and for the later decisions (the gait): in PPO runs of the fast preset with 4 passes per
batch instead of its 16 the start's raw std collapses and its KL is 3 to 550 times the
rest's, so it decides the logged mean (docs/learning.md, twentieth session).
"""

from __future__ import annotations

import argparse
import json
from typing import Any

import jax
import jax.numpy as jp
import ml_collections
import numpy as np

from vkhex import layout
from vkhex.learn import checkpoint as ckpt
from vkhex.learn import experiment, policy
from vkhex.sim import rollout
from vkhex.sim.env import VkHexEnv


def gaussian_kl(loc_old, scale_old, loc_new, scale_new):
    """Per entry KL(old || new) of two diagonal Gaussians, as Brax's
    ``NormalDistribution.kl_divergence`` computes it before its sum over entries."""
    return (
        jp.log(scale_new / scale_old + 1e-5)
        + (jp.square(scale_old) + jp.square(loc_old - loc_new)) / (2.0 * jp.square(scale_new))
        - 0.5
    )


def action_change(a_old, a_new, periodic_mask):
    """a_new - a_old per entry; on a periodic entry (the circle [-1, 1)) the shorter arc."""
    change = a_new - a_old
    return jp.where(periodic_mask, jp.mod(change + 1.0, 2.0) - 1.0, change)


def split_start(obs, decisions: int) -> dict[str, Any]:
    """{"start": ..., "running": ...}: ``_observations_fn``'s rows split into each rollout's
    first decision (the standing start, no leg started) and its later decisions."""
    per_env = obs.reshape(-1, decisions, obs.shape[-1])
    return {
        "start": per_env[:, 0],
        "running": per_env[:, 1:].reshape(-1, obs.shape[-1]),
    }


def _observations_fn(env: VkHexEnv, act, n_envs: int, decisions: int):
    """Jitted ``(params, key) -> [n_envs * decisions, obs]``: the observations of the policy
    ``act(params, obs)``'s rollouts, one compilation for every checkpoint of a run."""
    lo, hi = env.config.command.vx_range

    def one(params, key):
        k_reset, k_cmd = jax.random.split(key)
        vx = jax.random.uniform(k_cmd, (), minval=lo, maxval=hi)
        state = env.set_command(env.reset(k_reset), jp.array([vx, 0.0, 0.0]))

        def body(s, _):
            return env.step(s, act(params, s.obs)), s.obs

        return jax.lax.scan(body, state, None, length=decisions)[1]

    @jax.jit
    def observations(params, key):
        obs = jax.vmap(one, in_axes=(None, 0))(params, jax.random.split(key, n_envs))
        return obs.reshape(-1, obs.shape[-1])

    return observations


def shift(run: str, n_envs: int = 64, decisions: int = 4, seed: int = 0) -> dict[str, Any]:
    record = experiment.read_config(run)
    is_ppo = record["algorithm"] == "ppo"
    nets, like = policy.policy_networks(record)
    cfg = rollout.eval_config(randomize=True, base=ml_collections.ConfigDict(record["env"]))
    env = VkHexEnv(cfg)
    act = jax.jit(policy.policy_apply(record, nets))
    periodic = tuple(record["agent"].get("periodic_entries") or ())
    periodic_mask = jp.array([i in periodic for i in range(layout.ACTION_SIZE)])

    @jax.jit
    def compare(old, new, obs):
        a_old, a_new = act(old, obs), act(new, obs)
        change = action_change(a_old, a_new, periodic_mask)
        saturated = (jp.abs(a_old) > 0.99).mean(0)
        if not is_ppo:  # the action's change only
            nan = jp.full(a_old.shape[-1], jp.nan)
            return nan, jp.abs(change).mean(0), saturated, nan, nan

        def raw(params):
            normalizer, pi = params
            logits = nets.policy_network.apply(normalizer, pi, obs)
            return nets.parametric_action_distribution.create_dist(logits)

        d_old, d_new = raw(old), raw(new)
        kl = gaussian_kl(d_old.loc, d_old.scale, d_new.loc, d_new.scale)
        loc_change = jp.abs(d_new.loc - d_old.loc).mean(0)
        return kl.mean(0), jp.abs(change).mean(0), saturated, d_old.scale.mean(0), loc_change

    checkpointer = ckpt.Checkpointer(run)
    steps = checkpointer.steps()
    checkpointer.close()
    params = {s: policy.restore_policy_params(run, like, s) for s in steps}
    names = [
        name if n == 1 else f"{name}[{k}]" for name, n in layout.ACTION_LAYOUT for k in range(n)
    ]
    observations = _observations_fn(env, act, n_envs, decisions)
    pairs = []
    for old, new in zip(steps[:-1], steps[1:], strict=True):
        obs = observations(params[old], jax.random.PRNGKey(seed))
        kl, da, sat, std, dloc = (np.asarray(x) for x in compare(params[old], params[new], obs))
        by_state = {}
        for name, part in split_start(obs, decisions).items():
            p_kl, p_da, _, p_std, _ = (
                np.asarray(x) for x in compare(params[old], params[new], part)
            )
            by_state[name] = {
                "observations": int(part.shape[0]),
                "kl_sum": float(p_kl.sum()) if is_ppo else None,
                "mean_abs_action_change": [float(x) for x in p_da],
                "old_raw_std": [float(x) for x in p_std] if is_ppo else None,
            }
        tanh = np.array([i not in periodic for i in range(len(kl))])
        pairs.append(
            {
                "old": old,
                "new": new,
                "kl_sum": float(kl.sum()) if is_ppo else None,
                # the KL's share in tanh entries saturated at most observations
                "kl_tanh_saturated_share": float(
                    (kl * tanh * (sat > 0.5)).sum() / max(kl.sum(), 1e-12)
                )
                if is_ppo
                else None,
                "entries": [
                    {
                        "entry": str(names[i]),
                        "periodic": not bool(tanh[i]),
                        "kl": float(kl[i]) if is_ppo else None,
                        "mean_abs_action_change": float(da[i]),
                        "old_saturated_share": float(sat[i]) if tanh[i] else None,
                        "old_raw_std": float(std[i]) if is_ppo else None,
                        # |new - old| of the raw mean; on a periodic entry a whole period
                        # (2) of it leaves the action as it was
                        "mean_abs_raw_loc_change": float(dloc[i]) if is_ppo else None,
                    }
                    for i in range(len(kl))
                ],
                # the same split by state: the standing start (each rollout's first
                # decision, 1 in episode_length of PPO's batch) and every later decision
                **by_state,
            }
        )
    return {
        "run": run,
        "algorithm": record["algorithm"],
        "envs": n_envs,
        "decisions": decisions,
        "seed": seed,
        "pairs": pairs,
    }


def main(argv: list[str] | None = None) -> dict[str, Any]:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("run")
    p.add_argument("--envs", type=int, default=64)
    p.add_argument("--decisions", type=int, default=4)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", help="write the result here")
    a = p.parse_args(argv)
    out = shift(a.run, a.envs, a.decisions, a.seed)
    for pr in out["pairs"]:
        kl = "" if pr["kl_sum"] is None else f"  KL sum {pr['kl_sum']:9.3f}"
        if pr["kl_sum"] is not None:
            kl += f"  share in saturated tanh entries {pr['kl_tanh_saturated_share']:.2f}"
        print(f"{pr['old']:>9,} -> {pr['new']:>9,}{kl}")
        for part in ("start", "running"):
            b = pr[part]
            line = "" if b["kl_sum"] is None else f"KL sum {b['kl_sum']:9.3f}  "
            da = " ".join(f"{x:.2f}" for x in b["mean_abs_action_change"])
            std = (
                ""
                if b["old_raw_std"] is None
                else "  std " + " ".join(f"{x:.3f}" for x in b["old_raw_std"])
            )
            print(f"    {part:>8} ({b['observations']} obs)  {line}|da| {da}{std}")
        for e in pr["entries"]:
            sat = "-" if e["old_saturated_share"] is None else f"{e['old_saturated_share']:.2f}"
            raw = ""
            if e["kl"] is not None:
                raw = (
                    f"  KL {e['kl']:8.3f}  std {e['old_raw_std']:.3f}"
                    f"  |d raw loc| {e['mean_abs_raw_loc_change']:.3f}"
                )
            print(
                f"    {e['entry']:>16}  |da| {e['mean_abs_action_change']:.3f}"
                f"  saturated {sat}{raw}"
            )
    if a.json:
        with open(a.json, "w") as f:
            json.dump(out, f, indent=1)
    return out


if __name__ == "__main__":
    main()
