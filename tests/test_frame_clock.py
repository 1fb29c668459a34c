"""The sender's clock from the frame counter (hil.cycle.frame_clock): drift, jitter, bursts, restarts, gaps."""

from __future__ import annotations

import numpy as np
import pytest

from hil.cycle.frame_clock import ClockSettings, SenderClock

pytestmark = pytest.mark.compute  # nothing here is timed by the wall clock (tests/conftest.py)

MODULUS = 16


def sender(seconds: float, period: float, rng: np.random.Generator, t0: float = 1000.0, jitter: float = 2e-4,
           hold: tuple[float, float] | None = None, ppm: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Sampling times (our clock) and arrivals of a sender at ``period`` (its clock) drifting by ``ppm``; delays:
    exponential scatter of mean ``jitter``, and ``hold`` = (held s, every s): frames held and released together."""
    n = int(seconds / period)
    sampled = t0 + np.arange(n) * period * (1.0 + ppm * 1e-6)
    arrival = sampled + rng.exponential(jitter, n)
    if hold is not None:
        held, every = hold
        phase = (sampled - t0) % every
        inside = phase > every - held
        release = sampled - phase + every
        arrival = np.where(inside, np.maximum(arrival, release), arrival)
    return sampled, arrival


def observe(clock: SenderClock, arrival: np.ndarray, steps: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Feed the frames in arrival order; (sampling times, timed-by-counter flags), in that order."""
    order = np.argsort(arrival, kind="stable")
    steps = np.ones(len(arrival), dtype=int) if steps is None else steps
    out, timed = np.empty(len(arrival)), np.zeros(len(arrival), dtype=bool)
    for k, i in enumerate(order):
        out[k] = clock.observe(float(arrival[i]), None if k == 0 else int(steps[i]))
        timed[k] = clock.timed
    return out, timed


@pytest.mark.parametrize("ppm", [0.0, 100.0, -100.0])
def test_drift_and_jitter_give_the_sampling_time_within_tens_of_microseconds(ppm: float) -> None:
    rng = np.random.default_rng(1)
    sampled, arrival = sender(10.0, 1e-3, rng, ppm=ppm, jitter=3e-4)
    clock = SenderClock()
    t, timed = observe(clock, arrival)
    settled = np.arange(len(t)) > 1000  # after the learning block and a couple of fits
    assert timed[settled].all()
    err = np.abs(t - sampled)[settled]
    by_arrival = np.abs(arrival - sampled)[settled]
    print(f"ppm {ppm:+g}: sampling-time error p99 {np.percentile(err, 99) * 1e6:.1f} µs, "
          f"by arrival {np.percentile(by_arrival, 99) * 1e6:.1f} µs")
    assert np.percentile(err, 99) < 30e-6 and err.max() < 100e-6
    assert np.percentile(by_arrival, 99) > 10 * np.percentile(err, 99)
    assert clock.period == pytest.approx(1e-3 * (1 + ppm * 1e-6), rel=2e-6)


@pytest.mark.parametrize("period", [1e-2, 2e-3])
def test_held_and_released_frames_keep_their_own_times(period: float) -> None:
    """40 ms held every 1.5 s (the relay of the cross-process test): the burst gets the times it was sampled at."""
    rng = np.random.default_rng(2)
    sampled, arrival = sender(8.0, period, rng, jitter=5e-5, hold=(0.04, 1.5))
    clock = SenderClock()
    t, timed = observe(clock, arrival)
    settled = sampled > sampled[0] + 0.5
    late = (arrival - sampled > 0.005) & settled
    assert late.sum() >= 4 * 3  # several bursts, each several frames
    assert timed[settled].all()
    assert np.abs(t - sampled)[settled].max() < 2e-4
    assert clock.relearns == 0


def test_a_sender_restart_relearns_the_clock() -> None:
    rng = np.random.default_rng(3)
    s1, a1 = sender(2.0, 1e-3, rng)
    s2, a2 = sender(2.0, 1e-3, rng, t0=s1[-1] + 0.0123)  # restarted: a new schedule, its counter from 0
    clock = SenderClock()
    t1, _ = observe(clock, a1)
    t2 = np.array([clock.observe(float(a), None if k == 0 else 1) for k, a in enumerate(a2)])
    assert clock.relearns == 1 and clock.timed
    assert np.abs(t2[300:] - s2[300:]).max() < 1e-4  # after one block by arrival: by the counter again
    assert np.abs(t1[500:] - s1[500:]).max() < 1e-4


def test_a_long_gap_relearns_and_lost_frames_are_counted_by_the_step() -> None:
    rng = np.random.default_rng(4)
    sampled, arrival = sender(4.0, 1e-3, rng, jitter=1e-4)
    keep = np.ones(len(sampled), dtype=bool)
    keep[1500:1507] = False  # 7 frames lost: the counter says so (step 8)
    keep[2500:2900] = False  # 0.4 s of silence: more than the counter can count
    idx = np.flatnonzero(keep)
    steps = np.diff(idx, prepend=idx[0] - 1) % MODULUS
    clock = SenderClock()
    t, timed = observe(clock, arrival[idx], steps)
    assert clock.relearns == 1
    err = np.abs(t - sampled[idx])
    assert err[(idx > 600) & (idx < 2500)].max() < 1e-4  # across the short loss: still exact
    assert err[idx > 3200].max() < 1e-4  # re-learnt after the silence (one block timed by arrival)
    assert timed[(idx > 600) & (idx < 2500)].all() and timed[idx > 3200].all()


def test_a_schedule_that_slips_is_relearnt_and_no_schedule_falls_back_to_arrival() -> None:
    rng = np.random.default_rng(5)
    sampled, arrival = sender(4.0, 1e-3, rng, jitter=5e-5)
    slipped = sampled + np.where(np.arange(len(sampled)) >= 2000, 0.01, 0.0)  # the sender's clock 10 ms behind
    clock = SenderClock()
    t, _ = observe(clock, slipped + (arrival - sampled))
    assert clock.relearns == 1
    assert np.abs(t - slipped)[2000 + clock.settings.slip_frames :].max() < 1e-4  # after a few paced late frames
    # no fixed schedule at all (a sender that sends when it gets the CPU): the counter is unusable, arrival it is
    irregular = np.cumsum(rng.uniform(0.2e-3, 1.8e-3, 4000)) + 1000.0
    clock = SenderClock()
    t, timed = observe(clock, irregular)
    assert not timed[-1] and np.array_equal(t[~timed], irregular[~timed])


def test_times_never_go_back_nor_after_the_arrival() -> None:
    rng = np.random.default_rng(6)
    _, arrival = sender(3.0, 2e-3, rng, jitter=1e-3, hold=(0.04, 0.7))
    t, _ = observe(SenderClock(), arrival)
    assert (np.diff(t) >= 0).all() and (t <= np.sort(arrival)).all()


def test_bad_settings_are_refused() -> None:
    with pytest.raises(ValueError, match="positive"):
        ClockSettings(block_s=0.0)
    with pytest.raises(ValueError, match="block_frames"):
        ClockSettings(block_frames=2)
