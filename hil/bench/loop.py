"""The control loop across processes: ``firmware-sim`` and ``hil run`` on python-can ``udp_multicast``.

Both processes run inside a private network namespace made for the run (``ip netns``): its loopback carries the
multicast group, so nothing leaves the machine (udp_multicast would otherwise send out of eth0). Without permission
to create a namespace the loop is not measured at all (:class:`NamespaceError`); there is no fallback to the host
network.

Per rate: the rig at the same frame rate as the control cycle (one displacement frame per cycle); beside it, first,
the bare deadline grid (``python -m hil.service.pacing``: no work, the service's pacing, on the cycle thread's CPU
under the same SCHED_FIFO priority) for as long, then the service armed for ``seconds``, with the figures from its own
``--summary-json`` (:class:`hil.service.runner.TimingStats`). A rate holds when the service's misses exceed the bare
loop's of the same run by less than :data:`hil.service.pacing.MISS_MARGIN_PCT`: what the bare loop misses is the
machine's, whatever the cycle costs.
"""

from __future__ import annotations

import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from hil.service.pacing import MISS_MARGIN_PCT, excess_misses_hold

GROUP = "239.74.0.1"  # IPv4 multicast group inside the namespace (IPv6 over lo does not deliver here)
REALTIME_PRIORITY = 50  # SCHED_FIFO priority of the service's cycle thread in the bench
# The simulated rig stands in for the leg's own controller board: under SCHED_FIFO on the first CPU (the service's
# cycle thread takes the last), so the figures are the service's and not a starved rig's. Without it, at load 4-7
# under `nice -n 10`, the rig delivered 4-12 of its frames in a minute at every rate and every run faulted
# (stale_feedback).
RIG_PRIORITY = 40
# the bare loop beside each run: as long as the run, up to 10 s (10,000 cycles at 1 kHz, 2,000 at 200 Hz: the 0.1 %
# margin is 10 and 2 misses there; longer only lengthens the full bench, three runs per rate)
BARE_MAX_S = 10.0
STARTUP_TIMEOUT_S = 120.0  # a cold numba cache on a loaded 2-core machine takes tens of seconds

# Controller stages (hil.cycle.controller) and the runner's publish, by the names the issue uses.
# "ik" is the whole setpoint (trajectory, EIKNN, drive map); "write" runs from the servo's end to the frames encoded,
# so it holds the lifecycle update too.
STAGE_NAMES = {"read": "receive/decode", "filter": "filter", "estimate_energy": "filter + energy",
               "ik": "setpoint (network)", "servo": "servo", "write": "lifecycle + encode", "energy": "energy",
               "records": "records", "publish": "MCAP + telemetry"}  # fmt: skip


class NamespaceError(Exception):
    """A private network namespace could not be made: the cross-process loop is not measured."""


def _ip(*args: str) -> None:
    proc = subprocess.run(["ip", *args], capture_output=True, text=True)
    if proc.returncode != 0:
        raise NamespaceError(f"`ip {' '.join(args)}` failed: {proc.stderr.strip() or proc.returncode}")


@contextmanager
def private_network(name: str | None = None) -> Iterator[str]:
    """A network namespace (default name: per process) with only ``lo`` up and 239.0.0.0/8 routed to it; deleted
    afterwards."""
    name = name or f"eiknn-bench-{os.getpid()}"
    try:
        _ip("netns", "add", name)
    except FileNotFoundError:
        raise NamespaceError("the `ip` command (iproute2) is not installed") from None
    try:
        _ip("netns", "exec", name, "ip", "link", "set", "lo", "up")
        _ip("netns", "exec", name, "ip", "route", "add", "239.0.0.0/8", "dev", "lo")
        yield name
    finally:
        subprocess.run(["ip", "netns", "del", name], capture_output=True)


def cycle_cpu() -> int:
    """The CPU of the service's cycle thread and of the bare loop: the last (the rig takes the first)."""
    return max(os.sched_getaffinity(0))


def cycle_thread_settings() -> str:
    """The [control] lines that put the service's cycle thread on the last CPU under SCHED_FIFO (the rig takes the
    first, :func:`claim_rig`)."""
    return f"cpu_affinity = [{cycle_cpu()}]\nrealtime_priority = {REALTIME_PRIORITY}\n"


