"""The array backend of the robot stages: the only code in ``vkhex.robot`` that knows JAX.

Every stage below the policy is written once, against an array namespace ``xp``: NumPy
(float64) on the robot and in sim2sim, ``jax.numpy`` (float32, under ``jit``) in the MJX env.
The stages take ``xp`` from their array inputs with ``namespace``; constructors without array
inputs take it as an argument. Where the two backends really differ, the difference is here:

* ``namespace(*arrays)``: ``jax.numpy`` when an input is a JAX array or tracer, else
  ``numpy``. It never imports JAX: it looks JAX up in ``sys.modules``, so on the robot, where
  nothing imports JAX, every stage runs NumPy.
* ``set_at(x, index, value)``: ``x`` with ``x[index] = value`` as a new array
  (``x.at[index].set(value)`` on JAX, whose arrays are immutable; copy and assign on NumPy).

``clip`` and ``float_dtype`` are the same expression on both backends, kept here because
every stage uses them: ``clip`` is ``minimum(maximum(x, lo), hi)``, which is exactly what
``jax.numpy.clip`` computes and on NumPy avoids ``np.clip``'s dispatch (a few microseconds per
call on [18]-element arrays, which the 500 Hz loop pays dozens of times).

State (``GaitState``, ``SMCState``, ...) are ``NamedTuple``s, which JAX treats as pytrees
without any registration, so no module here has to import JAX to make them ``jit``-able.
Params are frozen dataclasses of floats and NumPy constants; JAX code closes over them
(they are compile-time constants of the jitted step), it never passes them as arguments.
"""

from __future__ import annotations

import sys
from types import ModuleType
from typing import Any

import numpy as np

Array = Any  # a numpy.ndarray, a jax.Array or a tracer; shapes in each docstring


def namespace(*arrays: Any) -> ModuleType:
    """``jax.numpy`` if any argument is a JAX array (or tracer), else ``numpy``."""
    jax = sys.modules.get("jax")
    if jax is not None:
        for a in arrays:
            if isinstance(a, jax.Array):
                return jax.numpy
    return np


def set_at(x: Array, index: Any, value: Any) -> Array:
    """A copy of ``x`` with ``x[index] = value`` (``x`` itself is left unchanged)."""
    if namespace(x) is not np:
        return x.at[index].set(value)
    out = x.copy()
    out[index] = value
    return out


def clip(x: Array, lo: Any, hi: Any, xp: ModuleType) -> Array:
    """``xp.clip(x, lo, hi)``, as ``minimum(maximum(x, lo), hi)`` (see module docstring).

    Python floats (NumPy's float64 scalars are floats) take Python's min / max, the same
    IEEE result without a ufunc call."""
    if isinstance(x, float) and isinstance(lo, float) and isinstance(hi, float):
        return min(max(x, lo), hi)
    return xp.minimum(xp.maximum(x, lo), hi)


def float_dtype(xp: ModuleType) -> Any:
    """The backend's default float: float64 on NumPy, float32 on JAX (float64 under x64)."""
    return xp.asarray(0.0).dtype
