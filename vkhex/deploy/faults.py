"""Fault handling of the robot runtime: no non-finite or out-of-limit torque, whatever comes in.

Every input of ``Controller`` is checked where it enters, and a bad value is never passed on
(a value is bad when it is not finite or lies outside ``SensorLimits``):

===========  ==========================  ====================================================
kind         checked                     a bad value
===========  ==========================  ====================================================
base_linvel  every policy step (100 Hz;  held elementwise: each bad element keeps its last
base_angvel  ``tick`` checks each        good value; before any good value a safe default:
base_height  reading once)               zero velocity, the stance height, zero command
target_vel   ... and ``set_action``
q, qd        every substep (500 Hz)      held the same way; default the reset pose, zero
action       the policy's action, or     non-finite, or the policy held its own output: the
             ``set_action``'s            last action is kept (the whole vector)
state        every substep               non-finite torque: the substep is not taken (planner
                                         and SMC state not advanced, the previous torque
                                         sent again); every n_substeps substeps the whole
                                         state is checked and, if not finite, the last state
                                         that passed is put back
===========  ==========================  ====================================================

Given finite inputs within the limits every stage of ``vkhex.robot`` gives finite outputs
(``tests/test_faults.py`` shows it stage by stage over wide inputs), so ``state`` is a
backstop that nothing in the current stack trips. The torque is always within +-tau_max.
A wrongly sized input is a wiring bug, not a fault: it raises ValueError.

What a watchdog reads (``Controller.faults``, a ``Monitor``): ``fault`` (True while the
latest check of any kind failed: an input stays faulty until its next good reading),
``counts`` (failed checks per kind since the controller was built; ``reset`` keeps them),
``consecutive`` (failed checks in a row per kind), ``stale_s`` (the longest time any input
has been held, s) and ``status()`` (all of it as plain values, for a log). The policies
(``NumpyPolicy``, ``OnnxPolicy``) carry ``Counters`` of their own (``PolicyGuard``): an
observation row with a non-finite value is not run, and a row whose action is not finite
is not returned; both get the held action instead.

NumPy only. This module is the runtime's one place for fault handling; the controller calls
it at a few marked points (``# faults:``), so its clocking can change (e.g. a policy that
decides every N ticks on the mean of the readings) by calling the same checks on each reading.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Iterable, Mapping
from typing import Any

import numpy as np

from vkhex import constants
from vkhex.robot.kinematics import LegGeometry

TICK_KINDS = ("base_linvel", "base_angvel", "base_height", "target_vel", "action")
SUBSTEP_KINDS = ("q", "qd", "state")
KINDS = TICK_KINDS + SUBSTEP_KINDS
POLICY_KINDS = ("obs", "action")


@dataclasses.dataclass(frozen=True)
class SensorLimits:
    """What a plausible reading is; outside it the reading is held like a non-finite one.

    Generous on purpose: a reading outside these is a sensor, estimator or wiring fault,
    not a hard moment of walking (the 10 kg robot walks at <= 0.6 m/s).
    linvel_max: |base_linvel| per component, m/s. angvel_max: |base_angvel| per component,
    rad/s (35 rad/s is the +-2000 deg/s full scale of common MEMS gyros). height_min /
    height_max: base_height, m (stands at ~0.30). q_margin: rad beyond the joint limits of
    the bundle's geometry (encoder zero error, overshoot). qd_max: |qd|, rad/s (hobby
    servos turn at <= ~7 rad/s unloaded). target_vel_max: |target_vel| per component, m/s.
    """

    linvel_max: float = 10.0
    angvel_max: float = 35.0
    height_min: float = -1.0
    height_max: float = 2.0
    q_margin: float = 0.5
    qd_max: float = 100.0
    target_vel_max: float = 10.0


class Counters:
    """Fault counts of a set of kinds.

    counts[kind]: failed checks (for a batch: failed rows) since construction.
    active[kind]: the latest check of that kind failed. consecutive[kind]: failed checks in
    a row (0 after a good one). periods[kind]: s between checks of that kind (for stale_s).
    """

    def __init__(self, kinds: Iterable[str], periods: Mapping[str, float] | None = None):
        self.kinds = tuple(kinds)
        self.periods = dict(periods or {})
        self.counts = dict.fromkeys(self.kinds, 0)
        self.consecutive = dict.fromkeys(self.kinds, 0)
        self.active = dict.fromkeys(self.kinds, False)

    def record(self, kind: str, failed: int | bool) -> None:
        """One check of ``kind``; failed: whether it failed (or how many rows did)."""
        n = int(failed)
        if n:
            self.counts[kind] += n
            self.consecutive[kind] += 1
            self.active[kind] = True
        elif self.active[kind]:
            self.consecutive[kind] = 0
            self.active[kind] = False

    def clear_active(self) -> None:
        """Forgets the latest checks (counts stay): a fresh start."""
        self.consecutive = dict.fromkeys(self.kinds, 0)
        self.active = dict.fromkeys(self.kinds, False)

    @property
    def fault(self) -> bool:
        """True while the latest check of any kind failed."""
        return any(self.active.values())

    @property
    def stale_s(self) -> float:
        """The longest run of failed checks of any kind, in seconds (0.0 when healthy)."""
        return max((n * self.periods.get(k, 0.0) for k, n in self.consecutive.items()), default=0.0)

    def status(self) -> dict[str, Any]:
        """Plain values: fault, stale_s, active (the failing kinds), counts, consecutive."""
        return {
            "fault": self.fault,
            "stale_s": self.stale_s,
            "active": [k for k in self.kinds if self.active[k]],
            "counts": dict(self.counts),
            "consecutive": dict(self.consecutive),
        }


class Hold:
    """Inputs checked together against [lo, hi] elementwise; a bad element is replaced by
    that element's last good value (NaN and +-inf fail the comparisons whatever the bounds).

    parts: (name, shape, lo, hi) per input; good: name -> last good value, a dict that holds
    of the same names share. One concatenated check for all parts: at 500 Hz every NumPy call
    on an [18] array costs about a microsecond.
    """

    def __init__(
        self, parts: Iterable[tuple[str, tuple[int, ...], Any, Any]], good: dict[str, np.ndarray]
    ):
        parts = tuple(parts)
        self.names = tuple(p[0] for p in parts)
        self.shapes = tuple(p[1] for p in parts)
        self.sizes = tuple(math.prod(shape) for shape in self.shapes)
        ends = np.cumsum(self.sizes)
        self.slices = tuple(slice(e - n, e) for e, n in zip(ends, self.sizes, strict=True))
        self.lo = np.concatenate(
            [
                np.broadcast_to(np.asarray(lo, np.float64), shape).ravel()
                for _, shape, lo, _ in parts
            ]
        )
        self.hi = np.concatenate(
            [
                np.broadcast_to(np.asarray(hi, np.float64), shape).ravel()
                for _, shape, _, hi in parts
            ]
        )
        self.good = good
        self._none_held = [False] * len(parts)
        self._views = [
            (s, None if len(shape) == 1 else shape)
            for s, shape in zip(self.slices, self.shapes, strict=True)
        ]

    def reset(self, name: str, value: Any) -> None:
        """The value of one part held until its first good reading (within its bounds)."""
        i = self.names.index(name)
        value = np.array(value, np.float64).reshape(self.shapes[i])
        lo, hi = self.lo[self.slices[i]], self.hi[self.slices[i]]
        if not np.all((value.ravel() >= lo) & (value.ravel() <= hi)):
            raise ValueError(f"{name}: default {value} is outside its limits [{lo}, {hi}]")
        self.good[name] = value

    def __call__(self, *values: Any) -> tuple[list[np.ndarray], list[bool]]:
        """(the value to use of each part, whether any of its elements was held). Raises
        ValueError on a wrong size."""
        flat = []
        for v, name, size in zip(values, self.names, self.sizes, strict=True):
            a = np.asarray(v, np.float64)
            if a.ndim != 1 or a.size != size:
                if a.size != size:
                    raise ValueError(f"{name}: expected {size} values, got shape {a.shape}")
                a = a.reshape(-1)
            flat.append(a)
        y = np.concatenate(flat)  # a copy: the caller may reuse its buffers
        ok = (y >= self.lo) & (y <= self.hi)
        if _all(ok):
            held = self._none_held
        else:
            prev = np.concatenate([self.good[name].reshape(-1) for name in self.names])
            y = np.where(ok, y, prev)
            held = [not _all(ok[s]) for s in self.slices]
        out = [y[s] if shape is None else y[s].reshape(shape) for s, shape in self._views]
        for name, value in zip(self.names, out, strict=True):
            self.good[name] = value
        return out, held


_all = np.logical_and.reduce  # ndarray.all() costs a Python-level call more
_sum = np.add.reduce


def all_finite(*trees: Any) -> bool:
    """True if every float in the arrays (or NamedTuples / tuples of arrays) is finite."""
    leaves: list[np.ndarray] = []
    for t in trees:
        leaves.extend(a.ravel() for a in t) if isinstance(t, tuple) else leaves.append(t.ravel())
    return bool(_all(np.isfinite(np.concatenate(leaves))))


class Monitor(Counters):
    """The controller's checks (module docstring): holds for every sensor input, the action
    and the torque, and the counters a watchdog reads."""

    def __init__(
        self,
        geometry: LegGeometry,
        tau_max: np.ndarray,
        ctrl_dt: float,
        physics_dt: float,
        limits: SensorLimits | None = None,
    ):
        """tau_max: [18] N·m (check_tau_max); ctrl_dt, physics_dt: the two periods, s."""
        self.tau_max = check_tau_max(tau_max)
        self._tau_lo = -self.tau_max
        self.check_every = max(1, round(ctrl_dt / physics_dt))
        periods = {**dict.fromkeys(TICK_KINDS, ctrl_dt), **dict.fromkeys(SUBSTEP_KINDS, physics_dt)}
        super().__init__(KINDS, periods)
        lim = limits or SensorLimits()
        self.limits = lim
        q_min = np.tile(geometry.q_min, constants.NUM_LEGS) - lim.q_margin
        q_max = np.tile(geometry.q_max, constants.NUM_LEGS) + lim.q_margin
        n = constants.NUM_JOINTS
        bounds = {
            "base_linvel": ((3,), -lim.linvel_max, lim.linvel_max),
            "base_angvel": ((3,), -lim.angvel_max, lim.angvel_max),
            "base_height": ((), lim.height_min, lim.height_max),
            "target_vel": ((3,), -lim.target_vel_max, lim.target_vel_max),
            "q": ((n,), q_min, q_max),
            "qd": ((n,), -lim.qd_max, lim.qd_max),
        }
        self.good: dict[str, np.ndarray] = {}

        def hold(*names: str) -> Hold:
            return Hold([(name, *bounds[name]) for name in names], self.good)

        self.holds = {name: hold(name) for name in bounds}
        self._tick = hold("base_linvel", "base_angvel", "base_height", "target_vel")
        self._joints = hold("q", "qd")

    def reset(self, base_height: float) -> None:
        """Holds back to their defaults (zero velocities and command, this stance height m,
        q zero until ``set_start``); the latest checks forgotten, counts kept."""
        self.clear_active()
        for name, hold in self.holds.items():
            value = base_height if name == "base_height" else np.zeros(hold.shapes[0])
            hold.reset(name, value)
        self._good, self._since_check = (), 0

    def set_start(self, q: np.ndarray, state: tuple[Any, ...]) -> None:
        """The start the controller was reset to: q [18] rad, the pose held until the first
        good joint reading; state, the last good state (see ``substep``)."""
        self.holds["q"].reset("q", q)
        self._good, self._since_check = state, 0

    def check(self, kind: str, x: Any) -> np.ndarray:
        """The value of one input to use (held where bad), the check recorded."""
        (value,), (held,) = self.holds[kind](x)
        self.record(kind, held)
        return value

    def _checks(self, hold: Hold, *values: Any) -> list[np.ndarray]:
        out, held = hold(*values)
        for name, h in zip(hold.names, held, strict=True):
            self.record(name, h)
        return out

    def sensors(self, s: Any) -> Any:
        """A ``Sensors`` with the fields the policy step reads checked (base_linvel,
        base_angvel, base_height, target_vel); q and qd are checked per substep."""
        linvel, angvel, height, target = self._checks(
            self._tick, s.base_linvel, s.base_angvel, s.base_height, s.target_vel
        )
        # dataclasses.replace keeps any other fields a Sensors may carry (100 Hz: its few
        # microseconds do not matter)
        return dataclasses.replace(
            s, base_linvel=linvel, base_angvel=angvel, base_height=float(height), target_vel=target
        )

    def joints(self, q: Any, qd: Any) -> tuple[np.ndarray, np.ndarray]:
        """(q [18] rad, qd [18] rad/s) checked."""
        n = constants.NUM_JOINTS
        if type(q) is np.ndarray and type(qd) is np.ndarray and q.shape == qd.shape == (n,):
            # the 500 Hz path: one copy, one range test, no per-part bookkeeping
            y = np.concatenate((q, qd), dtype=np.float64)
            if _all((y >= self._joints.lo) & (y <= self._joints.hi)):
                q, qd = y[:n], y[n:]
                self.good["q"], self.good["qd"] = q, qd
                if self.active["q"] or self.active["qd"]:
                    self.record("q", False)
                    self.record("qd", False)
                return q, qd
        (q, qd), (held_q, held_qd) = self._joints(q, qd)
        self.record("q", held_q)
        self.record("qd", held_qd)
        return q, qd

    def action(self, action: Any, held: np.ndarray, policy: Any = None) -> np.ndarray:
        """[size] the action to latch: ``held`` (the last action) instead of a non-finite
        one, or of one the policy reports it held itself (its ``faults.fault``)."""
        action = np.array(action, np.float64).reshape(held.shape)
        policy_faults = getattr(policy, "faults", None)
        bad = not np.isfinite(action).all() or bool(getattr(policy_faults, "fault", False))
        self.record("action", bad)
        return held if bad else action

    def substep(
        self, prev: tuple[Any, ...], new: tuple[Any, ...], tau: np.ndarray
    ) -> tuple[tuple[Any, ...], np.ndarray | None]:
        """Whether to take one substep's result. prev, new: the controller state before and
        after it (planner state, SMC state, q_des); tau [18] N·m its torque.

        Returns (the state to keep, the torque to send: tau clipped to +-tau_max, or None to
        send the previous one). A non-finite torque keeps ``prev``; every ``check_every``
        substeps ``new`` is checked whole and, if not finite, the last state that passed
        this check is put back. Records ``state``.
        """
        self._since_check += 1
        if not math.isfinite(_sum(tau)):  # a NaN or inf anywhere makes the sum so
            self.record("state", True)
            return prev, None
        # The stack clips already; clipped here again, the limit holds whatever stack runs.
        tau = np.minimum(np.maximum(tau, self._tau_lo), self.tau_max)
        if self._since_check >= self.check_every:
            self._since_check = 0
            if not all_finite(*new):
                self.record("state", True)
                return self._good, None
            self._good = new
        self.record("state", False)
        return new, tau


def check_tau_max(tau_max: np.ndarray) -> np.ndarray:
    """[18] torque limits, N·m, checked finite and > 0 (ValueError otherwise)."""
    tau_max = np.array(np.broadcast_to(np.asarray(tau_max, np.float64), (constants.NUM_JOINTS,)))
    if not (np.isfinite(tau_max).all() and (tau_max > 0.0).all()):
        raise ValueError(f"tau_max must be finite and > 0 N·m, got {tau_max}")
    return tau_max


class PolicyGuard:
    """What the policies (NumpyPolicy, OnnxPolicy) do with bad inputs and outputs.

    obs [..., obs_size]: a row with a non-finite value is not run (a zero row goes to the
    network in its place) and gets the held action (counted ``obs``); a row whose action
    is not finite (e.g. an overflow on a huge but finite input, or bad weights) gets the
    held action too (counted ``action``). The held action is the last action returned for a
    single observation [obs_size] that was good; zeros before any (batches do not update
    it). ``faults.fault`` tells whether the latest call held anything.
    """

    def __init__(self, action_size: int, dtype: Any = np.float64):
        self.faults = Counters(POLICY_KINDS)
        self.held = np.zeros(action_size, dtype)

    def __call__(self, run: Callable[[np.ndarray], np.ndarray], obs: Any) -> np.ndarray:
        """run: the network, obs [..., obs_size] -> action [..., action_size]; applied to
        obs [..., obs_size] with the checks above."""
        obs = np.asarray(obs)
        if obs.ndim == 1:  # the robot's case, kept to a few NumPy calls
            if not np.isfinite(obs).all():
                return self._held(1, 0)
            action = run(obs)
            if not np.isfinite(action).all():
                return self._held(0, 1)
            self._held(0, 0)
            self.held = np.array(action, self.held.dtype)
            return action
        bad_obs = ~np.isfinite(obs).all(axis=-1)
        if bad_obs.any():
            obs = np.where(bad_obs[..., None], 0.0, obs)
        action = run(obs)
        bad_action = ~np.isfinite(action).all(axis=-1) & ~bad_obs
        self._held(int(bad_obs.sum()), int(bad_action.sum()))
        bad = bad_obs | bad_action
        if bad.any():
            return np.where(bad[..., None], self.held.astype(action.dtype), action)
        return action

    def _held(self, bad_obs: int, bad_action: int) -> np.ndarray:
        self.faults.record("obs", bad_obs)
        self.faults.record("action", bad_action)
        return self.held.copy()
