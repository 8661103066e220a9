"""Per-tick latency of the deploy runtime on one CPU core (the robot's 10 ms budget).

    python -m benchmarks.deploy_latency RUN_DIR | --bundle policy.npz
        [--ticks 2000] [--core 0] [--json PATH]

One tick = ``Controller.tick``: observation, policy, then the 5 low-level substeps
(gait planner, trajectories, IK, finite-difference q̇_des, SMC). Measured separately:
the policy call alone and the 5 substeps alone, for the NumPy MLP and for ONNX Runtime
(1 intra-op thread, sequential). The process pins itself to one core
(``os.sched_setaffinity``) and sets OMP/MKL/OpenBLAS threads to 1 before NumPy loads.
Reports median, p99 and max per tick in microseconds and the median's margin against
10 ms. No JAX is imported (the bundle is exported in a subprocess if missing).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import pathlib  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable, Sequence  # noqa: E402

import numpy as np  # noqa: E402

from vkhex import constants, deploy  # noqa: E402

BUDGET_US = 10_000.0  # the policy period on the robot, 100 Hz


def _stats(samples_ns: list[int]) -> dict[str, float]:
    us = np.asarray(samples_ns, np.float64) / 1e3
    return {
        "median_us": float(np.median(us)),
        "p99_us": float(np.percentile(us, 99)),
        "max_us": float(np.max(us)),
        "mean_us": float(np.mean(us)),
    }


def _time(fn: Callable[[int], object], n: int, warmup: int = 50) -> dict[str, float]:
    for i in range(warmup):
        fn(i)
    samples = []
    for i in range(n):
        t0 = time.perf_counter_ns()
        fn(i)
        samples.append(time.perf_counter_ns() - t0)
    return _stats(samples)


def _measure_one(bundle: deploy.Bundle, policy: deploy.controller.PolicyFn, ticks: int) -> dict:
    rng = np.random.default_rng(0)
    ctrl = deploy.Controller.from_bundle(bundle, policy=policy)
    target = np.array([0.3, 0.0, 0.0])
    q0 = ctrl.reset(target)
    readings = [
        deploy.Sensors(
            base_linvel=target + 0.05 * rng.standard_normal(3),
            base_angvel=0.1 * rng.standard_normal(3),
            base_height=ctrl.stance_height + 0.01 * rng.standard_normal(),
            q=q0 + 0.02 * rng.standard_normal(constants.NUM_JOINTS),
            qd=0.5 * rng.standard_normal(constants.NUM_JOINTS),
            target_vel=target,
        )
        for _ in range(64)
    ]
    obs = [ctrl.observation(s) for s in readings]

    def substeps(i: int) -> None:
        s = readings[i % len(readings)]
        for _ in range(ctrl.n_substeps):
            ctrl.substep(s.q, s.qd)

    out = {
        "tick": _time(lambda i: ctrl.tick(readings[i % len(readings)]), ticks),
        "policy": _time(lambda i: policy(obs[i % len(obs)]), ticks),
        "substeps": _time(substeps, ticks),
        "n_substeps": ctrl.n_substeps,
    }
    out["budget_margin"] = BUDGET_US / out["tick"]["median_us"]
    return out


def measure(bundle: deploy.Bundle, onnx_path: pathlib.Path | None, ticks: int) -> dict:
    """Latency figures (see module docstring) for each available policy backend."""
    policies: dict[str, deploy.controller.PolicyFn] = {"numpy": deploy.NumpyPolicy(bundle)}
    if onnx_path is not None and onnx_path.exists():
        policies["onnx"] = deploy.OnnxPolicy(onnx_path, intra_op_threads=1)
    return {name: _measure_one(bundle, policy, ticks) for name, policy in policies.items()}


def main(argv: Sequence[str] | None = None) -> dict:
    p = argparse.ArgumentParser(
        prog="python -m benchmarks.deploy_latency", description=__doc__.splitlines()[0]
    )
    p.add_argument("run_dir", nargs="?", type=pathlib.Path)
    p.add_argument("--bundle", type=pathlib.Path, help="deploy .npz (its .onnx beside it)")
    p.add_argument("--ticks", type=int, default=2000)
    p.add_argument("--core", type=int, default=None, help="CPU to pin to (default: first)")
    p.add_argument("--json", type=pathlib.Path)
    args = p.parse_args(argv)
    if (args.run_dir is None) == (args.bundle is None):
        p.error("give exactly one of RUN_DIR and --bundle")
    if hasattr(os, "sched_setaffinity"):
        core = args.core if args.core is not None else min(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {core})
    if args.bundle is None:
        from eval.sim2sim import _bundle_path

        npz = _bundle_path(args.run_dir)
    else:
        npz = args.bundle
    results = measure(deploy.load_bundle(npz), npz.with_suffix(".onnx"), args.ticks)
    record = {
        "bundle": str(npz),
        "ticks": args.ticks,
        "cpu_affinity": sorted(os.sched_getaffinity(0))
        if hasattr(os, "sched_getaffinity")
        else None,
        "machine": platform.processor() or platform.machine(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "results": results,
    }
    for name, r in results.items():
        t, pol, sub = r["tick"], r["policy"], r["substeps"]
        print(
            f"{name:5s} tick median {t['median_us']:7.1f} us  p99 {t['p99_us']:7.1f} us  "
            f"max {t['max_us']:7.1f} us  (policy {pol['median_us']:.1f} us, "
            f"{r['n_substeps']} substeps {sub['median_us']:.1f} us)  "
            f"{r['budget_margin']:.0f}x under 10 ms"
        )
    if args.json:
        args.json.write_text(json.dumps(record, indent=2))
    return record


if __name__ == "__main__":
    main()
