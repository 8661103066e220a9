"""Export a trained policy for deployment: a NumPy bundle (.npz) and an ONNX model.

``make_bundle(run_dir)`` reads the run's newest checkpoint through
``vkhex.learn.policy.load_policy_params`` and returns the arrays of the deploy bundle
(format in ``vkhex.deploy.policy``): the actor MLP's layers, the observation
normalizer, the layouts, the run's env config, the leg geometry and the torque
limits of ``assets/scene_flat.xml``. ``build_onnx(bundle)`` turns the same arrays
into an ONNX graph, ``obs [N, 17] float32 -> action [N, 7]``:

    Sub(mean) -> Div(std) -> (Gemm -> activation)* -> Gemm -> Slice[:, :7] -> Tanh

and, when the policy has periodic entries (the phase offsets of the cpu / fast presets,
``vkhex.learn.agents.networks.squash``), ``Where(mask, x - 2 floor((x + 1) / 2), tanh x)``
as the head.

The graph is built with ``onnx.helper``, not an exporter library: jax2onnx 0.17.1
(the current release) converts such a function correctly under jax 0.10.2, but it
requires ``orbax-checkpoint<0.11.37`` (vkhex pins 0.12.13) and pulls in ~20 more
packages (huggingface-hub, netron, equinox, orbax-export, ...), for a graph of
nine nodes that is the same one either way. See docs/deploy.md.
"""

from __future__ import annotations

import io
import json
import os
import pathlib
import re
from typing import Any

import numpy as np

from vkhex import constants, layout

ONNX_OPSET = 17
# vkhex.learn.ppo.make_networks builds the PPO policy with linen.tanh.
_PPO_ACTIVATION = "tanh"


def _layer_names(actor_params: Any) -> list[str]:
    """The Flax MLP's layer names in layer order (by their trailing index)."""

    def index(name: str) -> int:
        m = re.search(r"(\d+)$", name)
        if m is None:
            raise ValueError(f"unexpected layer {name!r} in the actor parameters")
        return int(m.group(1))

    return sorted(actor_params["params"], key=index)


def _dense_layers(actor_params: Any) -> list[tuple[np.ndarray, np.ndarray]]:
    """[(kernel [in, out], bias [out])] of a Flax MLP, in layer order."""
    tree = actor_params["params"]
    layers = []
    for name in _layer_names(actor_params):
        leaf = tree[name]
        if set(leaf) != {"kernel", "bias"}:
            raise ValueError(f"layer {name!r} is not a plain Dense layer: {sorted(leaf)}")
        layers.append((np.asarray(leaf["kernel"]), np.asarray(leaf["bias"])))
    return layers


def geometry_dict(mj_model) -> dict[str, Any]:
    """Leg geometry of the model as plain float64 lists (``LegGeometry.from_dict``)."""
    from vkhex.robot import mjcf

    return mjcf.leg_geometry(mj_model).to_dict()


