"""Sim-to-sim: the NumPy deploy runtime (vkhex.deploy) driving native MuJoCo, no JAX.

    python -m eval.sim2sim RUN_DIR [--speeds 0.1,0.2,0.3,0.4] [--seconds 8] [--randomize]
        [--repeats 3] [--policy onnx|numpy] [--gait tripod] [--video PATH] [--json PATH]
    python -m eval.sim2sim --bundle policy.npz --gait tripod --speeds 0.3

The robot side runs exactly as it would on hardware: ``vkhex.deploy.Controller`` with
the exported policy (ONNX Runtime or the NumPy MLP, from RUN_DIR/export/, written by
``python -m train.export`` in a subprocess when missing, so this process never imports
JAX), fed one sensor reading every 100 Hz tick (``Controller.policy_step``, which runs
the policy on the run's decision clock, the env's ``decision`` config), and the low level
at every 2 ms physics step of a plain ``mujoco.MjModel`` of assets/scene_flat.xml on the
CPU. ``--gait`` replaces the policy by a fixed rhythmic action (the gait planner alone,
walking at each speed, started in that gait).

``--randomize``: each episode draws paper Table 3 physics (the run's env config
``randomization`` section, applied to the MjModel fields with NumPy as
``vkhex.sim.randomize`` does for MJX) and adds Table 4 sensor noise (the config's ``noise``
section) to what the controller reads. The controller keeps the nominal torque limit
(a robot does not know its servos' spread); MuJoCo clips to the randomized one. No
pushes. Episodes end on the env's terminations (``vkhex.robot.terminations``, the same
code the MJX env runs, here on native MjData).

Figures per speed, per 100 Hz tick over the window after ``--warmup`` s, as
vkhex.sim.rollout.summarize does for the MJX rollouts:
mean speed along the command (body frame), falls, and CoT = Σ|τ ω| dt / (m g d) with
τ the torque MuJoCo applied, m the (randomized) total mass and d = mean speed x time.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import pathlib
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence
from typing import Any

import mujoco
import numpy as np

from vkhex import constants, deploy
from vkhex.robot import gait as dgait
from vkhex.robot import mjcf, observation, terminations

_GRAVITY = 9.81


# ------------------------------------------------------------------ model and ids
@dataclasses.dataclass(frozen=True)
class Ids:
    """Addresses resolved once by name: the joints', the terminations' and the bodies and
    geoms that Table 3 randomizes (leg_bodies [18], friction_geoms: floor and feet)."""

    joints: mjcf.JointIds
    term: terminations.TerminationIds
    leg_bodies: np.ndarray
    friction_geoms: np.ndarray

    @classmethod
    def of(cls, m: mujoco.MjModel) -> Ids:
        body, geom = mujoco.mjtObj.mjOBJ_BODY, mujoco.mjtObj.mjOBJ_GEOM
        legs = tuple(f"{lg}_{k}" for lg in constants.LEGS for k in ("coxa", "femur", "tibia"))
        friction = (constants.FLOOR_GEOM, *constants.FOOT_GEOMS)
        return cls(
            joints=mjcf.joint_ids(m),
            term=mjcf.termination_ids(m),
            leg_bodies=np.array([mujoco.mj_name2id(m, body, n) for n in legs]),
            friction_geoms=np.array([mujoco.mj_name2id(m, geom, n) for n in friction]),
        )


def randomize_model(
    m: mujoco.MjModel, ids: Ids, cfg: Mapping[str, Any], rng: np.random.Generator
) -> mujoco.MjModel:
    """Draws paper Table 3 physics into m, in place (same fields and ranges as
    vkhex.sim.randomize); cfg: the env config's ``randomization`` section. Returns m."""
    m.body_ipos[ids.joints.torso] += rng.uniform(-cfg["com_offset"], cfg["com_offset"], 3)
    off = cfg["link_mass_offset"]
    m.body_mass[ids.leg_bodies] += rng.uniform(-off, off, len(ids.leg_bodies))
    m.body_inertia[:] *= rng.uniform(*cfg["inertia_scale"], (m.nbody, 1))
    scale = rng.uniform(*cfg["torque_scale"], (m.nu, 1))
    m.actuator_ctrlrange[:] *= scale
    m.actuator_forcerange[:] *= scale
    m.geom_friction[ids.friction_geoms, 0] = rng.uniform(*cfg["friction"])
    return m


