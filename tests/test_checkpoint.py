"""Checkpoint integrity: digests, non-finite refusal, corrupt steps named, skipped and moved.

Pure orbax on small pytrees (no env, no compile): each test takes well under a second.
"""

from __future__ import annotations

import os
import pathlib

import jax.numpy as jnp
import numpy as np
import pytest

from vkhex.learn import checkpoint as ckpt


def _tree(seed: float = 0.0) -> dict:
    rng = np.random.default_rng(int(seed))
    return {
        "w": jnp.asarray(rng.normal(size=(256, 256)).astype(np.float32)),
        "b": jnp.full((7,), seed, jnp.float32),
        "count": jnp.asarray(3, jnp.int32),
    }


def _save(run: pathlib.Path, steps: tuple[int, ...]) -> None:
    c = ckpt.Checkpointer(run, max_to_keep=10)
    try:
        for s in steps:
            c.save(s, _tree(s), _tree(s), wall_seconds=10.0 * s)
    finally:
        c.close()


def _largest_file(step_dir: pathlib.Path, item: str) -> pathlib.Path:
    files = [p for p in (step_dir / item).rglob("*") if p.is_file()]
    return max(files, key=lambda p: p.stat().st_size)


def _scribble(path: pathlib.Path, nbytes: int = 4096) -> None:
    """Overwrites ``nbytes`` random bytes in the middle of ``path``."""
    with open(path, "r+b") as f:
        f.seek(path.stat().st_size // 2)
        f.write(np.random.default_rng(1).bytes(nbytes))


def test_digest_is_of_content_and_shape():
    a = _tree(1)
    assert ckpt.tree_digest(a) == ckpt.tree_digest(_tree(1))
    assert ckpt.tree_digest(a) != ckpt.tree_digest(_tree(2))
    b = dict(a, b=a["b"].reshape(1, 7))
    assert ckpt.tree_digest(a) != ckpt.tree_digest(b)


def test_random_bytes_in_the_newest_step_are_refused_and_the_older_step_restored(tmp_path):
    """Without the digest, orbax restores the scribbled array silently (values ~1e38)."""
    _save(tmp_path, (1, 2))
    _scribble(_largest_file(tmp_path / "checkpoints" / "2", "state"))
    c = ckpt.Checkpointer(tmp_path)
    try:
        step, tree = c.restore("state", _tree())
        assert step == 1
        np.testing.assert_array_equal(np.asarray(tree["w"]), np.asarray(_tree(1)["w"]))
        with pytest.raises(ckpt.CheckpointError, match="step 2: checksum mismatch in 'state'"):
            c.restore("state", _tree(), step=2)
    finally:
        c.close()


def test_quarantine_moves_the_bad_step_so_the_next_save_at_it_works(tmp_path, capsys):
    """A truncated newest step used to be skipped once and then block every save at its
    step (StepAlreadyExistsError); now it is moved to corrupt_checkpoints/."""
    _save(tmp_path, (1, 2))
    big = _largest_file(tmp_path / "checkpoints" / "2", "state")
    os.truncate(big, big.stat().st_size // 3)
    c = ckpt.Checkpointer(tmp_path)
    try:
        step, _ = c.restore("state", _tree(), quarantine=True)
        assert step == 1 and c.steps() == [1]
        assert (tmp_path / "corrupt_checkpoints" / "2").is_dir()
        err = capsys.readouterr().err
        assert "checkpoint step 2" in err and "corrupt_checkpoints" in err
        c.save(2, _tree(2), _tree(2))
        assert c.steps() == [1, 2] and c.restore("state", _tree())[0] == 2
    finally:
        c.close()


def test_all_steps_bad_moves_nothing(tmp_path):
    """If no step restores (e.g. a config that does not match), none is quarantined."""
    _save(tmp_path, (1,))
    c = ckpt.Checkpointer(tmp_path)
    try:
        wrong = {"w": jnp.zeros((3, 3)), "b": jnp.zeros(7), "count": jnp.zeros((), jnp.int32)}
        with pytest.raises(ckpt.CheckpointError) as e:
            c.restore("state", wrong, quarantine=True)
        assert "\n" not in str(e.value)
        assert c.steps() == [1] and not (tmp_path / "corrupt_checkpoints").exists()
    finally:
        c.close()


def test_non_finite_policy_is_never_saved(tmp_path):
    c = ckpt.Checkpointer(tmp_path)
    try:
        bad = dict(_tree(), b=jnp.full((7,), jnp.nan))
        with pytest.raises(ckpt.NonFiniteError, match=r"\['b'\]"):
            c.save(1, _tree(), bad)
        with pytest.raises(ckpt.NonFiniteError):
            c.save(1, _tree(), _tree(), must_be_finite={"critic": jnp.array([jnp.inf])})
        assert c.steps() == []
    finally:
        c.close()


def test_a_nan_policy_saved_before_the_check_is_refused_on_restore(tmp_path):
    """Steps written without digests (older vkhex) are still checked for finite params."""
    import orbax.checkpoint as ocp

    bad = dict(_tree(), b=jnp.full((7,), jnp.nan))
    m = ocp.CheckpointManager(
        tmp_path / "checkpoints",
        options=ocp.CheckpointManagerOptions(create=True),
        item_names=("state", "policy"),
    )
    m.save(
        1,
        args=ocp.args.Composite(
            state=ocp.args.StandardSave(_tree()), policy=ocp.args.StandardSave(bad)
        ),
    )
    m.wait_until_finished()
    m.close()
    c = ckpt.Checkpointer(tmp_path)
    try:
        with pytest.raises(ckpt.CheckpointError, match="non-finite policy values in"):
            c.restore("policy", _tree())
        with pytest.raises(ckpt.CheckpointError, match="non-finite"):
            c.restore("state", _tree())
    finally:
        c.close()


def test_wall_seconds_are_stored_per_step(tmp_path):
    _save(tmp_path, (1, 2))
    c = ckpt.Checkpointer(tmp_path)
    try:
        assert c.wall_seconds(2) == 20.0 and c.wall_seconds(1) == 10.0
    finally:
        c.close()


def test_digest_matches_a_restore_without_target(tmp_path):
    """The policy item is checked from orbax's target-free restore (dicts and lists where
    the saved tree had a flax struct and a tuple): the digest must not change with that."""
    from brax.training.acme import running_statistics

    policy = (running_statistics.init_state(jnp.ones((17,))), {"params": _tree(3)})
    c = ckpt.Checkpointer(tmp_path)
    try:
        c.save(1, _tree(), policy)
        step, state = c.restore("state", _tree())
        assert step == 1
        assert c.restore("policy", policy)[0] == 1
    finally:
        c.close()


def test_digest_survives_a_cast_to_the_templates_dtype(tmp_path):
    """load_policy's template has the normalizer's std_eps as a Python float (float64 in
    orbax's target) where the trainer saved float32: the same values must pass."""
    from brax.training.acme import running_statistics

    saved = running_statistics.init_state(jnp.ones((17,)))
    saved = saved.replace(std_eps=jnp.float32(saved.std_eps))
    c = ckpt.Checkpointer(tmp_path)
    try:
        c.save(1, _tree(), (saved, {"params": _tree(3)}))
        like = (running_statistics.init_state(jnp.ones((17,))), {"params": _tree(3)})
        assert c.restore("policy", like)[0] == 1
    finally:
        c.close()


def test_zero_size_leaves_beside_a_none_field_round_trip(tmp_path):
    """A TrainState saved without its replay buffer (``--no-checkpoint-buffer``: the field
    is None) that also holds zero-size arrays (mjx.Data's ``act`` of a model without
    activations, stored as None): orbax hands such a state back as plain dicts without
    the None entries, which the restore used to refuse ("does not match the expected
    structure": eval.critic_probe on every such run). It is matched by path now."""
    import flax.struct

    @flax.struct.dataclass
    class State:
        params: dict
        data: dict
        buffer: object = None

    state = State(
        params={"w": jnp.arange(3.0), "b": jnp.ones(2)},
        data={"qpos": jnp.arange(4.0), "act": jnp.zeros((0,)), "ten": jnp.zeros((2, 0))},
    )
    c = ckpt.Checkpointer(tmp_path)
    c.save(5, state, {"w": jnp.arange(3.0)})
    like = State(params=state.params, data=state.data)
    step, got = c.restore("state", like)
    c.close()
    assert step == 5 and isinstance(got, State) and got.buffer is None
    np.testing.assert_array_equal(got.params["w"], state.params["w"])
    np.testing.assert_array_equal(got.data["qpos"], state.data["qpos"])
    assert got.data["act"].shape == (0,) and got.data["ten"].shape == (2, 0)
    wrong = State(params={"w": jnp.arange(3.0)}, data=state.data)  # a leaf short
    with pytest.raises(ckpt.CheckpointError):
        ckpt.Checkpointer(tmp_path).restore("state", wrong)


def test_restore_keeps_a_fresh_states_weak_typed_scalars(tmp_path):
    """A fresh init holds weak-typed scalars (Brax's normalizer std_eps is a Python float);
    orbax restores them strongly typed, and a jitted step traced on the restored state
    compiled again instead of reusing the fresh state's program (measured: a resumed SAC
    run compiled train_chunk afresh). The restore gives them back weak-typed, so one
    trace serves both states."""
    import jax

    fresh = {**_tree(1), "eps": jnp.asarray(0.0)}  # weak, as a Python float init leaves it
    assert fresh["eps"].weak_type and not fresh["count"].weak_type
    c = ckpt.Checkpointer(tmp_path)
    try:
        c.save(1, fresh, fresh, wall_seconds=1.0)
        step, got = c.restore("state", jax.eval_shape(lambda: fresh))
    finally:
        c.close()
    assert step == 1 and got["eps"].weak_type and not got["count"].weak_type
    assert got["eps"].dtype == fresh["eps"].dtype and got["count"].dtype == jnp.int32
    traces = []

    @jax.jit
    def f(tree):
        traces.append(1)
        return tree["eps"] + tree["b"]

    f(fresh)
    f(got)
    assert len(traces) == 1
    np.testing.assert_array_equal(np.asarray(f(got)), np.asarray(f(fresh)))
