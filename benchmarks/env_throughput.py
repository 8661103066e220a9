"""Throughput of the batched VkHex env against a bare ``mjx.step`` of the same model.

    python -m benchmarks.env_throughput [--batch-sizes 1,8,32,128] [--steps N]
        [--unroll 20] [--json PATH] [--randomize] [--per-tick] [--go1]

One env step is one policy decision: ``ticks_per_step`` 100 Hz ticks with the action
held (the env's ``decision`` config, half a gait cycle by default; ``--per-tick`` sets
``decision.cycles = None``, one tick per env step, the paper's MDP and the unit of the
tables measured before decisions existed). For each batch size B it measures two
jitted functions, each a ``lax.scan`` of ``unroll`` env steps over the whole batch,
which is how the trainers run the env (they unroll env steps under ``lax.scan`` inside
one jit):

* **env**: the env wrapped as Brax's trainers wrap it (``brax.envs.wrappers.training.wrap``:
  vmap or domain-randomized vmap, episode limit, auto-reset), one random action
  U[-1, 1]^7 per env per env step drawn inside the scan. Each tick runs ``n_substeps``
  physics steps with the whole hierarchy (gait planner, trajectory, IK, SMC) in front
  of each ``mjx.step``, plus the per-tick measurements; each env step adds rewards,
  terminations and observation over its window.
* **bare**: the same ``mjx.Model`` (randomized the same way under ``--randomize``),
  the same batch of initial ``mjx.Data`` (the env's reset pose) and the same
  ``ticks_per_step x n_substeps`` ``mjx.step`` calls per env step, with ``ctrl`` held
  at zero and nothing else.

Reported per batch size: compile time (trace + lowering + XLA compile, from JAX's
monitoring events during the first call) of the unroll and of reset, the first-call
wall time, env steps/s (decisions summed over the batch, from the median timed call),
ticks/s (env steps/s x ticks_per_step) and physics steps/s (ticks/s x substeps), for
both, and the hierarchy overhead ratio = bare physics steps/s / env physics steps/s.

Each jitted function is called twice before timing, and the benchmark asserts that
its jit cache still holds one entry: a ``step`` state that differed from ``reset``'s
in dtype or weak type would compile a second time and be missed by a one-call warm-up.

``--go1`` (needs ``mujoco_playground``: ``bash benchmarks/go1_venv.sh``) also runs MuJoCo
Playground's Go1JoystickFlatTerrain (MJX-JAX, its own 4 ms / Newton 1 / 5 / Euler
settings, feet-only contacts) at each batch size, right after vkhex's rows, the same way:
Playground's own Brax training wrap (``wrapper.wrap_for_brax_training``), a jitted
``lax.scan`` of ``unroll`` ticks with fresh U[-1, 1]^12 actions, the same warm-up and
timing. Go1's visual meshes are stripped from its XML beforehand (they are not in the
wheel; contype = conaffinity = 0, so they take no part in the physics). Both envs
report robot-seconds per wall-second = env steps/s x the seconds one env step covers
(vkhex: its decision, ``env.dt``, 0.01 s with ``--per-tick``; Go1: ctrl_dt 0.02 s), and
the row the ratio vkhex / Go1.

The JSON records the persistent compilation cache directory (``vkhex.compile_cache``):
with a warm cache the XLA part of "compile s" is a load; for cold compile figures run
with ``VKHEX_COMPILE_CACHE=off``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any

import jax
import jax.numpy as jp
import mujoco
from brax.envs.wrappers import training as brax_training
from mujoco import mjx

from vkhex import layout
from vkhex.sim import env as vkenv

_COMPILE_EVENTS = (
    "/jax/core/compile/jaxpr_trace_duration",
    "/jax/core/compile/jaxpr_to_mlir_module_duration",
    "/jax/core/compile/backend_compile_duration",
)
WARMUP_CALLS = 2
# PJRT_NPROC (the XLA:CPU pool size) is set by `import vkhex`, against jaxlib
# 0.10.2's CPU LAPACK deadlock that hung three default runs at B=128 here; see
# vkhex/__init__.py and benchmarks/README.md.


@dataclasses.dataclass(frozen=True)
class Args:
    """Command line; also the keyword arguments of ``run_benchmark``."""

    batch_sizes: tuple[int, ...] = (1, 8, 32, 128)
    steps: int = 100  # timed env steps per batch size (rounded up to whole unrolls)
    unroll: int = 20  # env steps per jitted call, as in a trainer's unroll
    randomize: bool = False  # paper Table 3 domain randomization (per-env model)
    seed: int = 0
    json: str | None = None
    per_tick: bool = False  # decision.cycles = None: one 100 Hz tick per env step
    go1: bool = False  # Playground's Go1 beside vkhex at each batch size
    bare: bool = True  # the bare mjx.step rows


@contextmanager
def _compile_timer() -> Iterator[dict[str, float]]:
    """Sums JAX's trace / lower / compile durations (s) recorded inside the block."""
    totals = {e: 0.0 for e in _COMPILE_EVENTS}

    def listener(event: str, duration: float, **_: Any) -> None:
        if event in totals:
            totals[event] += duration

    jax.monitoring.register_event_duration_secs_listener(listener)
    try:
        yield totals
    finally:
        jax.monitoring.unregister_event_duration_listener(listener)


