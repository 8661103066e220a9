"""Load a trained policy from a run directory: ``load_policy(run_dir)``."""

from __future__ import annotations

import pathlib
from collections.abc import Callable
from typing import Any

import jax

from vkhex import checkpoint as ckpt
from vkhex import experiment, layout

PolicyFn = Callable[[jax.Array], jax.Array]


def load_policy_params(run_dir: str | pathlib.Path, step: int | None = None):
    """(config record, networks, policy params) of a run's checkpoint at ``step``, or
    of its newest readable one."""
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


def policy_apply(record: dict, nets) -> Callable[[Any, jax.Array], jax.Array]:
    """``apply(params, obs [..., 17]) -> action [..., 7]``: the deterministic policy of a
    run (``record`` = its config.json) with the params as an argument, so one jitted
    function evaluates every checkpoint of the run."""
    if record["algorithm"] == "ppo":
        from vkhex import ppo

        return lambda params, obs: ppo.deterministic_policy(nets, params)(obs)
    from vkhex import agents

    return lambda params, obs: agents.deterministic_policy(nets, params)(obs)


def load_policy(run_dir: str | pathlib.Path, step: int | None = None) -> PolicyFn:
    """The deterministic policy ``obs [..., 17] -> action [..., 7]``, normalization included."""
    record, nets, params = load_policy_params(run_dir, step)
    apply = policy_apply(record, nets)
    return lambda obs: apply(params, obs)
