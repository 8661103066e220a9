"""The trainers' live progress display: a stage ("compiling ...", with what compiles), steps,
rate, ETA.

On a terminal it is one line redrawn four times a second by ``rich.live`` (elapsed
seconds tick during a compile), cut to the terminal's width; elsewhere (a log file, CI)
it prints a plain line at each stage, each report, and every ``PLAIN_EVERY`` s of
in-chunk updates. The rate, and so the ETA, is measured from the first update after the
compile (``tick`` or a report past the start), so compile time does not inflate the ETA.
``format_line`` is the pure formatting, for tests.
"""

from __future__ import annotations

import math
import sys
import threading
import time
from typing import Any

PLAIN_EVERY = 30.0  # s between plain-text in-chunk lines


def fmt_seconds(s: float) -> str:
    """``1h02m``, ``3m07s`` or ``?``."""
    if not math.isfinite(s):
        return "?"
    s = int(s)
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"


def format_line(
    label: str,
    step: int,
    total: int,
    width: int,
    stage: str | None = None,
    stage_seconds: float = 0.0,
    rate: float | None = None,
    extras: tuple[str, ...] = (),
    bar: bool = True,
    detail: str | None = None,
) -> str:
    """One status line of at most ``width`` characters: label, bar (10-30 cells), count,
    stage (with its ``detail``, e.g. what is compiling) or rate and ETA, extras. Extras are
    dropped to make room for the bar; with no room for a bar, it goes, and then extras
    until the line fits; the detail is cut last."""
    frac = min(step / max(total, 1), 1.0)
    count = f"{step:,}/{total:,} ({100 * frac:.0f}%)"
    if stage is not None:
        tail = [f"{stage} {stage_seconds:.0f} s" + (f": {detail}" if detail else "")]
    else:
        eta = max(total - step, 0) / rate if rate else float("inf")
        tail = [f"{rate:,.0f} steps/s" if rate else "- steps/s", f"ETA {fmt_seconds(eta)}"]
    head = f"[{label}] "
    base = [count, *tail]

    def text(n: int) -> str:
        return "  ".join([*base, *extras[:n]])

    def room(n: int) -> int:  # bar cells that fit with n extras
        return width - len(head) - len(text(n)) - 3

    n = len(extras)
    while bar and n > 0 and room(n) < 10:
        n -= 1
    if bar and room(n) >= 10:
        cells = min(room(n), 30)
        done = int(cells * frac)
        return f"{head}[{'#' * done}{'-' * (cells - done)}] {text(n)}"
    n = len(extras)
    while n > 0 and len(head) + len(text(n)) > width:
        n -= 1
    return f"{head}{text(n)}"[:width]


def _extras(metrics: dict[str, float]) -> tuple[str, ...]:
    ret = metrics.get("eval/episode_reward", metrics.get("charts/episode_reward"))
    ep_len = metrics.get("eval/episode_length", metrics.get("charts/episode_length"))
    out = []
    if ret is not None:
        out.append(f"return {ret:.1f}")
    if ep_len is not None:
        out.append(f"ep_len {ep_len:.0f}")
    if ret is None and "training/rollout_reward" in metrics:
        # No evaluation (PPO run_evals=False): the training batch's own figures.
        out.append(f"reward/decision {metrics['training/rollout_reward']:.3f}")
        if "training/rollout_fall" in metrics:
            out.append(f"falls {100 * metrics['training/rollout_fall']:.2f}%")
    return tuple(out)


class Progress:
    """steps/total with a stage, in-chunk ``tick``s and per-report ``update``s."""

    def __init__(self, total: int, label: str, start: int = 0, stream=None):
        self.total, self.label, self.start = total, label, start
        self.stream = stream if stream is not None else sys.stdout
        self.tty = self.stream.isatty()
        self.step = start
        self.extras: tuple[str, ...] = ()
        self.stage_text: str | None = None
        self.stage_detail: str | None = None
        self.stage_t0 = time.perf_counter()
        self._origin: tuple[float, int] | None = None  # (time, step) after the compile
        self._last_plain = 0.0
        self._lock = threading.Lock()
        self._live = None
        if self.tty:
            from rich.console import Console
            from rich.live import Live

            console = Console(file=self.stream)
            self._live = Live(
                get_renderable=self._renderable,
                console=console,
                refresh_per_second=4,
                transient=False,
            )
            self._live.start()

    # ----------------------------------------------------------------- state
    def rate(self) -> float | None:
        """Steps/s since the first post-compile update (None until two points exist)."""
        if self._origin is None:
            return None
        t0, s0 = self._origin
        dt = time.perf_counter() - t0
        return (self.step - s0) / dt if dt > 0 and self.step > s0 else None

    def line(self, width: int = 80) -> str:
        with self._lock:
            return format_line(
                self.label,
                self.step,
                self.total,
                width,
                stage=self.stage_text,
                stage_seconds=time.perf_counter() - self.stage_t0,
                rate=self.rate(),
                extras=self.extras,
                detail=self.stage_detail,
            )

    def _renderable(self):
        from rich.text import Text

        width = self._live.console.width if self._live is not None else 80
        return Text(self.line(max(width - 1, 20)), no_wrap=True, overflow="crop")

    def _plain(self, force: bool = False) -> None:
        now = time.perf_counter()
        if self.tty or not (force or now - self._last_plain >= PLAIN_EVERY):
            return
        self._last_plain = now
        self.stream.write(self.line(100) + "\n")
        self.stream.flush()

    # ----------------------------------------------------------------- events
    def stage(self, text: str) -> None:
        """Shows ``text`` (e.g. "compiling ...") with its elapsed seconds until the next
        step past the start."""
        with self._lock:
            self.stage_text, self.stage_t0 = text, time.perf_counter()
            self.stage_detail = None
        self._plain(force=True)

    def detail(self, text: str | None) -> None:
        """What the stage is doing now (e.g. "XLA jit(training_epoch)"), shown after it on
        a terminal while the stage lasts; None clears it."""
        with self._lock:
            self.stage_detail = text

    def note(self, text: str) -> None:
        """A line of its own (kept above the live line on a terminal)."""
        if self._live is not None:
            self._live.console.print(text, markup=False, highlight=False)
        else:
            self.stream.write(text + "\n")
            self.stream.flush()

    def _advance(self, step: int) -> None:
        with self._lock:
            if step > self.start and self.stage_text is not None:
                self.stage_text = self.stage_detail = None
            if step > self.start and self._origin is None:
                self._origin = (time.perf_counter(), step)
            self.step = max(self.step, step)

    def tick(self, step: Any) -> None:
        """In-chunk update (between the parts of an off-policy chunk): the env step only."""
        self._advance(int(step))
        self._plain()

    def update(self, step: int, metrics: dict[str, float]) -> None:
        """A report (after an evaluation): step and the return / episode length shown."""
        self._advance(step)
        with self._lock:
            self.extras = _extras(metrics) or self.extras
        self._plain(force=True)

    def close(self) -> None:
        if self._live is not None:
            self._live.stop()
            self._live = None
        self.stream.flush()
