"""The exported policy outside JAX: the deploy bundle (.npz), a NumPy MLP and ONNX Runtime.

Bundle (written by ``vkhex.learn.export.write_npz``, read by ``load_bundle``), plain arrays, no
pickle:

    layer_<i>_weight [in, out], layer_<i>_bias [out]   i = 0 .. num_layers - 1
    hidden_activation   str, applied after every layer but the last
    obs_mean, obs_std   [obs_size]  the normalizer: x = (obs - mean) / std (no clipping)
    action_size         7     action = tanh(last layer's first 7 outputs), except on
    periodic_entries    [k]   int: those entries are wrapped onto [-1, 1) instead,
                        x - 2 floor((x + 1) / 2) (absent in older bundles: none)
    obs_layout, action_layout, env_config, geometry   JSON strings (the observation
                        layout is ``vkhex.layout.obs_layout_for(env_config)``: 17-D,
                        or 53-D with the planner state)
    tau_max [18] N·m, physics_dt s, algorithm, source (run dir and checkpoint step)

The head covers all vkhex actors: SAC's mode tanh(mean) (mean = first half of the
output), TD3/DDPG tanh(out), Brax PPO's NormalTanhDistribution mode tanh(loc).
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Callable
from typing import Any

import numpy as np

from vkhex import layout
from vkhex.deploy import faults
from vkhex.robot.kinematics import LegGeometry

ACTIVATIONS: dict[str, Callable[[np.ndarray], np.ndarray]] = {
    "tanh": np.tanh,
    "relu": lambda x: np.maximum(x, 0.0),
    "elu": lambda x: np.where(x > 0.0, x, np.expm1(np.minimum(x, 0.0))),
    "silu": lambda x: x / (1.0 + np.exp(-x)),
}


@dataclasses.dataclass(frozen=True)
class Bundle:
    """Everything the robot side needs, loaded from the .npz (see module docstring)."""

    weights: tuple[np.ndarray, ...]
    biases: tuple[np.ndarray, ...]
    hidden_activation: str
    obs_mean: np.ndarray
    obs_std: np.ndarray
    action_size: int
    periodic_entries: tuple[int, ...]
    env_config: dict[str, Any]
    geometry: LegGeometry
    tau_max: np.ndarray
    physics_dt: float
    algorithm: str
    source: dict[str, Any]


def check_layouts(
    obs_layout: str, action_layout: str, env_config: dict[str, Any] | None = None
) -> None:
    """Raises ValueError when a bundle's layouts differ from vkhex.layout's for its env
    config (``obs_layout_for``; without a config, e.g. an ONNX file's metadata, either
    of vkhex's observation layouts)."""
    if env_config is None:
        wants = [json.dumps(layout.obs_layout(planner)) for planner in (False, True)]
    else:
        wants = [json.dumps(layout.obs_layout_for(env_config))]
    want_act = json.dumps(layout.ACTION_LAYOUT)
    got_obs = json.dumps(json.loads(obs_layout))
    got_act = json.dumps(json.loads(action_layout))
    if got_obs not in wants or got_act != want_act:
        raise ValueError(
            f"bundle layouts {got_obs} / {got_act} differ from vkhex.layout "
            f"{' or '.join(wants)} / {want_act}"
        )


def load_bundle(path: str | os.PathLike) -> Bundle:
    """Reads and checks a deploy bundle .npz."""
    with np.load(path, allow_pickle=False) as z:
        env_config = json.loads(str(z["env_config"]))
        check_layouts(str(z["obs_layout"]), str(z["action_layout"]), env_config)
        n = int(z["num_layers"])
        return Bundle(
            weights=tuple(np.asarray(z[f"layer_{i}_weight"], np.float64) for i in range(n)),
            biases=tuple(np.asarray(z[f"layer_{i}_bias"], np.float64) for i in range(n)),
            hidden_activation=str(z["hidden_activation"]),
            obs_mean=np.asarray(z["obs_mean"], np.float64),
            obs_std=np.asarray(z["obs_std"], np.float64),
            action_size=int(z["action_size"]),
            periodic_entries=tuple(
                int(i) for i in (z["periodic_entries"] if "periodic_entries" in z else ())
            ),
            env_config=env_config,
            geometry=LegGeometry.from_dict(json.loads(str(z["geometry"]))),
            tau_max=np.asarray(z["tau_max"], np.float64),
            physics_dt=float(z["physics_dt"]),
            algorithm=str(z["algorithm"]),
            source=json.loads(str(z["source"])),
        )


class NumpyPolicy:
    """Deterministic policy obs [..., obs_size] -> action [..., 7] in float64 NumPy.

    The action is always finite: a row of obs with a non-finite value, or whose action is
    not finite, gets the held action instead, counted in ``faults`` (``faults.PolicyGuard``).
    """

    def __init__(self, bundle: Bundle):
        if bundle.hidden_activation not in ACTIVATIONS:
            raise ValueError(f"unknown activation {bundle.hidden_activation!r}")
        self._weights, self._biases = bundle.weights, bundle.biases
        self._act = ACTIVATIONS[bundle.hidden_activation]
        self._mean, self._std = bundle.obs_mean, bundle.obs_std
        self._action_size = bundle.action_size
        self._periodic = np.asarray(bundle.periodic_entries, np.int64)
        # faults: bad observation rows and non-finite actions are held, counted
        self._guard = faults.PolicyGuard(bundle.action_size)
        self.faults = self._guard.faults

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return self._guard(self._forward, obs)

    def _forward(self, obs: np.ndarray) -> np.ndarray:
        x = (np.asarray(obs, np.float64) - self._mean) / self._std
        last = len(self._weights) - 1
        for i, (w, b) in enumerate(zip(self._weights, self._biases, strict=True)):
            x = x @ w + b
            if i < last:
                x = self._act(x)
        pre = x[..., : self._action_size]
        action = np.tanh(pre)
        p = self._periodic
        action[..., p] = pre[..., p] - 2.0 * np.floor(0.5 * (pre[..., p] + 1.0))
        return action


class OnnxPolicy:
    """The same policy through ONNX Runtime (CPU). Input ``obs`` [N, obs_size] float32.

    Bad inputs and outputs as NumpyPolicy (``faults``)."""

    def __init__(self, path: str | os.PathLike, intra_op_threads: int = 1):
        import onnxruntime as ort

        opts = ort.SessionOptions()
        opts.intra_op_num_threads = intra_op_threads
        opts.inter_op_num_threads = 1
        opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        self._session = ort.InferenceSession(
            str(path), sess_options=opts, providers=["CPUExecutionProvider"]
        )
        meta = self._session.get_modelmeta().custom_metadata_map
        if "obs_layout" in meta:
            check_layouts(meta["obs_layout"], meta["action_layout"])
        size = self._session.get_outputs()[0].shape[-1]
        # faults: bad observation rows and non-finite actions are held, counted
        size = size if isinstance(size, int) else layout.ACTION_SIZE
        self._guard = faults.PolicyGuard(size, np.float32)
        self.faults = self._guard.faults

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return self._guard(self._forward, np.asarray(obs, np.float32))

    def _forward(self, obs: np.ndarray) -> np.ndarray:
        batched = obs.reshape(-1, obs.shape[-1])
        (action,) = self._session.run(["action"], {"obs": batched})
        return action.reshape(obs.shape[:-1] + (action.shape[-1],))