def bare_loop(rate_hz: float, seconds: float) -> dict[str, Any]:
    """The bare deadline grid in its own process, placed as the service's cycle thread: its figures
    (:class:`hil.service.pacing.PacingFigures` and what it got from the OS)."""
    argv = [sys.executable, "-m", "hil.service.pacing", "--rate", f"{rate_hz:g}", "--seconds", f"{seconds:g}",
            "--cpu", str(cycle_cpu()), "--priority", str(REALTIME_PRIORITY)]  # fmt: skip
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=seconds + 60)
    if proc.returncode != 0:
        raise RuntimeError(f"the bare loop at {rate_hz:g} Hz exited {proc.returncode}: {proc.stderr[-600:]}")
    return json.loads(proc.stdout)


def service_config(rate_hz: float, log_dir: Path, zenoh_port: int, trigger: str = "clock") -> str:
    """TOML for ``hil run``: the shipped defaults but on udp_multicast at ``rate_hz``, logging and telemetry on, and
    the cycle thread on the last CPU under SCHED_FIFO (refused and reported where the machine does not allow it)."""
    return (f'[bus]\ninterface = "udp_multicast"\nchannel = "{GROUP}"\n\n'
            # allow_overrun: the bench measures the rates that do not hold too (hil run would refuse to arm there)
            f'[control]\nrate_hz = {rate_hz:g}\narm = true\nallow_overrun = true\ntrigger = "{trigger}"\n'
            f"{cycle_thread_settings()}\n"
            # the same allowance as the shipped 5 ms at 1 kHz: 5 periods of feedback before stale, at any rate
            f"[estimator]\nmax_age_s = {max(0.005, 5.0 / rate_hz):g}\n\n"
            f'[logging]\ndir = "{log_dir}"\nenabled = true\n\n'
            f'[telemetry]\nenabled = true\nlisten = ["tcp/127.0.0.1:{zenoh_port}"]\n')  # fmt: skip


def _in_netns(netns: str, argv: list[str]) -> list[str]:
    return ["ip", "netns", "exec", netns, *argv]


def claim_rig(pid: int, priority: int = RIG_PRIORITY) -> dict[str, Any]:
    """The rig process on the first CPU under SCHED_FIFO: every thread it has now, and those it starts later (they
    inherit both); what it got. The relay of hil.bench.bunching, standing in for a USB-CAN adapter, is claimed the
    same way."""
    cpu, refused = min(os.sched_getaffinity(0)), []
    try:
        tasks = [int(t) for t in os.listdir(f"/proc/{pid}/task")]
    except OSError:  # the rig already ended (its start-up failed: run_rate reports its log)
        tasks = []
    for tid in tasks:
        try:
            os.sched_setaffinity(tid, {cpu})
        except OSError as exc:
            refused.append(f"cpu {cpu}: {exc.strerror}")
        try:
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
        except OSError as exc:
            refused.append(f"SCHED_FIFO {priority}: {exc.strerror}")
    try:
        fifo, cpus = os.sched_getscheduler(pid) == os.SCHED_FIFO, sorted(os.sched_getaffinity(pid))
    except OSError:
        fifo, cpus = False, []
    return {"cpus": cpus, "policy": "fifo" if fifo else "other", "priority": priority if fifo else 0,
            "refused": sorted(set(refused))}  # fmt: skip