def _timed(fn: Callable[..., Any], *args: Any) -> tuple[Any, float]:
    """Calls ``fn`` and waits for the result; returns (result, wall seconds)."""
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    return out, time.perf_counter() - t0


def _cache_size(jitted: Any) -> int:
    return int(jitted._cache_size())


def _warm(
    jitted: Any, advance: Callable[[Any], tuple], args: tuple, max_compiles: int = 1
) -> tuple[tuple, dict]:
    """First call (timing its compile), then WARMUP_CALLS - 1 more; checks one compile.

    ``advance(out) -> args`` builds the next call's arguments from a result, so the
    warm-up feeds the function its own output as the timed loop will.
    """
    with _compile_timer() as ct:
        out, first = _timed(jitted, *args)
    info = {
        "compile_s": sum(ct.values()),
        "trace_s": ct[_COMPILE_EVENTS[0]],
        "lower_s": ct[_COMPILE_EVENTS[1]],
        "xla_compile_s": ct[_COMPILE_EVENTS[2]],
        "first_call_s": first,
    }
    for _ in range(WARMUP_CALLS - 1 + (max_compiles - 1)):
        out, _ = _timed(jitted, *advance(out))
    info["cache_size"] = _cache_size(jitted)
    if info["cache_size"] > max_compiles:
        raise AssertionError(
            f"{jitted} compiled {info['cache_size']} times in {WARMUP_CALLS} calls: "
            "its output differs from its input in dtype, shape or weak type"
        )
    return advance(out), info


def _time_loop(jitted: Any, advance: Callable[[Any], tuple], args: tuple, calls: int) -> list:
    times = []
    for _ in range(calls):
        out, dt = _timed(jitted, *args)
        args = advance(out)
        times.append(dt)
    return times


def _rates(times: Sequence[float], batch: int, unroll: int, substeps: int, ticks: int = 1) -> dict:
    """Rates of the median call of ``unroll`` env steps of ``ticks`` ticks of ``substeps``
    physics steps each, over ``batch`` envs."""
    median = statistics.median(times)
    env_sps = batch * unroll / median
    return {
        "call_s_median": median,
        "call_s_min": min(times),
        "call_s_max": max(times),
        "call_s": list(times),
        "env_steps_per_s": env_sps,
        "ticks_per_s": env_sps * ticks,
        "physics_steps_per_s": env_sps * ticks * substeps,
    }


def n_substeps(env: vkenv.VkHexEnv) -> int:
    """Physics steps per 100 Hz tick, as the env derives it."""
    return round(env.tick_dt / float(env.mj_model.opt.timestep))


