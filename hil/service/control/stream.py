"""Streamed foot targets, time-parameterised within the HDU limits: a source of desired foot positions that the
controller samples like a trajectory (``at(k)`` for cycle k of the motion), fed with targets between cycles.

Pure. The foot moves on a straight line toward the latest target with bounded speed and acceleration, braking so it
stops on the target (|v| ≤ √(2·a·d)). The bounds come from the HDU limits through EIKNN: for a target the solver's
pose at the foot and at the target, and at a small step toward it, give the HDU travel per metre of foot travel (the
largest of the three HDUs and of the two ends), and the foot may move at ``fraction`` of v_max and a_max divided by
it. A target with a time ``t`` is reached no sooner than that (the limits still cap the speed). When no target came
for ``timeout`` seconds the foot decelerates at the same bound and holds; the next target resumes. A target where
EIKNN finds no in-limit pose (outside the workspace) is rejected and counted; the foot keeps its course.

EIKNN here is the controller's network in its no-preview form: one stateless solve per point (the solver's own
step with no previous pose).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from hil.eiknn import EiknnSolver
from hil.leg.drive import hdu_displacement
from hil.leg.params import LEG, Leg

Array = NDArray[np.float64]
PROBE = 1e-3  # m of foot travel over which the HDU travel per metre is measured
ARRIVED = 1e-6  # m: closer than this and slower than ARRIVED/period, the foot is on the target
GUARD = 0.9  # of v_max and a_max the HDU-space guard keeps to: the cycle's own (rate-limited) solve differs a little


@dataclass
class StreamCounters:
    received: int = 0
    rejected: int = 0
    last_rejection: str = ""
    silences: int = 0


@dataclass
class _Stream:
    name: str = "stream"
    source: str = "stream"
    travel: Array = field(default_factory=lambda: np.array([0.1, 0.1]))  # m: the % error's scale (no path)


class StreamSource:
    """Desired foot positions from streamed targets; the controller's trajectory while in stream mode."""

    streamed = True
    loop = True  # never runs out of samples
    start_theta1 = None  # the path ahead is not known: the policy network starts at its start network's guess
    accel_trim = None  # and is not trimmed (hil.eiknn.trim_search needs the path)

    def __init__(self, start: Array, period: float, solver: EiknnSolver, timeout: float, fraction: float = 0.5,
                 leg: Leg = LEG, counters: StreamCounters | None = None) -> None:  # fmt: skip
        self.period, self.timeout, self.fraction, self.leg = period, timeout, fraction, leg
        self._solver = solver  # stateless use only (reset before every solve)
        self.trajectory = _Stream()
        self.counters = StreamCounters() if counters is None else counters
        self.target: Array | None = None
        self.not_before: float | None = None  # stream time (s) before which the target is not reached
        self.v_cap = self.a_cap = 0.0
        self._last_arrival: float | None = None
        self.silent = False
        self.restart(start)

    def restart(self, start: Array) -> None:
        """Begin again at ``start`` at rest (sample 0 of a new motion); a fresh target is kept."""
        self._start = np.asarray(start, dtype=float).copy()
        self.pos, self.vel = self._start.copy(), np.zeros(2)
        self.not_before = None  # a timed target's clock was the old motion's
        self._k = 0  # the sample self.pos is
        self._samples = {0: self.pos.copy()}
        pose = self._solve(self.pos)
        self._s = pose if pose is not None else np.full(3, np.nan)  # HDU displacements at pos (EIKNN)
        self._v_s = np.zeros(3)  # HDU velocities of the last step

    # ---- the trajectory interface ----------------------------------------------------------------------------
    def preview(self, k: int, offsets: tuple[float, ...]) -> None:
        """A streamed target has no path ahead: a policy network runs in its posture-only form (it says so:
        ``solver.preview_active``)."""
        return None

    def trim(self, k: int) -> float:
        """No trim on a stream (its path is not known ahead)."""
        return 0.0

    @property
    def start(self) -> Array:
        return self._start

    @property
    def samples(self) -> Array:
        return np.array([self._start, self._start])

    def holds(self, k: int) -> bool:
        """Stopped for want of targets (a silent stream): a path may be loaded, arm starts it."""
        return self.silent and not np.any(self.vel)

    def at(self, k: int) -> Array:
        if k < self._k - 2:  # a restart of the motion's clock (a new approach): continue from where it is
            self._k, self._samples = k, {k: self.pos.copy()}
        while self._k < k:
            self._advance()
            self._k += 1
            self._samples[self._k] = self.pos.copy()
            self._samples.pop(self._k - 4, None)
        return self._samples.get(k, self.pos)

    # ---- targets ----------------------------------------------------------------------------------------------
    def offer(self, x: float, y: float, t: float | None, now: float) -> str:
        """A target arrived at ``now`` (s, any clock the caller keeps); '' when taken, else why it was rejected."""
        self.counters.received += 1
        target = np.array([x, y], dtype=float)
        ends = [self.pos, target]
        poses = [self._solve(p) for p in ends]
        if poses[1] is None:
            why = (f"target ({x:.4f}, {y:.4f}) m has no pose within the joint and HDU limits (outside the "
                   "workspace); x forward, y up from the hip, in metres")  # fmt: skip
            self.counters.rejected += 1
            self.counters.last_rejection = why
            return why
        distance = float(np.linalg.norm(target - self.pos))
        gain = 1.0
        if distance > ARRIVED:
            u = (target - self.pos) / distance
            gains = []
            for p, pose in zip(ends, poses, strict=True):
                probe = self._solve(p + PROBE * u) if pose is not None else None
                if pose is not None and probe is not None:
                    gains.append(float(np.max(np.abs(probe - pose))) / PROBE)
            gain = max(gains) if gains else gain
        gain = max(gain, 1e-3)
        self.v_cap = self.fraction * self.leg.limits.v_max / gain
        self.a_cap = self.fraction * self.leg.limits.a_max / gain
        self.target = target
        self.not_before = None if t is None else self._k * self.period + t
        self._last_arrival = now
        if self.silent:
            self.silent = False
        return ""

    def tick(self, now: float) -> bool:
        """Between cycles: True when the stream has just gone silent (longer than the timeout)."""
        if self.silent or self._last_arrival is None or now - self._last_arrival <= self.timeout:
            return False
        self.silent = True
        self.counters.silences += 1
        self.target = None
        return True

    # ---- motion -----------------------------------------------------------------------------------------------
    def _advance(self) -> None:
        T = self.period
        a = self.a_cap if self.a_cap > 0 else self.fraction * self.leg.limits.a_max
        if self.target is None:  # silent: brake at the bound and hold
            speed = float(np.linalg.norm(self.vel))
            self._step(np.zeros(2) if speed <= a * T else self.vel - self.vel / speed * a * T)
            return
        d = self.target - self.pos
        distance = float(np.linalg.norm(d))
        if distance <= ARRIVED and float(np.linalg.norm(self.vel)) * T <= ARRIVED:
            self._step(np.zeros(2), self.target)
            return
        v_cap = self.v_cap
        if self.not_before is not None:
            remaining = self.not_before - self._k * self.period
            if remaining > T:
                v_cap = min(v_cap, 1.875 * distance / remaining)  # a quintic's peak speed over what is left
        speed = min(v_cap, float(np.sqrt(2.0 * a * distance)), distance / T)
        wanted = d / max(distance, 1e-12) * speed
        dv = wanted - self.vel
        step = float(np.linalg.norm(dv))
        if step > a * T:
            dv *= a * T / step
        self._step(self.vel + dv)

    def _step(self, vel: Array, to: Array | None = None) -> None:
        """Move one period at ``vel``, guarded in HDU space: the foot-space bounds come from a linearisation at the
        ends; where EIKNN's poses along the way would need more than v_max or a_max, the step is scaled back."""
        T, limits = self.period, self.leg.limits
        nxt = to if to is not None else self.pos + vel * T
        s_next = self._solve(self.pos, nxt)
        for _ in range(4):
            if s_next is None or not np.all(np.isfinite(self._s)):
                break
            v_s = (s_next - self._s) / T
            over = max(float(np.max(np.abs(v_s))) / (GUARD * limits.v_max),
                       float(np.max(np.abs(v_s - self._v_s))) / (GUARD * limits.a_max * T))  # fmt: skip
            if over <= 1.0:
                break
            vel = self.vel + (vel - self.vel) / over  # less change of velocity
            nxt = self.pos + vel * T
            s_next = self._solve(self.pos, nxt)
        if s_next is not None and np.all(np.isfinite(self._s)):
            self._v_s = (s_next - self._s) / T
        self.pos, self.vel = nxt.copy(), vel
        self._s = s_next if s_next is not None else np.full(3, np.nan)

    def _solve(self, X: Array, X_next: Array | None = None) -> Array | None:
        """EIKNN's HDU displacements at foot X_next coming from X (the network's inputs as the cycle gives them; X
        alone: at rest there), with no previous pose and no preview; None: no in-limit pose."""
        solver = self._solver
        solver.reset()
        X_next = X if X_next is None else X_next
        if solver.is_policy:
            # its stateless answer is the start network, whose posture-only preview is extrapolated from the speed
            # between the two inputs: from a moving pair it jumps with every change of speed (the guard below then
            # brakes the foot to a crawl); at rest it is a smooth function of the position
            X = X_next
        theta, ok, _ = solver.step(X[0], X[1], X_next[0], X_next[1])
        solver.reset()
        return hdu_displacement(theta, self.leg) if ok and np.all(np.isfinite(theta)) else None