def cpu_seconds(pid: int) -> float | None:
    """User + system CPU time of a process so far (s; None once it is gone)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()  # after the command name, which may hold spaces
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")  # utime, stime (fields 14, 15)


def _stop(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(10.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def run_rate(netns: str, rate_hz: float, seconds: float, workdir: Path, trigger: str = "clock") -> dict[str, Any]:
    """One run at ``rate_hz``: the loop entry (see :func:`loop_entry`) plus the raw summary."""
    workdir.mkdir(parents=True, exist_ok=True)
    config = workdir / f"service-{rate_hz:g}.toml"
    config.write_text(service_config(rate_hz, workdir / "logs", 17447, trigger))
    summary_path = workdir / f"summary-{rate_hz:g}.json"
    rig_log = (workdir / f"firmware-{rate_hz:g}.log").open("w+b")
    svc_log = (workdir / f"service-{rate_hz:g}.log").open("w+b")
    py = sys.executable
    rig = subprocess.Popen(_in_netns(netns, [py, "-m", "firmware_sim.main", "--interface", "udp_multicast",
                                             "--channel", GROUP, "--rate", f"{rate_hz:g}",
                                             # its default (5 ms) is 5 periods at 1 kHz: keep 5 periods at any rate
                                             "--command-timeout", f"{max(0.005, 5.0 / rate_hz):g}"]),
                           stdout=rig_log, stderr=subprocess.STDOUT)  # fmt: skip
    try:
        rig_claim = claim_rig(rig.pid)  # `ip netns exec` execs the rig: the same process
        _wait_for(rig, rig_log, b"running on", STARTUP_TIMEOUT_S)
        bare = bare_loop(rate_hz, min(seconds, BARE_MAX_S))  # with the rig running beside it, as the service will
        argv = [py, "-m", "hil.cli", "run", "--config", str(config), "--arm", "--seconds", f"{seconds:g}",
                "--summary-json", str(summary_path), "--log-level", "WARNING"]
        cpu0, wall0 = cpu_seconds(rig.pid), time.monotonic()
        svc = subprocess.run(_in_netns(netns, argv), stdout=svc_log, stderr=subprocess.STDOUT,
                             timeout=STARTUP_TIMEOUT_S + seconds + 30)
        cpu1, wall1 = cpu_seconds(rig.pid), time.monotonic()
        # the simulated rig's share of its CPU while the service started and ran: a real rig's board is not on the
        # controller's machine, this one takes it from the service's two cores
        if cpu0 is not None and cpu1 is not None:
            rig_claim["cpu_pct"] = round(100.0 * (cpu1 - cpu0) / max(wall1 - wall0, 1e-9), 1)
    finally:
        _stop(rig)
        rig_log.close()
    svc_log.seek(0)
    tail = svc_log.read()[-2000:].decode(errors="replace")
    svc_log.close()
    if svc.returncode != 0 or not summary_path.exists():
        raise RuntimeError(f"hil run at {rate_hz:g} Hz exited {svc.returncode}: {tail}")
    summary = json.loads(summary_path.read_text())
    entry = loop_entry(rate_hz, seconds, summary)
    return {**entry, "bare": bare, "excess_miss_pct": round(entry["deadline_miss_pct"] - bare["miss_pct"], 3),
            "trigger": trigger, "rig_realtime": rig_claim, "summary": summary}


def _wait_for(proc: subprocess.Popen[bytes], log: Any, marker: bytes, timeout: float) -> None:
    """Poll the process's log for ``marker`` (the rig prints it once its bus is open)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        log.seek(0)
        if marker in log.read():
            return
        if proc.poll() is not None:
            log.seek(0)
            raise RuntimeError(f"firmware-sim exited {proc.returncode}: {log.read()[-2000:].decode(errors='replace')}")
        time.sleep(0.05)
    raise RuntimeError(f"firmware-sim did not start within {timeout:g} s")


def loop_entry(rate_hz: float, seconds: float, summary: dict[str, Any]) -> dict[str, Any]:
    """The figures of one run, from ``hil run --summary-json``: what ``hil bench --json`` lists under ``loop``."""
    timing = summary["timing"]
    cycles = max(int(timing["cycles"]), 1)

    def pct(d: dict[str, float], keys: tuple[str, ...] = ("p50", "p99", "max")) -> dict[str, float]:
        return {k: round(float(d[k]), 1) for k in keys}

    frames = summary.get("frames", {})
    rejected = summary.get("rejected", {})
    return {
        "rate_hz": rate_hz,
        "achieved_hz": round(cycles / seconds, 1),
        "cycles": cycles,
        "deadline_misses": int(timing["overruns"]),
        "triggered_pct": round(100.0 * timing.get("triggered", 0) / cycles, 1),
        "deadline_miss_pct": round(100.0 * timing["overruns"] / cycles, 3),
        "latency_us": pct(timing["latency_us"]),
        "compute_us": pct(timing["compute_us"], ("p50", "p99")),
        "jitter_us": pct(timing["jitter_us"]),
        "stages_us": {STAGE_NAMES.get(k, k): pct(v, ("p50", "p99")) for k, v in timing["stages_us"].items()},
        "frames_received": frames.get("received"),
        "own_frames_received": rejected.get("unknown_id"),  # udp_multicast delivers each bus its own frames
        "state": summary.get("state_before_stop"),
        "fault": summary.get("fault"),
        "realtime": summary.get("realtime"),  # what the cycle thread got: CPUs, policy, refusals
        "rate_check": summary.get("rate_check"),  # hil run's own start-up verdict on the rate (hil.service.rate_check)
    }