def make_env_fns(env: vkenv.VkHexEnv, batch: int, unroll: int, randomize: bool, seed: int):
    """Jitted ``reset(keys [B, 2]) -> State`` and ``run(state, key) -> (state, key)``.

    ``run`` is a ``lax.scan`` of ``unroll`` env steps of the trainer-wrapped env, one
    random action U[-1, 1]^7 per env per step.
    """
    randomization_fn = None
    if randomize:
        keys = jax.random.split(jax.random.PRNGKey(seed + 1), batch)
        fn = env.randomization_fn
        randomization_fn = lambda sys: fn(sys, keys)  # noqa: E731
    wrapped = brax_training.wrap(
        env, episode_length=env.episode_steps, randomization_fn=randomization_fn
    )

    def run(state, key):
        def tick(carry, _):
            state, key = carry
            key, k_act = jax.random.split(key)
            action = jax.random.uniform(k_act, (batch, layout.ACTION_SIZE), minval=-1.0, maxval=1.0)
            return (wrapped.step(state, action), key), None

        (state, key), _ = jax.lax.scan(tick, (state, key), None, length=unroll)
        return state, key

    return jax.jit(wrapped.reset), jax.jit(run)


def make_bare_fn(env: vkenv.VkHexEnv, batch: int, unroll: int, randomize: bool, seed: int):
    """Jitted ``run(data [B]) -> data``: ``unroll`` x ``ticks_per_step`` x ``n_substeps``
    bare ``mjx.step``s."""
    sys_v, in_axes = env.sys, None
    if randomize:
        keys = jax.random.split(jax.random.PRNGKey(seed + 1), batch)
        sys_v, in_axes = env.randomization_fn(env.sys, keys)
    substeps = n_substeps(env) * env.ticks_per_step

    def one(sys: mjx.Model, data: mjx.Data) -> mjx.Data:
        data = data.replace(ctrl=jp.zeros(sys.nu))

        def phys(data, _):
            return mjx.step(sys, data), None

        data, _ = jax.lax.scan(phys, data, None, length=unroll * substeps)
        return data

    return jax.jit(lambda data: jax.vmap(one, in_axes=(in_axes, 0))(sys_v, data))


def bench_batch(env: vkenv.VkHexEnv, batch: int, args: Args, bare: bool = True) -> dict:
    """All measurements for one batch size; see the module docstring (bare=False: the env
    only, no bare rows)."""
    substeps = n_substeps(env)
    calls = max(1, math.ceil(args.steps / args.unroll))
    reset, run = make_env_fns(env, batch, args.unroll, args.randomize, args.seed)
    key = jax.random.PRNGKey(args.seed)
    k_reset, k_act = jax.random.split(key)

    def next_keys(_):
        nonlocal k_reset
        k_reset, k = jax.random.split(k_reset)
        return (jax.random.split(k, batch),)

    _, reset_info = _warm(reset, next_keys, next_keys(None))
    state = jax.block_until_ready(reset(*next_keys(None)))
    data0 = state.pipeline_state.data

    step_args, env_info = _warm(run, lambda out: out, (state, k_act))
    env_times = _time_loop(run, lambda out: out, step_args, calls)
    env_info["cache_size_after_timing"] = _cache_size(run)
    ticks = env.ticks_per_step
    env_rates = _rates(env_times, batch, args.unroll, substeps, ticks)
    if not bare:
        return {
            "batch": batch,
            "timed_calls": calls,
            "timed_env_steps": calls * args.unroll * batch,
            "reset": reset_info,
            "env": {**env_info, **env_rates},
        }

    bare_fn = make_bare_fn(env, batch, args.unroll, args.randomize, args.seed)
    bare_args, bare_info = _warm(bare_fn, lambda out: (out,), (data0,))
    bare_times = _time_loop(bare_fn, lambda out: (out,), bare_args, calls)
    bare_info["cache_size_after_timing"] = _cache_size(bare_fn)

    bare_rates = _rates(bare_times, batch, args.unroll, substeps, ticks)
    return {
        "batch": batch,
        "timed_calls": calls,
        "timed_env_steps": calls * args.unroll * batch,
        "reset": reset_info,
        "env": {**env_info, **env_rates},
        "bare": {**bare_info, **bare_rates},
        "overhead_ratio": bare_rates["physics_steps_per_s"] / env_rates["physics_steps_per_s"],
    }