def make_bundle(run_dir: str | os.PathLike, step: int | None = None) -> dict[str, np.ndarray]:
    """The deploy bundle's arrays (see vkhex.deploy.policy) of a run's checkpoint."""
    import mujoco

    from vkhex.learn import experiment, policy

    record = experiment.read_config(run_dir)
    _, like = policy.policy_networks(record)
    step, (normalizer, actor_params) = policy.restore_policy_step(run_dir, like, step)
    algorithm = record["algorithm"]
    agent = record["agent"]
    periodic = np.asarray(agent.get("periodic_entries", ()), np.int64).reshape(-1)
    if algorithm == "ppo":
        activation, normalize = _PPO_ACTIVATION, True
    else:
        activation, normalize = agent["actor_activation"], bool(agent["normalize_observations"])
    obs_layout = layout.obs_layout_for(record["env"])
    obs_size = layout.size(obs_layout)
    mean = np.asarray(normalizer.mean, np.float32) if normalize else np.zeros(obs_size)
    std = np.asarray(normalizer.std, np.float32) if normalize else np.ones(obs_size)

    m = mujoco.MjModel.from_xml_path(str(constants.SCENE_XML))
    act = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, n) for n in constants.ACTUATOR_NAMES]
    layers = _dense_layers(actor_params)
    out: dict[str, np.ndarray] = {
        "num_layers": np.asarray(len(layers)),
        "hidden_activation": np.asarray(activation),
        "obs_mean": mean.astype(np.float32),
        "obs_std": std.astype(np.float32),
        "action_size": np.asarray(layout.ACTION_SIZE),
        "periodic_entries": periodic,
        "obs_layout": np.asarray(json.dumps(obs_layout)),
        "action_layout": np.asarray(json.dumps(layout.ACTION_LAYOUT)),
        "env_config": np.asarray(json.dumps(record["env"])),
        "geometry": np.asarray(json.dumps(geometry_dict(m))),
        "tau_max": np.asarray(m.actuator_ctrlrange[act, 1], np.float64),
        "physics_dt": np.asarray(float(m.opt.timestep)),
        "algorithm": np.asarray(algorithm),
        "source": np.asarray(
            json.dumps({"run_dir": str(pathlib.Path(run_dir).resolve()), "step": step})
        ),
    }
    for i, (w, b) in enumerate(layers):
        out[f"layer_{i}_weight"] = w.astype(np.float32)
        out[f"layer_{i}_bias"] = b.astype(np.float32)
    if layers[-1][0].shape[1] < layout.ACTION_SIZE or layers[0][0].shape[0] != obs_size:
        raise ValueError(f"actor shapes {[w.shape for w, _ in layers]} do not fit the layouts")
    return out


def write_npz(bundle: dict[str, np.ndarray], path: str | os.PathLike) -> pathlib.Path:
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, **bundle)
    return path


