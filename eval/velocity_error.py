"""What the velocity term measures: the per-decision window-mean velocity error of held
fixed gaits, split along and across the command.

    python -m eval.velocity_error [--speeds 0.1 0.3] [--duties 0.15 0.5]
        [--step_factors 0.9 1.0] [--patterns tripod] [--randomize] [--seeds 4]
        [--env KEY=VALUE ...] [--json PATH]

Why: the reward's eq. 11 term is a kernel of the error ||v_cmd - v|| of the decision
window's mean velocity (``vkhex.sim.rewards.velocity``). Its slope in the speed along the
command, the only thing a step length or a duty changes on purpose, is what makes precise
tracking pay against the energy term. If most of the error lies across the command
(sideways drift, vertical motion) or in decision-to-decision noise, that slope is small
even at a kink-shaped kernel: this tool reports, per fixed gait (the grid of
``eval.gait_landscape``: duty x offset pattern x step factor of the speed-matched step), the
mean along-command speed and its S.D. over decisions, the mean |error| along and across the
command, the mean 3-D error and the velocity term it earns (with the env's reward config,
``--env`` overrides applied). The first two decisions of each rollout (the start) are left
out; nominal model, or with ``--randomize`` Table 3 models, Table 4 noise and pushes, a
model per seed.
"""

from __future__ import annotations

import argparse
import json
import pathlib
from typing import Any

import jax
import jax.numpy as jp
import numpy as np

from eval import gait_landscape
from vkhex.sim import env as env_lib
from vkhex.sim import rollout

SKIP = 2  # decisions left out at the start of each rollout


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="python -m eval.velocity_error", description=__doc__.split("\n")[0]
    )
    p.add_argument("--speeds", type=float, nargs="+", default=[0.1, 0.3])
    p.add_argument("--duties", type=float, nargs="+", default=[0.15, 0.5])
    p.add_argument("--step_factors", type=float, nargs="+", default=[0.9, 1.0])
    p.add_argument("--patterns", nargs="+", default=["tripod"], help="rhythmic offset patterns")
    p.add_argument("--randomize", action="store_true", help="Table 3 models, noise, pushes")
    p.add_argument("--seeds", type=int, default=4)
    p.add_argument("--env", nargs="*", default=[], metavar="KEY=VALUE")
    p.add_argument("--json", default=None)
    return p.parse_args(argv)


def run(args: argparse.Namespace) -> dict[str, Any]:
    cfg = gait_landscape.fixed_gait_config(None, args.randomize, args.env)
    env = env_lib.VkHexEnv(cfg)
    grid_args = gait_landscape.parse_args(
        ["--speeds", *map(str, args.speeds), "--duties", *map(str, args.duties),
         "--step_factors", *map(str, args.step_factors), "--slow_factors",
         "--random_patterns", "0"]
    )  # fmt: skip
    rows = gait_landscape.grid(grid_args, env._gait_params)
    rows = [r for r in rows if r["pattern"] in args.patterns]
    n = env.episode_steps

    def one(key, command, action):
        state = env.set_command(env.reset(key), command)

        def body(s, _):
            s = env.step(s, action)
            m = s.metrics
            return s, jp.stack([m["speed"], m["speed_error"], m["reward/vel"], s.done])

        _, trace = jax.lax.scan(body, env_lib.batched_like(state, key), None, length=n)
        return trace

    fn = rollout.vmap_over_models(env, one) if args.randomize else jax.vmap(one)
    s = args.seeds
    keys = jax.random.split(jax.random.PRNGKey(0), len(rows) * s)
    commands = jp.array([[r["speed"], 0.0, 0.0] for r in rows for _ in range(s)])
    actions = jp.array([r["action"] for r in rows for _ in range(s)])
    trace = np.asarray(jax.jit(fn)(keys, commands, actions))  # [rows * seeds, n, 4]
    out = []
    for i, r in enumerate(rows):
        t = trace[i * s : (i + 1) * s, SKIP:]
        alive = np.cumsum(t[..., 3], axis=1) == 0
        v, err, vel = t[..., 0][alive], t[..., 1][alive], t[..., 2][alive]
        along = np.abs(r["speed"] - v)
        across = np.sqrt(np.maximum(err**2 - along**2, 0.0))
        out.append(
            {k: r[k] for k in ("speed", "duty", "pattern", "step_factor", "step")}
            | dict(
                mean_speed=float(v.mean()),
                sd_speed=float(v.std()),
                error_along=float(along.mean()),
                error_across=float(across.mean()),
                error=float(err.mean()),
                vel_term=float(vel.mean()),
                fell=float(1.0 - alive[:, -1].mean()),
            )
        )
    return {"config": {"randomize": args.randomize, "seeds": s, "env": args.env,
                       "reward": cfg.reward.to_dict()}, "rows": out}  # fmt: skip


def main(argv: list[str] | None = None) -> dict[str, Any]:
    args = parse_args(argv)
    result = run(args)
    print("speed  duty  pattern  f     v      sd     along  across  |e|    vel term")
    for r in result["rows"]:
        print(
            f"{r['speed']:.2f}  {r['duty']:.2f}  {r['pattern']:<7}  {r['step_factor']:.2f}  "
            f"{r['mean_speed']:.3f}  {r['sd_speed']:.4f} {r['error_along']:.4f} "
            f"{r['error_across']:.4f}  {r['error']:.4f} {r['vel_term']:.3f}"
        )
    if args.json:
        path = pathlib.Path(args.json)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(result, indent=1))
        print(f"wrote {path}")
    return result


if __name__ == "__main__":
    main()
