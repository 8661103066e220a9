"""Suite-wide setup: one compilation cache per session, and work split over two processes.

vkhex turns on a persistent compilation cache in ``~/.cache/vkhex/jax`` by default
(``vkhex.compile_cache``). The suite instead uses one fresh directory for the session,
removed at the end, so it neither reads nor writes the user's cache and a run on a clean
clone starts cold, as CI does; tests that compile the same function (and the trainer
subprocesses they start, which inherit ``VKHEX_COMPILE_CACHE``) share its entries, and so
do the pytest-xdist workers (the controller makes the directory, the workers inherit it).
``VKHEX_TEST_COMPILE_CACHE`` overrides the choice: a directory to keep between runs, or
``off`` for none.

pyproject runs the suite in two pytest-xdist workers (``-n 2 --dist loadgroup``): XLA
compiles on one core, and most of the suite's time is XLA compiling. Each test module is
one work unit, so its module fixtures compile once, in one worker; the slow end-to-end
runs of tests/test_train_cli.py are units of their own (``SEPARATE``). Units go out
longest first (``COST``, seconds measured on the shared 2-core machine), so that no
long unit starts last. ``pytest -n 0`` runs everything in one process.
"""

from __future__ import annotations

import os
import shutil
import sys
import tempfile

import pytest

_OWN = None
_choice = os.environ.get("VKHEX_TEST_COMPILE_CACHE")
if _choice is None:
    _OWN = tempfile.mkdtemp(prefix="vkhex-test-jax-cache-")
    _choice = _OWN
    # xdist workers start after this file is imported in the controller: they inherit it.
    os.environ["VKHEX_TEST_COMPILE_CACHE"] = _choice
os.environ["VKHEX_COMPILE_CACHE"] = _choice

# The suite is mostly XLA compiling small batches that then run for a few steps, so it
# trades run speed for compile speed (2-core CPU, 2026-12-22, the same programs, less
# optimised):
# - LLVM at optimisation level 0: about 2x faster compiles (test_env + test_decisions +
#   test_rollout_cli + test_paper_eval 196 s against 247 s, the same 69 passes; a tiny td3
#   training run 137 s against 159 s);
# - XLA:CPU's older loop emitters instead of its fusion emitters, and LLVM's expensive passes
#   off: XLA's share of the tiny td3 run's three compiles 17.0 s against 30.6 s, the run
#   44.9 s against 60.8 s (sixth session; fusion emitters off alone 46.8 and 48.5 s, the
#   baseline 59.8-72.1 s over three runs).
# - XLA's while-loop-invariant code motion off: the env's nested loops (decision, tick,
#   substep, solver) made the simplification pipeline iterate to its fixed point once per
#   nesting level; XLA of a 3-decision make_rollout 8.2 -> 6.6 s, of env.step 8.1 -> 6.2 s
#   (min of repeated compiles of the same module, 2026-12-25), test_env.py 171 / 157 ->
#   144 / 136 CPU s (A/B, back to back), the same passes and tolerances (the loops'
#   invariants are then computed inside them: no run time measurably lost at these sizes).
# Workers and trainer subprocesses inherit them; a flag the user sets wins.
FAST_COMPILE = (
    "--xla_backend_optimization_level=0",
    "--xla_cpu_use_fusion_emitters=false",
    "--xla_llvm_disable_expensive_passes=true",
    "--xla_disable_hlo_passes=while-loop-invariant-code-motion",
)
for _flag in FAST_COMPILE:
    if _flag.split("=")[0] not in os.environ.get("XLA_FLAGS", ""):
        os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {_flag}".strip()

if "vkhex" in sys.modules:  # imported before this file (a plugin): point JAX there now
    from vkhex import compile_cache

    compile_cache.configure(compile_cache.resolve())

# Tests that are a work unit of their own (a substring of the node id -> the unit's name;
# tests sharing a module fixture share a unit).
SEPARATE = {
    "test_train_cli.py::test_track_and_gait_returns": "train_cli_sac",
    "test_train_cli.py::test_tiny_run_checkpoints_and_reloads[ppo]": "train_cli_ppo",
    "test_train_cli.py::test_tiny_run_checkpoints_and_reloads[sac]": "train_cli_sac",
    "test_train_cli.py::test_sac_resume": "train_cli_sac",
    "test_train_cli.py::test_ctrl_c": "train_cli_sac",
    # One unit, so that they run one after the other in one worker: DDPG's run then loads
    # the evaluation program TD3's wrote to the session cache (the same deterministic actor
    # on the same env; measured 2026-12-24: its XLA 8.3 s -> 1.0 s, cached).
    "test_train_cli.py::test_tiny_run_checkpoints_and_reloads[td3]": "train_cli_td3_ddpg",
    "test_train_cli.py::test_tiny_run_checkpoints_and_reloads[ddpg]": "train_cli_td3_ddpg",
}
# Seconds per unit (the train_cli units measured alone on the idle 2-core CPU of
# 2026-12-22, the rest earlier, nice'd beside a training job); units not listed go after
# these, in collection order.
COST = {
    "train_cli_sac": 370,
    "train_cli_ppo": 175,
    "test_rollout_cli.py": 170,
    "test_env.py": 150,
    "test_reproduce.py": 145,
    "train_cli_td3_ddpg": 145,
    "test_offpolicy.py": 110,
    "test_decisions.py": 105,
    "test_benchmarks.py": 90,
    "test_paper_eval.py": 80,
    "test_deploy.py": 45,
    "test_parallel.py": 40,
    "test_sim2sim.py": 30,
    "test_gait.py": 30,
}


def _unit(item) -> str:
    for key, name in SEPARATE.items():
        if key in item.nodeid:
            return name
    return item.nodeid.split("::", 1)[0].rsplit("/", 1)[-1]


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config, items):
    """Each item's work unit as an xdist_group; the longest units first.

    tryfirst: xdist's worker reads the xdist_group marks in its own
    pytest_collection_modifyitems, which, registered after this file, runs first unless
    told otherwise; without it no test had a group (until 2026-12-22) and --dist
    loadgroup sent the items of a unit to both workers, each building the module
    fixtures."""
    units = {id(item): _unit(item) for item in items}
    for item in items:
        item.add_marker(pytest.mark.xdist_group(units[id(item)]))
    first_seen = {}
    for i, item in enumerate(items):
        first_seen.setdefault(units[id(item)], i)
    items.sort(key=lambda it: (-COST.get(units[id(it)], 0), first_seen[units[id(it)]]))


def pytest_collection_finish(session):
    """Python's cyclic GC tuned for tracing in each worker, once the test modules (JAX,
    MuJoCo, Brax, ...) are imported (``vkhex.learn.compiles.fewer_gc_passes``): tracing +
    lowering 4 make_rollout programs in a process holding the earlier ones 27.6 -> 23.4 s
    (alternating settings in one process, 2026-12-25)."""
    from vkhex.learn import compiles

    compiles.fewer_gc_passes()


def pytest_unconfigure(config):
    if _OWN is not None:
        shutil.rmtree(_OWN, ignore_errors=True)