def build_onnx(bundle: dict[str, np.ndarray]):
    """onnx.ModelProto of the bundle's policy; input ``obs`` [N, obs_size] (the bundle's
    layout), output ``action`` [N, 7]."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    def const(name: str, value: np.ndarray) -> onnx.TensorProto:
        return numpy_helper.from_array(np.asarray(value), name)

    n = int(bundle["num_layers"])
    activation = str(bundle["hidden_activation"])
    a = int(bundle["action_size"])
    obs_size = int(np.asarray(bundle["obs_mean"]).shape[0])
    inits = [
        const("obs_mean", bundle["obs_mean"].astype(np.float32)),
        const("obs_std", bundle["obs_std"].astype(np.float32)),
        const("head_starts", np.array([0], np.int64)),
        const("head_ends", np.array([a], np.int64)),
        const("head_axes", np.array([1], np.int64)),
    ]
    nodes = [
        helper.make_node("Sub", ["obs", "obs_mean"], ["centered"]),
        helper.make_node("Div", ["centered", "obs_std"], ["x0"]),
    ]
    x = "x0"
    for i in range(n):
        w, b = f"layer_{i}_weight", f"layer_{i}_bias"
        inits += [const(w, bundle[w].astype(np.float32)), const(b, bundle[b].astype(np.float32))]
        y = f"dense_{i}"
        nodes.append(helper.make_node("Gemm", [x, w, b], [y]))
        if i == n - 1:
            x = y
            break
        h = f"hidden_{i}"
        if activation == "tanh":
            nodes.append(helper.make_node("Tanh", [y], [h]))
        elif activation == "relu":
            nodes.append(helper.make_node("Relu", [y], [h]))
        elif activation == "elu":
            nodes.append(helper.make_node("Elu", [y], [h], alpha=1.0))
        elif activation == "silu":
            nodes.append(helper.make_node("Sigmoid", [y], [f"sigmoid_{i}"]))
            nodes.append(helper.make_node("Mul", [y, f"sigmoid_{i}"], [h]))
        else:
            raise ValueError(f"no ONNX mapping for activation {activation!r}")
        x = h
    nodes.append(helper.make_node("Slice", [x, "head_starts", "head_ends", "head_axes"], ["pre"]))
    periodic = np.asarray(bundle.get("periodic_entries", ()), np.int64).reshape(-1)
    if periodic.size == 0:
        nodes.append(helper.make_node("Tanh", ["pre"], ["action"]))
    else:
        mask = np.zeros((1, a), bool)
        mask[0, periodic] = True
        inits += [
            const("head_periodic", mask),
            const("one", np.array(1.0, np.float32)),
            const("half", np.array(0.5, np.float32)),
            const("two", np.array(2.0, np.float32)),
        ]
        nodes += [
            helper.make_node("Tanh", ["pre"], ["bounded"]),
            helper.make_node("Add", ["pre", "one"], ["pre_plus_one"]),
            helper.make_node("Mul", ["pre_plus_one", "half"], ["half_turns"]),
            helper.make_node("Floor", ["half_turns"], ["turns"]),
            helper.make_node("Mul", ["turns", "two"], ["unwind"]),
            helper.make_node("Sub", ["pre", "unwind"], ["wrapped"]),
            helper.make_node("Where", ["head_periodic", "wrapped", "bounded"], ["action"]),
        ]
    graph = helper.make_graph(
        nodes,
        "vkhex_policy",
        [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["N", obs_size])],
        [helper.make_tensor_value_info("action", TensorProto.FLOAT, ["N", a])],
        initializer=inits,
    )
    model = helper.make_model(
        graph,
        opset_imports=[helper.make_opsetid("", ONNX_OPSET)],
        producer_name="vkhex.export",
    )
    # Keeps the model loadable by ONNX Runtime builds older than this onnx package.
    model.ir_version = 8
    for key in ("obs_layout", "action_layout", "algorithm", "source"):
        entry = model.metadata_props.add()
        entry.key, entry.value = key, str(bundle[key])
    onnx.checker.check_model(model)
    return model


def write_onnx(bundle: dict[str, np.ndarray], path: str | os.PathLike) -> pathlib.Path:
    import onnx

    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    onnx.save(build_onnx(bundle), str(path))
    return path


def random_observations(
    rng: np.random.Generator, n: int, obs_layout: tuple[tuple[str, int], ...] = layout.OBS_LAYOUT
) -> np.ndarray:
    """[n, obs_size] float32 observations of a layout spanning realistic ranges (for parity
    checks).

    Body velocity +-1.2 m/s, angular velocity +-2 rad/s, height 0.1-0.4 m, previous
    action in [-1, 1], target vx 0-1.1 m/s and vy +-0.3 m/s, vz 0; planner state: clock
    sin/cos of uniform phases, duty 0.15-0.55, touchdown +-0.15 m, started 0 or 1.
    """
    s = layout.slices(obs_layout)
    obs = np.zeros((n, layout.size(obs_layout)), np.float32)
    obs[:, s["base_linvel"]] = rng.uniform(-1.2, 1.2, (n, 3))
    obs[:, s["base_angvel"]] = rng.uniform(-2.0, 2.0, (n, 3))
    obs[:, s["base_height"]] = rng.uniform(0.1, 0.4, (n, 1))
    obs[:, s["last_action"]] = rng.uniform(-1.0, 1.0, (n, layout.ACTION_SIZE))
    target = obs[:, s["target_vel"]]
    target[:, 0] = rng.uniform(0.0, 1.1, n)
    target[:, 1] = rng.uniform(-0.3, 0.3, n)
    obs[:, s["target_vel"]] = target
    if "gait_clock" in s:
        phase = 2 * np.pi * rng.uniform(0.0, 1.0, (n, 6))
        obs[:, s["gait_clock"]] = np.concatenate([np.sin(phase), np.cos(phase)], axis=1)
        obs[:, s["gait_duty"]] = rng.uniform(0.15, 0.55, (n, 6))
        obs[:, s["gait_touchdown"]] = rng.uniform(-0.15, 0.15, (n, 12))
        obs[:, s["gait_started"]] = rng.integers(0, 2, (n, 6))
    return obs


def action_error(got: np.ndarray, want: np.ndarray, periodic=()) -> float:
    """Max |got - want| over [N, 7] actions, measured round the circle on the ``periodic``
    entries (there a = -1 and +1 are the same action, so float32 and float64 may land on
    either end)."""
    d = np.abs(np.asarray(got, np.float64) - np.asarray(want, np.float64))
    p = np.asarray(periodic, np.int64).reshape(-1)
    d[..., p] = np.minimum(d[..., p], 2.0 - d[..., p])
    return float(np.max(d))


def parity(
    run_dir: str | os.PathLike,
    bundle: dict[str, np.ndarray],
    onnx_path: str | os.PathLike | None,
    num: int = 4096,
    seed: int = 0,
) -> dict[str, float]:
    """Max |action difference| of the NumPy (and ONNX) policy vs vkhex.learn.policy.load_policy."""
    import jax

    from vkhex import deploy
    from vkhex.learn import policy

    obs_layout = json.loads(str(bundle["obs_layout"]))
    obs_layout = tuple((name, int(size)) for name, size in obs_layout)
    obs = random_observations(np.random.default_rng(seed), num, obs_layout)
    want = np.asarray(jax.jit(policy.load_policy(run_dir))(obs))
    numpy_policy = deploy.NumpyPolicy(bundle_from_arrays(bundle))
    p = bundle.get("periodic_entries", ())
    out = {"num_obs": float(num), "numpy": action_error(numpy_policy(obs), want, p)}
    if onnx_path is not None:
        out["onnx"] = action_error(deploy.OnnxPolicy(onnx_path)(obs), want, p)
    return out


def bundle_from_arrays(arrays: dict[str, np.ndarray]):
    """vkhex.deploy.Bundle of make_bundle's arrays, through the same .npz reader."""
    from vkhex import deploy

    buf = io.BytesIO()
    np.savez(buf, **arrays)
    buf.seek(0)
    return deploy.load_bundle(buf)


