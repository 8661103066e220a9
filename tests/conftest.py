"""Suite-wide setup: the tests keep out of the user's JAX compilation cache.

vkhex turns on a persistent compilation cache in ``~/.cache/vkhex/jax`` by default
(``vkhex.compile_cache``). The suite instead uses one fresh directory for the session,
removed at the end, so it neither reads nor writes the user's cache and a run on a clean
clone starts cold, as CI does; tests that compile the same function (and the trainer
subprocesses they start, which inherit ``VKHEX_COMPILE_CACHE``) share its entries.
``VKHEX_TEST_COMPILE_CACHE`` overrides the choice: a directory to keep between runs, or
``off`` for none.
"""

from __future__ import annotations

import os
import shutil
import sys
import tempfile

_OWN = None
_choice = os.environ.get("VKHEX_TEST_COMPILE_CACHE")
if _choice is None:
    _OWN = tempfile.mkdtemp(prefix="vkhex-test-jax-cache-")
    _choice = _OWN
os.environ["VKHEX_COMPILE_CACHE"] = _choice

if "vkhex" in sys.modules:  # imported before this file (a plugin): point JAX there now
    from vkhex import compile_cache

    compile_cache.configure(compile_cache.resolve())


def pytest_unconfigure(config):
    if _OWN is not None:
        shutil.rmtree(_OWN, ignore_errors=True)
