"""Data-parallel scaling of the off-policy trainer: env steps/s on 1, 2, 4, 8 devices.

    python -m benchmarks.scaling [--devices 1,2,4,8] [--algorithm sac] [--preset fast]
        [--envs-per-device 1024] [--batch-per-device 1024] [--strong]
        [--iterations 20] [--calls 5] [--buffer-rows 64] [--no-randomize]
        [--cpu-devices K] [--json PATH]

For each device count D (those larger than the machine has are skipped) it builds
the trainer of vkhex.learn.agents.offpolicy on the first D of `jax.devices()` for the
VkHex env as training uses it (domain randomization on unless --no-randomize),
with `learning_starts = 0` so every iteration is a full training iteration (one
vectorized env step of num_envs envs, insert, `grad_updates_per_step` gradient
steps of batch_size samples), and times jitted chunks of `--iterations`
iterations: compile time of the chunk, then `--calls` timed calls after one
warm-up call; rates come from the median call.

Sizes: weak scaling by default (num_envs = envs_per_device x D and batch_size =
batch_per_device x D, the global sizes growing with D, which is how one uses more
GPUs); `--strong` keeps the global sizes of the largest D for every D.
Efficiency = (rate(D) / rate(D0)) / (D / D0) for the smallest measured D0
(normally 1): 1.0 is perfect linear scaling of env steps/s. An env step is one policy
decision of the env's default config (``ticks_per_step`` 100 Hz ticks, in the result).

On CPU, `--cpu-devices K` splits the host into K XLA devices
(`--xla_force_host_platform_device_count`) for a smoke check of the machinery;
those devices share the same cores, so the numbers mean nothing there.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import statistics
import time
from collections.abc import Callable, Sequence
from typing import Any


@dataclasses.dataclass(frozen=True)
class Args:
    devices: tuple[int, ...] = (1, 2, 4, 8)
    algorithm: str = "sac"
    preset: str = "fast"
    envs_per_device: int = 1024
    batch_per_device: int = 1024
    strong: bool = False
    iterations: int = 20
    calls: int = 5
    buffer_rows: int = 64
    randomize: bool = True
    seed: int = 0
    cpu_devices: int | None = None
    json: str | None = None


def global_sizes(args: Args, num_devices: int) -> tuple[int, int]:
    """(num_envs, batch_size) for a run on `num_devices` devices."""
    d = max(args.devices) if args.strong else num_devices
    return args.envs_per_device * d, args.batch_per_device * d


def scaling_efficiency(devices: Sequence[int], rates: Sequence[float]) -> list[float]:
    """(rate / rate[0]) / (devices / devices[0]) for each entry; 1.0 is linear scaling."""
    d0, r0 = devices[0], rates[0]
    return [(r / r0) / (d / d0) for d, r in zip(devices, rates, strict=True)]


def measure(
    args: Args, num_devices: int, log: Callable[[str], None] = lambda s: None
) -> dict[str, Any]:
    import jax

    from vkhex.learn.agents import make_config
    from vkhex.learn.agents.offpolicy import make_trainer
    from vkhex.sim import env as vkenv

    env_cfg = vkenv.default_config()
    env_cfg.randomization.enabled = args.randomize
    env = vkenv.VkHexEnv(env_cfg)
    num_envs, batch_size = global_sizes(args, num_devices)
    cfg = make_config(
        args.preset,
        args.algorithm,
        num_envs=num_envs,
        batch_size=batch_size,
        buffer_size=args.buffer_rows * num_envs,
        learning_starts=0,
        episode_length=env.episode_steps,
        seed=args.seed,
    )
    devices = jax.devices()[:num_devices]
    trainer = make_trainer(env, cfg, env.randomization_fn, devices)
    state = trainer.init_fn(jax.random.PRNGKey(cfg.seed))
    jax.block_until_ready(state)
    t0 = time.perf_counter()
    chunk = trainer.train_chunk.lower(state, args.iterations).compile()
    compile_s = time.perf_counter() - t0
    state, metrics = chunk(state)  # warm-up; also fills the buffer past one row
    jax.block_until_ready(metrics)
    times = []
    for _ in range(args.calls):
        t0 = time.perf_counter()
        state, metrics = chunk(state)
        jax.block_until_ready((state, metrics))
        times.append(time.perf_counter() - t0)
    median = statistics.median(times)
    env_steps = args.iterations * cfg.steps_per_iteration
    grad_steps = args.iterations * cfg.grad_updates_per_step
    result = {
        "devices": num_devices,
        "device_kind": devices[0].device_kind,
        "num_envs": num_envs,
        "batch_size": batch_size,
        "envs_per_device": num_envs // num_devices,
        "ticks_per_step": env.ticks_per_step,
        "grad_updates_per_step": cfg.grad_updates_per_step,
        "compile_s": compile_s,
        "call_s": times,
        "call_s_median": median,
        "env_steps_per_call": env_steps,
        "env_steps_per_s": env_steps / median,
        "grad_steps_per_s": grad_steps / median,
        "samples_per_s": grad_steps * batch_size / median,
        "critic_loss_finite": bool(jax.numpy.isfinite(metrics["losses/critic"])),
    }
    log(
        f"D={num_devices}: num_envs {num_envs}, batch {batch_size}, compile {compile_s:.1f} s, "
        f"{result['env_steps_per_s']:,.0f} env steps/s, "
        f"{result['grad_steps_per_s']:,.1f} grad steps/s"
    )
    return result


def run_benchmark(args: Args, log: Callable[[str], None] = lambda s: None) -> dict[str, Any]:
    import jax

    from benchmarks.env_throughput import machine_info

    available = len(jax.devices())
    counts = [d for d in args.devices if d <= available]
    skipped = [d for d in args.devices if d > available]
    if skipped:
        log(f"skipping device counts {skipped}: only {available} devices")
    results = [measure(args, d, log) for d in counts]
    eff = scaling_efficiency(counts, [r["env_steps_per_s"] for r in results])
    for r, e in zip(results, eff, strict=True):
        r["efficiency"] = e
    return {
        "args": dataclasses.asdict(args),
        "mode": "strong" if args.strong else "weak",
        "machine": machine_info(),
        "skipped_device_counts": skipped,
        "results": results,
    }


def format_table(result: dict[str, Any]) -> str:
    m = result["machine"]
    lines = [
        f"{m['device_kind']} ({m['platform']}) x {m['device_count']}, jax {m['jax']}, "
        f"{result['mode']} scaling, {result['args']['algorithm']} / {result['args']['preset']}",
        "",
        "| devices | num_envs | batch | compile s | env steps/s | grad steps/s | efficiency |",
        "|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in result["results"]:
        lines.append(
            f"| {r['devices']} | {r['num_envs']} | {r['batch_size']} | {r['compile_s']:.1f} "
            f"| {r['env_steps_per_s']:,.0f} | {r['grad_steps_per_s']:,.1f} "
            f"| {r['efficiency']:.2f} |"
        )
    return "\n".join(lines)


def _parse(argv: Sequence[str] | None) -> Args:
    d = Args()
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--devices", default=",".join(map(str, d.devices)))
    p.add_argument("--algorithm", default=d.algorithm, choices=("sac", "td3", "ddpg"))
    p.add_argument("--preset", default=d.preset)
    p.add_argument("--envs-per-device", type=int, default=d.envs_per_device)
    p.add_argument("--batch-per-device", type=int, default=d.batch_per_device)
    p.add_argument("--strong", action="store_true", help="fixed global sizes (largest D)")
    p.add_argument("--iterations", type=int, default=d.iterations)
    p.add_argument("--calls", type=int, default=d.calls)
    p.add_argument("--buffer-rows", type=int, default=d.buffer_rows)
    p.add_argument("--no-randomize", dest="randomize", action="store_false")
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--cpu-devices", type=int, default=None, help="split the CPU into K devices")
    p.add_argument("--json", default=None)
    a = p.parse_args(argv)
    return Args(
        devices=tuple(int(s) for s in a.devices.split(",") if s.strip()),
        algorithm=a.algorithm,
        preset=a.preset,
        envs_per_device=a.envs_per_device,
        batch_per_device=a.batch_per_device,
        strong=a.strong,
        iterations=a.iterations,
        calls=a.calls,
        buffer_rows=a.buffer_rows,
        randomize=a.randomize,
        seed=a.seed,
        cpu_devices=a.cpu_devices,
        json=a.json,
    )


def main(argv: Sequence[str] | None = None) -> None:
    args = _parse(argv)
    # Read when JAX creates its backends (the first device query), not at import;
    # PJRT_NPROC is set by `import vkhex` (vkhex/__init__.py).
    if args.cpu_devices:
        os.environ["JAX_PLATFORMS"] = "cpu"
        flag = f"--xla_force_host_platform_device_count={args.cpu_devices}"
        os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {flag}".strip()
    result = run_benchmark(args, log=lambda s: print(s, flush=True))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=2)
    print(format_table(result))


if __name__ == "__main__":
    main()
