"""Silences MuJoCo MJX's notice that its optional Warp backend is not installed.

``mujoco.mjx.warp`` (mujoco-mjx 3.17.0) *prints* ``Failed to import warp: No module named
'warp'`` and ``Failed to import mujoco_warp: ...`` to stdout whenever it is imported without
NVIDIA Warp, which vkhex never uses; every command that builds an env printed both lines.
``install()`` (called by ``vkhex/__init__.py``) wraps that one module's import so that those
two lines are dropped **only when they say the ``warp`` module is missing**; anything else
the import prints (e.g. a Warp that is installed but fails to load) still reaches stdout.
``VKHEX_BACKEND_NOTICES=1`` turns the filter off.
"""

from __future__ import annotations

import contextlib
import importlib.abc
import importlib.machinery
import io
import os
import sys
import types

MODULE = "mujoco.mjx.warp"
_PREFIXES = ("Failed to import warp:", "Failed to import mujoco_warp:")
_MISSING = "No module named 'warp'"


def drop_missing_warp_notices(text: str) -> str:
    """``text`` less the lines that only say the optional ``warp`` module is not installed."""
    lines = text.splitlines(keepends=True)
    return "".join(line for line in lines if not (line.startswith(_PREFIXES) and _MISSING in line))


class _QuietLoader(importlib.abc.Loader):
    """Runs the wrapped loader with stdout captured, then re-emits what is not a notice."""

    def __init__(self, loader: importlib.abc.Loader):
        self._loader = loader

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> types.ModuleType | None:
        return self._loader.create_module(spec)

    def exec_module(self, module: types.ModuleType) -> None:
        buf = io.StringIO()
        try:
            with contextlib.redirect_stdout(buf):
                self._loader.exec_module(module)
        finally:
            sys.stdout.write(drop_missing_warp_notices(buf.getvalue()))

    def __getattr__(self, name: str):
        return getattr(self._loader, name)


class _Finder(importlib.abc.MetaPathFinder):
    """Finds ``MODULE`` through the other finders and wraps its loader."""

    def find_spec(self, name, path, target=None):
        if name != MODULE:
            return None
        for finder in sys.meta_path:
            if finder is self or not hasattr(finder, "find_spec"):
                continue
            spec = finder.find_spec(name, path, target)
            if spec is not None and spec.loader is not None:
                spec.loader = _QuietLoader(spec.loader)
                return spec
        return None


def install() -> None:
    """Adds the filter to ``sys.meta_path`` (idempotent; no-op with VKHEX_BACKEND_NOTICES=1)."""
    if os.environ.get("VKHEX_BACKEND_NOTICES") == "1" or MODULE in sys.modules:
        return
    if not any(isinstance(f, _Finder) for f in sys.meta_path):
        sys.meta_path.insert(0, _Finder())
