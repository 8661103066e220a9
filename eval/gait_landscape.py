"""The fixed-gait landscape of the training task: which fixed action the reward ranks best
at each commanded speed, before any learning.

    python -m eval.gait_landscape [--json eval/results/gait_landscape.json]
                                  [--plot eval/results/gait_landscape.png] [--quick]

A grid of fixed actions: duty factor (P_swing) x phase-offset pattern (the three rhythmic
gaits' and ``--random_patterns`` random ones, drawn once from ``--pattern_seed``) x step
length (``--step_factors`` times the step s = v (1 - P) T that walks at the command),
and the three rhythmic gaits at ``--slow_factors`` of that step (0: stepping in place) to
show that the reward ranks walking at the command above walking slower or not at all.
Every action runs at every commanded speed for one training episode (env
``episode_seconds``, decisions of the env's default config, a command held for the whole
episode) on ``--seeds`` models with Table 3 randomization, Table 4 noise and pushes, as
in training; the robot starts in the action's own gait (``initial_gait = "action"``).
Rollout i of every action at a speed meets the same model and noise (paired seeds).

Per action and speed: the return per decision (eq. 15 with vkhex's deviations, the env's
default reward, summed up to and including a fall and divided by the episode's decisions)
with its standard error over seeds, the mean speed, CoT and falls. Per speed: the best
action overall, and the best action of each family (the rhythmic gait nearest to the
action, ``vkhex.sim.rollout.nearest_gait``), with the paired difference of each family's
best to the overall best and its standard error. "The optimum depends on speed" means
the best family changes between speeds, each time by more than two standard errors.

The defaults are the grid of the committed ``eval/results/gait_landscape.json`` (7 duties,
the range's top 0.55 among them, x 4 patterns x 2 step factors x 7 speeds, less the steps
over ``gait.step_length_max``, plus the slow rhythmic gaits; 4 seeds, 1208 rollouts, 17 min
on 2 shared CPU cores); a GPU takes ``--seeds 8 --random_patterns 3 --step_factors 0.9 1.0
1.1 1.2 --batch 4096``. ``--decision_cycles 1`` evaluates the same actions with one
decision per gait cycle (a diagnostic of the decision window, see docs/hierarchy.md).
"""

from __future__ import annotations

import argparse
import json
import pathlib
import time
from collections.abc import Sequence
from typing import Any

import jax
import jax.numpy as jp
import ml_collections
import numpy as np

from eval.switch_value import parse_variant
from vkhex.learn import experiment
from vkhex.robot import gait
from vkhex.sim import env as env_lib
from vkhex.sim import rewards, rollout

SPEEDS = (0.05, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6)
# The range's top (gait.duty_max 0.55) is the only duty whose step to 0.6 m/s fits the
# planner's 0.19 m bound (gait.step_length_max), so it is on the grid.
DUTIES = (0.15, 1 / 6, 0.25, 1 / 3, 0.42, 0.5, 0.55)
STEP_FACTORS = (1.0, 1.15)
SLOW_FACTORS = (0.0, 0.5)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="python -m eval.gait_landscape", description=__doc__.split("\n")[0]
    )
    p.add_argument("--json", metavar="PATH", default="eval/results/gait_landscape.json")
    p.add_argument("--plot", metavar="PATH", default="eval/results/gait_landscape.png")
    p.add_argument("--speeds", type=float, nargs="+", default=list(SPEEDS))
    p.add_argument("--duties", type=float, nargs="+", default=list(DUTIES))
    p.add_argument("--step_factors", type=float, nargs="+", default=list(STEP_FACTORS))
    p.add_argument(
        "--slow_factors",
        type=float,
        nargs="*",
        default=list(SLOW_FACTORS),
        help="step factors below 1 of the rhythmic gaits (under-speed rows)",
    )
    p.add_argument(
        "--action_noise",
        type=float,
        default=0.0,
        help="pre-tanh Gaussian std on every entry of the action, drawn afresh each "
        "decision (the exploration noise of a SAC / PPO policy around its mean)",
    )
    p.add_argument("--random_patterns", type=int, default=1)
    p.add_argument("--pattern_seed", type=int, default=0)
    p.add_argument("--seeds", type=int, default=4, help="randomized models per action")
    p.add_argument("--nominal", action="store_true", help="no randomization, noise, pushes")
    p.add_argument("--batch", type=int, default=512, help="rollouts per compiled call")
    p.add_argument("--quick", action="store_true", help="a tiny grid and 2 decisions (tests, CPU)")
    p.add_argument("--episode_steps", type=int, default=None, help="decisions (default env's)")
    p.add_argument(
        "--env",
        nargs="*",
        default=[],
        metavar="KEY=VALUE",
        help="env-config overrides (e.g. reward.energy_speed=capped), to rank reward designs",
    )
    p.add_argument(
        "--decision_cycles",
        type=float,
        default=None,
        help="gait cycles per decision (default: the env's decision.cycles)",
    )
    return p.parse_args(argv)


