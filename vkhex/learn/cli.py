"""The trainers' entry point: ``run(algorithm, argv)`` calls ``vkhex.learn.experiment.run``
with ``backend``, the function that picks the algorithm's trainer module.

``experiment`` holds what every trainer shares (flags, run directory, logging, resume) and
imports no backend; the backends (``ppo`` for PPO, ``offpolicy_runner`` for SAC / TD3 /
DDPG) import ``experiment``. The choice lives here, one level above both, so no import runs
in a circle; ``experiment`` calls ``backend`` only after the flags parse, so ``--help``
imports no JAX.
"""

from __future__ import annotations

import pathlib
import types
from collections.abc import Sequence

from vkhex.learn import compiles, experiment


def backend(algorithm: str) -> types.ModuleType:
    """The trainer module of an algorithm in ``experiment.ALGORITHMS``, imported; then
    Python's GC is tuned for the tracing that follows (``compiles.fewer_gc_passes``)."""
    if algorithm not in experiment.ALGORITHMS:
        raise ValueError(f"unknown algorithm {algorithm!r}, not in {experiment.ALGORITHMS}")
    if algorithm == "ppo":
        from vkhex.learn import ppo as module
    else:
        from vkhex.learn import offpolicy_runner as module
    compiles.fewer_gc_passes()  # the heavy imports are done; tracing comes next
    return module


def run(algorithm: str, argv: Sequence[str] | None = None) -> pathlib.Path | None:
    """``python -m train.<algorithm>``: parse, train, save. Returns the run directory
    (None after ``--print-config``)."""
    return experiment.run(algorithm, argv, backend)
