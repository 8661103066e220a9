"""Ctrl-C for trainers: never a KeyboardInterrupt inside a compile, always exit 130.

Python's default SIGINT handler raises KeyboardInterrupt wherever the main thread is,
including inside XLA's C++ compiler, which crashed the first compile (exit 139). The
handler here never raises:

- while nothing would be lost (before training has made progress that the next
  checkpoint would keep: start-up, env building, the first compile), the first Ctrl-C
  exits at once;
- later, the first Ctrl-C asks the trainer to stop at its next checkpoint (``requested``;
  the trainer calls ``check`` after each save, which raises ``Stopped``) and a second
  Ctrl-C exits at once. The off-policy trainers save that checkpoint as soon as the
  training call in flight returns (``offpolicy.train``'s ``should_stop``; about 1/25 of an
  evaluation interval), PPO at its next evaluation.

Exiting at once is ``os._exit(130)`` after a message saying what the run directory kept:
orbax finalizes a checkpoint by renaming a complete temporary directory, so a step that
was being written is simply absent, and config.json is written atomically.
"""

from __future__ import annotations

import os
import signal
import sys
from collections.abc import Callable

EXIT_CODE = 130  # 128 + SIGINT, the shell's convention


class Stopped(Exception):
    """The trainer stopped at a checkpoint because of Ctrl-C."""


class Interrupt:
    """The SIGINT policy above. ``kept()`` says what the run directory holds now."""

    def __init__(self, kept: Callable[[], str], stream=None):
        self.kept = kept
        self.stream = stream
        self.requested = False
        # False once training has progressed past what is saved.
        self.lossless = True
        self._previous = None

    def _write(self, text: str) -> None:
        stream = self.stream or sys.__stderr__
        # Show the cursor again (a live progress display hides it).
        stream.write(("\x1b[?25h" if stream.isatty() else "") + text)
        stream.flush()

    def exit_now(self) -> None:
        self._write(f"\ninterrupted: {self.kept()}\n")
        os._exit(EXIT_CODE)

    def handle(self, signum: int = signal.SIGINT, frame=None) -> None:
        if self.requested or self.lossless:
            self.exit_now()
        self.requested = True
        self._write(
            "\ninterrupt: stopping at the next checkpoint; Ctrl-C again to quit now "
            f"({self.kept()})\n"
        )

    def check(self) -> None:
        """Raises Stopped if a stop was requested (call right after a checkpoint)."""
        if self.requested:
            raise Stopped

    def install(self) -> Interrupt:
        self._previous = signal.signal(signal.SIGINT, self.handle)
        return self

    def uninstall(self) -> None:
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)
            self._previous = None
