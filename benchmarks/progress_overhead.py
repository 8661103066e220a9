"""Cost of the off-policy trainers' in-chunk progress: a chunk run in parts.

    python -m benchmarks.progress_overhead [--env vkhex|toy] [--iterations 120]
        [--parts 12,4] [--calls 5] [--json PATH]

With live progress (``on_step``) ``vkhex.learn.agents.offpolicy.train`` runs each chunk as
several calls of the one jitted ``train_chunk`` and waits for each before the next (the
chunk has no host callback, so the persistent compilation cache keeps it). This builds
the trainer (SAC, the ``cpu`` preset's sizes: 32 envs, batch 256, ``learning_starts = 0``
so every iteration trains) and times ``--iterations`` iterations as one call and as P
calls for each P of ``--parts`` (the cpu preset's 250-iteration chunk runs in 25 parts
of 10), alternating after one warm-up of each; the overhead is
1 - (median rate in parts) / (median rate in one call). On CPU every call also copies
the train state (no buffer donation there). On a shared CPU the calls vary by several
per cent: run it on an idle machine. The toy env (a point mass) has almost no env cost,
so it is the worst case for the overhead.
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
    p.add_argument("--parts", default="12,4", help="comma-separated numbers of calls")
    p.add_argument("--calls", type=int, default=5)
    p.add_argument("--json")
    a = p.parse_args(argv)

    from vkhex.learn.agents import offpolicy

    env, cfg = _env(a.env), _config(a.env)
    trainer = offpolicy.make_trainer(env, cfg)
    ways = {"one_call": 1}
    for n in (int(v) for v in a.parts.split(",")):
        if a.iterations % n:
            raise SystemExit(f"--iterations {a.iterations} does not divide into {n} parts")
        ways[f"parts_{n}"] = n

    def run(state, parts):
        for _ in range(parts):
            state, _ = trainer.train_chunk(state, a.iterations // parts)
            int(state.env_steps)  # what train() waits for before its progress update
        return state

    states, times = {}, {k: [] for k in ways}
    for name, parts in ways.items():
        t0 = time.perf_counter()
        states[name] = run(trainer.init_fn(jax.random.PRNGKey(0)), parts)  # compile, warm-up
        print(f"{name}: compile + first call {time.perf_counter() - t0:.1f} s", flush=True)
    for _ in range(a.calls):
        for name, parts in ways.items():
            t0 = time.perf_counter()
            states[name] = run(states[name], parts)
            jax.block_until_ready(states[name])
            times[name].append(time.perf_counter() - t0)
    steps = a.iterations * cfg.steps_per_iteration
    sps = {k: steps / statistics.median(v) for k, v in times.items()}
    out = {
        "env": a.env,
        "device": jax.devices()[0].device_kind,
        "iterations": a.iterations,
        "parts": a.parts,
        "calls_s": times,
        "steps_per_s": sps,
        "overhead": {k: 1.0 - v / sps["one_call"] for k, v in sps.items() if k != "one_call"},
    }
    print(json.dumps(out, indent=2))
    if a.json:
        pathlib.Path(a.json).write_text(json.dumps(out, indent=2))
    return out


if __name__ == "__main__":
    main()
