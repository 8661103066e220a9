"""Load a trained policy from a run directory: ``load_policy(run_dir)``."""

from __future__ import annotations

import pathlib
from collections.abc import Callable

import jax

from vkhex import checkpoint as ckpt
from vkhex import experiment, layout

PolicyFn = Callable[[jax.Array], jax.Array]


def load_policy_params(run_dir: str | pathlib.Path, step: int | None = None):
    """(config record, networks, policy params) of a run's newest readable checkpoint."""
    record = experiment.read_config(run_dir)
    algorithm = record["algorithm"]
    if algorithm == "ppo":
        from vkhex import ppo

        nets, like = ppo.policy_like(record, layout.OBS_SIZE, layout.ACTION_SIZE)
    else:
        from vkhex import agents, offpolicy_runner

        cfg = offpolicy_runner.agent_config_from_json(record["agent"])
        nets = agents.networks_from_config(cfg, layout.OBS_SIZE, layout.ACTION_SIZE)
        like = offpolicy_runner.policy_like(cfg, layout.OBS_SIZE, layout.ACTION_SIZE)
    checkpointer = ckpt.Checkpointer(run_dir)
    try:
        _, params = checkpointer.restore("policy", like, step)
    finally:
        checkpointer.close()
    return record, nets, params


def load_policy(run_dir: str | pathlib.Path, step: int | None = None) -> PolicyFn:
    """The deterministic policy ``obs [..., 17] -> action [..., 7]``, normalization included."""
    record, nets, params = load_policy_params(run_dir, step)
    if record["algorithm"] == "ppo":
        from vkhex import ppo

        return ppo.deterministic_policy(nets, params)
    from vkhex import agents

    return agents.deterministic_policy(nets, params)