GO1_ENV = "Go1JoystickFlatTerrain"


def load_go1():
    """Playground's Go1 joystick env on flat ground (MJX-JAX) and its config; raises
    SystemExit with the set-up command when mujoco_playground is missing."""
    try:
        from mujoco_playground import registry
    except ImportError:
        raise SystemExit(
            "--go1 needs mujoco_playground: bash benchmarks/go1_venv.sh, then run this "
            "benchmark with the python it prints"
        ) from None
    env = registry.load(GO1_ENV, config_overrides={"impl": "jax"})
    return env, registry.get_default_config(GO1_ENV)


def bench_go1(env, cfg, batch: int, args: Args) -> dict:
    """Go1 at one batch size, timed as ``bench_batch`` times vkhex's env."""
    from mujoco_playground import wrapper

    wrapped = wrapper.wrap_for_brax_training(env, episode_length=int(cfg.episode_length))
    calls = max(1, math.ceil(args.steps / args.unroll))
    n_act = env.action_size

    def run(state, key):
        def tick(carry, _):
            state, key = carry
            key, k_act = jax.random.split(key)
            action = jax.random.uniform(k_act, (batch, n_act), minval=-1.0, maxval=1.0)
            return (wrapped.step(state, action), key), None

        (state, key), _ = jax.lax.scan(tick, (state, key), None, length=args.unroll)
        return state, key

    reset, run = jax.jit(wrapped.reset), jax.jit(run)
    k_reset, k_act = jax.random.split(jax.random.PRNGKey(args.seed))
    state = jax.block_until_ready(reset(jax.random.split(k_reset, batch)))
    # Playground's Go1 state after a step differs from reset's (dtype / weak type), so its
    # unroll compiles twice; the timed calls must then reuse the second.
    step_args, info = _warm(run, lambda out: out, (state, k_act), max_compiles=2)
    times = _time_loop(run, lambda out: out, step_args, calls)
    info["cache_size_after_timing"] = _cache_size(run)
    if info["cache_size_after_timing"] != info["cache_size"]:
        raise AssertionError("Go1's unroll compiled again while timed")
    substeps = int(round(cfg.ctrl_dt / cfg.sim_dt))
    rates = _rates(times, batch, args.unroll, substeps)
    rates["robot_seconds_per_s"] = rates["env_steps_per_s"] * float(cfg.ctrl_dt)
    return {"batch": batch, **info, **rates, "ctrl_dt": float(cfg.ctrl_dt),
            "sim_dt": float(cfg.sim_dt), "substeps": substeps}  # fmt: skip


