"""What JAX is compiling now, from its monitoring events: for the progress line and logs.

JAX reports each top-level jit's three compile phases through ``jax.monitoring``: tracing
to a jaxpr, lowering to an MLIR module, XLA's compile (or, with the persistent cache,
loading the executable); each start carries the function's name (``record_scalar`` with
``fun_name``) and each end its duration. ``CompileWatch`` turns those into

* ``now``: the phase and function in progress (``XLA jit(training_epoch)``), which the
  trainers' progress line shows during its "compiling ..." stage;
* ``done``: one ``Compile`` per function (seconds per phase, whether XLA's part came from
  the persistent cache), and ``summary()``;
* with ``log_path`` (the trainers take it from ``VKHEX_COMPILE_LOG``): one JSON line per
  finished phase, wall-clock stamped, for start-up timing (``benchmarks/startup.py``).

Only outermost functions are reported (JAX times nested jits as part of their caller).
"""

from __future__ import annotations

import dataclasses
import gc
import json
import os
import threading
import time
from collections.abc import Callable
from typing import Any

LOG_ENV = "VKHEX_COMPILE_LOG"
_PHASES = {
    "/jax/core/compile/jaxpr_trace_duration": "trace",
    "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower",
    "/jax/core/compile/backend_compile_duration": "xla",
}
_LABEL = {"trace": "tracing", "lower": "lowering", "xla": "XLA"}
_CACHE_HIT = "/jax/compilation_cache/cache_hits"


@dataclasses.dataclass
class Compile:
    """One function's compile: seconds per phase; ``cached``: XLA's executable was loaded
    from the persistent cache."""

    name: str
    trace: float = 0.0
    lower: float = 0.0
    xla: float = 0.0
    cached: bool = False

    @property
    def seconds(self) -> float:
        return self.trace + self.lower + self.xla


def _short(name: str) -> str:
    """``jit(f)`` for lowering / XLA module names (``jit_f``), trace names as they are."""
    for prefix in ("jit_", "pmap_", "xla_pmap_"):
        if name.startswith(prefix):
            return f"{prefix.rstrip('_').removeprefix('xla_')}({name[len(prefix) :]})"
    return name


class CompileWatch:
    """Listens to JAX's compile events between ``start`` and ``stop``.

    on_change(text): called with ``now`` whenever a phase starts (text) or ends (None);
    on_done(compile): called when a function's XLA phase ends.
    """

    def __init__(
        self,
        on_change: Callable[[str | None], None] | None = None,
        on_done: Callable[[Compile], None] | None = None,
        log_path: str | os.PathLike | None = None,
    ):
        self.on_change, self.on_done = on_change, on_done
        self.now: str | None = None
        self.done: list[Compile] = []
        self._open: dict[str, Compile] = {}
        self._hit = False
        self._lock = threading.Lock()
        self._log = open(log_path, "a") if log_path else None  # noqa: SIM115
        self._started = False

    # ------------------------------------------------------------------ listeners
    def _scalar(self, event: str, value: float, **kw: Any) -> None:
        phase = _PHASES.get(event)
        if phase is None:
            return
        name = _short(str(kw.get("fun_name", "?")))
        with self._lock:
            self.now = f"{_LABEL[phase]} {name}"
            if phase == "xla":
                self._hit = False
        if self.on_change is not None:
            self.on_change(self.now)

    def _event(self, event: str, **kw: Any) -> None:
        if event == _CACHE_HIT:
            with self._lock:
                self._hit = True

    def _duration(self, event: str, seconds: float, **kw: Any) -> None:
        phase = _PHASES.get(event)
        if phase is None:
            return
        raw = str(kw.get("fun_name", "?"))
        name = _short(raw)
        finished = None
        with self._lock:
            # The trace phase names the Python function (f), the later phases the
            # module (jit_f): key both by the bare name.
            key = name.split("(", 1)[-1].rstrip(")")
            c = self._open.setdefault(key, Compile(name))
            setattr(c, phase, getattr(c, phase) + seconds)
            if phase != "trace":
                c.name = name
            if phase == "xla":
                c.cached = self._hit
                finished = self._open.pop(key)
                self.done.append(finished)
            self.now = None
            if self._log is not None:
                row = {"t": time.time(), "fun": name, "phase": phase, "seconds": seconds}
                if phase == "xla":
                    row["cached"] = self._hit
                self._log.write(json.dumps(row) + "\n")
                self._log.flush()
        if self.on_change is not None:
            self.on_change(None)
        if finished is not None and self.on_done is not None:
            self.on_done(finished)

    # ------------------------------------------------------------------ control
    def start(self) -> CompileWatch:
        from jax import monitoring

        if not self._started:
            monitoring.register_scalar_listener(self._scalar)
            monitoring.register_event_listener(self._event)
            monitoring.register_event_duration_secs_listener(self._duration)
            self._started = True
        return self

    def stop(self) -> None:
        from jax import monitoring

        if self._started:
            monitoring.unregister_scalar_listener(self._scalar)
            monitoring.unregister_event_listener(self._event)
            monitoring.unregister_event_duration_listener(self._duration)
            self._started = False
        if self._log is not None:
            self._log.close()
            self._log = None

    def summary(self) -> dict[str, float]:
        """Counts and seconds of the compiles so far (``cached``: XLA's part loaded)."""
        with self._lock:
            done = list(self.done)
        return {
            "functions": len(done),
            "cached": sum(c.cached for c in done),
            "trace_s": sum(c.trace for c in done),
            "lower_s": sum(c.lower for c in done),
            "xla_s": sum(c.xla for c in done),
        }


def describe(c: Compile) -> str:
    """``jit(f) 23.4 s (trace 2.1, lower 1.0, XLA 20.3)``; ``XLA cached`` when loaded."""
    xla = f"XLA {c.xla:.1f}{' cached' if c.cached else ''}"
    return f"{c.name} {c.seconds:.1f} s (trace {c.trace:.1f}, lower {c.lower:.1f}, {xla})"


# Cyclic-GC thresholds while tracing (CPython's defaults: 700, 10, 10).
GC_THRESHOLDS = (20_000, 20, 50)


def fewer_gc_passes() -> None:
    """Python's cyclic garbage collector tuned for JAX's tracing: every object alive now
    (the imported JAX, MuJoCo, Brax, ...) frozen out of later collections, and collections
    less often. Tracing allocates millions of short-lived objects, and each collection
    walked the whole heap. Call it once the heavy imports are done (the trainers do, in
    ``vkhex.learn.cli.backend``). Measured on the 2-core CPU, the tiny PPO run of
    tests/test_train_cli.py, two A/B pairs (2026-12-25): tracing of its four programs
    24.5 / 26.6 -> 20.1 / 23.1 s, the run 101 / 104 -> 94 / 97 s."""
    gc.collect()
    gc.freeze()
    gc.set_threshold(*GC_THRESHOLDS)
