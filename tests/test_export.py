"""Exported policies (ONNX Runtime, NumPy bundle) against vkhex.learn.policy.load_policy.

Run directories hold randomly initialized actors and a random observation normalizer
(vkhex.learn.export.write_random_run), one per actor head: SAC tanh(mean), TD3 tanh(out),
PPO tanh(loc) (preset paper), and SAC / PPO with the cpu preset's periodic offset entries
(wrapped onto [-1, 1) instead of tanh).
"""

from __future__ import annotations

import json

import jax
import numpy as np
import onnx
import pytest

from train import export as export_cli
from vkhex import deploy, layout
from vkhex.learn import export, policy

NUM_OBS = 4096
# The default env's observation: the paper's 17 entries and the planner state.
OBS_LAYOUT = layout.obs_layout(planner_state=True)
OBS_SIZE = layout.size(OBS_LAYOUT)
ALGORITHMS = ("sac", "td3", "ppo", "sac-cpu", "ppo-cpu")


@pytest.fixture(scope="module", params=ALGORITHMS)
def run(request, tmp_path_factory):
    algorithm, _, preset = request.param.partition("-")
    run_dir = export.write_random_run(
        tmp_path_factory.mktemp(request.param) / "run",
        algorithm,
        preset=preset or "paper",
        output_scale=6.0 if preset else 1.0,  # periodic heads: reach the wrap
    )
    bundle = export.make_bundle(run_dir)
    npz = export.write_npz(bundle, run_dir / "export" / "policy.npz")
    onnx_path = export.write_onnx(bundle, run_dir / "export" / "policy.onnx")
    return {"dir": run_dir, "bundle": bundle, "npz": npz, "onnx": onnx_path}


@pytest.fixture(scope="module")
def observations():
    return export.random_observations(np.random.default_rng(0), NUM_OBS, OBS_LAYOUT)


def test_parity_with_load_policy(run, observations):
    want = np.asarray(jax.jit(policy.load_policy(run["dir"]))(observations))
    # Random init must not leave the actions saturated, or the comparison means little.
    assert np.mean(np.abs(want) < 0.9) > 0.3 and np.std(want) > 0.1
    got_np = deploy.NumpyPolicy(deploy.load_bundle(run["npz"]))(observations)
    got_onnx = deploy.OnnxPolicy(run["onnx"])(observations)
    assert got_onnx.dtype == np.float32 and got_onnx.shape == (NUM_OBS, layout.ACTION_SIZE)
    periodic = run["bundle"]["periodic_entries"]
    if periodic.size:  # the wrap is exercised: some offset outputs lie beyond +-1
        pre = _head_input(run["bundle"], observations)[:, periodic]
        assert np.mean(np.abs(pre) > 1.0) > 0.02, np.mean(np.abs(pre) > 1.0)
    err_np = export.action_error(got_np, want, periodic)
    err_onnx = export.action_error(got_onnx, want, periodic)
    print(f"{run['bundle']['algorithm']}: numpy {err_np:.2e}, onnx {err_onnx:.2e}")
    assert err_np <= 1e-5 and err_onnx <= 1e-5


def _head_input(bundle, obs):
    """The actor's first 7 outputs (before tanh / wrap), in float64, from the bundle."""
    x = (obs - bundle["obs_mean"]) / bundle["obs_std"]
    n = int(bundle["num_layers"])
    for i in range(n):
        x = x @ bundle[f"layer_{i}_weight"] + bundle[f"layer_{i}_bias"]
        x = np.tanh(x) if i < n - 1 else x
    return x[:, : layout.ACTION_SIZE]


def test_periodic_presets_wrap_the_offsets_only(run):
    """cpu-preset runs mark the env's angle entries periodic (the default "spaced" basis's
    two lags); paper runs none."""
    want = (1, 2) if "cpu" in str(run["dir"]) else ()
    assert tuple(run["bundle"]["periodic_entries"]) == want


def test_normalizer_is_exported(run):
    """The bundle carries the run's normalizer (write_random_run makes it non-trivial)."""
    _, _, (normalizer, _) = policy.load_policy_params(run["dir"])
    np.testing.assert_allclose(run["bundle"]["obs_mean"], np.asarray(normalizer.mean))
    np.testing.assert_allclose(run["bundle"]["obs_std"], np.asarray(normalizer.std))
    assert np.ptp(run["bundle"]["obs_std"]) > 0.1


