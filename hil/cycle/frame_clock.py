"""When was a periodic sender's frame sampled? From its rolling counter and a learnt map of the sender's clock.

A frame's *arrival* time carries every delay between the sender's sampling and our receive call (a USB-CAN adapter's
latency timer, a relay, a loaded PC); frames held and released together arrive as a burst of "fresh" readings of an
old position, which a filter timed by arrival reads as spikes. The sender samples on its own fixed schedule and
numbers each frame with a rolling counter, so the counter, unwrapped, says *which* period a frame belongs to:

    t_sample(n) = offset + n·period

with ``period`` the sender's period measured on our clock (so the drift between the two clocks is in it). Delays
only ever add, so the line lies under every (n, arrival) point and touches the frames that came on time: it is the
*lower envelope* of arrival − schedule. :class:`SenderClock` learns it online:

- *learning*: over the first block (``block_s``, at least ``block_frames`` frames) the period is the slope of the
  frames' lower convex hull at the block's middle (robust to a stall and its burst inside the block), the offset
  puts the line under all of them; meanwhile frames are timed by their arrival;
- *envelope*: each block keeps its earliest frame (least delay); the line is refitted through the last ``blocks``
  minima (least squares: the drift, or a period learnt wrong at first; taken only when the minima lie on the
  line within ``jump_s``), and any frame earlier than the line lowers it at once;
- *re-learning*: after a sender restart or an unknown counter step, after a silence or an apparent delay longer
  than ``max_delay_s`` (more frames lost than the counter can count, or a jump of the sender's clock) everything
  is learnt again (one block by arrival); the offset alone starts over when a whole block arrived later than the
  line by more than ``jump_s``, or ``slip_frames`` frames in a row did, each at the sender's pace (the sender's
  schedule slipped: the minimum alone would never rise again; held frames come in a burst, not at the pace);
  frames lost beyond the counter's reach (more than its modulus in a row) look like that too, and are caught so;
- *fallback*: while learning, and when the block minima do not lie on a line (scatter above ``jump_s``: the sender
  has no fixed schedule), frames are timed by arrival; :attr:`timed` says which is in use.

A frame is never placed after its arrival nor before the previous frame (the filter's time only moves forward). Pure:
no clock, no I/O; the controller feeds it each displacement frame's arrival and counter step.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from itertools import pairwise

import numpy as np


@dataclass(frozen=True)
class ClockSettings:
    block_s: float = 0.25  # s, one envelope block: long enough to hold an on-time frame whatever the bursts
    block_frames: int = 8  # a block holds at least this many frames (slow senders: a longer block)
    blocks: int = 8  # block minima the line is fitted through: the memory of the envelope (about 2 s)
    max_delay_s: float = 0.25  # s, a longer silence or apparent delay re-learns the offset
    jump_s: float = 0.002  # s, a block (or slip_frames paced frames) this much later than the line: a slip
    slip_frames: int = 4  # consecutive frames later than jump_s, each at the sender's pace (not a burst): a slip

    def __post_init__(self) -> None:
        if not (self.block_s > 0 and self.max_delay_s > 0 and self.jump_s > 0):
            raise ValueError("block_s, max_delay_s and jump_s must be positive")
        if self.block_frames < 4 or self.blocks < 2 or self.slip_frames < 2:
            raise ValueError("block_frames must be >= 4, blocks >= 2 and slip_frames >= 2")


class SenderClock:
    """Sampling times of one periodic sender's frames. ``observe(arrival, step)`` per frame, in arrival order."""

    def __init__(self, settings: ClockSettings = ClockSettings()) -> None:
        self.settings = settings
        self.period: float | None = None  # s per counter step, on our clock
        self.offset = 0.0  # s, t_sample(n) = offset + n·period
        self.relearns = 0  # offsets started over (not counting the first)
        self.timed = False  # the last frame was timed by its counter (else: by its arrival)
        self._n = 0  # unwrapped counter of the last frame
        self._last_arrival: float | None = None
        self._last_t = -np.inf
        self._learning: list[tuple[int, float]] = []
        self._minima: deque[tuple[int, float]] = deque(maxlen=settings.blocks)
        self._block_start: float | None = None  # arrival of the block's first frame
        self._block_count = 0
        self._block_best: tuple[int, float] | None = None  # (n, arrival) of the block's earliest frame
        self._scatter_ok = True  # the block minima lie on a line
        self.delay = 0.0  # s, the last frame's arrival minus its sampling time (0.0 when timed by arrival)
        self._late_run = 0  # consecutive paced frames later than jump_s
        self._late_min = np.inf  # s, the least lateness among them
        self._last_slip: float | None = None  # arrival at the last slip

    def observe(self, arrival: float, step: int | None) -> float:
        """The sampling time (s, our clock) of a frame that arrived at ``arrival``, ``step`` counter periods after
        the previous one (the receiver's counter step; None or 0: unknown, e.g. the first frame or a restart)."""
        s = self.settings
        last = self._last_arrival
        self._last_arrival = arrival if last is None else max(arrival, last)
        if step is None or step <= 0 or last is None or arrival - last > s.max_delay_s:
            return self._restart(arrival, counted=last is not None)
        self._n += step
        n = self._n
        if self.period is None:
            self._learning.append((n, arrival))
            if self._block_full(arrival):
                self._learn()
            return self._by_arrival(arrival)
        line = self.offset + n * self.period
        if arrival - line > s.max_delay_s:  # more lost than the counter can count, or the sender's clock jumped
            return self._restart(arrival)
        if arrival < line:  # earlier than the envelope: the envelope is too high
            self.offset -= line - arrival
            line = arrival
        line = self._slipped(arrival, arrival - last, line)
        self._add_to_block(n, arrival)
        if not self._scatter_ok:
            return self._by_arrival(arrival)
        t = max(min(line, arrival), self._last_t)
        self._last_t, self.timed, self.delay = t, True, arrival - t
        return t

    # ---- pieces --------------------------------------------------------------------------------------------
    def _slipped(self, arrival: float, interval: float, line: float) -> float:
        """Frames that keep coming at the sender's pace but later than the line: the sender's schedule slipped
        behind its counter (a stalled sender that skipped periods without counting them, a sender restarted
        unseen). Held frames are not that: they come in a burst. Returns the (possibly raised) line at this frame."""
        s, period = self.settings, self.period
        assert period is not None
        late = arrival - line
        if late <= s.jump_s or interval < 0.5 * period:
            self._late_run, self._late_min = 0, np.inf
            return line
        self._late_run += 1
        self._late_min = min(self._late_min, late)
        if self._late_run < s.slip_frames:
            return line
        self.offset += self._late_min
        self._slip(arrival)
        self._late_run, self._late_min = 0, np.inf
        return self.offset + self._n * period

    def _slip(self, arrival: float) -> None:
        """The schedule slipped: the envelope starts over. Two slips within the envelope's memory: the sender keeps
        no schedule, and frames are timed by arrival until three clean blocks lie on a line again."""
        s = self.settings
        self.relearns += 1
        self._minima.clear()
        if self._last_slip is not None and arrival - self._last_slip < s.block_s * s.blocks:
            self._scatter_ok = False
        self._last_slip = arrival

    def _by_arrival(self, arrival: float) -> float:
        t = max(arrival, self._last_t)
        self._last_t, self.timed, self.delay = t, False, 0.0
        return t

    def _restart(self, arrival: float, counted: bool = True) -> float:
        """Learn the sender's clock over again from this frame on (a restarted sender may run at another rate);
        meanwhile frames are timed by arrival."""
        self.relearns += counted
        self._n = 0
        self._late_run, self._late_min = 0, np.inf
        self._minima.clear()
        self._block_start, self._block_count, self._block_best = None, 0, None
        self._scatter_ok, self._last_slip = True, None
        self.period = None
        self._learning = [(0, arrival)]
        return self._by_arrival(arrival)

    def _block_full(self, arrival: float) -> bool:
        start = self._learning[0][1] if self.period is None else self._block_start
        count = len(self._learning) if self.period is None else self._block_count
        return start is not None and count >= self.settings.block_frames and arrival - start >= self.settings.block_s

    def _learn(self) -> None:
        """The period from the learning block: the slope of its lower convex hull where the hull spans the block's
        middle (delays only add, so the hull runs through the frames that came on time, under a stall and its
        burst alike); the line under all its frames."""
        pts = self._learning
        hull: list[tuple[int, float]] = []
        n0, a0 = pts[0]
        for n, a in pts:  # monotone chain, lower half; relative to the first point for conditioning
            p = (n - n0, a - a0)
            while len(hull) >= 2:
                (n1, a1), (n2, a2) = hull[-2], hull[-1]
                if (n2 - n1) * (p[1] - a1) - (a2 - a1) * (p[0] - n1) <= 0.0:
                    hull.pop()
                else:
                    break
            hull.append(p)
        middle = 0.5 * (pts[-1][0] - n0)
        period = 0.0
        for (n1, a1), (n2, a2) in pairwise(hull):
            if n1 <= middle <= n2 and n2 > n1:
                period = (a2 - a1) / (n2 - n1)
                break
        if not period > 0.0:  # a degenerate block (all frames at once): learn over the next one
            self._learning = self._learning[-1:]
            return
        n = np.array([q[0] for q in pts], dtype=float)
        a = np.array([q[1] for q in pts])
        self.period = period
        self.offset = float(np.min(a - n * period))
        best = int(np.argmin(a - n * period))
        self._minima.append((int(n[best]), float(a[best])))
        self._learning = []
        self._block_start, self._block_count, self._block_best = None, 0, None

    def _add_to_block(self, n: int, arrival: float) -> None:
        assert self.period is not None
        if self._block_start is None:
            self._block_start, self._block_count, self._block_best = arrival, 0, (n, arrival)
        self._block_count += 1
        best = self._block_best
        if best is None or arrival - n * self.period < best[1] - best[0] * self.period:
            self._block_best = (n, arrival)
        if not self._block_full(arrival):
            return
        n_best, a_best = self._block_best  # type: ignore[misc]
        self._block_start, self._block_count, self._block_best = None, 0, None
        if a_best - (self.offset + n_best * self.period) > self.settings.jump_s:
            # the whole block came late: the sender's schedule slipped; start the envelope over from this block
            self.offset = a_best - n_best * self.period
            self._slip(a_best)
        self._minima.append((n_best, a_best))
        self._fit()

    def _fit(self) -> None:
        """Least squares through the block minima (the drift), then lowered under the earliest (an envelope)."""
        m = len(self._minima)
        if m < 3:
            return
        # centred sums in plain floats: a handful of points, cheaper than numpy and well conditioned although the
        # arrivals are large numbers (monotonic seconds)
        n0, a0 = self._minima[0]
        n_mean = sum(p[0] - n0 for p in self._minima) / m
        a_mean = sum(p[1] - a0 for p in self._minima) / m
        snn = sna = 0.0
        for n, a in self._minima:
            dn, da = n - n0 - n_mean, a - a0 - a_mean
            snn += dn * dn
            sna += dn * da
        if not snn > 0.0 or not sna > 0.0:
            return
        slope = sna / snn
        residual = [(a - a0 - a_mean) - slope * (n - n0 - n_mean) for n, a in self._minima]
        self._scatter_ok = max(abs(r) for r in residual) <= self.settings.jump_s
        if not self._scatter_ok:  # the minima do not lie on a line: no schedule to learn from (timed by arrival)
            return
        self.period = slope
        # the line through the centroid, lowered under the earliest minimum: t(n) = offset + n·period
        self.offset = a0 + a_mean - slope * (n0 + n_mean) + min(residual)
