"""Orbax checkpoints of a run: the full training state and, separately, the policy.

Layout: ``RUN_DIR/checkpoints/<step>/{state,policy}``. ``policy`` holds only what
inference needs (observation normalizer + actor params), so ``load_policy`` can
restore it without rebuilding the trainer. ``state`` holds everything a resume
needs (params, target params, optimizer states, normalizer, replay buffer unless
dropped, env state, RNG, counters).

Orbax writes each step to a temporary directory and renames it when complete, so
a killed process leaves the previous checkpoints intact. Damage afterwards is caught
on restore: every step carries, in orbax's per-step ``custom_metadata``, the SHA-256
of each item's arrays (``tree_digest``) and the run's accumulated wall seconds; a
restored item whose digest differs, or a policy with a non-finite value, is refused.
``restore`` names each refused step and falls back to the newest older step that
passes; a trainer resuming (``quarantine=True``) also moves refused steps to
``RUN_DIR/corrupt_checkpoints/`` so that none stays the newest or blocks a later save
at its step. ``save`` refuses a non-finite policy (``NonFiniteError``). Steps written
before the digests existed are checked for finite policy params only.
"""

from __future__ import annotations

import hashlib
import json
import pathlib
import shutil
import sys
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp


class CheckpointError(RuntimeError):
    """No checkpoint of the run could be restored (the message is one line)."""


class NonFiniteError(ValueError):
    """A tree to be saved holds NaN or inf; nothing was written."""


def _path_name(path: tuple) -> str:
    """A key path as ``a/b/0``, the same for a dataclass field, a dict key or a list index
    (orbax restores containers without a target as dicts and lists)."""
    parts = []
    for k in path:
        for attr in ("name", "key", "idx"):
            if hasattr(k, attr):
                parts.append(str(getattr(k, attr)))
                break
        else:
            parts.append(str(k))
    return "/".join(parts)


def _canonical(a: np.ndarray) -> np.ndarray:
    """``a`` widened to one dtype per kind (float64, int64, uint64), so that a digest does
    not change when orbax casts a leaf to the restore target's dtype (e.g. a Python float
    field, float64 in a template, saved as float32 by a jitted trainer)."""
    for kind, wide in (("f", np.float64), ("i", np.int64), ("u", np.uint64)):
        if a.dtype.kind == kind:
            return a.astype(wide)
    return a


def tree_digest(tree: Any) -> str:
    """SHA-256 (hex) of a pytree's array leaves: path name, dtype kind, shape and values
    (widened, ``_canonical``), in path-name order, so that it depends on neither the
    container types nor casts that keep the values.

    ``None`` leaves (zero-size arrays, see ``_drop_empty``) are skipped.
    """
    leaves = jax.tree_util.tree_leaves_with_path(tree)
    h = hashlib.sha256()
    for name, leaf in sorted(((_path_name(p), x) for p, x in leaves), key=lambda t: t[0]):
        a = np.ascontiguousarray(_canonical(np.asarray(leaf)))
        h.update(f"{name}:{a.dtype.str}{a.shape}".encode())
        h.update(a.data if a.size else b"")
    return h.hexdigest()


def nonfinite_paths(tree: Any) -> list[str]:
    """Key paths (``jax.tree_util.keystr``) of the floating leaves holding NaN or inf."""
    bad = []
    for path, leaf in jax.tree_util.tree_leaves_with_path(tree):
        a = np.asarray(leaf)
        if np.issubdtype(a.dtype, np.inexact) and not np.all(np.isfinite(a)):
            bad.append(jax.tree_util.keystr(path))
    return bad


def _one_line(e: BaseException, limit: int = 200) -> str:
    text = str(e).strip().splitlines()
    first = text[0] if text else ""
    return f"{type(e).__name__}: {first[:limit]}"


def _abstract(tree: Any) -> Any:
    return jax.tree.map(ocp.utils.to_shape_dtype_struct, tree)


def _drop_empty(tree: Any) -> Any:
    """Orbax refuses zero-size arrays (e.g. mjx.Data.act of a model without
    activations); they are stored as None and rebuilt from the template."""
    return jax.tree.map(lambda x: None if getattr(x, "size", 1) == 0 else x, tree)


