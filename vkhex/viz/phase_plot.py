"""Support/swing phase diagram of a rollout (paper Fig. 10).

One row per leg in ``constants.LEGS`` order (RF at the top, LF at the bottom),
black bars where the leg is in support, grey where it swings, time on x. Uses
matplotlib's Agg backend (no display needed).
"""

from __future__ import annotations

import os

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from vkhex import constants  # noqa: E402

SUPPORT_COLOR = "black"
SWING_COLOR = "0.75"


def runs(mask: np.ndarray) -> list[tuple[int, int, bool]]:
    """Run-length encoding of a 1-D bool array: [(start, length, value), ...]."""
    mask = np.asarray(mask, dtype=bool)
    if mask.size == 0:
        return []
    edges = np.flatnonzero(mask[1:] != mask[:-1]) + 1
    starts = np.concatenate([[0], edges])
    ends = np.concatenate([edges, [mask.size]])
    return [(int(s), int(e - s), bool(mask[s])) for s, e in zip(starts, ends, strict=True)]


def plot_phases(
    swing: np.ndarray,
    dt: float,
    path: str | os.PathLike | None = None,
    *,
    title: str | None = None,
    t0: float = 0.0,
    legs: tuple[str, ...] = constants.LEGS,
):
    """Draws the phase diagram; writes a PNG when path is given.

    swing: [T, NUM_LEGS] bool, True where a leg swings (``gait.in_swing``), one
    row per step dt s apart starting at t0 s. Returns the matplotlib Figure
    (closed after saving when path is given).
    """
    swing = np.asarray(swing, dtype=bool)
    if swing.ndim != 2 or swing.shape[1] != len(legs):
        raise ValueError(f"swing must be [T, {len(legs)}], got {swing.shape}")
    fig, ax = plt.subplots(figsize=(8.0, 0.45 * len(legs) + 1.2), dpi=100)
    for row, leg_swing in enumerate(swing.T):
        y = len(legs) - 1 - row
        for start, length, is_swing in runs(leg_swing):
            ax.broken_barh(
                [(t0 + start * dt, length * dt)],
                (y - 0.4, 0.8),
                facecolors=SWING_COLOR if is_swing else SUPPORT_COLOR,
            )
    ax.set_yticks(range(len(legs)))
    ax.set_yticklabels([f"{leg} ({i + 1})" for i, leg in reversed(list(enumerate(legs)))])
    ax.set_xlim(t0, t0 + len(swing) * dt)
    ax.set_ylim(-0.6, len(legs) - 0.4)
    ax.set_xlabel("time (s)")
    ax.set_title(title or "support (black) / swing (grey)")
    fig.tight_layout()
    if path is not None:
        fig.savefig(path)
        plt.close(fig)
    return fig