def patterns(num_random: int, seed: int) -> dict[str, tuple[float, ...]]:
    """Offset patterns of legs 2..6 (cycles): the rhythmic gaits' and random draws."""
    out = {name: tuple(offsets) for name, (_, offsets) in gait.RHYTHMIC_GAITS.items()}
    rng = np.random.default_rng(seed)
    for i in range(num_random):
        out[f"random{i}"] = tuple(float(x) for x in rng.uniform(0.0, 1.0, 5))
    return out


def grid(args: argparse.Namespace, params: gait.GaitParams) -> list[dict[str, Any]]:
    """The fixed actions per speed: dicts of speed, duty, pattern, offsets, step factor,
    step (m) and the [7] action; steps over ``step_length_max`` are left out."""
    rows = []
    for v in args.speeds:
        cells = [
            (name, offsets, duty, f)
            for name, offsets in patterns(args.random_patterns, args.pattern_seed).items()
            for duty in args.duties
            for f in args.step_factors
        ]
        cells += [
            (name, offsets, duty, f)
            for name, (duty, offsets) in gait.RHYTHMIC_GAITS.items()
            for f in args.slow_factors
        ]
        for name, offsets, duty, f in cells:
            step = f * float(gait.feedforward_step(v, duty, params))
            if step > params.step_length_max + 1e-9:
                continue
            cmd = gait.GaitCommand(
                duty=np.float64(duty),
                offsets=np.asarray(offsets, np.float64),
                step_length=np.float64(step),
                heading=np.array([1.0, 0.0]),
            )
            action = gait.command_to_action(cmd, params)
            rows.append(
                dict(
                    speed=float(v),
                    duty=float(duty),
                    pattern=name,
                    offsets=[float(o) for o in offsets],
                    step_factor=float(f),
                    step=step,
                    action=[float(a) for a in action],
                )
            )
    return rows


def make_run(env: env_lib.VkHexEnv, num_steps: int, randomize: bool, action_noise: float = 0.0):
    """jitted (keys [B, 2], commands [B, 3], actions [B, 7]) -> [B, 5 + len(TERMS)]
    per-rollout sums over the decisions up to and including a fall: return, speed, power,
    decisions alive, fell, and the return of each reward term (``rewards.TERMS`` order).
    ``action_noise`` > 0: each decision's action is tanh(atanh(action) + noise * N(0, 1))
    (entries clipped to +-0.995 before atanh), a policy exploring around the action."""

    def one(key, command, action):
        state = env.set_command(env.reset(key), command)
        pre = jp.arctanh(jp.clip(action, -0.995, 0.995))
        noise_keys = jax.random.split(jax.random.fold_in(key, 1), num_steps)

        def body(carry, k):
            state, alive = carry
            a = action
            if action_noise > 0:
                a = jp.tanh(pre + action_noise * jax.random.normal(k, pre.shape))
            nxt = env.step(state, a)
            w = alive.astype(jp.float32)
            terms = [nxt.metrics[f"reward/{k}"] for k in rewards.TERMS]
            out = w * jp.stack(
                [nxt.reward, nxt.metrics["speed"], nxt.metrics["power"], jp.ones(()), *terms]
            )
            return (nxt, alive & (nxt.done < 0.5)), out

        init = env_lib.batched_like((state, jp.ones((), bool)), key)  # one trace of body
        (_, alive), sums = jax.lax.scan(body, init, noise_keys)
        sums = jp.sum(sums, axis=0)
        return jp.concatenate([sums[:4], (~alive).astype(jp.float32)[None], sums[4:]])

    if not randomize:
        return jax.jit(jax.vmap(one))

    batched = rollout.vmap_over_models(env, one)

    return jax.jit(batched)


