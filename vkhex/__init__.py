"""vkhex: adaptive hexapod gaits with RL on a hierarchical controller, in JAX + MuJoCo MJX."""

import os
import time

from vkhex import quiet

# Wall-clock origin of "wall/seconds" in training logs: compile time included.
IMPORTED_AT = time.time()

# jaxlib 0.10's CPU LAPACK kernels (the batched Cholesky of MJX's Newton solver)
# split a batch over XLA's CPU thread pool and block a pool thread until the
# pieces finish; with one pool thread per core, a 2-core machine deadlocks at
# batch sizes of ~64 and up (measured: training and benchmarks hung with every
# thread idle). A larger pool avoids it. Takes effect only if set before JAX
# creates its CPU client; a user's own setting wins.
os.environ.setdefault("PJRT_NPROC", str(max(16, os.cpu_count() or 1)))

# MJX prints "Failed to import warp" on import without the optional Warp backend.
quiet.install()

__version__ = "0.1.0"
