"""Walking test of a TD3 / DDPG run's target actor (the Polyak average the trainer keeps in
its checkpointed state, tau per actor update) against its online actor (the checkpoint's
policy item), at every kept checkpoint: does the averaged actor walk where the online one
misses? Issue 12's test (0.1-0.6 m/s every 0.05 within 15 %, no fall, randomized models,
3 seeds, 8 s).

    PYTHONPATH=. python docs/results/cpu_s24_target_actor/target_actor.py OUT.json RUN [RUN ...]

Run on /tmp/c18/{td3_s0,td3_s1,td3_s2,ddpg_s1,ddpg_s2} (the eighteenth session's cpu runs,
docs/results/cpu_relvel_step019/training/); merged:
eval/results/target_actor_td3_ddpg_cpu_relvel_step019.json.
"""

import json
import os
import sys

import jax
import jax.numpy as jp
import orbax.checkpoint as ocp

from eval import track
from vkhex.learn import checkpoint as ckpt
from vkhex.learn import experiment, policy
from vkhex.sim import rollout

# SPEEDS=0.125,0.175,... in the environment: other commands (the twenty-fifth session's
# off-grid check).
SPEEDS = [
    float(v)
    for v in os.environ.get("SPEEDS", "0.1,0.15,0.2,0.25,0.3,0.35,0.4,0.45,0.5,0.55,0.6").split(",")
]


def main(out_path: str, runs: list[str]) -> None:
    out = {}
    for run in runs:
        record = experiment.read_config(run)
        env, roll, like, _ = track._compiled(record, True, 8.0)
        checkpointer = ckpt.Checkpointer(run)
        steps = checkpointer.steps()
        checkpointer.close()
        out[run] = []
        for step in steps:
            online = policy.restore_policy_params(run, like, step)
            with ocp.PyTreeCheckpointer() as raw:
                state = raw.restore(f"{run}/checkpoints/{step}/state")
            target = jax.tree.map(
                lambda a, b: jp.asarray(b, dtype=a.dtype), online[1], state["target_actor_params"]
            )
            row = {"step": step}
            for name, params in (("online", online), ("target", (online[0], target))):
                sweep = rollout.sweep_policy(env, roll, SPEEDS, seeds=(0, 1, 2), params=params)
                walks, rows = track._scored(sweep, 0.15)
                row[name] = {
                    "walks": walks,
                    "speeds": [round(float(r["mean_speed"]), 3) for r in rows],
                    "duty": [round(float(r["duty_factor"]), 2) for r in rows],
                    "fell": [float(r["fell_fraction"]) for r in rows],
                }
                print(run, step, name, walks, row[name]["speeds"], flush=True)
            out[run].append(row)
    with open(out_path, "w") as f:
        json.dump(out, f, indent=1)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2:])
