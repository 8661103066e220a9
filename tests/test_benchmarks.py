"""The throughput benchmark's machinery: retrace detection, rates, and a slow smoke run."""

import math
import pathlib
import subprocess

import jax
import jax.numpy as jp
import pytest

from benchmarks import env_throughput as bench


def test_warm_accepts_a_fixed_point_signature():
    f = jax.jit(lambda x: x * 2.0)
    args, info = bench._warm(f, lambda out: (out,), (jp.ones(3, jp.float32),))
    assert info["cache_size"] == 1
    assert info["compile_s"] > 0.0
    assert info["first_call_s"] >= info["xla_compile_s"]
    assert args[0].shape == (3,)


def test_warm_rejects_a_second_compile():
    # int32 in, float32 out: the second warm-up call sees a new dtype and recompiles,
    # the failure mode of a step whose state differs from reset's.
    f = jax.jit(lambda x: x / 2)
    with pytest.raises(AssertionError, match="compiled 2 times"):
        bench._warm(f, lambda out: (out,), (jp.ones(3, jp.int32),))


def test_rates_use_the_median_call():
    r = bench._rates([0.5, 0.1, 0.2], batch=4, unroll=10, substeps=5)
    assert r["call_s_median"] == 0.2
    assert math.isclose(r["env_steps_per_s"], 4 * 10 / 0.2)
    assert math.isclose(r["ticks_per_s"], r["env_steps_per_s"])
    assert math.isclose(r["physics_steps_per_s"], 5 * 4 * 10 / 0.2)


def test_rates_count_every_tick_of_a_decision():
    r = bench._rates([0.2], batch=4, unroll=10, substeps=5, ticks=35)
    assert math.isclose(r["env_steps_per_s"], 4 * 10 / 0.2)
    assert math.isclose(r["ticks_per_s"], 35 * 4 * 10 / 0.2)
    assert math.isclose(r["physics_steps_per_s"], 5 * 35 * 4 * 10 / 0.2)


@pytest.mark.slow
def test_smoke_run():
    result = bench.run_benchmark(batch_sizes=(2,), steps=2, unroll=2)
    (r,) = result["results"]
    c = result["config"]
    assert r["batch"] == 2 and r["timed_env_steps"] == 2 * 2
    # An env step is a decision of the default config's ticks (one 0.7 s gait cycle).
    assert c["ticks_per_step"] == 70 and c["decision_seconds"] == 70 * c["ctrl_dt"]
    for part in ("env", "bare"):
        assert r[part]["cache_size"] == 1 == r[part]["cache_size_after_timing"]
        assert math.isfinite(r[part]["physics_steps_per_s"]) and r[part]["physics_steps_per_s"] > 0
        assert math.isclose(
            r[part]["physics_steps_per_s"],
            r[part]["env_steps_per_s"] * c["ticks_per_step"] * c["substeps"],
        )
    assert r["reset"]["cache_size"] == 1
    ratio = r["bare"]["physics_steps_per_s"] / r["env"]["physics_steps_per_s"]
    assert math.isclose(r["overhead_ratio"], ratio)
    assert "| 2 |" in bench.format_table(result)


def test_physics_variants_load_with_their_settings():
    """Each variant of benchmarks.physics_settings is the committed model with only its
    <option> changed, and vkhex.constants points at it inside use_variant only."""
    import mujoco

    from benchmarks import physics_settings as ps
    from vkhex import constants

    committed = mujoco.MjModel.from_xml_path(str(constants.SCENE_XML))
    before = constants.SCENE_XML
    with ps.use_variant("dt2.5ms_euler_iter2_ls6"):
        m = mujoco.MjModel.from_xml_path(str(constants.SCENE_XML))
        assert constants.SCENE_XML != before
    assert constants.SCENE_XML == before
    assert m.opt.timestep == 0.0025 and m.opt.iterations == 2 and m.opt.ls_iterations == 6
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_EULER
    assert (m.nv, m.ngeom, m.nu) == (committed.nv, committed.ngeom, committed.nu)
    assert float(m.body_mass.sum()) == float(committed.body_mass.sum())
    # The file holds Euler + Newton 2 / 6 ("committed"); "before" is the earlier 4 / 8.
    with ps.use_variant("committed"):
        same = mujoco.MjModel.from_xml_path(str(constants.SCENE_XML))
    for field in ("timestep", "iterations", "ls_iterations", "integrator", "cone",
                  "disableflags"):  # fmt: skip
        assert getattr(same.opt, field) == getattr(committed.opt, field), field
    with ps.use_variant("before"):
        before = mujoco.MjModel.from_xml_path(str(constants.SCENE_XML))
    assert (before.opt.iterations, before.opt.ls_iterations) == (4, 8)
    assert before.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    with ps.use_variant("notorso"):
        free = mujoco.MjModel.from_xml_path(str(constants.SCENE_XML))
    assert free.geom_conaffinity[free.geom("torso").id] == 0


def test_go1_mode_says_how_to_set_it_up(monkeypatch):
    import builtins

    real = builtins.__import__

    def no_playground(name, *a, **k):
        if name.startswith("mujoco_playground"):
            raise ImportError(name)
        return real(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", no_playground)
    with pytest.raises(SystemExit, match="go1_venv.sh"):
        bench.load_go1()


BENCHMARKS = pathlib.Path(__file__).resolve().parent.parent / "benchmarks"


@pytest.mark.parametrize("script", sorted(p.name for p in BENCHMARKS.glob("*.sh")))
def test_gpu_scripts_parse(script):
    """The device-machine scripts cannot be run here; bash at least parses each one."""
    path = BENCHMARKS / script
    proc = subprocess.run(["bash", "-n", str(path)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr


def test_startup_finds_ppos_training_epoch_with_and_without_evaluations():
    """benchmarks.startup stops at the training function's compile: for PPO the second
    pmapped "_fun" (the first is the training envs' reset), whether or not the preset's
    evaluation compiles ("reset", "generate_eval_unroll") come between them."""
    from benchmarks import startup

    def rows(*names):
        return [{"fun": f"jit({n})", "phase": "xla", "t": float(i)} for i, n in enumerate(names)]

    evaluating = rows("_uniform", "_fun", "reset", "generate_eval_unroll", "_fun")
    plain = rows("randomize_one", "_fun", "_fun")
    for log in (evaluating, plain):
        found = startup._training_compiled(log, startup.TRAIN_FN["ppo"])
        assert [r["t"] for r in found] == [log[-1]["t"]]
    assert startup._training_compiled(rows("_fun", "reset"), startup.TRAIN_FN["ppo"]) == []
    chunk = rows("init_fn", "evaluate", "train_chunk")
    assert startup._training_compiled(chunk, startup.TRAIN_FN["sac"]) == chunk[-1:]