# ------------------------------------------------------------------ terminations
def fall_reason(
    m: mujoco.MjModel, d: mujoco.MjData, ids: Ids, params: terminations.TerminationParams
) -> str | None:
    """The first paper §3.5 condition (``terminations.CONDITIONS`` order, then ``nan``:
    non-finite or exploded physics) that native MjData meets, or None."""
    hits = terminations.check(
        terminations.pose(d, ids.term), terminations.sizes(m, ids.term), params
    )
    hits["nan"] = terminations.exploded(d.qpos, d.qvel, params)
    return next((name for name, hit in hits.items() if hit), None)


# ------------------------------------------------------------------ one episode
@dataclasses.dataclass(frozen=True)
class Noise:
    """Gaussian sigmas (paper Table 4), already scaled; zeros when off."""

    joint_pos: float = 0.0
    joint_vel: float = 0.0
    base_height: float = 0.0
    base_linvel: float = 0.0
    base_angvel: float = 0.0

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any]) -> Noise:
        """cfg: the env config's ``noise`` section (its enabled flag is ignored here)."""
        s = float(cfg["scale"])
        return cls(**{f.name: s * float(cfg[f.name]) for f in dataclasses.fields(cls)})


def run_episode(
    bundle: deploy.Bundle,
    policy: deploy.controller.PolicyFn | None,
    speed: float,
    seconds: float,
    *,
    randomize: bool = False,
    seed: int = 0,
    gait: str | None = None,
    warmup: float = 2.0,
    record: bool = False,
) -> dict[str, Any]:
    """One episode at a commanded +x speed (m/s); policy, or the fixed ``gait`` action.

    The loop runs ``seconds`` of 100 Hz ticks (whole decisions): each tick hands the
    controller that tick's (noisy) reading, which it adds to its decision window, deciding
    on its own clock. Returns mean_speed (m/s), fell, fall_reason, cot, world_speed_x,
    seconds (walked), faults (the runtime's fault counts by kind, only those > 0), and,
    with record, qpos [T, nq] per tick.
    """
    cfg = bundle.env_config
    rng = np.random.default_rng(seed)
    m = mujoco.MjModel.from_xml_path(str(constants.SCENE_XML))
    ids = Ids.of(m)
    if randomize:
        m = randomize_model(m, ids, cfg["randomization"], rng)
    noise = Noise.from_config(cfg["noise"]) if randomize else Noise()
    d = mujoco.MjData(m)
    ctrl = deploy.Controller.from_bundle(bundle, policy=policy)
    if ctrl.physics_dt != float(m.opt.timestep):
        raise ValueError(f"bundle physics_dt {ctrl.physics_dt} != model {m.opt.timestep}")
    command = np.array([speed, 0.0, 0.0])
    heading = dgait.heading(command)
    fixed = None if gait is None else dgait.rhythmic_action(gait, speed, ctrl.gait_params, np)
    term = terminations.TerminationParams.from_config(cfg["termination"])
    j = ids.joints
    q0 = ctrl.reset(command, initial_gait=gait)
    d.qpos[:] = m.qpos0
    d.qpos[j.root_qadr + 2] = ctrl.stance_height
    d.qpos[j.qadr] = q0
    d.qvel[:] = 0.0
    mujoco.mj_forward(m, d)

    ticks = int(round(seconds / float(cfg["ctrl_dt"])))
    ticks = -(-ticks // ctrl.decision_ticks) * ctrl.decision_ticks  # whole decisions, as MJX
    warm = min(int(round(warmup / float(cfg["ctrl_dt"]))), ticks // 2)
    dt = ctrl.physics_dt
    speeds, energy, qpos, x_at = [], [], [], {}
    reason = None

    def v_body() -> np.ndarray:
        rot = d.xmat[j.torso].reshape(3, 3)
        return observation.body_linvel(rot, d.qvel[j.root_vadr : j.root_vadr + 3])

    for k in range(ticks):
        if k == warm:
            x_at["start"] = d.qpos[j.root_qadr : j.root_qadr + 2].copy()
        if fixed is not None:
            ctrl.set_action(fixed, command)
        else:
            ctrl.policy_step(
                deploy.Sensors(
                    base_linvel=v_body() + noise.base_linvel * rng.standard_normal(3),
                    base_angvel=d.qvel[j.root_vadr + 3 : j.root_vadr + 6]
                    + noise.base_angvel * rng.standard_normal(3),
                    base_height=d.qpos[j.root_qadr + 2] + noise.base_height * rng.standard_normal(),
                    q=d.qpos[j.qadr],
                    qd=d.qvel[j.vadr],
                    target_vel=command,
                )
            )
        e = 0.0
        for _ in range(ctrl.n_substeps):
            q = d.qpos[j.qadr] + noise.joint_pos * rng.standard_normal(constants.NUM_JOINTS)
            qd = d.qvel[j.vadr] + noise.joint_vel * rng.standard_normal(constants.NUM_JOINTS)
            d.ctrl[j.act] = ctrl.substep(q, qd)
            mujoco.mj_step(m, d)
            e += float(np.sum(np.abs(d.actuator_force[j.act] * d.qvel[j.vadr]))) * dt
        speeds.append(float(v_body()[:2] @ heading))
        energy.append(e)
        if record:
            qpos.append(d.qpos.copy())
        reason = fall_reason(m, d, ids, term)
        if reason is not None:
            break
    window = slice(warm, None)
    walked = len(speeds[window]) * float(cfg["ctrl_dt"])
    mean_speed = float(np.mean(speeds[window])) if walked > 0 else float("nan")
    mass = float(np.sum(m.body_mass))
    distance = mean_speed * walked
    cot = float(np.sum(energy[window])) / (mass * _GRAVITY * distance) if distance > 1e-6 else None
    out = {
        "cmd": speed,
        "mean_speed": mean_speed,
        "fell": reason is not None,
        "fall_reason": reason,
        "fall_time": (len(speeds) * float(cfg["ctrl_dt"])) if reason else None,
        "seconds": len(speeds) * float(cfg["ctrl_dt"]),
        "cot": cot,
        "world_speed_x": (
            float((d.qpos[j.root_qadr] - x_at["start"][0]) / walked)
            if "start" in x_at and walked > 0
            else None
        ),
        "mass": mass,
        "seed": seed,
        # vkhex.deploy.faults: readings the runtime held, by kind (all 0 when healthy)
        "faults": {k: n for k, n in ctrl.faults.counts.items() if n},
    }
    if record:
        out["qpos"] = np.asarray(qpos)
    return out


def evaluate(
    bundle: deploy.Bundle,
    policy: deploy.controller.PolicyFn | None,
    speeds: Sequence[float],
    seconds: float,
    *,
    randomize: bool = False,
    repeats: int = 1,
    seed: int = 0,
    gait: str | None = None,
    warmup: float = 2.0,
    record: bool = False,
) -> list[dict[str, Any]]:
    """One summary row per speed (mean and S.D. over repeats) plus its episodes."""
    rows = []
    for i, v in enumerate(speeds):
        eps = [
            run_episode(
                bundle,
                policy,
                float(v),
                seconds,
                randomize=randomize,
                seed=seed + 1000 * i + r,
                gait=gait,
                warmup=warmup,
                record=record and r == 0,
            )  # fmt: skip
            for r in range(repeats)
        ]
        ms = [e["mean_speed"] for e in eps]
        cots = [e["cot"] for e in eps if e["cot"] is not None and not e["fell"]]
        rows.append(
            {
                "cmd": float(v),
                "mean_speed": float(np.mean(ms)),
                "speed_sd": float(np.std(ms)),
                "falls": int(sum(e["fell"] for e in eps)),
                "repeats": repeats,
                "cot": float(np.mean(cots)) if cots else None,
                "cot_sd": float(np.std(cots)) if cots else None,
                "episodes": eps,
            }
        )
    return rows


# ------------------------------------------------------------------ CLI
def _bundle_path(run_dir: pathlib.Path) -> pathlib.Path:
    """RUN_DIR/export/policy.npz, exported in a subprocess when missing (keeps JAX out)."""
    path = run_dir / "export" / "policy.npz"
    if not path.exists():
        cmd = [sys.executable, "-m", "train.export", str(run_dir), "--check", "0"]
        print("exporting: " + " ".join(cmd), flush=True)
        subprocess.run(cmd, check=True)
    return path


def make_policy(kind: str, npz: pathlib.Path, bundle: deploy.Bundle):
    if kind == "onnx":
        return deploy.OnnxPolicy(npz.with_suffix(".onnx"))
    return deploy.NumpyPolicy(bundle)


def _write_video(path: str, rows: list[dict], dt: float) -> None:
    m = mujoco.MjModel.from_xml_path(str(constants.SCENE_XML))
    qpos = np.concatenate([r["episodes"][0]["qpos"] for r in rows])
    try:
        from vkhex.viz import render
    except ImportError:
        render = None
    if render is not None:
        frames, fps = render.render_rollout(m, qpos, dt)
        render.write_video(path, frames, fps)
        return
    import mediapy

    stride = max(1, int(round(1.0 / (dt * 50.0))))
    data = mujoco.MjData(m)
    with mujoco.Renderer(m, height=360, width=480) as renderer:
        frames = []
        for q in qpos[::stride]:
            data.qpos[:] = q
            mujoco.mj_forward(m, data)
            renderer.update_scene(data)
            frames.append(renderer.render())
    mediapy.write_video(path, np.asarray(frames), fps=1.0 / (dt * stride))


def main(argv: Sequence[str] | None = None) -> list[dict[str, Any]]:
    p = argparse.ArgumentParser(prog="python -m eval.sim2sim", description=__doc__.splitlines()[0])
    p.add_argument("run_dir", nargs="?", type=pathlib.Path, help="run directory")
    p.add_argument("--bundle", type=pathlib.Path, help="deploy .npz instead of RUN_DIR")
    p.add_argument("--speeds", default="0.1,0.2,0.3,0.4", help="commanded +x speeds, m/s")
    p.add_argument("--seconds", type=float, default=8.0)
    p.add_argument("--warmup", type=float, default=2.0, help="s left out of the figures")
    p.add_argument("--randomize", action="store_true", help="Table 3 physics + Table 4 noise")
    p.add_argument("--repeats", type=int, default=1, help="episodes per speed")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--policy", choices=("onnx", "numpy"), default="onnx")
    p.add_argument("--gait", choices=tuple(dgait.RHYTHMIC_GAITS), help="fixed gait, no policy")
    p.add_argument("--video", help="mp4 of each speed's first episode")
    p.add_argument("--json", type=pathlib.Path)
    args = p.parse_args(argv)
    if (args.run_dir is None) == (args.bundle is None):
        p.error("give exactly one of RUN_DIR and --bundle")
    npz = args.bundle or _bundle_path(args.run_dir)
    bundle = deploy.load_bundle(npz)
    policy = None if args.gait else make_policy(args.policy, npz, bundle)
    speeds = [float(s) for s in args.speeds.split(",")]
    t0 = time.perf_counter()
    rows = evaluate(
        bundle, policy, speeds, args.seconds, randomize=args.randomize, repeats=args.repeats,
        seed=args.seed, gait=args.gait, warmup=args.warmup, record=args.video is not None,
    )  # fmt: skip
    who = f"gait {args.gait}" if args.gait else f"policy ({args.policy}) {npz}"
    mode = "randomized (Table 3 + Table 4 noise)" if args.randomize else "nominal"
    print(f"sim2sim {who}, {mode}, {args.seconds} s, {time.perf_counter() - t0:.1f} s wall")
    print("  cmd    speed   sd      falls  CoT")
    for r in rows:
        cot = f"{r['cot']:.3f}" if r["cot"] is not None else "-"
        print(
            f"  {r['cmd']:.3f}  {r['mean_speed']:.3f}  {r['speed_sd']:.3f}  "
            f"{r['falls']}/{r['repeats']}    {cot}"
        )
    if args.video:
        _write_video(args.video, rows, float(bundle.env_config["ctrl_dt"]))
        print(f"wrote {args.video}")
    if args.json:
        clean = [
            {**r, "episodes": [{k: v for k, v in e.items() if k != "qpos"} for e in r["episodes"]]}
            for r in rows
        ]
        meta = {"who": who, "randomize": args.randomize, "seconds": args.seconds}
        args.json.write_text(json.dumps({"meta": meta, "rows": clean}, indent=2))
    return rows


if __name__ == "__main__":
    main()
