"""Joint trajectory tracking: nonlinear integral sliding-mode control and a PD baseline.

Paper eqs. 7-9, applied per joint (SPEC §2). With e = q_des - q, ė = q̇_des - q̇:

  ρ(λe) = λ tanh(λe)                                   (eq. 7)
  s     = K_P e + K_I ∫ρ(λe) dτ + K_D ė                (eq. 8)
  q̇_cmd = K_P⁻¹ [η1 sat(s/Φ) + η2 s + K_I ρ(λe) + K_D ë] + q̇_des   (eq. 9, joint space)

Substituting q̇ = q̇_cmd into ṡ = K_P ė + K_I ρ + K_D ë gives ṡ = -η1 sat(s/Φ) - η2 s, the
reaching law the paper's law is built on. The paper writes eq. 9 in foot space through the
Jacobian pseudo-inverse; vkhex's IK already turns foot targets into joint targets, so the law
runs on joints. sgn is softened to sat(s/Φ) (boundary layer Φ) against chattering. The paper
names η̂1, η̂2 "estimates for adaptation laws" but prints no adaptation law: here they are
fixed gains from config.

A hobby servo takes a position / velocity command, not a torque; its inner velocity loop
τ = K_v (q̇_cmd - q̇), clipped to the (randomizable) stall torque, turns the SMC's velocity
command into the joint torque MuJoCo applies.

Every function is elementwise over joints: pass [J] arrays (J = 18 for the robot, leg-major
hip/knee/ankle) or any broadcastable batch [..., J], NumPy float64 or jax.numpy float32
(``vkhex.robot.xp``). Gains are per joint type in config and expanded to J joints (float64
NumPy constants) by `expand_joint_types`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from types import ModuleType
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from vkhex.constants import JOINTS_PER_LEG, NUM_LEGS
from vkhex.robot.xp import Array, clip, namespace

if TYPE_CHECKING:
    import ml_collections


def default_config() -> ml_collections.ConfigDict:
    """Controller gains, physical units, one (hip, knee, ankle) triple per gain.

    The paper prints no gain values. These were tuned in MuJoCo with the paper's Table 4
    joint sensor noise on the measurements (eval/joint_tracking.py reproduces the grids and
    the SMC-vs-PD comparison); without noise a simulated PD improves without bound as its
    gain grows, which no hobby servo or noisy encoder allows.
    """
    import ml_collections

    smc = ml_collections.ConfigDict(
        dict(
            # Weight of e in s; dimensionless. 1 makes s an error in rad.
            k_p=(1.0, 1.0, 1.0),
            # Weight of the nonlinear error integral in s, 1/s.
            k_i=(4.0, 4.0, 4.0),
            # Weight of ė in s, s.
            k_d=(0.05, 0.05, 0.05),
            # ρ = λ tanh(λe): slope λ² near e = 0, saturates at λ, which bounds how fast the
            # integral can wind up on a large error. 1/sqrt(rad) in effect (ρ ≈ λ² e).
            lam=(3.0, 3.0, 3.0),
            # Switching gain η̂1 (fixed: the paper gives no adaptation law), rad/s.
            eta1=(0.2, 0.2, 0.2),
            # Proportional reaching gain η̂2 (fixed), 1/s.
            eta2=(60.0, 60.0, 60.0),
            # Boundary layer of sat(s/Φ) that replaces sgn(s) against chattering, rad.
            phi=(0.02, 0.02, 0.02),
            # Servo inner velocity loop gain, N·m·s/rad. Applied explicitly at the 2 ms physics
            # step, so k_v dt / I_joint must stay well under 1 (ankle I ≈ 8e-3 kg·m²).
            k_v=(1.0, 1.0, 1.0),
            # Anti-windup clamp on ∫ρ dτ, rad·s (besides conditional integration).
            integral_limit=(0.2, 0.2, 0.2),
            # ë in eq. 9 from a filtered finite difference of ė. Off (a deviation): through the
            # servo loop the K_D ë term is acceleration feedback of k_v K_D / K_P = 0.05 kg·m²,
            # ~6x the ankle's inertia, arriving one filtered step late; measured in
            # eval/joint_tracking.py it multiplies the RMS tracking error by 2.5-60x.
            use_edd=False,
            # First-order low-pass time constant of the ë estimate, s.
            edd_filter_tau=0.01,
        )
    )
    pd = ml_collections.ConfigDict(
        dict(
            # Position gain, N·m/rad: best of the PD grid on the loaded (floor) scenario with
            # Table 4 sensor noise, eval/joint_tracking.py.
            k_p=(480.0, 480.0, 480.0),
            # Velocity gain, N·m·s/rad. Explicit at the 2 ms step: k_d dt / I_joint < 2, so
            # the ankle goes unstable near 8.
            k_d=(4.0, 4.0, 4.0),
        )
    )
    return ml_collections.ConfigDict(dict(smc=smc, pd=pd))


def expand_joint_types(per_type: Sequence[float], num_legs: int = NUM_LEGS) -> np.ndarray:
    """Tiles a (hip, knee, ankle) triple over legs, leg-major like JOINT_NAMES.

    per_type: [len(JOINTS_PER_LEG)]. Returns [num_legs * len(JOINTS_PER_LEG)] float64.
    """
    arr = np.asarray(per_type, dtype=np.float64)
    if arr.shape != (len(JOINTS_PER_LEG),):
        raise ValueError(f"expected one value per joint type {JOINTS_PER_LEG}, got {per_type}")
    return np.tile(arr, num_legs)


_SMC_GAINS = ("k_p", "k_i", "k_d", "lam", "eta1", "eta2", "phi", "k_v", "integral_limit")


@dataclasses.dataclass(frozen=True, eq=False)
class SMCParams:
    """Sliding-mode gains, each [J] (one per joint); units as in default_config()."""

    k_p: np.ndarray
    k_i: np.ndarray
    k_d: np.ndarray
    lam: np.ndarray
    eta1: np.ndarray
    eta2: np.ndarray
    phi: np.ndarray
    k_v: np.ndarray
    integral_limit: np.ndarray
    edd_filter_tau: float = 0.01
    use_edd: bool = False

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any], num_legs: int = NUM_LEGS) -> SMCParams:
        """cfg: the `smc` section of default_config() (or of a bundle's plain dict)."""
        arrays = {n: expand_joint_types(cfg[n], num_legs) for n in _SMC_GAINS}
        return cls(
            **arrays, edd_filter_tau=float(cfg["edd_filter_tau"]), use_edd=bool(cfg["use_edd"])
        )


@dataclasses.dataclass(frozen=True, eq=False)
class PDParams:
    """PD gains, each [J]: k_p N·m/rad, k_d N·m·s/rad."""

    k_p: np.ndarray
    k_d: np.ndarray

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any], num_legs: int = NUM_LEGS) -> PDParams:
        """cfg: the `pd` section of default_config()."""
        return cls(
            k_p=expand_joint_types(cfg["k_p"], num_legs),
            k_d=expand_joint_types(cfg["k_d"], num_legs),
        )


