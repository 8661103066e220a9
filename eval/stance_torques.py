"""Static joint torques of the nominal stance on the floor, against the servo limit
(paper Table 1: 2.7 N·m servos).

Cases: all six legs in stance, and a tripod stance (RF, RR, LM on the ground; RM, LR, LF
lifted by raising their knees until the foot is `--lift` m up), each at the nominal torque
limit (2.697 N·m, 27.5 kg·cm) and at 80 % of it (the low end of Table 3's randomization).
The robot is settled with the joint controller (SMC by default) and the actuator forces are
averaged over the last 0.5 s.

  python -m eval.stance_torques [--json PATH] [--controller smc|pd]
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from eval import joint_tracking as jt
from vkhex import constants as C
from vkhex.robot import control

TRIPOD_STANCE_LEGS = ("RF", "RR", "LM")


def knee_lift(geo: jt.LegGeometry, stance: np.ndarray, lift: float) -> float:
    """Knee increment (rad) that raises the foot by `lift` m, the ankle angle kept."""
    _, k, a = stance

    def z(dk: float) -> float:
        return geo.l2 * np.sin(k + dk) + geo.l3 * np.sin(k + dk + a)

    lo, hi = 0.0, 1.0
    for _ in range(60):  # dz/dk = the foot's lever from the knee axis > 0 here: monotone
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if z(mid) - z(0.0) < lift else (lo, mid)
    return 0.5 * (lo + hi)


def stance_reference(stance: np.ndarray, lifted: tuple[str, ...], dk: float, t_lift: float):
    """Holds the stance; legs in `lifted` raise their knee by dk (rad), smoothly over 0.5 s
    from t_lift (s)."""
    q0 = np.tile(stance, (C.NUM_LEGS, 1))
    offset = np.zeros_like(q0)
    for leg in lifted:
        offset[C.LEGS.index(leg), 1] = dk

    def q_des(t: float) -> np.ndarray:
        w = np.clip((t - t_lift) / 0.5, 0.0, 1.0)
        return (q0 + offset * (3 * w**2 - 2 * w**3)).reshape(-1)

    return q_des


def measure(
    ctrl_name: str,
    lifted: tuple[str, ...],
    tau_max: float,
    lift: float = 0.05,
    duration: float = 3.0,
    average: float = 0.5,
) -> dict:
    """Settles one case and returns its torques and posture."""
    model = jt.floor_model()
    geo = jt.leg_geometry(model)
    stance = jt.nominal_stance()
    dk = knee_lift(geo, stance, lift)
    cfg = control.default_config()
    ctrl = (
        jt.make_smc(control.SMCParams.from_config(cfg.smc))
        if ctrl_name == "smc"
        else jt.make_pd(control.PDParams.from_config(cfg.pd))
    )
    z0 = jt.stance_height(geo, stance)
    r = jt.simulate(model, ctrl, stance_reference(stance, lifted, dk, 0.5), duration, tau_max, z0)
    m = r.t >= duration - average
    tau = r.tau[m].mean(axis=0).reshape(C.NUM_LEGS, len(C.JOINTS_PER_LEG))
    err = np.abs(r.q_des[m] - r.q[m]).max(axis=0)
    ground = [i for i, leg in enumerate(C.LEGS) if leg not in lifted]
    air = [i for i, leg in enumerate(C.LEGS) if leg in lifted]

    def per_type(rows: list[int]) -> dict:
        if not rows:
            return {}
        mx = np.abs(tau[rows]).max(axis=0)
        return {
            j: {"max_abs_tau": float(mx[n]), "pct_limit": float(100 * mx[n] / tau_max)}
            for n, j in enumerate(C.JOINTS_PER_LEG)
        }

    saturated = np.abs(r.tau_cmd[m]) >= tau_max * (1 - 1e-6)
    height = float(r.torso_z[m].mean())
    tilt = float(np.rad2deg(r.torso_tilt[m].max()))
    return {
        "tau_max": tau_max,
        "lifted_legs": list(lifted),
        "knee_lift_deg": float(np.rad2deg(dk)) if lifted else 0.0,
        "stance_legs": per_type(ground),
        "lifted_legs_torque": per_type(air),
        "tau_mean": {n: float(v) for n, v in zip(C.JOINT_NAMES, tau.reshape(-1), strict=True)},
        "torso_height_m": height,
        "nominal_height_m": z0,
        "max_tilt_deg": tilt,
        "max_joint_error_deg": float(np.rad2deg(err.max())),
        "saturated_fraction": float(saturated.mean()),
        # Standing: body within 2 cm of the nominal height, level within 5°, and the joints
        # within 2° of their targets (no leg collapsing under a saturated servo).
        "stands": bool(abs(height - z0) < 0.02 and tilt < 5.0 and np.rad2deg(err.max()) < 2.0),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", default=None, help="write the results here")
    ap.add_argument("--controller", choices=("smc", "pd"), default="smc")
    ap.add_argument("--lift", type=float, default=0.05, help="foot lift of the swing legs, m")
    args = ap.parse_args()
    others = tuple(leg for leg in C.LEGS if leg not in TRIPOD_STANCE_LEGS)
    results = {}
    for scale in (1.0, 0.8):
        for case, lifted in (("six", ()), ("tripod", others)):
            key = f"{case}_limit{int(round(100 * scale))}"
            res = measure(args.controller, lifted, jt.TAU_MAX * scale, args.lift)
            results[key] = res
            print(
                f"{key}: tau_max={res['tau_max']:.3f} N·m, stands={res['stands']}, "
                f"height={res['torso_height_m']:.4f} m (nominal {res['nominal_height_m']:.4f}), "
                f"tilt={res['max_tilt_deg']:.2f} deg, "
                f"max joint err={res['max_joint_error_deg']:.3f} deg, "
                f"saturated={100 * res['saturated_fraction']:.1f} %"
            )
            for group in ("stance_legs", "lifted_legs_torque"):
                for j, v in res[group].items():
                    print(
                        f"    {group:18s} {j:5s} max|tau|={v['max_abs_tau']:.3f} N·m "
                        f"({v['pct_limit']:.1f} % of limit)"
                    )
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=2)


if __name__ == "__main__":
    main()
