"""Bunched feedback across processes: rig, relay and service, the relay holding the rig's frames now and then.

    python -m hil.bench.bunching [--rates 100 500] [--seconds 8] [--timing counter arrival]

Three processes: ``firmware-sim`` in one private network namespace, ``hil run`` in another, and
:mod:`firmware_sim.relay` between them (udp_multicast cross-talks inside one namespace, so each side has its own).
Per rate, the same run with the relay forwarding everything at once and with it holding the rig's frames 40 ms every
1.5 s and releasing them together (what a USB-CAN adapter's latency timer or a loaded PC does). The figure is the
peak *true* foot error while tracking: the rig's ground truth (forward kinematics of the plant's joint angles,
interpolated at each cycle's time) against the desired foot of that cycle, so a stale or bunched reading can neither
hide nor fake an error. Both processes run on this machine's one monotonic clock: the rig reports the monotonic time
of its t = 0, the service logs wall-clock times (converted with this process's wall − monotonic difference).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from hil.bench.loop import (
    GROUP,
    RIG_PRIORITY,
    STARTUP_TIMEOUT_S,
    _in_netns,
    _stop,
    _wait_for,
    claim_rig,
    cycle_thread_settings,
    private_network,
)
from hil.leg.kinematics import foot_position
from hil.service.mcap_log import read_log

HOLD_S, EVERY_S = 0.04, 1.5
SETTLE_S = 0.5  # s of tracking left out at the start (the motion starting from rest)
# The rig and the relay stand in for hardware of their own (the leg's controller board, a USB-CAN adapter): as in
# hil.bench.loop they run under SCHED_FIFO on the first CPU, the relay above the rig (it only forwards), and the
# service's cycle thread on the last, so the figure is the filter's and not three processes' fight over two cores.
# Without it, at 500 Hz on this 2-core machine, the run without holds already faulted (firmware_fault: the service's
# cycles overran 11 % of their deadlines and the rig's command timeout expired).
RELAY_PRIORITY = RIG_PRIORITY + 5


def _config(rate_hz: float, log_dir: Path, timing: str) -> str:
    return (f'[bus]\ninterface = "udp_multicast"\nchannel = "{GROUP}"\n\n'
            f"[control]\nrate_hz = {rate_hz:g}\narm = true\n{cycle_thread_settings()}\n"
            # a 40 ms hold must not make the estimate stale (that would be a fault, not what is measured here)
            f'[estimator]\nmax_age_s = {HOLD_S + 0.02 + 5.0 / rate_hz:g}\ntiming = "{timing}"\n\n'
            f'[logging]\ndir = "{log_dir}"\nenabled = true\n\n[telemetry]\nenabled = false\n')  # fmt: skip


def run_once(rate_hz: float, hold_s: float, seconds: float, workdir: Path, timing: str = "counter") -> dict[str, Any]:
    """One run of rig, relay and service; the peak true foot error while tracking (mm) and the service's health."""
    workdir.mkdir(parents=True, exist_ok=True)
    tag = f"{rate_hz:g}-{hold_s:g}-{timing}"
    config = workdir / f"service-{tag}.toml"
    logs = workdir / f"logs-{tag}"
    config.write_text(_config(rate_hz, logs, timing))
    truth, summary_path = workdir / f"truth-{tag}.json", workdir / f"summary-{tag}.json"
    py, pid = sys.executable, os.getpid()
    with private_network(f"eiknn-relay-{pid}-rig") as rig_ns, private_network(f"eiknn-relay-{pid}-svc") as svc_ns:
        rig_log = (workdir / f"firmware-{tag}.log").open("w+b")
        relay_log = (workdir / f"relay-{tag}.log").open("w+b")
        svc_log = (workdir / f"service-{tag}.log").open("w+b")
        rig = subprocess.Popen(_in_netns(rig_ns, [py, "-m", "firmware_sim.main", "--interface", "udp_multicast",
                                                  "--channel", GROUP, "--rate", f"{rate_hz:g}",
                                                  "--command-timeout", f"{max(0.005, 5.0 / rate_hz):g}",
                                                  # a 100 µs plant step: the rig keeps real time on a loaded
                                                  # 2-core machine (both runs alike)
                                                  "--plant-step", "1e-4", "--truth-out", str(truth)]),
                               stdout=rig_log, stderr=subprocess.STDOUT)  # fmt: skip
        relay = subprocess.Popen([py, "-m", "firmware_sim.relay", "--rig-netns", rig_ns, "--service-netns", svc_ns,
                                  "--channel", GROUP, "--hold", f"{hold_s:g}", "--every", f"{EVERY_S:g}"],
                                 stdout=relay_log, stderr=subprocess.STDOUT)  # fmt: skip
        try:
            claim_rig(rig.pid)
            _wait_for(rig, rig_log, b"running on", STARTUP_TIMEOUT_S)
            _wait_for(relay, relay_log, b"relaying", STARTUP_TIMEOUT_S)
            claim_rig(relay.pid, RELAY_PRIORITY)  # both forwarding threads are running by now
            argv = [py, "-m", "hil.cli", "run", "--config", str(config), "--arm", "--seconds", f"{seconds:g}",
                    "--summary-json", str(summary_path), "--log-level", "WARNING"]
            svc = subprocess.run(_in_netns(svc_ns, argv), stdout=svc_log, stderr=subprocess.STDOUT,
                                 timeout=STARTUP_TIMEOUT_S + seconds + 30)  # fmt: skip
        finally:
            _stop(relay)
            _stop(rig)
        svc_log.seek(0)
        tail = svc_log.read()[-2000:].decode(errors="replace")
        relay_log.seek(0)
        relayed = relay_log.read().decode(errors="replace").strip().splitlines()[-1:]
        for f in (rig_log, relay_log, svc_log):
            f.close()
    if svc.returncode != 0 or not summary_path.exists():
        raise RuntimeError(f"hil run at {rate_hz:g} Hz exited {svc.returncode}: {tail}")
    summary = json.loads(summary_path.read_text())
    try:
        tracking = _tracking(read_log(summary["mcap"][0]), json.loads(truth.read_text()))
    except RuntimeError as exc:  # say why: usually a fault before the motion began (a loaded machine)
        raise RuntimeError(f"{rate_hz:g} Hz, hold {hold_s:g} s: {exc}; the service ended in "
                           f"{summary['state_before_stop']} (fault {summary['fault']}), the rig at real-time factor "
                           f"{json.loads(truth.read_text())['loop']['realtime_factor']:.2f}") from None
    return {"rate_hz": rate_hz, "hold_s": hold_s, "timing": timing, "relay": relayed[0] if relayed else "",
            "fault": summary["fault"], "state": summary["state_before_stop"], **tracking}


