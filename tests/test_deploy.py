"""The robot runtime (vkhex.deploy) and the one source of the stack below the policy.

The env and the runtime run the same ``vkhex.robot.hierarchy.substep``; what can still differ
is the backend. Parity is checked by construction: the jitted float32 JAX stack (as in the
env) and the float64 NumPy runtime (``deploy.Controller``) get the same long random action
sequence (one action per 10 ms tick, held a few ticks like a policy, saturated at times, a
heading reversal halfway) and the same random joint readings (one per 2 ms substep); foot
targets, joint targets and torques are compared at every substep, and the run must contain
many lift-off latch events and offset slews. With JAX in float64 the two backends agree to
rounding. The runtime also must not import JAX, Flax, Brax, MuJoCo or ml_collections.
"""

from __future__ import annotations

import ast
import json
import operator
import pathlib
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jp
import mujoco
import numpy as np
import pytest

import vkhex
from vkhex import constants, layout
from vkhex import deploy as dp
from vkhex.learn import export
from vkhex.robot import control, gait, hierarchy, mjcf, observation
from vkhex.sim import env as vkenv

TICKS = 1000  # 5000 substeps (10 s, 12.5 gait cycles: ~70 lift-offs)
PACKAGE_DIR = pathlib.Path(vkhex.__file__).parent
FORBIDDEN = ("jax", "jaxlib", "flax", "brax", "mujoco", "optax", "orbax")
# The robot path: the runtime and the stages (vkhex.robot.mjcf, the MJCF reader, is
# used by the env, the exporter and sim2sim, never by the runtime).
ROBOT_PATH = [
    *sorted((PACKAGE_DIR / "deploy").glob("*.py")),
    *sorted((PACKAGE_DIR / "robot").glob("*.py")),
]
ROBOT_PATH = [p for p in ROBOT_PATH if p.name != "mjcf.py"]


def _variant_config(variant: str):
    cfg = vkenv.default_config()
    cfg.initial_gait = "tripod"  # both runs start from the same rhythmic standing start
    if variant == "pd":  # with the paper's "legs" offset basis, to share its compile
        cfg.controller = "pd"
        cfg.gait.offset_basis = "legs"
    elif variant == "live_mean":  # with the other planner options, in one variant
        cfg.gait.live_support_speed = True
        cfg.gait.latch = "mean"
        cfg.gait.duty_basis = "neighbour"
        cfg.gait.offset_basis = "legs"
    elif variant == "prior":  # the gait-prior option, with the paper preset's latching
        cfg.gait.step_residual = 0.05
        cfg.gait.offset_prior = "tripod"
        cfg.gait.offset_basis = "legs"
        cfg.gait.latch = "instant"
    return cfg


@pytest.fixture(scope="module")
def mj_model():
    return mujoco.MjModel.from_xml_path(str(constants.SCENE_XML))