class SMCState(NamedTuple):
    """Per-joint controller memory, carried in the env state.

    integral: [J] ∫ρ(λe) dτ, rad·s. prev_ed: [J] last ė, rad/s. edd: [J] filtered ë, rad/s².
    primed: [J] 1 once prev_ed holds a real sample (0 right after init / reset).
    """

    integral: Array
    prev_ed: Array
    edd: Array
    primed: Array

    def replace(self, **fields: Array) -> SMCState:
        return self._replace(**fields)


def smc_init(n: int, xp: ModuleType) -> SMCState:
    """Zero state for n joints, in the backend's default float."""
    z = xp.zeros((n,))
    return SMCState(integral=z, prev_ed=z, edd=z, primed=z)


def rho(lam: Array, e: Array) -> Array:
    """Eq. 7, ρ(λe) = λ tanh(λe). e: [..., J] rad."""
    return lam * namespace(e).tanh(lam * e)


def _smc_velocity_command(
    params: SMCParams,
    integral: Array,
    edd: Array,
    e: Array,
    ed: Array,
    qd_des: Array,
    xp: ModuleType,
) -> Array:
    """Eqs. 8-9 with sgn -> sat. Returns q̇_cmd [..., J] rad/s."""
    r = rho(params.lam, e)
    s = params.k_p * e + params.k_i * integral + params.k_d * ed
    sat = clip(s / params.phi, -1.0, 1.0, xp)
    edd_term = params.k_d * edd if params.use_edd else 0.0
    return (params.eta1 * sat + params.eta2 * s + params.k_i * r + edd_term) / params.k_p + qd_des


def smc_torque(
    params: SMCParams,
    state: SMCState,
    q_des: Array,
    qd_des: Array,
    q: Array,
    qd: Array,
    tau_max: Array,
    dt: float | Array,
) -> tuple[Array, SMCState]:
    """One control step of the integral SMC through the servo velocity loop.

    q_des, q: [..., J] rad; qd_des, qd: [..., J] rad/s; tau_max: [..., J] N·m (> 0, may be
    randomized per joint); dt: controller period, s. Returns (tau [..., J] N·m with
    |tau| <= tau_max, new state).
    """
    xp = namespace(q_des, qd_des, q, qd, tau_max, *state)
    e = q_des - q
    ed = qd_des - qd

    a = dt / (params.edd_filter_tau + dt)
    edd_raw = xp.where(state.primed > 0, (ed - state.prev_ed) / dt, 0.0)
    edd = state.edd + a * (edd_raw - state.edd)

    # Conditional integration: while the servo is saturated in the direction the integral
    # would push, integrating only stores error the actuator cannot act on (windup).
    r = rho(params.lam, e)
    trial = clip(state.integral + r * dt, -params.integral_limit, params.integral_limit, xp)
    tau_trial = params.k_v * (_smc_velocity_command(params, trial, edd, e, ed, qd_des, xp) - qd)
    winding = (xp.abs(tau_trial) > tau_max) & (xp.sign(r) == xp.sign(tau_trial))
    integral = xp.where(winding, state.integral, trial)

    tau_raw = params.k_v * (_smc_velocity_command(params, integral, edd, e, ed, qd_des, xp) - qd)
    tau = clip(tau_raw, -tau_max, tau_max, xp)
    new_state = SMCState(integral=integral, prev_ed=ed, edd=edd, primed=xp.ones_like(state.primed))
    return tau, new_state


def pd_torque(
    params: PDParams,
    q_des: Array,
    qd_des: Array,
    q: Array,
    qd: Array,
    tau_max: Array,
) -> Array:
    """PD baseline, tau = k_p (q_des - q) + k_d (q̇_des - q̇), clipped to ±tau_max.

    Shapes and units as smc_torque. Returns tau [..., J] N·m.
    """
    xp = namespace(q_des, qd_des, q, qd, tau_max)
    tau = params.k_p * (q_des - q) + params.k_d * (qd_des - qd)
    return clip(tau, -tau_max, tau_max, xp)
