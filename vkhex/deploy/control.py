"""NumPy joint controllers: integral sliding-mode control through the servo velocity loop,
and the PD baseline. Port of ``vkhex.control`` (equations in its docstring); per joint,
arrays [18] (leg-major hip/knee/ankle).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from vkhex.constants import JOINTS_PER_LEG, NUM_LEGS


def expand_joint_types(per_type: Sequence[float]) -> np.ndarray:
    """(hip, knee, ankle) triple -> [18], leg-major."""
    arr = np.asarray(per_type, np.float64)
    if arr.shape != (len(JOINTS_PER_LEG),):
        raise ValueError(f"expected one value per joint type {JOINTS_PER_LEG}, got {per_type}")
    return np.tile(arr, NUM_LEGS)


def _clip(x: np.ndarray, lo, hi) -> np.ndarray:
    """np.clip without its dispatch overhead (a few us per call on [18] arrays)."""
    return np.minimum(np.maximum(x, lo), hi)


_SMC_GAINS = ("k_p", "k_i", "k_d", "lam", "eta1", "eta2", "phi", "k_v", "integral_limit")


@dataclasses.dataclass(frozen=True)
class SMCParams:
    """Per-joint [18] gains (units in vkhex.control.default_config) and the ë switches."""

    k_p: np.ndarray
    k_i: np.ndarray
    k_d: np.ndarray
    lam: np.ndarray
    eta1: np.ndarray
    eta2: np.ndarray
    phi: np.ndarray
    k_v: np.ndarray
    integral_limit: np.ndarray
    edd_filter_tau: float
    use_edd: bool

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any]) -> SMCParams:
        """cfg: ``control.smc`` of the env config."""
        gains = {n: expand_joint_types(cfg[n]) for n in _SMC_GAINS}
        return cls(
            **gains, edd_filter_tau=float(cfg["edd_filter_tau"]), use_edd=bool(cfg["use_edd"])
        )


@dataclasses.dataclass(frozen=True)
class PDParams:
    """k_p [18] N·m/rad, k_d [18] N·m·s/rad."""

    k_p: np.ndarray
    k_d: np.ndarray

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any]) -> PDParams:
        """cfg: ``control.pd`` of the env config."""
        return cls(expand_joint_types(cfg["k_p"]), expand_joint_types(cfg["k_d"]))


@dataclasses.dataclass(frozen=True)
class SMCState:
    """integral ∫ρ dτ rad·s, prev_ed rad/s, edd rad/s², primed (0/1): each [18]."""

    integral: np.ndarray
    prev_ed: np.ndarray
    edd: np.ndarray
    primed: np.ndarray


def smc_init(n: int) -> SMCState:
    z = np.zeros(n)
    return SMCState(integral=z, prev_ed=z, edd=z, primed=z)


def _velocity_command(
    p: SMCParams, integral: np.ndarray, edd: np.ndarray, e: np.ndarray, ed: np.ndarray,
    qd_des: np.ndarray,
) -> np.ndarray:  # fmt: skip
    r = p.lam * np.tanh(p.lam * e)
    s = p.k_p * e + p.k_i * integral + p.k_d * ed
    sat = _clip(s / p.phi, -1.0, 1.0)
    edd_term = p.k_d * edd if p.use_edd else 0.0
    return (p.eta1 * sat + p.eta2 * s + p.k_i * r + edd_term) / p.k_p + qd_des


def smc_torque(
    p: SMCParams,
    state: SMCState,
    q_des: np.ndarray,
    qd_des: np.ndarray,
    q: np.ndarray,
    qd: np.ndarray,
    tau_max: np.ndarray,
    dt: float,
) -> tuple[np.ndarray, SMCState]:
    """One SMC step. q_des, q rad; qd_des, qd rad/s; tau_max N·m; dt s.

    Returns (tau [18] N·m with |tau| <= tau_max, new state).
    """
    e = q_des - q
    ed = qd_des - qd
    a = dt / (p.edd_filter_tau + dt)
    edd_raw = np.where(state.primed > 0, (ed - state.prev_ed) / dt, 0.0)
    edd = state.edd + a * (edd_raw - state.edd)

    r = p.lam * np.tanh(p.lam * e)
    trial = _clip(state.integral + r * dt, -p.integral_limit, p.integral_limit)
    tau_trial = p.k_v * (_velocity_command(p, trial, edd, e, ed, qd_des) - qd)
    winding = (np.abs(tau_trial) > tau_max) & (np.sign(r) == np.sign(tau_trial))
    integral = np.where(winding, state.integral, trial)

    tau_raw = p.k_v * (_velocity_command(p, integral, edd, e, ed, qd_des) - qd)
    tau = _clip(tau_raw, -tau_max, tau_max)
    return tau, SMCState(integral=integral, prev_ed=ed, edd=edd, primed=np.ones_like(e))


def pd_torque(
    p: PDParams,
    q_des: np.ndarray,
    qd_des: np.ndarray,
    q: np.ndarray,
    qd: np.ndarray,
    tau_max: np.ndarray,
) -> np.ndarray:
    """tau = k_p (q_des - q) + k_d (q̇_des - q̇), clipped to ±tau_max (N·m)."""
    return _clip(p.k_p * (q_des - q) + p.k_d * (qd_des - qd), -tau_max, tau_max)