def _path_key(path: tuple) -> str:
    """A leaf's path as "a/0/b", the same for a dataclass field, a dict key and a list
    index (orbax may hand a dataclass back as dicts of its fields)."""
    return "/".join(str(getattr(k, "name", getattr(k, "key", getattr(k, "idx", k)))) for k in path)


def _refill_empty(like: Any, restored: Any) -> Any:
    """``restored`` in ``like``'s structure, zero-size leaves (saved as None) rebuilt.

    When ``like`` holds a None field (a state saved without its replay buffer) orbax
    returns plain dicts without the None entries, so leaves are matched by path; a leaf
    of ``like`` that is neither restored nor zero-size is an error. Scalars that are
    weak-typed in ``like`` come back weak-typed (``_weak_as``)."""
    leaves, treedef = jax.tree_util.tree_flatten(like)
    got = jax.tree_util.tree_leaves(restored, is_leaf=lambda x: x is None)
    if len(got) != len(leaves):
        by_path = {_path_key(p): v for p, v in jax.tree_util.tree_flatten_with_path(restored)[0]}
        got = [
            by_path.pop(_path_key(p), None)
            for p, _ in jax.tree_util.tree_flatten_with_path(like)[0]
        ]
        missing = [r is None and x.size > 0 for x, r in zip(leaves, got, strict=True)]
        if any(missing) or by_path:
            raise ValueError("restored checkpoint does not match the expected structure")
    filled = [
        jnp.zeros(x.shape, x.dtype) if r is None else _weak_as(x, r)
        for x, r in zip(leaves, got, strict=True)
    ]
    return treedef.unflatten(filled)


def _weak_as(like: Any, leaf: Any) -> Any:
    """``leaf`` weak-typed where ``like`` is a weak-typed scalar (a fresh init's Python
    float, e.g. Brax's normalizer ``std_eps``). Orbax restores it strongly typed, and a
    jitted function traced on the one compiles again for the other: measured, a resumed
    SAC run compiled its ``train_chunk`` afresh (14.3 s on the 2-core CPU) where a fresh
    run loaded it from the persistent cache."""
    if getattr(like, "weak_type", False) and like.shape == ():
        weak = jnp.asarray(np.asarray(leaf).item())  # a Python scalar: weak-typed
        if weak.dtype == like.dtype:
            return weak
    return leaf


