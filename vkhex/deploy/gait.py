"""NumPy gait planner: per-leg phase clock, latching and offset slew.

A line-for-line NumPy port of ``vkhex.gait`` (see its docstring for the
continuity rule); float64. Everything is for one robot (six legs).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

import numpy as np

from vkhex import layout
from vkhex.constants import NUM_LEGS

RHYTHMIC_GAITS = layout.RHYTHMIC_GAITS  # one table, pure Python (vkhex/layout.py)


@dataclasses.dataclass(frozen=True)
class GaitParams:
    """cycle_time T s; offset_slew_rate cycles/s (< 1/T); duty range; step_length_max m."""

    cycle_time: float
    offset_slew_rate: float
    duty_min: float
    duty_max: float
    step_length_max: float
    offset_seam: float = 0.0
    live_support_speed: bool = False
    latch_mean: bool = False
    step_residual: float | None = None  # m; None: the paper's step mapping
    offset_prior: str | None = None  # rhythmic gait at a zero offset action

    @property
    def offset_center(self) -> np.ndarray:
        """[5] offsets of legs 2..6 at a zero action, cycles (``layout.offset_center``)."""
        return np.asarray(layout.offset_center(self.offset_seam, self.offset_prior), np.float64)

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any]) -> GaitParams:
        """cfg: the ``gait`` section of the env config (plain dict)."""
        p = cls(
            cycle_time=float(cfg["cycle_time"]),
            offset_slew_rate=float(cfg["offset_slew_rate"]),
            duty_min=float(cfg["duty_min"]),
            duty_max=float(cfg["duty_max"]),
            step_length_max=float(cfg["step_length_max"]),
            # Bundles exported before these keys existed ran the first mapping.
            offset_seam=float(cfg.get("offset_seam", 0.0)),
            live_support_speed=bool(cfg.get("live_support_speed", False)),
            latch_mean=cfg.get("latch", "instant") == "mean",
            step_residual=(
                None if cfg.get("step_residual") is None else float(cfg["step_residual"])
            ),
            offset_prior=cfg.get("offset_prior"),
        )
        if p.cycle_time <= 0.0 or not 0.0 <= p.offset_slew_rate < 1.0 / p.cycle_time:
            raise ValueError(f"need cycle_time > 0 and 0 <= offset_slew_rate < 1/T: {p}")
        if not 0.0 < p.duty_min <= p.duty_max < 1.0:
            raise ValueError(f"need 0 < duty_min <= duty_max < 1: {p}")
        return p


@dataclasses.dataclass(frozen=True)
class GaitCommand:
    """duty P_swing; offsets [5] cycles; step_length m; heading [2] body-frame xy."""

    duty: float
    offsets: np.ndarray
    step_length: float
    heading: np.ndarray


@dataclasses.dataclass(frozen=True)
class GaitState:
    """clock, offsets, duty: [6]; touchdown, liftoff, support: [6, 2] body-frame xy, m;
    support_velocity: [6, 2] m/s (see ``vkhex.gait.GaitState``)."""

    clock: np.ndarray
    offsets: np.ndarray
    duty: np.ndarray
    touchdown: np.ndarray
    liftoff: np.ndarray
    support: np.ndarray
    support_velocity: np.ndarray
    command_sum: np.ndarray


_BELOW_ONE = float(np.nextafter(1.0, 0.0))


def wrap01(x: np.ndarray) -> np.ndarray:
    """x mod 1 into [0, 1)."""
    r = x - np.floor(x)
    return np.where(r >= 1.0, r - 1.0, r)


def _wrap_half(x: np.ndarray) -> np.ndarray:
    return x - np.floor(x + 0.5)


def _full_offsets(cmd: GaitCommand) -> np.ndarray:
    return np.concatenate([[0.0], wrap01(np.asarray(cmd.offsets, np.float64))])


def _touchdown(cmd: GaitCommand, params: GaitParams) -> np.ndarray:
    s = min(max(float(cmd.step_length), 0.0), params.step_length_max)
    heading = np.asarray(cmd.heading, np.float64)
    heading = heading / max(1.0, float(np.linalg.norm(heading)))
    return 0.5 * s * heading


def _duty(cmd: GaitCommand, params: GaitParams) -> float:
    return min(max(float(cmd.duty), params.duty_min), params.duty_max)


def init_state(cmd: GaitCommand, params: GaitParams) -> GaitState:
    """Standing: clocks at the command's offsets, all latched steps zero."""
    offsets = _full_offsets(cmd)
    zeros = np.zeros((NUM_LEGS, 2))
    return GaitState(
        clock=offsets,
        offsets=offsets,
        duty=np.full(NUM_LEGS, _duty(cmd, params)),
        touchdown=zeros,
        liftoff=zeros,
        support=zeros,
        support_velocity=zeros,
        command_sum=np.zeros((NUM_LEGS, 4)),
    )


