"""Joint-tracking scenarios in native MuJoCo: SMC vs PD at the same servo torque limit.

Two scenarios, both with the controller at every 2 ms physics step:
  * "air":    torso welded in the air (free joint removed), legs track walking-like joint
              sinusoids (tripod phasing). Inertia and leg weight only.
  * "floor":  robot standing on the floor, holding the nominal stance under gravity, then a
              slow squat and sway of the body with the feet kept fixed (joint targets from a
              small IK here), so the legs carry the 10 kg body while they move.

`python -m eval.joint_tracking` runs the gain grids and prints the comparison; the
functions are reused by tests/test_control.py and eval/stance_torques.py.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import itertools
import json
from collections.abc import Callable

import jax
import mujoco
import numpy as np

from vkhex import constants as C
from vkhex.robot import control, kinematics, mjcf

TAU_MAX = 2.697  # N·m: 27.5 kg·cm servo stall torque (paper Table 1)

# Controller(q_des, qd_des, q, qd, tau_max, dt) -> tau; may keep its own state.
Controller = Callable[
    [np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, float], np.ndarray
]


def nominal_stance() -> np.ndarray:
    """(hip, knee, ankle) stance angles, rad, from vkhex.robot.kinematics.default_config()."""
    cfg = kinematics.default_config()
    return np.array([cfg.stance_hip, cfg.stance_knee, cfg.stance_ankle], dtype=np.float64)


# vkhex.robot.kinematics on float64 NumPy, the geometry read from the model by name.
LegGeometry = kinematics.LegGeometry


def leg_geometry(model: mujoco.MjModel) -> LegGeometry:
    """Hip mounts, link lengths and joint limits of the (compiled) model."""
    return mjcf.leg_geometry(model)


def leg_fk(geo: LegGeometry, q: np.ndarray) -> np.ndarray:
    """Foot centres in the body frame. q: [6, 3] rad. Returns [6, 3] m."""
    return kinematics.fk_body(np.asarray(q, np.float64).reshape(-1), geo)


def leg_ik(geo: LegGeometry, foot: np.ndarray) -> np.ndarray:
    """Knee-up IK (the stance's), clamped. foot: [6, 3] body frame m. Returns q [6, 3] rad."""
    return kinematics.ik_body(np.asarray(foot, np.float64), geo).reshape(C.NUM_LEGS, -1)


def air_model() -> mujoco.MjModel:
    """The robot with its free joint removed: torso welded where the XML puts it (z 0.32)."""
    spec = mujoco.MjSpec.from_file(str(C.ROBOT_XML))
    spec.delete(spec.joint(C.ROOT_JOINT))
    return spec.compile()


def floor_model() -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_path(str(C.SCENE_XML))


@dataclasses.dataclass(frozen=True)
class Indices:
    qpos: np.ndarray  # [18] qpos address of each joint in JOINT_NAMES order
    qvel: np.ndarray  # [18]
    act: np.ndarray  # [18] actuator ids in JOINT_NAMES order


def indices(model: mujoco.MjModel) -> Indices:
    return Indices(
        qpos=np.array([model.joint(n).qposadr[0] for n in C.JOINT_NAMES]),
        qvel=np.array([model.joint(n).dofadr[0] for n in C.JOINT_NAMES]),
        act=np.array([model.actuator(n).id for n in C.ACTUATOR_NAMES]),
    )


def stance_height(geo: LegGeometry, stance: np.ndarray) -> float:
    """Torso height with every foot sphere resting on z = 0, m."""
    feet = leg_fk(geo, np.tile(stance, (C.NUM_LEGS, 1)))
    return float(-feet[:, 2].max() + geo.foot_radius)


# --- reference trajectories: t [s] -> q_des [18] rad -----------------------------------------


def air_reference(stance: np.ndarray, amp=(0.3, 0.3, 0.3), freq: float = 1.0):
    """Walking-like sinusoids about the stance, tripod groups half a cycle apart."""
    amp = np.asarray(amp)
    leg_phase = np.array([0.0, np.pi] * (C.NUM_LEGS // 2))
    joint_phase = np.array([0.0, np.pi / 2, np.pi])

    def q_des(t: float) -> np.ndarray:
        arg = 2 * np.pi * freq * t + leg_phase[:, None] + joint_phase[None, :]
        return (stance[None, :] + amp[None, :] * np.sin(arg)).reshape(-1)

    return q_des


def floor_reference(
    geo: LegGeometry,
    stance: np.ndarray,
    settle: float = 1.0,
    squat: float = 0.015,
    squat_freq: float = 0.5,
    sway: float = 0.03,
    sway_freq: float = 0.25,
):
    """Hold the stance for `settle` s, then squat (±m) and sway sideways (±m), feet fixed.

    The stance is already folded close to the ankle's range (-154.67° of -178°): the body can
    go down only about 2 cm before the leg folds flat, so the squat is ±1.5 cm about it.
    Both motions fade in over the first second.
    """
    feet0 = leg_fk(geo, np.tile(stance, (C.NUM_LEGS, 1)))

    def q_des(t: float) -> np.ndarray:
        tt = max(t - settle, 0.0)
        ramp = np.sin(0.5 * np.pi * min(tt, 1.0)) ** 2
        dz = -squat * ramp * np.sin(2 * np.pi * squat_freq * tt)
        dy = sway * ramp * np.sin(2 * np.pi * sway_freq * tt)
        return leg_ik(geo, feet0 - np.array([0.0, dy, dz])).reshape(-1)

    return q_des


def derivative(f: Callable[[float], np.ndarray], h: float = 1e-4) -> Callable[[float], np.ndarray]:
    return lambda t: (f(t + h) - f(t - h)) / (2 * h)


# --- controllers ------------------------------------------------------------------------------


def make_smc(params: control.SMCParams, n: int = C.NUM_JOINTS) -> Controller:
    """A stateful closure around the jitted (float32) smc_torque (state kept between calls)."""
    fn = jax.jit(functools.partial(control.smc_torque, params))
    state = [control.smc_init(n, jax.numpy)]

    def ctrl(q_des, qd_des, q, qd, tau_max, dt):
        tau, state[0] = fn(state[0], q_des, qd_des, q, qd, tau_max, dt)
        return np.asarray(tau)

    return ctrl


def make_pd(params: control.PDParams) -> Controller:
    fn = jax.jit(functools.partial(control.pd_torque, params))
    return lambda q_des, qd_des, q, qd, tau_max, dt: np.asarray(fn(q_des, qd_des, q, qd, tau_max))


def smc_params(**overrides) -> control.SMCParams:
    cfg = control.default_config().smc
    for k, v in overrides.items():
        cfg[k] = v if isinstance(v, (bool, tuple)) else (float(v),) * 3
    return control.SMCParams.from_config(cfg)


def pd_params(k_p: float, k_d: float) -> control.PDParams:
    cfg = control.default_config().pd
    cfg.k_p, cfg.k_d = (float(k_p),) * 3, (float(k_d),) * 3
    return control.PDParams.from_config(cfg)


# --- simulation -------------------------------------------------------------------------------


@dataclasses.dataclass
class Rollout:
    """Logged at every physics step. t: [T] s; q, q_des: [T, 18] rad; tau: [T, 18] N·m
    (actuator force MuJoCo applied); tau_cmd: [T, 18] N·m (controller output, before MuJoCo's
    ctrlrange); torso_z: [T] m and torso_tilt: [T] rad, angle of body z from world z (nan
    with a welded torso)."""

    t: np.ndarray
    q: np.ndarray
    q_des: np.ndarray
    tau: np.ndarray
    tau_cmd: np.ndarray
    torso_z: np.ndarray
    torso_tilt: np.ndarray

    def rms(self, t_from: float = 0.0, t_to: float = np.inf) -> float:
        """RMS joint tracking error over all joints in [t_from, t_to), rad."""
        m = (self.t >= t_from) & (self.t < t_to)
        return float(np.sqrt(np.mean((self.q_des[m] - self.q[m]) ** 2)))

    def rms_per_type(self, t_from: float = 0.0) -> np.ndarray:
        """[3] RMS error of hip, knee, ankle joints, rad."""
        m = self.t >= t_from
        e = (self.q_des[m] - self.q[m]).reshape(m.sum(), C.NUM_LEGS, len(C.JOINTS_PER_LEG))
        return np.sqrt(np.mean(e**2, axis=(0, 1)))


def simulate(
    model: mujoco.MjModel,
    ctrl: Controller,
    q_des_fn: Callable[[float], np.ndarray],
    duration: float,
    tau_max: np.ndarray | float = TAU_MAX,
    torso_z0: float | None = None,
    noise: tuple[float, float] = (0.0, 0.0),
    seed: int = 0,
) -> Rollout:
    """Runs `ctrl` at every physics step for `duration` s, starting at q_des(0).

    torso_z0: free-joint height for a floating model (None for the welded one).
    noise: (σ_q rad, σ_q̇ rad/s) Gaussian noise on what the controller measures; the logged
    tracking error is always against the true joint angles.
    """
    rng = np.random.default_rng(seed)
    idx = indices(model)
    data = mujoco.MjData(model)
    qd_des_fn = derivative(q_des_fn)
    data.qpos[idx.qpos] = q_des_fn(0.0)
    data.qvel[idx.qvel] = qd_des_fn(0.0)
    floating = torso_z0 is not None
    # Free joint qpos is (x, y, z, quaternion); z sits 2 after its address.
    z_adr = model.joint(C.ROOT_JOINT).qposadr[0] + 2 if floating else None
    if floating:
        data.qpos[z_adr] = torso_z0
    mujoco.mj_forward(model, data)
    tau_max = np.broadcast_to(np.asarray(tau_max, dtype=np.float32), (C.NUM_JOINTS,))
    dt = float(model.opt.timestep)
    steps = int(round(duration / dt))
    log = {k: [] for k in ("t", "q", "q_des", "tau", "tau_cmd", "torso_z", "torso_tilt")}
    torso = model.body(C.ROOT_BODY).id
    for _ in range(steps):
        t = float(data.time)
        q_des, qd_des = q_des_fn(t), qd_des_fn(t)
        q, qd = data.qpos[idx.qpos].copy(), data.qvel[idx.qvel].copy()
        q_meas = q + noise[0] * rng.standard_normal(q.shape)
        qd_meas = qd + noise[1] * rng.standard_normal(qd.shape)
        tau_cmd = ctrl(
            q_des.astype(np.float32), qd_des.astype(np.float32),
            q_meas.astype(np.float32), qd_meas.astype(np.float32), tau_max, dt,
        )  # fmt: skip
        data.ctrl[idx.act] = tau_cmd
        mujoco.mj_step(model, data)
        log["tau_cmd"].append(tau_cmd)
        log["t"].append(t)
        log["q"].append(q)
        log["q_des"].append(q_des)
        log["tau"].append(data.actuator_force[idx.act].copy())
        log["torso_z"].append(data.qpos[z_adr] if floating else np.nan)
        zz = data.xmat[torso][8]  # world-z component of the body z axis
        log["torso_tilt"].append(np.arccos(np.clip(zz, -1.0, 1.0)) if floating else np.nan)
    return Rollout(**{k: np.asarray(v) for k, v in log.items()})


@dataclasses.dataclass(frozen=True)
class Scenario:
    name: str
    model: mujoco.MjModel
    q_des_fn: Callable[[float], np.ndarray]
    duration: float
    t_measure: float  # RMS measured from here on, s
    torso_z0: float | None


def scenarios(floor_duration: float = 5.0, air_duration: float = 3.0) -> dict[str, Scenario]:
    stance = nominal_stance()
    air = air_model()
    floor = floor_model()
    geo = leg_geometry(floor)
    return {
        "air": Scenario("air", air, air_reference(stance), air_duration, 0.5, None),
        "floor": Scenario(
            "floor", floor, floor_reference(geo, stance), floor_duration, 0.5,
            stance_height(geo, stance),
        ),
    }  # fmt: skip


def run(
    scn: Scenario,
    ctrl: Controller,
    tau_max: float = TAU_MAX,
    noise: tuple[float, float] = (0.0, 0.0),
    seed: int = 0,
) -> Rollout:
    return simulate(scn.model, ctrl, scn.q_des_fn, scn.duration, tau_max, scn.torso_z0, noise, seed)


TABLE4_NOISE = (0.003, 0.03)  # joint position rad, joint velocity rad/s (paper Table 4, σ)


def pd_grid(
    scn: Scenario, k_ps, k_ds, noise: tuple[float, float] = TABLE4_NOISE
) -> list[tuple[float, float, float]]:
    """[(k_p, k_d, rms rad)] for every gain pair."""
    out = []
    for k_p, k_d in itertools.product(k_ps, k_ds):
        r = run(scn, make_pd(pd_params(k_p, k_d)), noise=noise)
        out.append((float(k_p), float(k_d), r.rms(scn.t_measure)))
    return out


def compare(scn: Scenario, noise: tuple[float, float] = TABLE4_NOISE) -> dict:
    """RMS tracking error (rad) and peak commanded torque (N·m) of the default SMC, the SMC
    with the ë term, and the default PD, on one scenario."""
    cfg = control.default_config()
    ctrls = {
        "smc": make_smc(control.SMCParams.from_config(cfg.smc)),
        "smc_edd": make_smc(smc_params(use_edd=True)),
        "pd": make_pd(control.PDParams.from_config(cfg.pd)),
    }
    out = {}
    for name, ctrl in ctrls.items():
        r = run(scn, ctrl, noise=noise)
        out[name] = {
            "rms": r.rms(scn.t_measure),
            "rms_per_type": r.rms_per_type(scn.t_measure).tolist(),
            "max_tau_cmd": float(np.abs(r.tau_cmd).max()),
        }
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", default=None, help="write the results here")
    args = ap.parse_args()
    deg = np.rad2deg
    results = {}
    for name, scn in scenarios().items():
        grid = pd_grid(scn, (80, 160, 320, 480, 640, 960), (1.0, 2.0, 4.0, 6.0))
        for k_p, k_d, rms in grid:
            print(f"{name:5s} PD k_p={k_p:6.1f} k_d={k_d:4.1f} rms={deg(rms):.4f} deg (noisy)")
        best = min(grid, key=lambda g: np.nan_to_num(g[2], nan=np.inf))
        noisy, clean = compare(scn), compare(scn, noise=(0.0, 0.0))
        clean_pd_hi = run(scn, make_pd(pd_params(2560.0, 1.0))).rms(scn.t_measure)
        results[name] = dict(pd_grid=grid, pd_best=best, noisy=noisy, clean=clean,
                             clean_pd_k2560_rms=clean_pd_hi)  # fmt: skip
        for label, res in (("noisy", noisy), ("clean", clean)):
            print(
                f"{name} {label}: SMC {deg(res['smc']['rms']):.4f} deg, "
                f"SMC+ë {deg(res['smc_edd']['rms']):.4f} deg, PD {deg(res['pd']['rms']):.4f} deg"
            )
        print(f"{name}: PD grid best k_p={best[0]} k_d={best[1]} rms={deg(best[2]):.4f} deg; "
              f"noise-free PD k_p=2560 rms={deg(clean_pd_hi):.4f} deg")  # fmt: skip
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=2)


if __name__ == "__main__":
    main()