def _paired(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """Mean and standard error of a - b over paired seeds."""
    d = np.asarray(a) - np.asarray(b)
    se = float(np.std(d, ddof=1) / np.sqrt(d.size)) if d.size > 1 else 0.0
    return float(np.mean(d)), se


def summarize_speed(rows: list[dict[str, Any]], speed: float) -> dict[str, Any]:
    """Best action overall and per family at one speed (see module docstring)."""
    mine = [r for r in rows if r["speed"] == speed]
    best = max(mine, key=lambda r: r["return_per_decision"])
    tracking = [r for r in mine if r["step_factor"] >= 1.0]
    slower = [r for r in mine if r["step_factor"] < 1.0]
    under = None
    if tracking and slower:
        t = max(tracking, key=lambda r: r["return_per_decision"])
        u = max(slower, key=lambda r: r["return_per_decision"])
        diff, diff_se = _paired(np.asarray(t["per_seed"]), np.asarray(u["per_seed"]))
        under = {
            "best_slower": {k: u[k] for k in ("duty", "pattern", "step_factor", "mean_speed")},
            "margin": diff,
            "margin_se": diff_se,
        }
    families: dict[str, Any] = {}
    for r in mine:
        fam = r["family"]
        if fam not in families or r["return_per_decision"] > families[fam]["return_per_decision"]:
            families[fam] = r
    fam_rows = {}
    for fam, r in families.items():
        diff, se = _paired(np.asarray(best["per_seed"]), np.asarray(r["per_seed"]))
        fam_rows[fam] = {
            "action": {k: r[k] for k in ("duty", "pattern", "step_factor", "step")},
            "return_per_decision": r["return_per_decision"],
            "se": r["se"],
            "mean_speed": r["mean_speed"],
            "cot": r["cot"],
            "fell_fraction": r["fell_fraction"],
            "terms_per_decision": r["terms_per_decision"],
            "below_best": diff,
            "below_best_se": se,
        }
    ranked = sorted(fam_rows, key=lambda f: -fam_rows[f]["return_per_decision"])
    margin = se = None
    if len(ranked) > 1:
        margin, se = _paired(
            np.asarray(families[ranked[0]]["per_seed"]),
            np.asarray(families[ranked[1]]["per_seed"]),
        )
    return {
        "speed": speed,
        "best": {k: best[k] for k in ("duty", "pattern", "step_factor", "step", "family")},
        "best_return_per_decision": best["return_per_decision"],
        "best_family": ranked[0],
        "runner_up_family": ranked[1] if len(ranked) > 1 else None,
        "family_margin": margin,
        "family_margin_se": se,
        "family_margin_over_2se": (margin > 2 * se) if margin is not None else None,
        "families": fam_rows,
        # Best action at >= the command's step minus the best slower one (paired).
        "over_slower": under,
    }


def fixed_gait_config(
    decision_cycles: float | None, randomize: bool, env_overrides: Sequence[str] = ()
) -> ml_collections.ConfigDict:
    """The default env for held actions: the robot starts in the action's own gait, one
    command per episode, decisions of ``decision_cycles`` (None: the default's), training
    conditions (randomization, noise, pushes) when ``randomize``, then ``env_overrides``
    ("key=value" strings, as ``--env``; a typo raises experiment.UsageError)."""
    cfg = env_lib.default_config()
    # The grid sets each gait's offsets itself: the paper's free mapping expresses any (the
    # default "spaced" basis would move offsets closer than the duty allows).
    cfg.gait.offset_basis = "legs"
    cfg.initial_gait = "action"
    cfg.command.resample_seconds = None
    if decision_cycles is not None:
        cfg.decision.cycles = decision_cycles
    cfg.noise.enabled = cfg.push.enabled = cfg.randomization.enabled = randomize
    return experiment.apply_overrides(cfg, parse_variant("env:" + ",".join(env_overrides))[1])


def run(args: argparse.Namespace) -> dict[str, Any]:
    randomize = not args.nominal
    cfg = fixed_gait_config(args.decision_cycles, randomize, args.env)
    env = env_lib.VkHexEnv(cfg)
    params = env._gait_params
    num_steps = args.episode_steps or env.episode_steps
    rows = grid(args, params)
    n_seeds = args.seeds
    run_fn = make_run(env, num_steps, randomize, args.action_noise)

    keys, commands, actions = [], [], []
    for r in rows:
        for s in range(n_seeds):
            keys.append(jax.random.fold_in(jax.random.PRNGKey(s), int(round(r["speed"] * 1000))))
            commands.append([r["speed"], 0.0, 0.0])
            actions.append(r["action"])
    keys = jp.stack(keys)
    commands = jp.asarray(commands, jp.float32)
    actions = jp.asarray(actions, jp.float32)
    t0 = time.time()
    out = []
    n = keys.shape[0]
    batch = min(args.batch, n)
    for start in range(0, n, batch):
        sl = slice(start, start + batch)
        k, c, a = keys[sl], commands[sl], actions[sl]
        pad = batch - k.shape[0]
        if pad:  # one compiled shape for every chunk
            k = jp.concatenate([k, jp.tile(k[-1:], (pad, 1))])
            c = jp.concatenate([c, jp.tile(c[-1:], (pad, 1))])
            a = jp.concatenate([a, jp.tile(a[-1:], (pad, 1))])
        res = np.asarray(run_fn(k, c, a))
        out.append(res[: batch - pad])
        print(f"  {min(start + batch, n)}/{n} rollouts, {time.time() - t0:.0f} s", flush=True)
    res = np.concatenate(out).reshape(len(rows), n_seeds, 5 + len(rewards.TERMS))
    mass = float(np.sum(env.mj_model.body_mass))
    for r, per in zip(rows, res, strict=True):
        ret, speed_sum, power_sum, alive, fell = per.T[:5]
        r["terms_per_decision"] = {
            k: float(np.mean(per[:, 5 + i]) / num_steps) for i, k in enumerate(rewards.TERMS)
        }
        per_decision = ret / num_steps
        alive = np.maximum(alive, 1.0)
        v = speed_sum / alive
        p = power_sum / alive
        r["per_seed"] = [float(x) for x in per_decision]
        r["return_per_decision"] = float(np.mean(per_decision))
        r["se"] = float(np.std(per_decision, ddof=1) / np.sqrt(n_seeds)) if n_seeds > 1 else 0.0
        r["mean_speed"] = float(np.mean(v))
        r["power"] = float(np.mean(p))
        r["cot"] = float(np.mean(p / (mass * 9.81 * np.maximum(v, 1e-3))))
        r["fell_fraction"] = float(np.mean(fell))
        r["family"] = rollout.nearest_gait(r["duty"], r["offsets"])[0]
    speeds = sorted({r["speed"] for r in rows})
    summary = [summarize_speed(rows, v) for v in speeds]
    return {
        "config": {
            "randomized": randomize,
            "seeds": n_seeds,
            "decisions": num_steps,
            "decision_seconds": env.dt,
            "cycle_time": float(cfg.gait.cycle_time),
            "reward": cfg.reward.to_dict(),
            "duties": list(args.duties),
            "step_factors": list(args.step_factors),
            "slow_factors": list(args.slow_factors),
            "action_noise": float(args.action_noise),
            "patterns": patterns(args.random_patterns, args.pattern_seed),
            "device": jax.devices()[0].device_kind,
            "wall_seconds": time.time() - t0,
        },
        "summary": summary,
        "rows": [{k: v for k, v in r.items() if k != "action"} for r in rows],
    }


def table(result: dict[str, Any]) -> str:
    """Plain-text table: per speed the best family, its margin, each family's best."""
    fams = sorted(gait.RHYTHMIC_GAITS)
    head = (
        "speed  best (duty, pattern, f)        margin +- se   "
        + "  ".join(f"{f:>16}" for f in fams)
        + "   over slower +- se"
    )
    lines = [head]
    for s in result["summary"]:
        b = s["best"]
        margin = s["family_margin"]
        m = "   -" if margin is None else f"{margin:6.3f} +- {s['family_margin_se']:.3f}"
        cells = []
        for f in fams:
            r = s["families"].get(f)
            cells.append(
                f"{'-':>16}"
                if r is None
                else f"{r['return_per_decision']:7.3f} ({r['mean_speed']:.2f})".rjust(16)
            )
        under = s.get("over_slower")
        u = "" if under is None else f"   {under['margin']:6.3f} +- {under['margin_se']:.3f}"
        lines.append(
            f"{s['speed']:.2f}   {b['family']:>9} {b['duty']:.2f} {b['pattern']:>9} "
            f"{b['step_factor']:.1f}  {m}   " + "  ".join(cells) + u
        )
    return "\n".join(lines)


def plot(result: dict[str, Any], path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    speeds = [s["speed"] for s in result["summary"]]
    for fam in sorted(gait.RHYTHMIC_GAITS):
        ys, es, cots, xs = [], [], [], []
        for s in result["summary"]:
            r = s["families"].get(fam)
            if r is None:
                continue
            xs.append(s["speed"])
            ys.append(r["return_per_decision"])
            es.append(2 * r["se"])
            cots.append(r["cot"] if r["fell_fraction"] == 0 else np.nan)
        ax1.errorbar(xs, ys, yerr=es, marker="o", capsize=3, label=f"best {fam}-like")
        ax2.plot(xs, cots, marker="o", label=f"best {fam}-like")
    ax1.set_xlabel("commanded speed (m/s)")
    ax1.set_ylabel("return per decision (+- 2 s.e.)")
    ax1.set_title("fixed-gait landscape: best action per family")
    ax1.legend()
    ax2.set_xlabel("commanded speed (m/s)")
    ax2.set_ylabel("cost of transport")
    ax2.set_yscale("log")
    ax2.set_xticks(speeds)
    ax2.legend()
    fig.tight_layout()
    pathlib.Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    if args.quick:
        args.speeds, args.duties, args.step_factors = [0.1, 0.5], [1 / 6, 0.5], [1.0]
        args.slow_factors = [0.0]
        args.random_patterns, args.seeds = 0, 2
        args.episode_steps = args.episode_steps or 2
    result = run(args)
    print(table(result))
    path = pathlib.Path(args.json)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(rollout.json_safe(result), indent=1) + "\n")
    print(f"wrote {path}")
    if args.plot:
        plot(result, args.plot)
        print(f"wrote {args.plot}")


if __name__ == "__main__":
    main()