def _support_velocity(touchdown: np.ndarray, duty: np.ndarray, params: GaitParams) -> np.ndarray:
    return -2.0 * touchdown / ((1.0 - duty)[:, None] * params.cycle_time)


def _hold_in_reach(xy: np.ndarray, params: GaitParams) -> np.ndarray:
    reach = 0.5 * params.step_length_max
    norm = np.linalg.norm(xy, axis=-1, keepdims=True)
    return xy * np.minimum(1.0, reach / np.maximum(norm, 1e-12))


def step(state: GaitState, cmd: GaitCommand, params: GaitParams, dt: float) -> GaitState:
    """Advances the planner by dt s (dt * clock_rate_max < 1)."""
    ref = wrap01(state.clock[0] + dt / params.cycle_time)
    max_slew = params.offset_slew_rate * dt
    slew = np.minimum(
        np.maximum(_wrap_half(_full_offsets(cmd) - state.offsets), -max_slew), max_slew
    )
    offsets = wrap01(state.offsets + slew)
    offsets[0] = 0.0
    clock = wrap01(ref + offsets)
    lift = clock < state.clock
    advance = np.where(lift, clock + 1.0 - state.clock, clock - state.clock)
    new_td = np.broadcast_to(_touchdown(cmd, params)[None, :], state.touchdown.shape)
    new_duty = np.full(state.duty.shape, _duty(cmd, params))
    this = np.concatenate([new_duty[:, None], new_td, np.ones_like(new_duty)[:, None]], axis=-1)
    summed = state.command_sum + this
    if params.latch_mean:  # the mean since the last lift-off, this step included
        latch_duty = summed[:, 0] / summed[:, 3]
        latch_td = summed[:, 1:3] / summed[:, 3:4]
    else:
        latch_duty, latch_td = new_duty, new_td
    end_of_support = (
        state.support + state.support_velocity * ((1.0 - state.clock) * params.cycle_time)[:, None]
    )
    liftoff = np.where(lift[:, None], _hold_in_reach(end_of_support, params), state.liftoff)
    touchdown = np.where(lift[:, None], latch_td, state.touchdown)
    duty = np.where(lift, latch_duty, state.duty)
    rate_source = new_td if params.live_support_speed else touchdown
    support_velocity = _support_velocity(rate_source, duty, params)
    touch = (state.clock < state.duty) & (clock >= duty) & ~lift
    moved = state.support + support_velocity * (advance * params.cycle_time)[:, None]
    landed = touchdown + support_velocity * ((clock - duty) * params.cycle_time)[:, None]
    support = np.where(touch[:, None], landed, moved)
    support = np.where((clock >= duty)[:, None], _hold_in_reach(support, params), state.support)
    return GaitState(
        clock=clock,
        offsets=offsets,
        duty=duty,
        touchdown=touchdown,
        liftoff=liftoff,
        support=support,
        support_velocity=support_velocity,
        command_sum=np.where(lift[:, None], 0.0, summed),
    )


def in_swing(state: GaitState) -> np.ndarray:
    """[6] bool: leg in swing (c < P)."""
    return state.clock < state.duty


