"""The stack below the policy, composed once (paper Fig. 3).

At the policy rate a 7-D action becomes a gait command (``command``); at every physics step
``substep`` runs gait planner -> foot trajectories -> IK -> finite-difference q̇_des -> joint
controller. The MJX env (``vkhex.sim.env``, jax.numpy inside ``lax.scan``) and the robot
runtime (``vkhex.deploy.Controller``, NumPy) both call these two functions, so the order of
operations, not only each stage, has one source. ``Hierarchy`` holds the static part (params,
geometry, the standing footholds) for one backend.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from types import ModuleType
from typing import Any, NamedTuple

from vkhex.robot import control, gait, kinematics, trajectory
from vkhex.robot.xp import Array

CONTROLLERS = ("smc", "pd")


@dataclasses.dataclass(frozen=True, eq=False)
class Hierarchy:
    """Static configuration of the stack.

    controller: "smc" (paper eqs. 7-9) or "pd". footholds: [6, 3] torso-frame feet of the
    standing pose, m, in the backend it was built for. dt: physics step, s.
    """

    gait: gait.GaitParams
    trajectory: trajectory.TrajectoryParams
    geometry: kinematics.LegGeometry
    smc: control.SMCParams
    pd: control.PDParams
    controller: str
    footholds: Array
    dt: float

    @classmethod
    def from_config(
        cls, cfg: Mapping[str, Any], geometry: kinematics.LegGeometry, dt: float, xp: ModuleType
    ) -> Hierarchy:
        """cfg: the env config (a ConfigDict, or a deploy bundle's plain dict); dt: the
        physics step, s; xp: the backend (numpy or jax.numpy)."""
        if cfg["controller"] not in CONTROLLERS:
            raise ValueError(f"unknown controller {cfg['controller']!r}, not in {CONTROLLERS}")
        return cls(
            gait=gait.GaitParams.from_config(cfg["gait"]),
            trajectory=trajectory.TrajectoryParams.from_config(cfg["trajectory"]),
            geometry=geometry,
            smc=control.SMCParams.from_config(cfg["control"]["smc"]),
            pd=control.PDParams.from_config(cfg["control"]["pd"]),
            controller=cfg["controller"],
            footholds=kinematics.nominal_footholds(cfg["kinematics"], geometry, xp),
            dt=float(dt),
        )


def decision_ticks(cfg: Mapping[str, Any]) -> int:
    """100 Hz ticks per policy decision of an env config (env ``decision.cycles`` gait
    cycles; 1 = every tick, the paper's, also for configs made before the key existed).
    The env steps this many ticks per decision; the robot runtime decides on the same clock.

    Raises ValueError unless ``decision.cycles`` gait cycles are a whole number of ticks.
    """
    decision = cfg.get("decision") or {}
    cycles = decision.get("cycles")
    if cycles is None:
        return 1
    seconds = float(cycles) * float(cfg["gait"]["cycle_time"])
    ticks = round(seconds / float(cfg["ctrl_dt"]))
    if ticks < 1 or abs(ticks * float(cfg["ctrl_dt"]) - seconds) > 1e-9:
        raise ValueError(
            f"decision.cycles {cycles} x cycle_time {cfg['gait']['cycle_time']} s is not a "
            f"whole number of {cfg['ctrl_dt']} s ticks"
        )
    return ticks


def command(h: Hierarchy, action: Array, target_vel: Array) -> gait.GaitCommand:
    """The gait command of a policy action [7] (clipped to [-1, 1]) walking toward a
    body-frame target velocity [3] m/s (its heading, and its speed for ``step_residual``)."""
    return gait.action_to_command(
        action, gait.heading(target_vel), h.gait, gait.planar_speed(target_vel)
    )


def foot_targets(h: Hierarchy, state: gait.GaitState) -> Array:
    """[6, 3] torso-frame foot targets, m: the footholds plus the trajectories' offsets."""
    return h.footholds + trajectory.foot_offsets(state, h.trajectory)


def start(h: Hierarchy, cmd: gait.GaitCommand) -> tuple[gait.GaitState, Array]:
    """The standing start under a command: (gait state, q_des [18] rad of its feet)."""
    state = gait.init_state(cmd, h.gait)
    return state, kinematics.ik_body(foot_targets(h, state), h.geometry)


class Substep(NamedTuple):
    """One physics step of the stack. gait, ctrl: the next planner and controller states;
    feet [6, 3] m; q_des [18] rad; qd_des [18] rad/s; tau [18] N·m, |tau| <= tau_max."""

    gait: gait.GaitState
    ctrl: control.SMCState
    feet: Array
    q_des: Array
    qd_des: Array
    tau: Array


def substep(
    h: Hierarchy,
    gait_state: gait.GaitState,
    ctrl_state: control.SMCState,
    q_des_prev: Array,
    cmd: gait.GaitCommand,
    q: Array,
    qd: Array,
    tau_max: Array,
) -> Substep:
    """Advances the planner by h.dt and computes the joint torques.

    q_des_prev: [18] the previous substep's joint targets, rad (q̇_des is their finite
    difference); q [18] rad, qd [18] rad/s: the joint measurement; tau_max: [18] N·m.
    The controller state passes through unchanged with ``controller = "pd"``.
    """
    gait_state = gait.step(gait_state, cmd, h.gait, h.dt)
    feet = foot_targets(h, gait_state)
    q_des = kinematics.ik_body(feet, h.geometry)
    qd_des = (q_des - q_des_prev) / h.dt
    if h.controller == "smc":
        tau, ctrl_state = control.smc_torque(h.smc, ctrl_state, q_des, qd_des, q, qd, tau_max, h.dt)
    else:
        tau = control.pd_torque(h.pd, q_des, qd_des, q, qd, tau_max)
    return Substep(gait_state, ctrl_state, feet, q_des, qd_des, tau)
