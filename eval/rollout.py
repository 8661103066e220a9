"""Evaluation rollouts of a rhythmic gait or a trained policy: JSON, video, phase plot.

    python -m eval.rollout --gait tripod --speed 0.3 --seconds 4 \
        --json out.json --video out.mp4 --phase-plot out.png
    python -m eval.rollout --policy runs/sac_0 --speed 0.4 --randomize --num-rollouts 3

With ``--policy`` the env is the run's own (its config.json: planner, gait prior, reward,
controller), as in ``eval.track``; without, ``vkhex.sim.env.default_config()``.
Without ``--randomize`` the model is nominal and sensor noise and pushes are off;
with it, Table 3 randomization (one model per rollout), Table 4 noise and pushes
are on. The command is along body +x. A rollout is whole policy decisions (the env's
``decision`` config; ``--seconds`` is rounded up to the next one) and its figures, phase
plot and video are per 100 Hz tick. A rhythmic gait starts in that gait (the env's
``initial_gait``); a policy starts as its run's config says. ``--video`` needs an OpenGL
backend (see ``vkhex.viz.render``) and ffmpeg.
"""

from __future__ import annotations

import argparse
import json
import pathlib
from typing import Any

import jax.numpy as jp
import ml_collections
import numpy as np

from vkhex.learn import experiment
from vkhex.sim import rollout
from vkhex.sim.env import VkHexEnv


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m eval.rollout", description=__doc__.split("\n")[0])
    who = p.add_mutually_exclusive_group()
    who.add_argument("--gait", choices=("tripod", "quadruped", "wave"), help="default tripod")
    who.add_argument("--policy", metavar="RUN_DIR", help="trained run, see vkhex.learn.policy")
    p.add_argument("--speed", type=float, default=0.3, help="commanded speed along +x, m/s")
    p.add_argument("--seconds", type=float, default=4.0, help="rollout length, s (whole decisions)")
    p.add_argument("--warmup", type=float, default=2.0, help="s left out of the figures")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--num-rollouts", type=int, default=1)
    p.add_argument("--randomize", action="store_true", help="Table 3 model, noise, pushes")
    p.add_argument("--json", metavar="PATH", help="write the figures as JSON")
    p.add_argument("--video", metavar="PATH.mp4", help="render rollout 0 (needs GL + ffmpeg)")
    p.add_argument("--fps", type=float, default=50.0, help="video frame rate (~)")
    p.add_argument("--max-frames", type=int, default=None, help="cap the video length")
    p.add_argument("--phase-plot", metavar="PATH.png", help="support/swing diagram of rollout 0")
    args = p.parse_args(argv)
    if args.policy is None and args.gait is None:
        args.gait = "tripod"
    if args.num_rollouts < 1:
        p.error("--num-rollouts must be >= 1")
    if args.seconds <= 0:
        p.error("--seconds must be > 0")
    return args


def _load_policy(run_dir: str) -> rollout.Policy:
    try:
        from vkhex.learn.policy import load_policy
    except ModuleNotFoundError as e:
        if e.name != "vkhex.learn.policy":
            raise
        raise SystemExit(
            "--policy needs vkhex/learn/policy.py (load_policy(run_dir) -> obs -> "
            "action[...,7]), which is not in this checkout yet"
        ) from e
    return load_policy(run_dir)


def env_config(args: argparse.Namespace) -> ml_collections.ConfigDict:
    """The rollout's env config: a policy's run's own (``--policy``), else the defaults."""
    base = None
    if args.policy is not None:
        base = ml_collections.ConfigDict(experiment.read_config(args.policy)["env"])
    return rollout.eval_config(args.randomize, initial_gait=args.gait, base=base)


def run(args: argparse.Namespace) -> tuple[dict[str, Any], dict[str, np.ndarray], VkHexEnv]:
    """Builds the env, runs the rollouts; returns (report, traj [T ticks, B, ...], env)."""
    env = VkHexEnv(env_config(args))
    num_steps = rollout.num_decisions(env, args.seconds)
    command = (args.speed, 0.0, 0.0)
    if args.policy is not None:
        run_fn = rollout.make_rollout(
            env, _load_policy(args.policy), num_steps, randomize=args.randomize
        )
        action = None
    else:
        try:
            action = rollout.rhythmic_action(env, args.gait, args.speed)
        except ValueError as e:
            raise SystemExit(str(e)) from e
        run_fn = rollout.make_rollout(env, None, num_steps, randomize=args.randomize)
    report, traj = rollout.evaluate(
        env,
        run_fn,
        command,
        seed=args.seed,
        num_rollouts=args.num_rollouts,
        warmup_seconds=args.warmup,
        action=None if action is None else jp.asarray(action),
    )
    report.update(
        gait=args.gait,
        policy=args.policy,
        speed=args.speed,
        seconds=num_steps * env.dt,
        decisions=num_steps,
        decision_seconds=env.dt,
        randomize=bool(args.randomize),
        gait_config=env.config.gait.to_dict(),
    )
    return report, traj, env


def write_outputs(
    args: argparse.Namespace, report: dict[str, Any], traj: dict[str, np.ndarray], env: VkHexEnv
) -> None:
    """Writes whichever of --json, --phase-plot, --video were asked for."""
    label = args.gait or f"policy {args.policy}"
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(rollout.json_safe(report), indent=2))
    if args.phase_plot:
        from vkhex.viz import phase_plot

        phase_plot.plot_phases(
            traj["swing"][:, 0],
            env.tick_dt,
            args.phase_plot,
            title=f"{label}, command {args.speed:.2f} m/s, "
            f"measured {report['rollouts'][0]['mean_speed']:.3f} m/s",
        )
    if args.video:
        from vkhex.viz import render

        frames, fps = render.render_rollout(
            env.mj_model,
            traj["qpos"][:, 0],
            env.tick_dt,
            fps=args.fps,
            max_frames=args.max_frames,
        )
        render.write_video(args.video, frames, fps)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    args = parse_args(argv)
    report, traj, env = run(args)
    write_outputs(args, report, traj, env)
    brief = {k: report.get(k) for k in ("mean_speed", "mean_speed_sd", "fell", "cot", "cot_sd")}
    print(json.dumps(rollout.json_safe(brief)))
    return report


if __name__ == "__main__":
    main()
