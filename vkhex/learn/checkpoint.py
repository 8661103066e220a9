"""Orbax checkpoints of a run: the full training state and, separately, the policy.

Layout: ``RUN_DIR/checkpoints/<step>/{state,policy}``. ``policy`` holds only what
inference needs (observation normalizer + actor params), so ``load_policy`` can
restore it without rebuilding the trainer. ``state`` holds everything a resume
needs (params, target params, optimizer states, normalizer, replay buffer unless
dropped, env state, RNG, counters).

Orbax writes each step to a temporary directory and renames it when complete, so
a killed process leaves the previous checkpoints intact. A checkpoint that is
truncated or corrupted afterwards fails to restore; ``restore`` then says which
step failed and why, and falls back to the newest older step that restores.
"""

from __future__ import annotations

import logging
import pathlib
from typing import Any

import jax
import jax.numpy as jnp
import orbax.checkpoint as ocp

log = logging.getLogger(__name__)


class CheckpointError(RuntimeError):
    """No checkpoint of the run could be restored."""


def _abstract(tree: Any) -> Any:
    return jax.tree.map(ocp.utils.to_shape_dtype_struct, tree)


def _drop_empty(tree: Any) -> Any:
    """Orbax refuses zero-size arrays (e.g. mjx.Data.act of a model without
    activations); they are stored as None and rebuilt from the template."""
    return jax.tree.map(lambda x: None if getattr(x, "size", 1) == 0 else x, tree)


def _refill_empty(like: Any, restored: Any) -> Any:
    leaves, treedef = jax.tree_util.tree_flatten(like)
    got = jax.tree_util.tree_leaves(restored, is_leaf=lambda x: x is None)
    if len(got) != len(leaves):
        raise ValueError("restored checkpoint does not match the expected structure")
    filled = [
        jnp.zeros(x.shape, x.dtype) if r is None else r for x, r in zip(leaves, got, strict=True)
    ]
    return treedef.unflatten(filled)


class Checkpointer:
    """Saves and restores ``{state, policy}`` pytrees under ``run_dir/checkpoints``."""

    def __init__(self, run_dir: str | pathlib.Path, max_to_keep: int = 3):
        self.directory = pathlib.Path(run_dir).resolve() / "checkpoints"
        options = ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=True)
        self._manager = ocp.CheckpointManager(
            self.directory, options=options, item_names=("state", "policy")
        )

    def steps(self) -> list[int]:
        return sorted(self._manager.all_steps())

    def save(self, step: int, state: Any, policy: Any) -> None:
        """Writes both items at ``step`` (env transitions) and waits until on disk."""
        self._manager.save(
            step,
            args=ocp.args.Composite(
                state=ocp.args.StandardSave(_drop_empty(state)),
                policy=ocp.args.StandardSave(_drop_empty(policy)),
            ),
            force=True,
        )
        self._manager.wait_until_finished()

    def _restore_item(self, step: int, item: str, like: Any) -> Any:
        target = _abstract(_drop_empty(like))
        args = ocp.args.Composite(**{item: ocp.args.StandardRestore(target)})
        return _refill_empty(like, self._manager.restore(step, args=args)[item])

    def restore(self, item: str, like: Any, step: int | None = None) -> tuple[int, Any]:
        """Restores ``item`` shaped like ``like``: at ``step``, or the newest that works.

        Raises CheckpointError naming every step tried and its error.
        """
        candidates = [step] if step is not None else list(reversed(self.steps()))
        if not candidates:
            raise CheckpointError(f"no checkpoint under {self.directory}")
        errors = []
        for s in candidates:
            try:
                return s, self._restore_item(s, item, like)
            except Exception as e:  # orbax raises many types for a damaged file
                why = f"{type(e).__name__}: {e}"
                msg = f"checkpoint step {s} in {self.directory} is unreadable: {why}"
                log.warning(msg)
                print(f"warning: {msg}", flush=True)
                errors.append(msg)
        raise CheckpointError("no checkpoint could be restored:\n  " + "\n  ".join(errors))

    def close(self) -> None:
        self._manager.close()
