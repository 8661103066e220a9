"""NumPy foot trajectories: improved-cycloid swing, sinusoidal support (paper eqs. 3-5).

Port of ``vkhex.trajectory`` (see its docstring); vectorized over legs.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from vkhex.deploy import gait


@dataclasses.dataclass(frozen=True)
class TrajectoryParams:
    """step_height h m, delta δ m, eta η (1)."""

    step_height: float
    delta: float
    eta: float

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any]) -> TrajectoryParams:
        """cfg: the ``trajectory`` section of the env config."""
        return cls(float(cfg["step_height"]), float(cfg["delta"]), float(cfg["eta"]))


def foot_offset(
    phi: np.ndarray,
    liftoff: np.ndarray,
    touchdown: np.ndarray,
    support: np.ndarray,
    params: TrajectoryParams,
) -> np.ndarray:
    """Offsets from the nominal footholds.

    phi: [L] phase ∈ [0, 2); liftoff, touchdown, support: [L, 2] m. Returns [L, 3]
    body frame, m.
    """
    swing = phi < 1.0
    tau = np.where(swing, phi, phi - 1.0)
    horizontal = tau - np.sin(2.0 * math.pi * tau) / (2.0 * math.pi)
    u = 2.0 * (tau - np.sin(4.0 * math.pi * tau) / (4.0 * math.pi)) - 1.0
    vertical = 1.0 - np.abs(u)
    xy_swing = liftoff + (touchdown - liftoff) * horizontal[:, None]
    xy = np.where(swing[:, None], xy_swing, support)
    support_z = -params.delta * np.sin(math.pi * tau) - params.eta * params.delta * np.sin(
        2.0 * math.pi * tau
    )
    z = np.where(swing, params.step_height * vertical, support_z)
    return np.concatenate([xy, z[:, None]], axis=-1)


def foot_offsets(state: gait.GaitState, params: TrajectoryParams) -> np.ndarray:
    """[6, 3] body-frame target offsets from the nominal footholds, m."""
    return foot_offset(gait.leg_phase(state), state.liftoff, state.touchdown, state.support, params)