def write_random_run(
    run_dir: str | os.PathLike,
    algorithm: str = "sac",
    seed: int = 0,
    env_config=None,
    preset: str = "paper",
    output_scale: float = 1.0,
) -> pathlib.Path:
    """A run directory holding a randomly initialized policy (no training).

    For tests and for trying the export / deploy pipeline before a policy is trained.
    The normalizer gets a random mean and std so that its export is exercised too.
    env_config: the env ConfigDict (default vkhex.sim.env.default_config()). preset: the
    agent preset ("cpu" / "fast" give the periodic offset head). output_scale multiplies
    the actor's output layer (so that a test's actions reach the wrap of that head).
    """
    import dataclasses

    import jax
    import jax.numpy as jp
    from brax.training.acme import running_statistics

    from vkhex.learn import agents, experiment, ppo
    from vkhex.learn import checkpoint as ckpt
    from vkhex.sim import env as vkenv

    run_dir = pathlib.Path(run_dir)
    env_config = env_config if env_config is not None else vkenv.default_config()
    k_net, k_mean, k_std = jax.random.split(jax.random.PRNGKey(seed), 3)
    obs_size = layout.size(layout.obs_layout_for(env_config))
    act_size = layout.ACTION_SIZE
    if algorithm == "ppo":
        agent = ppo.PRESETS[preset]
        actor = ppo.make_networks(agent, obs_size, act_size).policy_network.init(k_net)
        record = {"algorithm": "ppo", "preset": preset, "agent": dataclasses.asdict(agent)}
    else:
        agent = agents.make_config(preset, algorithm)
        actor, _ = agents.networks_from_config(agent, obs_size, act_size).init(k_net)
        record = {
            "algorithm": algorithm,
            "preset": preset,
            "checkpoint_buffer": False,
            "agent": dataclasses.asdict(agent),
        }
    if output_scale != 1.0:
        last = _layer_names(actor)[-1]
        layer = actor["params"][last]
        scaled = {k: v * output_scale for k, v in layer.items()}
        actor = {**actor, "params": {**actor["params"], last: scaled}}
    normalizer = running_statistics.init_state(jp.zeros((obs_size,)))
    normalizer = normalizer.replace(
        mean=0.3 * jax.random.normal(k_mean, (obs_size,)),
        std=jax.random.uniform(k_std, (obs_size,), minval=0.2, maxval=2.0),
    )
    experiment.write_config(run_dir, {**record, "env": env_config.to_dict()})
    checkpointer = ckpt.Checkpointer(run_dir)
    try:
        checkpointer.save(1, {"note": jp.zeros(())}, (normalizer, actor))
    finally:
        checkpointer.close()
    return run_dir