def leg_phase(state: GaitState) -> np.ndarray:
    """[6] paper phase φ ∈ [0, 2): [0, 1) swing, [1, 2) support."""
    c, p = state.clock, state.duty
    swing = c < p
    tau = np.where(swing, c / p, (c - p) / (1.0 - p))
    tau = np.minimum(np.maximum(tau, 0.0), _BELOW_ONE)
    return np.where(swing, 0.0, 1.0) + tau


def feedforward_step(speed: float, duty: float, params: GaitParams) -> float:
    """m: the step that walks at speed m/s with duty P_swing, s = v (1 - P) T."""
    return speed * (1.0 - duty) * params.cycle_time


def action_to_command(
    action: np.ndarray, heading: np.ndarray, params: GaitParams, speed: float = 0.0
) -> GaitCommand:
    """action [7] in [-1, 1] (clipped) -> command; heading [2] body-frame unit xy;
    speed |v_cmd| m/s, read only with step_residual."""
    a = np.clip(np.asarray(action, np.float64), -1.0, 1.0)
    u = 0.5 * (a + 1.0)
    duty = float(params.duty_min + u[0] * (params.duty_max - params.duty_min))
    if params.step_residual is None:
        step_length = float(u[NUM_LEGS] * params.step_length_max)
    else:
        step_length = feedforward_step(speed, duty, params) + a[NUM_LEGS] * params.step_residual
    return GaitCommand(
        duty=duty,
        offsets=wrap01(params.offset_center + 0.5 * a[1:NUM_LEGS]),
        step_length=float(step_length),
        heading=np.asarray(heading, np.float64),
    )


def command_to_action(cmd: GaitCommand, params: GaitParams, speed: float = 0.0) -> np.ndarray:
    """Inverse of action_to_command: [7] in [-1, 1]."""
    duty_span = max(params.duty_max - params.duty_min, 1e-12)
    duty_clipped = np.clip(cmd.duty, params.duty_min, params.duty_max)
    duty = (duty_clipped - params.duty_min) / duty_span
    step = np.clip(cmd.step_length, 0.0, params.step_length_max)
    if params.step_residual is None:
        length = step / max(params.step_length_max, 1e-12)
    else:
        residual = (step - feedforward_step(speed, duty_clipped, params)) / params.step_residual
        length = 0.5 * (np.clip(residual, -1.0, 1.0) + 1.0)
    offsets = wrap01(np.asarray(cmd.offsets, np.float64) - params.offset_center + 0.5)
    u = np.concatenate([[duty], offsets, [length]])
    return 2.0 * u - 1.0


def rhythmic_command(name: str, step_length: float, heading: np.ndarray) -> GaitCommand:
    """The fixed command of a gait in RHYTHMIC_GAITS; step_length m, heading [2]."""
    duty, offsets = RHYTHMIC_GAITS[name]
    return GaitCommand(
        duty=duty,
        offsets=np.asarray(offsets, np.float64),
        step_length=float(step_length),
        heading=np.asarray(heading, np.float64),
    )


def rhythmic_action(name: str, speed: float, params: GaitParams) -> np.ndarray:
    """[7] fixed action of a rhythmic gait at speed m/s (+x): s = v (1 - P) T.

    Raises ValueError when the step would exceed step_length_max.
    """
    duty, _ = RHYTHMIC_GAITS[name]
    step_length = feedforward_step(speed, duty, params)
    if step_length > params.step_length_max + 1e-9:
        raise ValueError(
            f"{name} at {speed} m/s needs a {step_length:.3f} m step, over "
            f"step_length_max {params.step_length_max} m"
        )
    cmd = rhythmic_command(name, step_length, np.array([1.0, 0.0]))
    return command_to_action(cmd, params, speed)


def heading(command: np.ndarray) -> np.ndarray:
    """[2] unit xy direction of a body-frame velocity command [3] m/s; +x near zero."""
    v = np.asarray(command, np.float64)[:2]
    n = float(np.linalg.norm(v))
    return v / max(n, 1e-6) if n > 1e-6 else np.array([1.0, 0.0])
