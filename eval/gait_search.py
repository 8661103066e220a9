"""Can local improvement of a held gait find the rhythmic gaits? An evolution strategy over
fixed actions on the training task's fixed-gait return, from uncoordinated starts.

    python -m eval.gait_search [--speeds 0.1 0.3 0.5] [--starts 3] [--generations 12]
                               [--sigma 0.3] [--sigma_final S] [--offset_squash tanh|wrap]
                               [--offset_basis legs|waves] [--nominal] [--json PATH]

The defaults made ``eval/results/gait_search_cpu.json`` (6 min on 2 CPU cores);
``_waves`` adds ``--offset_basis waves``, ``_waves_residual01`` also ``--offset_residual
0.1``, ``_nominal`` adds ``--nominal`` to the defaults. ``_nominal_decay`` is
``--nominal --speeds 0.3 0.5 --generations 24 --sigma_final 0.03`` (the constant sigma of
the first runs leaves the population a sigma-wide cloud round its mean: the mean's
distance to a gait then says little), and ``_nominal_decay_wrap`` adds ``--offset_squash
wrap`` (the offset entries wrapped onto [-1, 1) as the cpu / fast presets' actors produce
them, instead of tanh; the starts' z are the same numbers, so their gaits differ).

``eval.gait_landscape`` ranks a grid of fixed actions; this asks whether the landscape
leads there. Per commanded speed and start, a (mu, lambda) evolution strategy in the
policy's pre-tanh action space (action = tanh(z), as SAC squashes it): each generation
draws ``--population`` children z + sigma * N(0, I), scores each by the return per
decision of holding its action for ``--episode_steps`` decisions under training
conditions (Table 3 models, noise, pushes; ``--nominal``: the nominal model without
either, which takes the selection noise out; the robot starts in the action's own gait,
so this is the gait's settled worth, without a switch), and moves z to the mean of the best
quarter. Children of one start and generation meet the same models and noise (paired).
Start 0 is z = 0 (a freshly initialised policy's mean action); the others are drawn from
N(0, I) (``--start_seed``). ``--offset_basis waves`` searches the same landscape in the
metachronal-wave coordinates of ``gait.offset_basis`` (two lags and three residuals).
The three rhythmic gaits at the command are scored the same way each generation for
reference.

If the strategy climbs to a rhythmic gait's return from every start, the held-gait
landscape is benign and what stops the RL learners is elsewhere (the one-decision
switch, ``eval.critic_probe``); if it stalls below them, local search over these seven
numbers cannot find coordinated offsets and the action parameterisation is the obstacle.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import time
from typing import Any

import jax
import jax.numpy as jp
import numpy as np

from eval.gait_landscape import fixed_gait_config, make_run
from vkhex.learn.agents import networks
from vkhex.robot import gait
from vkhex.sim import env as env_lib
from vkhex.sim import rollout


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="python -m eval.gait_search", description=__doc__.split("\n")[0]
    )
    p.add_argument("--speeds", type=float, nargs="+", default=[0.1, 0.3, 0.5])
    p.add_argument("--starts", type=int, default=3, help="starts per speed (0: z = 0)")
    p.add_argument("--start_seed", type=int, default=0)
    p.add_argument("--generations", type=int, default=12)
    p.add_argument("--population", type=int, default=12, help="children per generation")
    p.add_argument("--sigma", type=float, default=0.3, help="pre-tanh mutation std")
    p.add_argument(
        "--sigma_final",
        type=float,
        default=None,
        help="last generation's std: sigma decays geometrically to it (default: constant)",
    )
    p.add_argument("--seeds", type=int, default=1, help="models per child (paired)")
    p.add_argument("--episode_steps", type=int, default=8, help="decisions per rollout")
    p.add_argument("--decision_cycles", type=float, default=None, help="default: the env's")
    p.add_argument(
        "--offset_basis",
        choices=gait.OFFSET_BASES,
        default="legs",
        help="what the action's offset entries are (env gait.offset_basis)",
    )
    p.add_argument("--offset_residual", type=float, default=0.5, help="env gait.offset_residual")
    p.add_argument(
        "--offset_squash",
        choices=("tanh", "wrap"),
        default="tanh",
        help="how z becomes the offset entries: tanh (bounded, ends at the seam) or the "
        "periodic wrap of agents.networks (no ends)",
    )
    p.add_argument(
        "--nominal",
        action="store_true",
        help="nominal model, no noise or pushes (no selection noise)",
    )
    p.add_argument("--json", metavar="PATH", default="eval/results/gait_search.json")
    return p.parse_args(argv)


def recombine(children: np.ndarray, scores: np.ndarray) -> np.ndarray:
    """(mu, lambda) step: the mean of the best quarter of ``children`` [P, A] by
    ``scores`` [P] (at least one); the parent is not kept (no elitism)."""
    mu = max(1, children.shape[0] // 4)
    best = np.argsort(-np.asarray(scores))[:mu]
    return np.mean(children[best], axis=0)


def sigma_at(sigma: float, final: float | None, g: int, generations: int) -> float:
    """Mutation std of generation ``g``: ``sigma`` decaying geometrically to ``final`` at
    the last generation (constant when ``final`` is None)."""
    if final is None or generations < 2:
        return float(sigma)
    return float(sigma * (final / sigma) ** (g / (generations - 1)))


def squash(z: np.ndarray, periodic: tuple[int, ...]) -> np.ndarray:
    """The action of pre-squash values z [..., A] as a policy's head makes it
    (``agents.networks.squash``): tanh, wrapped onto [-1, 1) on the ``periodic`` entries."""
    return np.asarray(networks.squash(jp.asarray(z, jp.float32), periodic), np.float64)


def describe(env: env_lib.VkHexEnv, action: np.ndarray) -> dict[str, Any]:
    """Duty, offsets, step and nearest rhythmic gait of an action."""
    heading = np.array([1.0, 0.0])
    cmd = gait.action_to_command(np.asarray(action, np.float64), heading, env._gait_params)
    offsets = [float(o) for o in np.asarray(cmd.offsets)]
    name, dist, _ = rollout.nearest_gait(float(cmd.duty), offsets)
    return {
        "action": [float(a) for a in action],
        "duty": float(cmd.duty),
        "offsets": offsets,
        "step": float(cmd.step_length),
        "nearest": name,
        "distance": float(dist),
        "like": bool(dist <= rollout.gait_match_radius()),
    }


def search(args: argparse.Namespace) -> dict[str, Any]:
    cfg = fixed_gait_config(args.decision_cycles, randomize=not args.nominal)
    cfg.gait.offset_basis = args.offset_basis
    cfg.gait.offset_residual = args.offset_residual
    env = env_lib.VkHexEnv(cfg)
    run_fn = make_run(env, args.episode_steps, not args.nominal)
    rng = np.random.default_rng(args.start_seed)
    dim = env.action_size
    starts = np.concatenate([np.zeros((1, dim)), rng.normal(size=(args.starts - 1, dim))])
    periodic = env.periodic_entries if args.offset_squash == "wrap" else ()
    names = list(gait.RHYTHMIC_GAITS)
    refs = {
        v: np.stack([np.asarray(rollout.rhythmic_action_within_reach(env, n, v)) for n in names])
        for v in args.speeds
    }
    z = {(v, s): starts[s].copy() for v in args.speeds for s in range(args.starts)}
    history: dict[tuple[float, int], list[dict[str, Any]]] = {k: [] for k in z}
    ref_hist: dict[float, list[list[float]]] = {v: [] for v in args.speeds}
    P, S = args.population, args.seeds
    t0 = time.time()
    for g in range(args.generations):
        keys, commands, actions, children = [], [], [], {}
        sigma = sigma_at(args.sigma, args.sigma_final, g, args.generations)
        for (v, s), zk in z.items():
            children[(v, s)] = zk + sigma * rng.normal(size=(P, dim))
            for i in range(P + len(names)):
                act = squash(children[(v, s)][i], periodic) if i < P else refs[v][i - P]
                for m in range(S):  # paired: one key per (speed, start, generation, seed)
                    key = jax.random.fold_in(jax.random.PRNGKey(1000 * g + m), 97 * s + 1)
                    keys.append(jax.random.fold_in(key, int(round(v * 1000))))
                    commands.append([v, 0.0, 0.0])
                    actions.append(act)
        commands = jp.asarray(commands, jp.float32)
        out = np.asarray(
            run_fn(jp.stack(keys), commands, jp.asarray(np.stack(actions), jp.float32))
        )
        per = out[:, 0].reshape(len(z), P + len(names), S).mean(-1) / args.episode_steps
        for j, (v, s) in enumerate(list(z)):
            scores = per[j, :P]
            z[(v, s)] = recombine(children[(v, s)], scores)
            mean_act = squash(z[(v, s)], periodic)
            history[(v, s)].append(
                {
                    "generation": g,
                    "sigma": sigma,
                    "best_child": float(scores.max()),
                    "mean_child": float(scores.mean()),
                    **describe(env, mean_act),
                }
            )
            if s == 0:
                ref_hist[v].append([float(x) for x in per[j, P:]])
        print(f"generation {g + 1}/{args.generations}: {time.time() - t0:.0f} s", flush=True)
    results = []
    for v in args.speeds:
        ref = np.mean(ref_hist[v], axis=0)
        for s in range(args.starts):
            h = history[(v, s)]
            results.append(
                {
                    "speed": v,
                    "start": s,
                    "start_action": describe(env, squash(starts[s], periodic)),
                    "final": h[-1],
                    "history": h,
                    "rhythmic_return_per_decision": dict(zip(names, map(float, ref), strict=True)),
                    "final_minus_best_rhythmic": h[-1]["best_child"] - float(ref.max()),
                }
            )
    return {
        "config": {
            **{k: v for k, v in vars(args).items() if k != "json"},
            "decision_seconds": env.dt,
            "device": jax.devices()[0].device_kind,
            "wall_seconds": time.time() - t0,
        },
        "results": results,
    }


def table(res: dict[str, Any]) -> str:
    lines = [
        "| speed | start | first best | final best | best rhythmic | final (duty, nearest, dist) |",
        "|---:|---:|---:|---:|---|---|",
    ]
    for r in res["results"]:
        ref = r["rhythmic_return_per_decision"]
        top = max(ref, key=ref.get)
        f = r["final"]
        lines.append(
            f"| {r['speed']:.2f} | {r['start']} | {r['history'][0]['best_child']:.3f} "
            f"| {f['best_child']:.3f} | {top} {ref[top]:.3f} "
            f"| {f['duty']:.2f}, {f['nearest']}, {f['distance']:.3f} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    args = parse_args(argv)
    res = search(args)
    print(table(res))
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(res, indent=1))
    return res


if __name__ == "__main__":
    main()