def _inputs(seed: int = 0):
    """Random actions [TICKS, 7] in (-1, 1), commands [TICKS, 3], joint readings."""
    rng = np.random.default_rng(seed)
    # Inside (-1, 1): a saturated offset action under the tripod prior is an offset of
    # exactly 0 or 1/2 cycle, a multiple of dt / T, where a lift-off is an exact tie that
    # each float format breaks its own way (one substep apart).
    actions = rng.uniform(-0.999, 0.999, (TICKS, layout.ACTION_SIZE))
    # Held for a few ticks at a time, like a policy, so that legs latch several values.
    actions = np.repeat(actions[::4], 4, axis=0)[:TICKS]
    angle = rng.uniform(-np.pi, np.pi)
    command = np.tile([0.4 * np.cos(angle), 0.4 * np.sin(angle), 0.0], (TICKS, 1))
    command[TICKS // 2 :, :2] *= -1.0  # a heading change halfway
    stance = np.tile([0.0, np.deg2rad(60.0), np.deg2rad(-154.67)], constants.NUM_LEGS)
    n = TICKS * 5
    q = stance + 0.15 * rng.standard_normal((n, constants.NUM_JOINTS))
    qd = 2.0 * rng.standard_normal((n, constants.NUM_JOINTS))
    return actions, command, q, qd


def _run_jax(cfg, mj_model, actions, command, q, qd):
    """The env's stack (hierarchy.command, hierarchy.substep) jitted as one lax.scan over
    the substeps, in JAX's default float (float32, or float64 under jax.enable_x64)."""
    dt = float(mj_model.opt.timestep)
    h = hierarchy.Hierarchy.from_config(cfg, mjcf.leg_geometry(mj_model), dt, jp)
    tau_max = jp.asarray(mj_model.actuator_ctrlrange[:, 1])
    per_substep = [jp.asarray(np.repeat(x, 5, axis=0)) for x in (actions, command)]

    @jax.jit
    def run(actions, command, q, qd):
        cmd0 = gait.rhythmic_command(cfg.initial_gait, 0.0, jp.array([1.0, 0.0]))
        start = hierarchy.command(h, gait.command_to_action(cmd0, h.gait), command[0])
        gstate, q_des = hierarchy.start(h, start)

        def body(carry, x):
            gstate, cstate, q_prev = carry
            action, target_vel, q, qd = x
            # The env computes the command once per tick; these are the same values.
            gcmd = hierarchy.command(h, action, target_vel)
            s = hierarchy.substep(h, gstate, cstate, q_prev, gcmd, q, qd, tau_max)
            out = {"feet": s.feet, "q_des": s.q_des, "tau": s.tau, "gait": s.gait, "ctrl": s.ctrl}
            out.update(clock=s.gait.clock, offsets=s.gait.offsets)
            return (s.gait, s.ctrl, s.q_des), out

        carry = (gstate, control.smc_init(constants.NUM_JOINTS, jp), q_des)
        return jax.lax.scan(body, carry, (actions, command, q, qd))[1]

    out = run(*per_substep, jp.asarray(q), jp.asarray(qd))
    # Floats to float64 for the comparison; the bool leaves (legs started) stay bool.
    return jax.tree.map(
        lambda x: np.asarray(x, np.float64 if jp.issubdtype(x.dtype, jp.floating) else x.dtype),
        out,
    )


def _run_numpy(cfg, mj_model, actions, command, q, qd, lockstep=None):
    """The robot runtime: deploy.Controller (float64 NumPy) with actions set per tick.

    lockstep: a _run_jax result; the controller then starts every tick from that run's
    state (planner, SMC, q_des), so only one tick of float32 rounding separates them.
    """
    geom = mjcf.leg_geometry(mj_model)
    ctrl = dp.Controller(
        cfg.to_dict(), geom, None, mj_model.actuator_ctrlrange[:, 1], float(mj_model.opt.timestep)
    )
    ctrl.reset(command[0])
    out = {"feet": [], "q_des": [], "tau": [], "clock": [], "offsets": []}
    k = 0
    for t in range(TICKS):
        if lockstep is not None and k > 0:
            at = operator.itemgetter(k - 1)
            ctrl.gait_state = jax.tree.map(at, lockstep["gait"])
            ctrl.smc_state = jax.tree.map(at, lockstep["ctrl"])
            ctrl.q_des = at(lockstep["q_des"])
        ctrl.set_action(actions[t], command[t])
        for _ in range(ctrl.n_substeps):
            ctrl.substep(q[k], qd[k])
            assert ctrl.last.tau.dtype == np.float64
            out["feet"].append(ctrl.last.feet)
            out["q_des"].append(ctrl.last.q_des)
            out["tau"].append(ctrl.last.tau)
            out["clock"].append(ctrl.gait_state.clock)
            out["offsets"].append(ctrl.gait_state.offsets)
            k += 1
    return {key: np.asarray(v) for key, v in out.items()}


@pytest.fixture(scope="module")
def inputs():
    return _inputs()


def _lifts(run) -> np.ndarray:
    """[T - 1, 6] bool: the leg's clock wrapped (a lift-off, where it latches the command)."""
    return run["clock"][1:] < run["clock"][:-1]


def _slewing(run) -> np.ndarray:
    """[T - 1] bool: some realized offset moved toward the command in this substep."""
    return np.any(np.abs(np.diff(run["offsets"], axis=0)) > 1e-9, axis=-1)


def _errors(a, b, keep=None) -> dict[str, float]:
    """Max |a - b| per quantity; keep: optional [T, 6] bool of the (substep, leg) pairs
    compared (every joint of a leg follows its leg)."""
    out = {}
    for k in ("feet", "q_des", "tau", "clock"):
        d = np.abs(a[k] - b[k]).reshape(len(a[k]), constants.NUM_LEGS, -1)
        if keep is not None:
            d = d[keep]
        out[k] = float(np.max(d))
    return out


def _tie_shifted(ref, got, max_events: int = 2) -> np.ndarray:
    """[T, 6] bool of the (substep, leg) pairs to compare between two free-running runs.

    A lift-off whose time the float32 clock's drift (~1e-5 cycles) puts within that drift
    of a substep boundary happens one substep earlier or later in the other run (a tie
    each float format breaks its own way; ~1 % of lift-offs at T = 0.7 s, 350 substeps a
    cycle). Such a leg may then latch another tick's command, so it is left out from the
    shifted lift-off until its second lift-off after it. Asserts that every lift-off of one
    run has one in the other on the same leg within one substep, and that at most
    ``max_events`` are shifted.
    """
    a, b = _lifts(ref), _lifts(got)
    keep = np.ones((len(ref["clock"]), constants.NUM_LEGS), bool)
    shifted = 0
    for leg in range(constants.NUM_LEGS):
        ta, tb = np.flatnonzero(a[:, leg]), np.flatnonzero(b[:, leg])
        assert len(ta) == len(tb), f"leg {leg}: {len(ta)} vs {len(tb)} lift-offs"
        assert np.all(np.abs(ta - tb) <= 1), (
            f"leg {leg}: lift-offs {ta[ta != tb]} vs {tb[ta != tb]}"
        )
        for i in np.flatnonzero(ta != tb):
            shifted += 1
            end = ta[i + 2] + 2 if i + 2 < len(ta) else len(keep)
            keep[min(ta[i], tb[i]) : end, leg] = False
    assert shifted <= max_events, f"{shifted} lift-offs shifted by a substep"
    return keep


@pytest.fixture(scope="module", params=["default", "prior", "live_mean", "pd"])
def float32_runs(request, mj_model, inputs):
    """(variant, the env's float32 stack, the float64 runtime free-running, in lockstep)."""
    cfg = _variant_config(request.param)
    ref = _run_jax(cfg, mj_model, *inputs)
    free = _run_numpy(cfg, mj_model, *inputs)
    lockstep = _run_numpy(cfg, mj_model, *inputs, lockstep=ref)
    return request.param, ref, free, lockstep


def _per_substep(a, b, key: str) -> np.ndarray:
    return np.max(np.abs(a[key] - b[key]), axis=-1)


def test_parity_float32_jax_vs_float64_numpy_per_tick(float32_runs):
    """Every one of the 1000 ticks (latches and slews included), from the same state: the
    float64 runtime gives the float32 env's foot targets, joint targets and torques to
    float32 rounding.

    Measured (4 variants x 3 seeds): feet <= 2.9e-7 m, q_des <= 2.5e-5 rad (medians 3e-8 m,
    2.2e-6 rad: the IK amplifies float32 rounding, most near the folded ankle), tau median
    3e-4 N·m: the SMC turns joint-target differences into torque at ~2000 N·m/rad
    (q̇_des = Δq_des / 2 ms, then eta2 = 60 /s). In at most 2 of 5000 substeps a rounding
    difference flips the SMC's anti-windup switch (|tau_trial| > tau_max) and that torque
    differs by up to 1 N·m.
    """
    variant, ref, _, got = float32_runs
    np.testing.assert_array_equal(_lifts(got), _lifts(ref))
    events = {"lifts": int(_lifts(got).sum()), "slewing_substeps": int(_slewing(got).sum())}
    assert events["lifts"] >= 60 and events["slewing_substeps"] >= 500, events
    err = _errors(ref, got)
    tau = _per_substep(ref, got, "tau")
    med = {k: float(np.median(_per_substep(ref, got, k))) for k in ("feet", "q_des", "tau")}
    print(f"{variant} per tick: float32 vs float64 max {err}, median {med}, {events}")
    assert err["clock"] < 1e-6 and err["feet"] < 1e-6 and med["feet"] < 1e-7
    assert err["q_des"] < 1e-4 and med["q_des"] < 1e-5
    assert med["tau"] < 2e-3 and np.mean(tau > 0.05) <= 1e-3


def test_parity_float32_jax_vs_float64_numpy_free_running(float32_runs):
    """The same 5000 substeps without resynchronizing: the float32 clock drifts by
    ~1e-5 cycles, which moves every target by its speed times that time.

    Both backends lift each leg off at the same substeps, but for the ties of
    ``_tie_shifted`` (a lift-off the drift puts within ~1e-5 cycles of a substep falls one
    substep apart; that leg is compared again from its second lift-off after it).
    Measured (4 variants, T = 0.7 s, 14 cycles): clock 2.8e-5, feet <= 1.0e-4 m, q_des
    <= 5.3e-3 rad; medians q_des 5e-5 rad, tau 4e-3 N·m (SMC); 2 % of the (substep, leg)
    pairs left out after shifted ties. The
    controllers amplify joint-target differences (the SMC as above, and its anti-windup
    switch keeps integrals apart once flipped; PD k_p 480 N·m/rad plus k_d on q̇_des), so
    single torques differ by up to 1.5 N·m.
    """
    variant, ref, got, _ = float32_runs
    keep = _tie_shifted(ref, got)
    np.testing.assert_array_equal(_slewing(got), _slewing(ref))
    err = _errors(ref, got, keep)
    med = {k: float(np.median(_per_substep(ref, got, k))) for k in ("feet", "q_des", "tau")}
    left_out = float(np.mean(~keep))
    print(f"{variant} free-running: float32 vs float64 max {err}, median {med}, {left_out=}")
    assert err["clock"] < 6e-5 and err["feet"] < 2e-4 and left_out < 0.05
    assert err["q_des"] < 1e-2 and med["q_des"] < 1e-4
    assert med["tau"] < 1e-2


def test_parity_float64_jax_vs_numpy(mj_model, inputs):
    """With JAX in float64 the one stack gives the same numbers on both backends."""
    cfg = _variant_config("default")
    with jax.enable_x64(True):
        ref = _run_jax(cfg, mj_model, *inputs)
    got = _run_numpy(cfg, mj_model, *inputs)
    err = _errors(ref, got)
    print("float64 parity", err)
    assert err["clock"] < 1e-12 and err["feet"] < 1e-12
    assert err["q_des"] < 1e-9 and err["tau"] < 1e-7


def _controller(mj_model, cfg, policy=None):
    return dp.Controller(
        cfg.to_dict(),
        mjcf.leg_geometry(mj_model),
        policy,
        mj_model.actuator_ctrlrange[:, 1],
        float(mj_model.opt.timestep),
    )


def _sensors(rng, target=(0.2, 0.1, 0.0)):
    return dp.Sensors(
        base_linvel=rng.standard_normal(3),
        base_angvel=rng.standard_normal(3),
        base_height=0.3 + 0.01 * rng.standard_normal(),
        q=np.zeros(constants.NUM_JOINTS),
        qd=np.zeros(constants.NUM_JOINTS),
        target_vel=np.asarray(target, float),
    )


@pytest.mark.parametrize("planner_state", [False, True])
def test_observation_follows_layout(mj_model, planner_state):
    rng = np.random.default_rng(1)
    cfg = vkenv.default_config()
    cfg.obs.planner_state = planner_state
    ctrl = _controller(mj_model, cfg)
    s = _sensors(rng)
    ctrl.reset(s.target_vel)
    ctrl.set_action(np.linspace(-0.9, 0.9, layout.ACTION_SIZE), s.target_vel)
    parts = {
        "base_linvel": s.base_linvel,
        "base_angvel": s.base_angvel,
        "base_height": [s.base_height],
        "last_action": np.linspace(-0.9, 0.9, layout.ACTION_SIZE),
        "target_vel": s.target_vel,
    }
    if planner_state:
        parts.update(observation.planner_parts(ctrl.gait_state))
    want = np.concatenate([parts[name] for name, _ in layout.obs_layout(planner_state)])
    assert want.shape == (53 if planner_state else 17,)
    np.testing.assert_array_equal(ctrl.observation(s), want)


def test_decision_clock_window_means_and_first_gait(mj_model):
    """The runtime decides as the env steps (vkhex.sim.env.VkHexEnv.step_trace): on the
    first tick after reset, then every decision_ticks ticks, the action held in between;
    the measured parts are the means of the readings since the last decision; the first
    decision's offsets become the standing legs' (initial gait "action")."""
    cfg = vkenv.default_config()
    cfg.initial_gait = "action"
    seen = []
    first = np.array([0.1, -0.5, 0.3, 0.9, -0.2, 0.6, 0.4])

    def policy(obs):
        seen.append(obs.copy())
        return first if len(seen) == 1 else np.tanh(obs[:7])

    ctrl = _controller(mj_model, cfg, policy)
    n = ctrl.decision_ticks
    assert n == vkenv.decision_ticks(cfg) == 70
    rng = np.random.default_rng(2)
    ctrl.reset(np.array([0.2, 0.1, 0.0]))
    readings, actions = [], []
    for _ in range(2 * n + 1):
        s = _sensors(rng)
        readings.append(s)
        actions.append(ctrl.tick(s) and ctrl.last_action.copy())
    assert len(seen) == 3  # ticks 0, n, 2n
    # Held between decisions.
    np.testing.assert_array_equal(actions[0], first)
    np.testing.assert_array_equal(actions[n - 1], first)
    assert not np.array_equal(actions[n], first)
    # The first decision sees the reset reading; the second the mean of readings 1..n.
    sl = layout.slices(ctrl.obs_layout)
    np.testing.assert_allclose(seen[0][sl["base_linvel"]], readings[0].base_linvel)
    mean_v = np.mean([r.base_linvel for r in readings[1 : n + 1]], axis=0)
    np.testing.assert_allclose(seen[1][sl["base_linvel"]], mean_v, atol=1e-12)
    mean_h = np.mean([r.base_height for r in readings[1 : n + 1]])
    np.testing.assert_allclose(seen[1][sl["base_height"]], [mean_h], atol=1e-12)
    np.testing.assert_array_equal(seen[1][sl["last_action"]], first)
    # The standing start took the first action's offsets (clocks moved with them).
    cmd = hierarchy.command(ctrl.hierarchy, first, np.array([0.2, 0.1, 0.0]))
    one = _controller(mj_model, cfg, lambda o: first)
    one.reset(np.array([0.2, 0.1, 0.0]))
    before = one.gait_state.clock.copy()
    one.policy_step(_sensors(rng))
    np.testing.assert_allclose(one.gait_state.offsets[1:], cmd.offsets, atol=1e-12)
    np.testing.assert_allclose(
        one.gait_state.clock[1:], (before[0] + cmd.offsets) % 1.0, atol=1e-12
    )
    assert not one.gait_state.started.any()
    # The paper's config decides on every tick with the last reading.
    paper = vkenv.default_config()
    paper.decision.cycles = None
    paper.obs.window_mean = False
    seen.clear()
    ctrl = _controller(mj_model, paper, lambda o: seen.append(o) or np.zeros(7))
    ctrl.reset(np.zeros(3))
    last = None
    for _ in range(3):
        last = _sensors(rng)
        ctrl.policy_step(last)
    assert len(seen) == 3
    np.testing.assert_array_equal(seen[-1][sl["base_linvel"]], last.base_linvel)


def test_no_forbidden_imports_in_source():
    """No module of the robot path (vkhex.deploy, vkhex.robot but its MJCF reader) imports
    JAX, Flax, Brax or MuJoCo, at any depth, and none reaches outside it but for
    vkhex.constants and vkhex.layout."""
    assert {p.parent.name for p in ROBOT_PATH} == {"deploy", "robot"} and len(ROBOT_PATH) > 8
    for path in ROBOT_PATH:
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module == "vkhex":
                names = [f"vkhex.{a.name}" for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            for name in names:
                assert name.split(".")[0] not in FORBIDDEN, f"{path.name} imports {name}"
                if name.startswith("vkhex"):
                    assert name in ("vkhex.constants", "vkhex.layout") or name.startswith(
                        ("vkhex.deploy", "vkhex.robot")
                    ), f"{path.name}: {name}"
                    assert name != "vkhex.robot.mjcf", f"{path.name} imports the MJCF reader"


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    run = export.write_random_run(tmp_path_factory.mktemp("deploy_run") / "run", "sac")
    bundle = export.make_bundle(run)
    npz = export.write_npz(bundle, run / "export" / "policy.npz")
    export.write_onnx(bundle, run / "export" / "policy.onnx")
    return npz


def test_tick_with_jax_blocked(exported):
    """A fresh interpreter where importing jax/flax/brax/mujoco/ml_collections raises runs
    a tick with both policy runtimes."""
    blocked = (*FORBIDDEN, "ml_collections")
    script = textwrap.dedent(
        f"""
        import importlib.abc, sys
        BLOCKED = {blocked!r}
        class Block(importlib.abc.MetaPathFinder):
            def find_spec(self, name, path=None, target=None):
                if name.split(".")[0] in BLOCKED:
                    raise ImportError(f"blocked: {{name}}")
                return None
        sys.meta_path.insert(0, Block())
        import json
        import numpy as np
        from vkhex import deploy
        bundle = deploy.load_bundle({str(exported)!r})
        out = {{}}
        for name, policy in (("numpy", deploy.NumpyPolicy(bundle)),
                             ("onnx", deploy.OnnxPolicy({str(exported.with_suffix(".onnx"))!r}))):
            ctrl = deploy.Controller.from_bundle(bundle, policy=policy)
            q = ctrl.reset(np.array([0.3, 0.0, 0.0]))
            s = deploy.Sensors(np.zeros(3), np.zeros(3), ctrl.stance_height, q,
                               np.zeros(18), np.array([0.3, 0.0, 0.0]))
            cmd = ctrl.tick(s)
            assert cmd.tau.shape == (ctrl.n_substeps, 18) and np.all(np.isfinite(cmd.tau))
            out[name] = ctrl.last_action.tolist()
        loaded = sorted(m for m in sys.modules if m.split(".")[0] in BLOCKED)
        print(json.dumps({{"loaded": loaded, **out}}))
        """
    )
    root = pathlib.Path(__file__).resolve().parent.parent
    res = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, cwd=root, timeout=120
    )
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert out["loaded"] == []
    np.testing.assert_allclose(out["numpy"], out["onnx"], atol=1e-5)