class Checkpointer:
    """Saves and restores ``{state, policy}`` pytrees under ``run_dir/checkpoints``."""

    def __init__(self, run_dir: str | pathlib.Path, max_to_keep: int = 3):
        self.directory = pathlib.Path(run_dir).resolve() / "checkpoints"
        self.quarantine_dir = self.directory.parent / "corrupt_checkpoints"
        options = ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=True)
        self._manager = ocp.CheckpointManager(
            self.directory, options=options, item_names=("state", "policy")
        )

    def steps(self) -> list[int]:
        return sorted(self._manager.all_steps())

    def save(
        self,
        step: int,
        state: Any,
        policy: Any,
        wall_seconds: float | None = None,
        must_be_finite: Any = None,
    ) -> None:
        """Writes both items at ``step`` (env transitions) and waits until on disk.

        wall_seconds: the run's accumulated wall time at this step, s (read back by
        ``wall_seconds``). Raises NonFiniteError, writing nothing, when ``policy`` or
        ``must_be_finite`` (e.g. the trainer's params) holds NaN or inf.
        """
        bad = nonfinite_paths({"policy": policy, "state": must_be_finite})
        if bad:
            shown = ", ".join(bad[:3]) + (f" and {len(bad) - 3} more" if len(bad) > 3 else "")
            raise NonFiniteError(f"step {step} not saved: non-finite values in {shown}")
        state, policy = _drop_empty(state), _drop_empty(policy)
        meta = {
            "sha256": {"state": tree_digest(state), "policy": tree_digest(policy)},
            "wall_seconds": wall_seconds,
        }
        self._manager.save(
            step,
            args=ocp.args.Composite(
                state=ocp.args.StandardSave(state),
                policy=ocp.args.StandardSave(policy),
            ),
            custom_metadata=meta,
            force=True,
        )
        self._manager.wait_until_finished()

    def metadata(self, step: int) -> dict[str, Any]:
        """The step's custom metadata ({} for steps saved before it existed).

        Read from orbax's ``<step>/_CHECKPOINT_METADATA`` JSON (orbax-checkpoint 0.12.13's
        ``manager.metadata(step)`` reads the same but logs a warning per item).
        """
        path = self.directory / str(step) / "_CHECKPOINT_METADATA"
        try:
            record = json.loads(path.read_text())
        except (OSError, ValueError) as e:
            raise CheckpointError(f"unreadable step metadata ({_one_line(e)})") from e
        return dict(record.get("custom_metadata") or {})

    def wall_seconds(self, step: int) -> float | None:
        """The run's accumulated wall seconds when ``step`` was saved (None if unknown)."""
        try:
            value = self.metadata(step).get("wall_seconds")
        except Exception:  # a damaged step: the caller falls back to the metrics
            return None
        return None if value is None else float(value)

    def _check(self, step: int, item: str, raw: Any, meta: dict[str, Any]) -> None:
        """Raises CheckpointError when ``raw`` (item as restored) is not what was saved."""
        want = meta.get("sha256", {}).get(item)
        if want is not None and tree_digest(raw) != want:
            raise CheckpointError(f"checksum mismatch in {item!r}")
        if item == "policy":
            bad = nonfinite_paths(raw)
            if bad:
                raise CheckpointError(f"non-finite policy values in {bad[0]}")

    def _restore_item(self, step: int, item: str, like: Any) -> Any:
        meta = self.metadata(step)
        target = _abstract(_drop_empty(like))
        args = ocp.args.Composite(**{item: ocp.args.StandardRestore(target)})
        raw = self._manager.restore(step, args=args)[item]
        self._check(step, item, raw, meta)
        if item != "policy":
            # A state is only as good as its policy: a NaN actor must not be resumed.
            args = ocp.args.Composite(policy=ocp.args.StandardRestore())
            self._check(step, "policy", self._manager.restore(step, args=args)["policy"], meta)
        return _refill_empty(like, raw)

    def _quarantine(self, step: int) -> pathlib.Path:
        """Moves a refused step out of orbax's sight (kept for inspection)."""
        self.quarantine_dir.mkdir(parents=True, exist_ok=True)
        dest = self.quarantine_dir / str(step)
        n = 1
        while dest.exists():
            dest, n = self.quarantine_dir / f"{step}.{n}", n + 1
        shutil.move(str(self.directory / str(step)), str(dest))
        self._manager.reload()
        return dest

    def restore(
        self, item: str, like: Any, step: int | None = None, quarantine: bool = False
    ) -> tuple[int, Any]:
        """Restores ``item`` shaped like ``like``: at ``step``, or the newest that passes.

        Each refused step is named on stderr; with ``quarantine``, once an older step
        passes, the refused newer ones are moved to ``corrupt_checkpoints/`` (only a
        trainer that owns the run does that).
        Raises CheckpointError (one line) naming every step tried and why it failed.
        """
        candidates = [step] if step is not None else list(reversed(self.steps()))
        if not candidates:
            raise CheckpointError(f"no checkpoint under {self.directory}")
        errors, refused = [], []
        for s in candidates:
            try:
                restored = self._restore_item(s, item, like)
            except Exception as e:  # orbax raises many types for a damaged file
                why = str(e) if isinstance(e, CheckpointError) else _one_line(e)
                print(
                    f"warning: checkpoint step {s} in {self.directory} is unusable ({why})",
                    file=sys.stderr,
                    flush=True,
                )
                errors.append(f"step {s}: {why}")
                refused.append(s)
                continue
            # Only once an older step passes: when every step fails, the cause is more
            # likely the caller's structure than damage, and nothing is moved.
            for bad in refused if quarantine else ():
                print(f"warning: moved step {bad} to {self._quarantine(bad)}", file=sys.stderr)
            return s, restored
        raise CheckpointError(f"no usable checkpoint in {self.directory} ({'; '.join(errors)})")

    def close(self) -> None:
        self._manager.close()