def machine_info() -> dict:
    dev = jax.devices()[0]
    cpu_model = platform.processor()
    try:
        with open("/proc/cpuinfo") as f:
            names = [ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name")]
        cpu_model = names[0] if names else cpu_model
    except OSError:
        pass
    load = os.getloadavg() if hasattr(os, "getloadavg") else None
    return {
        "platform": dev.platform,
        "device_kind": dev.device_kind,
        "device_count": jax.device_count(),
        "jax": jax.__version__,
        "mujoco": mujoco.__version__,
        "python": sys.version.split()[0],
        "cpu_model": cpu_model,
        "cpu_count": os.cpu_count(),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "pjrt_nproc": os.environ.get("PJRT_NPROC"),
        "loadavg": list(load) if load else None,
    }


def run_benchmark(
    batch_sizes: Sequence[int] = Args.batch_sizes,
    steps: int = Args.steps,
    unroll: int = Args.unroll,
    randomize: bool = Args.randomize,
    seed: int = Args.seed,
    log: Callable[[str], None] | None = None,
    per_tick: bool = Args.per_tick,
    go1: bool = False,
    bare: bool = True,
) -> dict:
    """Runs every batch size; returns the JSON-able result (see ``format_table``)."""
    from vkhex import compile_cache

    args = Args(
        tuple(batch_sizes), steps, unroll, randomize, seed, per_tick=per_tick, go1=go1, bare=bare
    )
    cfg = vkenv.default_config()
    if per_tick:
        cfg.decision.cycles = None
    env = vkenv.VkHexEnv(cfg)
    go1_env = load_go1() if go1 else None
    if randomize and env.randomization_fn is None:
        raise ValueError("the env config has no randomization function")
    result = {
        "machine": machine_info(),
        "config": {
            **{k: v for k, v in dataclasses.asdict(args).items() if k != "json"},
            "warmup_calls": WARMUP_CALLS,
            "substeps": n_substeps(env),
            "ticks_per_step": env.ticks_per_step,
            "physics_dt": float(env.mj_model.opt.timestep),
            "ctrl_dt": env.tick_dt,
            "decision_seconds": env.dt,
            "controller": env.config.controller,
            "action": "uniform [-1, 1]^7 per env per env step",
            "bare_ctrl": "zeros",
            "env_wrapping": "brax.envs.wrappers.training.wrap",
            "physics_option": _option_text(env.mj_model),
            "compile_cache": str(compile_cache.current() or "off"),
        },
        "results": [],
    }
    if go1_env is not None:
        result["config"]["go1"] = {
            "env": GO1_ENV,
            "impl": "jax",
            "ctrl_dt": float(go1_env[1].ctrl_dt),
            "sim_dt": float(go1_env[1].sim_dt),
            "physics_option": _option_text(go1_env[0].mj_model),
            "visual_meshes": "stripped (no contacts)",
        }
    for b in args.batch_sizes:
        t0 = time.perf_counter()
        r = bench_batch(env, b, args, bare=bare)
        r["env"]["robot_seconds_per_s"] = r["env"]["env_steps_per_s"] * env.dt
        r["wall_s"] = time.perf_counter() - t0
        result["results"].append(r)
        if log is not None:
            tail = (
                f"bare {r['bare']['physics_steps_per_s']:.4g} phys/s, "
                f"ratio {r['overhead_ratio']:.2f} "
                if bare
                else ""
            )
            log(
                f"B={b}: env {r['env']['physics_steps_per_s']:.4g} phys/s "
                f"({r['env']['robot_seconds_per_s']:.4g} robot-s/s), {tail}"
                f"({r['wall_s']:.0f} s)"
            )
        if go1_env is not None:
            t0 = time.perf_counter()
            g = bench_go1(*go1_env, b, args)
            g["wall_s"] = time.perf_counter() - t0
            r["go1"] = g
            r["vkhex_over_go1_robot_seconds"] = (
                r["env"]["robot_seconds_per_s"] / g["robot_seconds_per_s"]
            )
            if log is not None:
                log(
                    f"B={b}: Go1 {g['physics_steps_per_s']:.4g} phys/s "
                    f"({g['robot_seconds_per_s']:.4g} robot-s/s); vkhex / Go1 = "
                    f"{r['vkhex_over_go1_robot_seconds']:.2f} ({g['wall_s']:.0f} s)"
                )
    load = os.getloadavg() if hasattr(os, "getloadavg") else None
    result["machine"]["loadavg_after"] = list(load) if load else None
    return result


def format_table(result: dict) -> str:
    """Markdown table of a ``run_benchmark`` result."""
    m, c = result["machine"], result["config"]
    head = (
        f"{m['device_kind']} ({m['platform']}), {m['cpu_count']} CPUs ({m['cpu_model']}), "
        f"jax {m['jax']}, mujoco {m['mujoco']}; {c['substeps']} substeps/tick, "
        f"{c.get('ticks_per_step', 1)} ticks/env step, unroll {c['unroll']}, "
        f"randomize={c['randomize']}"
    )
    cols = (
        "| B | env compile s | env step/s | env phys/s | bare compile s | bare phys/s "
        "| overhead | reset compile s | cache |"
    )
    rule = "|" + "---:|" * 9
    rows = [head, "", cols, rule]
    for r in result["results"]:
        if "bare" not in r:
            continue
        e, b = r["env"], r["bare"]
        rows.append(
            f"| {r['batch']} | {e['compile_s']:.1f} | {e['env_steps_per_s']:.4g} "
            f"| {e['physics_steps_per_s']:.4g} | {b['compile_s']:.1f} "
            f"| {b['physics_steps_per_s']:.4g} | {r['overhead_ratio']:.2f} "
            f"| {r['reset']['compile_s']:.1f} | {e['cache_size']}/{b['cache_size']} |"
        )
    if any("go1" in r for r in result["results"]):
        rows += [
            "",
            "| B | vkhex env step/s | vkhex robot-s/s | Go1 env step/s | Go1 robot-s/s "
            "| vkhex / Go1 |",
            "|" + "---:|" * 6,
        ]
        for r in result["results"]:
            if "go1" not in r:
                continue
            e, g = r["env"], r["go1"]
            rows.append(
                f"| {r['batch']} | {e['env_steps_per_s']:.4g} | {e['robot_seconds_per_s']:.4g} "
                f"| {g['env_steps_per_s']:.4g} | {g['robot_seconds_per_s']:.4g} "
                f"| {r['vkhex_over_go1_robot_seconds']:.2f} |"
            )
    return "\n".join(rows)


def _option_text(m: mujoco.MjModel) -> dict:
    """The solver settings that set the physics cost."""
    o = m.opt
    return {
        "timestep": float(o.timestep),
        "iterations": int(o.iterations),
        "ls_iterations": int(o.ls_iterations),
        "solver": mujoco.mjtSolver(o.solver).name,
        "cone": mujoco.mjtCone(o.cone).name,
        "integrator": mujoco.mjtIntegrator(o.integrator).name,
        "disableflags": int(o.disableflags),
        "nv": int(m.nv),
        "ngeom": int(m.ngeom),
    }


def _parse(argv: Sequence[str] | None) -> Args:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--batch-sizes", default=",".join(map(str, Args.batch_sizes)))
    p.add_argument("--steps", type=int, default=Args.steps)
    p.add_argument("--unroll", type=int, default=Args.unroll)
    p.add_argument("--randomize", action="store_true")
    p.add_argument("--seed", type=int, default=Args.seed)
    p.add_argument("--json", default=None)
    p.add_argument("--per-tick", action="store_true", help="one 100 Hz tick per env step")
    p.add_argument(
        "--go1", action="store_true", help="also Playground's Go1 (needs mujoco_playground)"
    )
    p.add_argument("--no-bare", action="store_true", help="skip the bare mjx.step rows")
    a = p.parse_args(argv)
    sizes = tuple(int(s) for s in a.batch_sizes.split(",") if s.strip())
    return Args(
        sizes, a.steps, a.unroll, a.randomize, a.seed, a.json, a.per_tick, a.go1, not a.no_bare
    )


def main(argv: Sequence[str] | None = None) -> None:
    args = _parse(argv)
    result = run_benchmark(
        args.batch_sizes,
        args.steps,
        args.unroll,
        args.randomize,
        args.seed,
        log=lambda s: print(s, flush=True),
        per_tick=args.per_tick,
        go1=args.go1,
        bare=args.bare,
    )
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=2)
    print(format_table(result))


if __name__ == "__main__":
    main()
