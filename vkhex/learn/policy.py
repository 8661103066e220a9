"""Load a trained policy from a run directory: ``load_policy(run_dir)``."""

from __future__ import annotations

import pathlib
from collections.abc import Callable
from typing import Any

import jax

from vkhex import layout
from vkhex.learn import checkpoint as ckpt
from vkhex.learn import experiment

PolicyFn = Callable[[jax.Array], jax.Array]


def policy_networks(record: dict) -> tuple[Any, Any]:
    """(networks, a pytree shaped like the checkpoint's policy item) of a run's record
    (its observation size from the run's env config, ``vkhex.layout.obs_layout_for``)."""
    obs_size = layout.size(layout.obs_layout_for(record["env"]))
    if record["algorithm"] == "ppo":
        from vkhex.learn import ppo

        return ppo.policy_like(record, obs_size, layout.ACTION_SIZE)
    from vkhex.learn import agents, offpolicy_runner

    cfg = offpolicy_runner.agent_config_from_json(record["agent"])
    nets = agents.networks_from_config(cfg, obs_size, layout.ACTION_SIZE)
    return nets, offpolicy_runner.policy_like(cfg, obs_size, layout.ACTION_SIZE)


def restore_policy_step(
    run_dir: str | pathlib.Path, like: Any, step: int | None = None
) -> tuple[int, Any]:
    """(step, policy item) at ``step``, or at the newest step that passes the checks of
    ``vkhex.learn.checkpoint`` (digest, finite params); a refused step is named on stderr, and
    CheckpointError (one line) says why when none passes."""
    checkpointer = ckpt.Checkpointer(run_dir)
    try:
        return checkpointer.restore("policy", like, step)
    finally:
        checkpointer.close()


def restore_policy_params(run_dir: str | pathlib.Path, like: Any, step: int | None = None):
    """The policy item at ``step`` (or the newest good one), shaped like ``like``."""
    return restore_policy_step(run_dir, like, step)[1]


def load_policy_params(run_dir: str | pathlib.Path, step: int | None = None):
    """(config record, networks, policy params) of a run's checkpoint at ``step``, or
    of its newest readable one."""
    record = experiment.read_config(run_dir)
    nets, like = policy_networks(record)
    return record, nets, restore_policy_params(run_dir, like, step)


def policy_apply(record: dict, nets) -> Callable[[Any, jax.Array], jax.Array]:
    """``apply(params, obs [..., obs_size]) -> action [..., 7]``: the deterministic policy of a
    run (``record`` = its config.json) with the params as an argument, so one jitted
    function evaluates every checkpoint of the run."""
    if record["algorithm"] == "ppo":
        from vkhex.learn import ppo

        return lambda params, obs: ppo.deterministic_policy(nets, params)(obs)
    from vkhex.learn import agents

    return lambda params, obs: agents.deterministic_policy(nets, params)(obs)


def load_policy(run_dir: str | pathlib.Path, step: int | None = None) -> PolicyFn:
    """The deterministic policy ``obs [..., obs_size] -> action [..., 7]``, normalization
    included."""
    record, nets, params = load_policy_params(run_dir, step)
    apply = policy_apply(record, nets)
    return lambda obs: apply(params, obs)
