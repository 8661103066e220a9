"""Cost of the trainers' in-chunk progress updates (``on_step``, a ``jax.debug.callback``).

    python -m benchmarks.progress_overhead [--env vkhex|toy] [--iterations 120]
        [--every 6,31] [--calls 5] [--json PATH]

Builds the off-policy trainer (SAC, the ``cpu`` preset's sizes: 32 envs, batch 256, two
gradient steps per iteration, ``learning_starts = 0`` so every iteration trains) without
and with ``on_step`` every N iterations for each N of ``--every`` (for the cpu preset's
625-iteration chunk, 6 is about 100 updates a chunk and 31 about 20), and times jitted
chunks of ``--iterations`` iterations, alternating the trainers after one warm-up call
each; the overhead is 1 - (median rate with) / (median rate without). On a shared CPU the
calls vary by several per cent: run it on an idle machine. The toy
env (a point mass) has almost no env cost, so it is the worst case for the overhead.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import pathlib
import statistics
import sys
import time

import jax


def _config(env_name: str):
    from vkhex.learn import agents

    cfg = agents.make_config("cpu", "sac", learning_starts=0, buffer_size=20_000)
    if env_name == "toy":
        cfg = dataclasses.replace(cfg, episode_length=50)
    return cfg


def _env(env_name: str):
    if env_name == "toy":
        sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "tests"))
        from toy_env import PointMass

        return PointMass()
    from vkhex.learn import experiment
    from vkhex.sim import env as vkenv

    cfg = experiment.apply_overrides(vkenv.default_config(), experiment.preset_env_overrides("cpu"))
    return vkenv.VkHexEnv(cfg)


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(prog="python -m benchmarks.progress_overhead")
    p.add_argument("--env", choices=("vkhex", "toy"), default="vkhex")
    p.add_argument("--iterations", type=int, default=120)
    p.add_argument("--every", default="6,31", help="comma-separated iteration counts")
    p.add_argument("--calls", type=int, default=5)
    p.add_argument("--json")
    a = p.parse_args(argv)

    from vkhex.learn.agents import offpolicy

    env, cfg = _env(a.env), _config(a.env)
    ticks = []
    trainers = {"plain": offpolicy.make_trainer(env, cfg)}
    for n in (int(v) for v in a.every.split(",")):
        trainers[f"every_{n}"] = offpolicy.make_trainer(
            env, cfg, on_step=lambda s: ticks.append(int(s)), on_step_every=n
        )
    states, times = {}, {k: [] for k in trainers}
    for name, t in trainers.items():
        state = t.init_fn(jax.random.PRNGKey(0))
        t0 = time.perf_counter()
        state, _ = t.train_chunk(state, a.iterations)  # compile + warm-up
        jax.block_until_ready(state)
        states[name] = state
        print(f"{name}: compile + first call {time.perf_counter() - t0:.1f} s", flush=True)
    for _ in range(a.calls):
        for name, t in trainers.items():
            t0 = time.perf_counter()
            states[name], _ = t.train_chunk(states[name], a.iterations)
            jax.block_until_ready(states[name])
            times[name].append(time.perf_counter() - t0)
    jax.effects_barrier()
    steps = a.iterations * cfg.steps_per_iteration
    sps = {k: steps / statistics.median(v) for k, v in times.items()}
    out = {
        "env": a.env,
        "device": jax.devices()[0].device_kind,
        "iterations": a.iterations,
        "every": a.every,
        "calls_s": times,
        "steps_per_s": sps,
        "overhead": {k: 1.0 - v / sps["plain"] for k, v in sps.items() if k != "plain"},
        "callbacks": len(ticks),
    }
    print(json.dumps(out, indent=2))
    if a.json:
        pathlib.Path(a.json).write_text(json.dumps(out, indent=2))
    return out


if __name__ == "__main__":
    main()
