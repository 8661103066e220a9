"""Ownership and integrity of a run directory: lock, fresh / resume / overwrite, metrics.

Rules (``vkhex.learn.experiment.run`` applies them before it writes anything):

- one trainer per run directory: ``RUN_DIR/.lock`` holds an exclusive ``flock`` for the
  trainer's lifetime (released by the OS when the process dies, even by kill -9) and the
  owner's pid; a second trainer is refused (``RunLock``).
- ``--out`` at a directory that already holds anything is refused unless ``--resume``
  (continue it) or ``--overwrite`` (delete the run's own entries, ``RUN_ENTRIES``, first);
  ``--overwrite`` never deletes a directory that is not a vkhex run.
- a resume keeps what defines the run's shapes: ``resume_changes`` lists every difference
  between the saved config and the resumed one and refuses those under ``fixed`` keys.
- after a resume from step S, ``metrics.jsonl`` keeps only its rows with step <= S
  (``truncate_metrics``), so no step is logged twice, and ``wall/seconds`` continues from
  the run's accumulated wall time at S.
"""

from __future__ import annotations

import fcntl
import json
import os
import pathlib
import shutil
from collections.abc import Iterable, Mapping
from typing import Any

from vkhex.learn.validate import UsageError

LOCK_NAME = ".lock"
RUN_ENTRIES = ("config.json", "metrics.jsonl", "tb", "checkpoints", "corrupt_checkpoints")
# Keys of config.json compared on resume (versions and the git commit may change).
COMPARED = ("algorithm", "preset", "checkpoint_buffer", "agent", "env")


def write_json_atomic(path: pathlib.Path, record: Any) -> None:
    """Writes JSON through a temporary file and a rename: a kill leaves old or new."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(record, indent=2, default=str))
    os.replace(tmp, path)


def run_entries(run_dir: pathlib.Path) -> list[str]:
    """Which of ``RUN_ENTRIES`` exist in ``run_dir``."""
    return [name for name in RUN_ENTRIES if (run_dir / name).exists()]


def other_entries(run_dir: pathlib.Path) -> list[str]:
    """Entries of ``run_dir`` that are neither run entries nor the lock."""
    if not run_dir.is_dir():
        return []
    return sorted(p.name for p in run_dir.iterdir() if p.name not in (*RUN_ENTRIES, LOCK_NAME))


def check_fresh(run_dir: pathlib.Path, overwrite: bool) -> None:
    """Raises UsageError unless ``run_dir`` may hold a new run (absent, empty, or a run to
    be overwritten)."""
    if run_dir.exists() and not run_dir.is_dir():
        raise UsageError(f"--out {run_dir}: exists and is not a directory")
    ours, others = run_entries(run_dir), other_entries(run_dir)
    if not ours and not others:
        return
    if not ours:
        raise UsageError(
            f"--out {run_dir}: not empty and not a vkhex run ({', '.join(others[:3])}); "
            "pick another directory"
        )
    if not overwrite:
        raise UsageError(
            f"--out {run_dir}: already holds a run ({', '.join(ours)}); "
            f"--resume {run_dir} continues it, --overwrite replaces it"
        )


def clear_run(run_dir: pathlib.Path) -> None:
    """Deletes the run's own entries (``--overwrite``); other files stay."""
    for name in run_entries(run_dir):
        path = run_dir / name
        if path.is_dir():
            shutil.rmtree(path)
        else:
            path.unlink()


class RunLock:
    """An exclusive lock on a run directory, held until ``release`` or process exit."""

    def __init__(self, run_dir: pathlib.Path):
        run_dir.mkdir(parents=True, exist_ok=True)
        self.path = run_dir / LOCK_NAME
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            owner = os.read(fd, 64).decode(errors="replace").strip() or "?"
            os.close(fd)
            raise UsageError(
                f"{run_dir} is in use by another trainer (pid {owner}); "
                "wait for it to finish or pick another --out"
            ) from None
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self._fd: int | None = fd

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


def _flatten(record: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out = {}
    for k, v in record.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(_flatten(v, key + "."))
        else:
            out[key] = list(v) if isinstance(v, tuple) else v
    return out


def config_changes(saved: Mapping[str, Any], new: Mapping[str, Any]) -> list[tuple[str, Any, Any]]:
    """[(dotted key, saved value, new value)] over ``COMPARED``; a missing key reads None."""
    a = _flatten({k: saved.get(k) for k in COMPARED})
    b = _flatten({k: new.get(k) for k in COMPARED})
    return [(k, a.get(k), b.get(k)) for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]


def resume_changes(
    saved: Mapping[str, Any], new: Mapping[str, Any], fixed: Iterable[str]
) -> list[tuple[str, Any, Any]]:
    """The changes a resume makes; raises UsageError naming every change of a ``fixed`` key
    (a dotted key, or a prefix ending in '.')."""
    fixed = tuple(fixed)
    changes = config_changes(saved, new)
    refused = [c for c in changes if any(c[0] == f or c[0].startswith(f) for f in fixed)]
    if refused:
        what = "; ".join(f"{k}: run has {a!r}, asked {b!r}" for k, a, b in refused)
        raise UsageError(f"cannot resume with a different {what} (these fix the run's shapes)")
    return changes


def truncate_metrics(run_dir: pathlib.Path, step: int | None) -> int:
    """Keeps the rows of ``metrics.jsonl`` with step <= ``step`` (None: none); returns how
    many were dropped. A torn last line is dropped too."""
    path = run_dir / "metrics.jsonl"
    if not path.exists():
        return 0
    kept, dropped = [], 0
    for line in path.read_text().splitlines():
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            dropped += 1
            continue
        if step is not None and int(row.get("step", 0)) <= step:
            kept.append(line + "\n")
        else:
            dropped += 1
    if dropped:
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text("".join(kept))
        os.replace(tmp, path)
    return dropped


def logged_wall_seconds(run_dir: pathlib.Path, step: int) -> float | None:
    """``wall/seconds`` of the last metrics row at or before ``step`` (None if none)."""
    path = run_dir / "metrics.jsonl"
    if not path.exists():
        return None
    best = None
    for line in path.read_text().splitlines():
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue
        if int(row.get("step", 0)) <= step and "wall/seconds" in row:
            best = float(row["wall/seconds"])
    return best