def test_onnx_interface(run):
    model = onnx.load(str(run["onnx"]))
    (inp,), (out,) = model.graph.input, model.graph.output
    assert inp.name == "obs" and out.name == "action"
    dims = [d.dim_param or d.dim_value for d in inp.type.tensor_type.shape.dim]
    assert dims == ["N", OBS_SIZE]
    meta = {p.key: p.value for p in model.metadata_props}
    assert json.loads(meta["obs_layout"]) == [list(x) for x in OBS_LAYOUT]
    assert json.loads(meta["action_layout"]) == [list(x) for x in layout.ACTION_LAYOUT]
    session = deploy.OnnxPolicy(run["onnx"])
    for n in (1, 3):
        assert session(np.zeros((n, OBS_SIZE))).shape == (n, layout.ACTION_SIZE)
    assert session(np.zeros(OBS_SIZE)).shape == (layout.ACTION_SIZE,)


def test_bundle_layout_mismatch_is_rejected(run, tmp_path):
    arrays = dict(run["bundle"])
    arrays["obs_layout"] = np.asarray(json.dumps([["base_linvel", 3], ["other", 14]]))
    bad = export.write_npz(arrays, tmp_path / "bad.npz")
    with pytest.raises(ValueError, match="layouts"):
        deploy.load_bundle(bad)


def test_cli_writes_and_checks(tmp_path_factory):
    run_dir = export.write_random_run(tmp_path_factory.mktemp("cli") / "run", "sac", seed=3)
    onnx_path = run_dir / "out" / "p.onnx"
    result = export_cli.main([str(run_dir), "--onnx", str(onnx_path), "--check", "256"])
    assert onnx_path.exists() and (run_dir / "export" / "policy.npz").exists()
    assert result["parity"]["numpy"] <= 1e-5 and result["parity"]["onnx"] <= 1e-5


def _nan_run(tmp_path):
    """A run whose only checkpoint holds a NaN actor, written by plain orbax as vkhex
    before checkpoint checks did (vkhex's Checkpointer refuses to save it)."""
    import shutil

    import jax.numpy as jp
    import orbax.checkpoint as ocp

    run_dir = export.write_random_run(tmp_path / "run", "sac")
    record, _, (normalizer, actor) = policy.load_policy_params(run_dir)
    actor = jax.tree.map(lambda x: jp.full_like(x, jp.nan), actor)
    ckpt_dir = run_dir / "checkpoints"
    for p in ckpt_dir.iterdir():
        shutil.rmtree(p)
    m = ocp.CheckpointManager(ckpt_dir, item_names=("state", "policy"))
    m.save(
        5,
        args=ocp.args.Composite(
            state=ocp.args.StandardSave({"note": jp.zeros(())}),
            policy=ocp.args.StandardSave((normalizer, actor)),
        ),
    )
    m.wait_until_finished()
    m.close()
    return run_dir


def test_nan_policy_is_refused_by_load_policy_and_export(tmp_path, capsys):
    from vkhex.learn import checkpoint as ckpt

    run_dir = _nan_run(tmp_path)
    with pytest.raises(ckpt.CheckpointError, match="step 5: non-finite policy values") as e:
        policy.load_policy(run_dir)
    assert "\n" not in str(e.value)
    capsys.readouterr()
    with pytest.raises(SystemExit) as exit_:
        export_cli.main([str(run_dir), "--check", "16"])
    assert exit_.value.code == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("python -m train.export: error: no usable checkpoint")
    assert not (run_dir / "export").exists()


def test_export_without_onnx_says_what_to_install(tmp_path, monkeypatch, capsys):
    import sys

    monkeypatch.setitem(sys.modules, "onnx", None)
    with pytest.raises(SystemExit) as e:
        export_cli.main([str(tmp_path / "anything")])
    assert e.value.code == 1
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert "pip install -e '.[export]'" in line and "--no-onnx" in line


def test_paper_layout_run_exports_the_17_entries(tmp_path):
    """A run on the paper's observation (--preset paper: no planner state) exports and
    deploys with the 17-D layout, through the same reader."""
    from vkhex.sim import env as vkenv

    cfg = vkenv.default_config()
    cfg.obs.planner_state = False
    run_dir = export.write_random_run(tmp_path / "run", "td3", env_config=cfg)
    bundle = export.make_bundle(run_dir)
    assert bundle["obs_mean"].shape == (layout.OBS_SIZE,)
    onnx_path = export.write_onnx(bundle, tmp_path / "p.onnx")
    dims = onnx.load(str(onnx_path)).graph.input[0].type.tensor_type.shape.dim
    assert [d.dim_param or d.dim_value for d in dims] == ["N", layout.OBS_SIZE]
    errors = export.parity(run_dir, bundle, onnx_path, num=256)
    assert errors["numpy"] <= 1e-5 and errors["onnx"] <= 1e-5