def _tracking(log: dict[str, list[tuple[int, dict[str, Any]]]], truth: dict[str, Any]) -> dict[str, Any]:
    """Peak and RMS of |desired − true foot| over the tracked cycles, and the health counters at the end."""
    wall_minus_monotonic = time.time() - time.monotonic()
    origin = truth["loop"]["monotonic_origin_s"]
    rows = truth["series"]
    t_rig = np.array([r["t"] for r in rows])
    foot = foot_position(np.array([r["theta"] for r in rows]))
    state = {r["cycle"]: r["state"] for _, r in log["/health"]}
    tracked = [(ns / 1e9 - wall_minus_monotonic - origin, r) for ns, r in log["/foot"]
               if r["tracking"] and state.get(r["cycle"]) == "active"]  # fmt: skip
    if not tracked:
        raise RuntimeError("no cycle tracked the trajectory")
    t0 = tracked[0][0] + SETTLE_S
    t = np.array([t for t, _ in tracked if t >= t0])
    desired = np.array([r["desired"] for tt, r in tracked if tt >= t0])
    true = np.stack([np.interp(t, t_rig, foot[:, i]) for i in range(2)], axis=1)
    error = np.linalg.norm(desired - true, axis=1)
    last = log["/health"][-1][1]
    timings = [r.get("frame_timing") for _, r in log["/health"] if state.get(r["cycle"]) == "active"]
    return {"tracked_s": round(float(t[-1] - t[0]), 2), "peak_error_mm": round(float(error.max()) * 1e3, 2),
            "rms_error_mm": round(float(np.sqrt(np.mean(error**2))) * 1e3, 2),
            "spikes_rejected": last["spikes_rejected"], "lost_frames": last["rejected"].get("lost_frames"),
            "counter_timed_pct": round(100.0 * timings.count("counter") / max(len(timings), 1), 1)}  # fmt: skip


def compare(rate_hz: float, seconds: float, workdir: Path, timing: str = "counter") -> dict[str, Any]:
    """The run without holds and the run with them, and the rise of the peak error (mm)."""
    plain = run_once(rate_hz, 0.0, seconds, workdir, timing)
    held = run_once(rate_hz, HOLD_S, seconds, workdir, timing)
    return {"rate_hz": rate_hz, "timing": timing, "plain": plain, "held": held,
            "rise_mm": round(held["peak_error_mm"] - plain["peak_error_mm"], 2)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m hil.bench.bunching", description=__doc__.split("\n")[0])
    p.add_argument("--rates", type=float, nargs="+", default=[100.0, 500.0])
    p.add_argument("--seconds", type=float, default=8.0, help="s of each service run (approach included)")
    p.add_argument("--timing", nargs="+", default=["counter", "arrival"], choices=("counter", "arrival"))
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="eiknn-bunching-") as tmp:
        for timing in args.timing:
            for rate in args.rates:
                r = compare(rate, args.seconds, Path(tmp), timing)
                for name in ("plain", "held"):
                    e = r[name]
                    print(f"{rate:g} Hz, timed by {timing}, {name:5s}: peak {e['peak_error_mm']:.2f} mm, "
                          f"rms {e['rms_error_mm']:.2f} mm, spikes {e['spikes_rejected']}, "
                          f"counter-timed {e['counter_timed_pct']} %, fault {e['fault']}, {e['relay']}", flush=True)
                print(f"{rate:g} Hz, timed by {timing}: the holds raise the peak by {r['rise_mm']:+.2f} mm", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