def median_entry(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Repeated runs at one rate folded into one entry: the median of each figure (the machine is shared and
    noisy); the per-run miss percentages stay beside it. State and fault are those of the worst run."""

    def fold(values: list[Any]) -> Any:
        if isinstance(values[0], dict):
            return {k: fold([v[k] for v in values]) for k in values[0] if all(k in v for v in values)}
        if isinstance(values[0], (int, float)) and not isinstance(values[0], bool):
            return round(float(statistics.median(values)), 3)
        return values[0]

    worst = max(runs, key=lambda e: e["deadline_miss_pct"])
    figures = [{k: v for k, v in e.items() if k != "summary"} for e in runs]
    return {**fold(figures), "rate_hz": runs[0]["rate_hz"], "state": worst["state"], "fault": worst["fault"],
            "runs": len(runs), "deadline_miss_pct_runs": [e["deadline_miss_pct"] for e in runs]}  # fmt: skip


def measure_rates(rates: tuple[float, ...], seconds: float, repeats: int = 1,
                  workdir: Path | None = None, trigger: str = "clock") -> list[dict[str, Any]]:  # fmt: skip
    """Every rate ``repeats`` times in one namespace, one run after the other; one median entry per rate."""
    with tempfile.TemporaryDirectory(prefix="eiknn-bench-") as tmp, private_network() as netns:
        where = workdir or Path(tmp)
        out = []
        for rate in rates:
            try:
                out.append(median_entry([run_rate(netns, rate, seconds, where, trigger) for _ in range(repeats)]))
            except (RuntimeError, subprocess.TimeoutExpired) as exc:  # one rate failing keeps the others
                out.append({"rate_hz": rate, "error": str(exc)[-600:]})
        return out


def bare_miss_pct(entry: dict[str, Any]) -> float:
    """The bare loop's misses beside the run (0 where it was not run: then the service's own are judged)."""
    return float((entry.get("bare") or {}).get("miss_pct", 0.0))


def holds(entry: dict[str, Any]) -> bool:
    """The run kept up: its misses exceed the bare loop's by less than the margin, nearly every cycle ran, and no
    fault."""
    if "error" in entry:
        return False
    return (excess_misses_hold(entry["deadline_miss_pct"], bare_miss_pct(entry))
            and entry["achieved_hz"] >= 0.99 * entry["rate_hz"] and entry["fault"] is None)  # fmt: skip


def max_rate(measured: list[dict[str, Any]], seconds: float, refinements: int) -> dict[str, Any]:
    """The highest rate that holds: the best measured one, then bisection towards the first that did not."""
    ok = [e["rate_hz"] for e in measured if holds(e)]
    bad = [e["rate_hz"] for e in measured if not holds(e)]
    lo = max(ok) if ok else None
    hi = min((r for r in bad if lo is None or r > lo), default=None)
    tried: list[dict[str, Any]] = []
    if lo is not None and hi is not None and refinements > 0:
        with tempfile.TemporaryDirectory(prefix="eiknn-bench-") as tmp, private_network() as netns:
            for _ in range(refinements):
                mid = round((lo + hi) / 2 / 10) * 10
                if mid in (lo, hi):
                    break
                try:
                    entry = run_rate(netns, mid, seconds, Path(tmp))
                except (RuntimeError, subprocess.TimeoutExpired) as exc:
                    entry = {"rate_hz": mid, "error": str(exc)[-600:], "achieved_hz": None, "deadline_miss_pct": None}
                tried.append(entry)
                lo, hi = (mid, hi) if holds(entry) else (lo, mid)
    return {"max_rate_hz": lo, "first_failing_hz": hi, "miss_margin_pct": MISS_MARGIN_PCT,
            "refined": [{**{k: e[k] for k in ("rate_hz", "achieved_hz", "deadline_miss_pct")},
                         "bare_miss_pct": (e.get("bare") or {}).get("miss_pct")} for e in tried]}  # fmt: skip
