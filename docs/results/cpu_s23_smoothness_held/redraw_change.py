"""Where does the smoothness term's mean come from? A policy's mode action's squared change
(summed over entries, the short way round on the periodic ones) between consecutive
decisions, split into pairs under a held command and pairs across the env's command
redraw; the training env config, nominal model, random commands, one episode per env."""

import json
import sys

import jax
import jax.numpy as jp
import ml_collections
import numpy as np

from vkhex.learn import checkpoint as ckpt
from vkhex.learn import experiment, policy
from vkhex.learn.agents.networks import wrap_unit
from vkhex.sim.env import VkHexEnv

run, n = sys.argv[1], int(sys.argv[2])
record = experiment.read_config(run)
nets, like = policy.policy_networks(record)
env = VkHexEnv(ml_collections.ConfigDict(record["env"]))
periodic = tuple(env.periodic_entries)
pm = np.array([i in periodic for i in range(7)])
act = policy.policy_apply(record, nets)
c = ckpt.Checkpointer(run)
step = c.steps()[-1]
c.close()
params = policy.restore_policy_params(run, like, step)
T = env.episode_steps


def one(key):
    st = env.reset(key)

    def body(st, _):
        a = act(params, st.obs)
        nx = env.step(st, a)
        return nx, (a, st.pipeline_state.command, nx.done)

    return jax.lax.scan(body, st, None, length=T)[1]


a, cmd, done = (
    np.asarray(x) for x in jax.jit(jax.vmap(one))(jax.random.split(jax.random.PRNGKey(7), n))
)
d = a[:, 1:] - a[:, :-1]
d = np.where(pm, np.asarray(wrap_unit(jp.asarray(d))), d)
sq = np.sum(d**2, axis=-1)  # [n, T-1]
alive = np.cumsum(done, axis=1)[:, :-1] == 0
redraw = np.any(np.abs(cmd[:, 1:] - cmd[:, :-1]) > 1e-6, axis=-1) & alive
held = ~redraw & alive
held[:, 0] = False  # the first pair leaves the start
out = {
    "run": run,
    "step": int(step),
    "envs": n,
    "pairs_held": int(held.sum()),
    "pairs_redraw": int(redraw.sum()),
    "held_mean_sq_change": float(sq[held].mean()),
    "redraw_mean_sq_change": float(sq[redraw].mean()) if redraw.any() else None,
    "share_of_term_from_redraws": float(sq[redraw].sum() / (sq[redraw].sum() + sq[held].sum())),
    "redraw_mean_abs_dv": float(np.abs(cmd[:, 1:, 0] - cmd[:, :-1, 0])[redraw].mean()),
}
print(json.dumps(out, indent=1))
