"""vkhex: adaptive hexapod gaits with RL on a hierarchical controller, in JAX + MuJoCo MJX.

    constants.py, layout.py  names, sizes, the observation / action layouts, rhythmic gaits
    compile_cache.py         the persistent JAX compilation cache (on by default)
    robot/                   the stack below the policy, one source for NumPy and JAX
    sim/                     the MJX env, rewards, randomization, rollouts
    learn/                   agents, PPO, the experiment runner, checkpoints, export
    deploy/                  the robot runtime: 100 Hz / 500 Hz clocking, NumPy / ONNX policy
    viz/                     rendering and phase plots

Imports point down this list's dependency order: robot needs only constants and layout;
sim needs robot; learn needs sim; deploy needs robot only (no JAX); nothing imports learn
but the entry points and evaluations (tests/test_layout.py checks it).
"""

import os
import time

from vkhex import compile_cache, quiet

# Wall-clock origin of "wall/seconds" in training logs: compile time included.
IMPORTED_AT = time.time()

# jaxlib 0.10's CPU LAPACK kernels (the batched Cholesky of MJX's Newton solver)
# split a batch over XLA's CPU thread pool and block a pool thread until the
# pieces finish; with one pool thread per core, a 2-core machine deadlocks at
# batch sizes of ~64 and up (measured: training and benchmarks hung with every
# thread idle). A larger pool avoids it. Takes effect only if set before JAX
# creates its CPU client; a user's own setting wins.
os.environ.setdefault("PJRT_NPROC", str(max(16, os.cpu_count() or 1)))

# XLA:CPU compiles vkhex's programs faster with its older loop emitters than with the
# fusion emitters jaxlib 0.10 uses by default, and they run as fast (2-core CPU, sixth
# 2026-12-22 session, `python -m train.sac`, cpu preset, cold cache: its three compiles
# 63.0 and 73.7 s in two runs against 85.4 s, the same decisions/s; benchmarks/README.md,
# "Compile flags"). An XLA:CPU flag only: GPU programs are not affected. Takes effect only
# if set before JAX creates its CPU client; a user's own setting of the flag wins.
# Only for the jaxlib series that knows the flag: XLA aborts the process on an unknown
# flag in XLA_FLAGS, and jaxlib 0.11.2 (the GPU machine's) does not know this one
# (measured, seventh 2026-12-22 session: "Unknown flag in XLA_FLAGS", every trainer died
# at its first JAX call).
CPU_COMPILE_FLAG = "--xla_cpu_use_fusion_emitters=false"
CPU_COMPILE_FLAG_JAXLIB = ((0, 10),)  # (major, minor) series measured to accept it


def _jaxlib_series() -> tuple[int, ...] | None:
    """(major, minor) of the installed jaxlib, read from its metadata (no import)."""
    from importlib import metadata

    try:
        return tuple(int(x) for x in metadata.version("jaxlib").split(".")[:2])
    except (metadata.PackageNotFoundError, ValueError):
        return None


if (
    CPU_COMPILE_FLAG.split("=")[0] not in os.environ.get("XLA_FLAGS", "")
    and _jaxlib_series() in CPU_COMPILE_FLAG_JAXLIB
):
    os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {CPU_COMPILE_FLAG}".strip()

# MJX prints "Failed to import warp" on import without the optional Warp backend.
quiet.install()

# The persistent JAX compilation cache, on unless VKHEX_COMPILE_CACHE=off (see
# vkhex/compile_cache.py): a second start with the same shapes skips XLA's compile.
compile_cache.install()

__version__ = "0.1.0"
