"""The service under real systemd: what ops/systemd-scenario runs inside the QEMU guest (systemd is PID 1 there).

    python ops/systemd_check.py run OUT      # in the guest, as root: install the unit, drive it, check, print
    python ops/systemd_check.py dropin       # print the drop-in the guest installs (for reading, or verify)
    python ops/systemd_check.py exposure     # the shipped unit's `systemd-analyze security` score (at most 2.5)

It installs ops/eiknn-hil.service unchanged into /etc/systemd/system with one drop-in (:func:`dropin`), the way the
README's lab-PC section does (useradd, the config under /etc/eiknn-hil, enable --now), starts firmware-sim on vcan0
and a candump-like logger of the bus, and then checks, in order: READY reached (active/running, no restart); systemd
applied every line of the unit, the installed unit scores at most MAX_EXPOSURE and its sandbox is on the running
process (seccomp, no capabilities, SCHED_FIFO within LimitRTPRIO); `hil ctl status` answers and `hil ctl arm` moves
the leg (when this checkout has `hil ctl`); a SIGSTOPped service is killed by the watchdog and restarted by
Restart=on-failure; `systemctl stop` leaves a finished MCAP and the null command as the last VALVE_CMD on the bus; the
journal has the lifecycle lines. Each failed check is one line saying what was expected and what was seen; the
evidence (journal, bus log, firmware log, logs) is copied into OUT. Exit 0 only when every check held.
"""

from __future__ import annotations

import functools
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
import tomllib
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
UNIT = "eiknn-hil.service"
CHANNEL = "vcan0"
STATE_DIR = Path("/var/lib/eiknn-hil")  # the unit's StateDirectory= and WorkingDirectory=
CONFIG = Path("/etc/eiknn-hil/hil.toml")  # the unit's ExecStart reads it; the drop-in leaves that path alone
NUMBA_CACHE = STATE_DIR / "numba-cache"  # writable for the service (StateDirectory) under ProtectSystem=strict
ZENOH = "tcp/127.0.0.1:7447"  # the guest's own loopback: nothing else listens there
RATE_HZ = 10.0  # control rate the emulated CPU sustains with the rig beside it (docs/rig.md)
# The guest's interface has no can0: the unit's ExecStartPre brings up the bus it runs on, and its Wants=/After= on
# the can0 device would hold the start until the device job times out (there is no udev in the guest).
CAN0_DEVICE = "sys-subsystem-net-devices-can0.device"

# The service's start under TCG: its imports (scipy.stats, via filterpy, alone takes 4 s of CPU on the host) take
# 1-6 minutes in the guest (the longer when other VMs share the host; on a host that had slowed 5x, a start that
# only failed its bus check took 6.5 min). The unit's TimeoutStartSec (the manager's default, 90 s, for a real PC)
# is raised in the drop-in. Measured: the figures' start_s and stall_to_ready_s. A bound on liveness, not a figure.
START_TIMEOUT_S = 900.0
ARM_TRIES = 4  # hil ctl arm refused for stale feedback: tried again this often
MOVE_WITHIN_S = 30.0  # arm -> a displacement change on the bus
MOVED_M = 1e-3  # a displacement change that counts as motion (the rig's quantum is 1.25 µm)
WATCHDOG_S = 10.0  # the guest's WatchdogSec (the unit ships 2 s): see dropin()
RESTART_WITHIN_S = START_TIMEOUT_S + WATCHDOG_S + 10.0  # SIGSTOP -> the watchdog kill -> RestartSec -> READY again
STOP_WITHIN_S = 10.0  # the unit's TimeoutStopSec is 5 s
# `systemd-analyze security` of the unit at most this (0 best, 10 worst; 8.0 before the sandbox of issue 24)
MAX_EXPOSURE = 2.5
# the guest's cycle thread claims SCHED_FIFO at this priority (within the unit's LimitRTPRIO=, no capability) and
# every CPU for its affinity (a claim that constrains nothing but goes through the system-call filter)
REALTIME_PRIORITY = 1
# what PID 1 logs when it ignores or cannot apply a line of the unit (its parser, the IP firewall, the sandbox)
UNIT_WARNINGS = ("Unknown key", "Unknown section", "Unknown lvalue", "ignoring", "not supported",
                 "configures an IP firewall, but")  # fmt: skip


# ---- what the guest installs -----------------------------------------------------------------------------------
def hidden_by_protect_home(path: Path) -> bool:
    """ProtectHome= hides /home, /root and /run/user."""
    return any(path == p or p in path.parents for p in (Path("/home"), Path("/root"), Path("/run/user")))


def dropin(root: Path = ROOT, python_home: Path | None = None) -> str:
    """The only change to the shipped unit: where the checkout and its venv are, the interface, and what this
    machine needs (the interpreter's folder, numba's cache for the emulated CPU)."""
    python_home = python_home or Path(sys.base_prefix).resolve()
    hidden = [p for p in (root, python_home) if hidden_by_protect_home(p)]
    lines = [
        f"# written by ops/systemd_check.py: the unit run from the checkout {root}",
        "[Service]",
        "# the checkout instead of /opt/eiknn-hil; the guest's bus is vcan0 (a virtual bus has no bitrate)",
        "ExecStartPre=",
        f"ExecStartPre=+{root}/ops/can-up {CHANNEL}",
        "ExecStart=",
        f"ExecStart={root}/.venv/bin/hil run --config {CONFIG}",
        "# numba's cache compiled for the generic x86-64 CPU: the guest's emulated CPU would recompile for minutes",
        f"Environment=NUMBA_CPU_NAME=generic NUMBA_CACHE_DIR={NUMBA_CACHE}",
        "# the emulated CPU starts the service in minutes, not seconds (START_TIMEOUT_S in ops/systemd_check.py)",
        f"TimeoutStartSec={START_TIMEOUT_S:g}s",
        "# a busy host starves the emulated CPU for seconds at a time: with the shipped 2 s the watchdog killed a",
        "# healthy service in the guest (host load 7-9); a SIGSTOPped one is still caught within this",
        f"WatchdogSec={WATCHDOG_S:g}s",
    ]
    if hidden:
        lines += ["# this machine's checkout or interpreter lives where ProtectHome=yes hides it: an empty /home and",
                  "# /root with only these folders in them, read-only",
                  "ProtectHome=tmpfs",
                  "BindReadOnlyPaths=" + " ".join(str(p) for p in hidden)]  # fmt: skip
    return "\n".join(lines) + "\n"


def guest_config(shipped: Path = ROOT / "ops" / "hil.toml") -> str:
    """The lab-PC file (ops/hil.toml) with the VM rig's settings: vcan0, 10 Hz, and ops/rig-scenario's allowances
    for a plant in slow motion (docs/rig.md has the reasons)."""
    config = tomllib.loads(shipped.read_text())
    config["bus"]["channel"] = CHANNEL
    # the staleness limits are wider than the rig scenario's were (0.35 s, 2 periods; it has these now): the guest
    # shares the host with the checks' own processes (hil ctl, systemctl), and a stale_feedback fault came 9 s after
    # start at host load 7-9
    # energy_comparison off: its child processes (the geometric, DLS and DP energies of the path) compete with the
    # start-up's warm-up for the guest's two emulated CPUs (an earlier run's journal: ~66 s between the bus check
    # and the warm-up), at each READY (the first and the one after the watchdog's restart); the comparison itself
    # is tested by the suite and shown by hil demo
    # trim "none": the acceleration trim's search (hil.eiknn.trim_search) takes seconds per second of path on the
    # host and the emulated CPU is far slower still (the start search alone took 44.5 s for a 12 s line in the rig
    # scenario's guest); the unit, its lifecycle and the watchdog are what this scenario proves
    # start "network": the start search's 20 rollouts took 234 s in this guest at host load 14 (2026-12-22), at each
    # start (the first and the watchdog's restart), and the 900 s READY limit ran out; the search is tested on the host
    # allow_overrun: under TCG the cycle's compute is p50 26-29 ms, p99 79-114 ms at 10 Hz with a few overruns
    # (docs/rig.md), so the start-up rate check (hil.service.rate_check) says 10 Hz does not hold in the guest, and
    # would refuse the arm; the scenario proves the unit, not the emulated CPU's speed (the line is in the journal)
    # realtime: the unit's LimitRTPRIO= and system-call filter must let the cycle thread have SCHED_FIFO and its CPUs
    config["control"].update(rate_hz=RATE_HZ, stale_periods=3, approach_speed=0.1, following_error=0.05,
                             stuck_sensor_quanta=0, energy_comparison=False, trim="none", start="network",
                             realtime_priority=REALTIME_PRIORITY,
                             cpu_affinity=sorted(os.sched_getaffinity(0)), allow_overrun=True)  # fmt: skip
    config["estimator"] = {"max_age_s": 1.0, "noise_sigma": 1.0e-4}
    config["trajectory"] = {"kind": "table8", "start": [0.278, -0.758], "end": [0.178, -0.708], "duration": 20.0,
                            "loop": True}  # fmt: skip
    config["telemetry"].update(rate_hz=2.0, listen=[ZENOH])
    return "# written by ops/systemd_check.py from ops/hil.toml\n" + _toml(config)


def _toml(tables: dict[str, dict[str, Any]]) -> str:
    def value(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        return repr(v)

    return "".join(f"\n[{name}]\n" + "".join(f"{k} = {value(v)}\n" for k, v in body.items())
                   for name, body in tables.items())  # fmt: skip


def sh(*args: str, check: bool = True, timeout: float = 60.0) -> subprocess.CompletedProcess[str]:
    try:
        result = subprocess.run(args, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        raise StepError(f"`{' '.join(args)}` did not return within {timeout:g} s") from None
    if check and result.returncode != 0:
        raise StepError(f"`{' '.join(args)}` exited {result.returncode}: {(result.stderr or result.stdout).strip()}")
    return result


class StepError(RuntimeError):
    """A step that later checks depend on failed: the run stops there, with this message."""


def install() -> None:
    """README "Installing on a lab PC", steps 1-3, with the checkout in place of /opt/eiknn-hil."""
    if subprocess.run(["id", "eiknn"], capture_output=True).returncode != 0:
        sh("useradd", "--system", "--home", str(STATE_DIR), "eiknn")
    CONFIG.parent.mkdir(parents=True, exist_ok=True)
    CONFIG.write_text(guest_config())
    unit_dir = Path("/etc/systemd/system")
    shutil.copyfile(ROOT / "ops" / UNIT, unit_dir / UNIT)
    (unit_dir / f"{UNIT}.d").mkdir(exist_ok=True)
    (unit_dir / f"{UNIT}.d" / "checkout.conf").write_text(dropin())
    sh("systemctl", "mask", "--no-reload", CAN0_DEVICE)  # `enable --now` below reloads the manager once
    # the numba kernels the host compiled for the generic CPU, where the service may write (its StateDirectory)
    STATE_DIR.mkdir(parents=True, exist_ok=True)
    source = Path(os.environ["NUMBA_CACHE_DIR"])
    shutil.copytree(source, NUMBA_CACHE, dirs_exist_ok=True)
    sh("chown", "-R", "eiknn:eiknn", str(STATE_DIR))


# ---- the bus, seen from outside the service --------------------------------------------------------------------
@dataclass
class BusLog:
    """A candump-like logger on vcan0: the valve commands and displacements with their arrival times."""

    frames: list[tuple[float, int, bytes]] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)
    listening: threading.Event = field(default_factory=threading.Event)
    error: str = ""

    def start(self) -> None:
        """Returns at once: importing python-can takes seconds in the guest, while the service starts."""
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="candump", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        try:
            import can

            from hil.codec import CODEC, HduDisplacement, ValveCommand

            # the kernel filters: the emulated CPU has no time to spare for frames nobody checks
            ids = [CODEC.layout(t).frame_id for t in (HduDisplacement, ValveCommand)]
            filters = [{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in ids]
            self._bus = can.Bus(interface="socketcan", channel=CHANNEL, can_filters=filters)
            self.listening.set()
            while not self._stop.is_set():
                msg = self._bus.recv(timeout=0.2)
                if msg is not None and not msg.is_error_frame:
                    with self.lock:
                        self.frames.append((time.time(), msg.arbitration_id, bytes(msg.data)))
        except Exception as exc:  # the verdict says the logger died, with its reason
            self.error = f"{type(exc).__name__}: {exc}"

    def stop(self, path: Path) -> None:
        self._stop.set()
        self._thread.join(2.0)
        if self.listening.is_set():
            self._bus.shutdown()
        with self.lock, open(path, "w") as f:
            for t, can_id, data in self.frames:
                f.write(f"({t:.6f}) {CHANNEL} {can_id:03X}#{data.hex().upper()}\n")

    def decoded(self, frame_type: type, since: float = 0.0) -> list[tuple[float, Any]]:
        from hil.codec import CODEC, RejectedFrameError

        frame_id = CODEC.layout(frame_type).frame_id
        with self.lock:
            raw = [(t, d) for t, i, d in self.frames if i == frame_id and t >= since]
        out = []
        for t, data in raw:
            try:
                out.append((t, CODEC.decode(frame_id, data)))
            except RejectedFrameError:
                continue
        return out


# ---- the unit, seen through systemctl and the journal ----------------------------------------------------------
def exposure(*unit: str) -> float:
    """`systemd-analyze security`'s overall exposure (0 best, 10 worst) of a unit file (--offline=true FILE) or of
    a loaded unit (NAME)."""
    out = sh("systemd-analyze", "security", "--no-pager", *unit, check=False).stdout
    for line in reversed(out.splitlines()):
        if "Overall exposure level" in line:
            return float(line.split(":", 1)[1].split()[0])
    raise StepError(f"`systemd-analyze security {' '.join(unit)}` gave no overall exposure: {out.strip()[-300:]}")


def boot_journal() -> str:
    """What PID 1 said this boot (its warnings about a unit's lines are not all under --unit)."""
    return sh("journalctl", "--no-pager", "-b", "-o", "short-monotonic", "_PID=1", check=False).stdout


def unit_warnings(log: str) -> list[str]:
    """PID 1's lines about this unit that say it ignored or could not apply something."""
    return [line.split(": ", 1)[-1] for line in log.splitlines()
            if UNIT in line and any(w in line for w in UNIT_WARNINGS)]  # fmt: skip


def sandbox(pid: int) -> dict[str, Any]:
    """The sandbox as the kernel holds it for the running service: /proc/PID/status, and its threads' policies."""
    fields = dict(line.split(":", 1) for line in Path(f"/proc/{pid}/status").read_text().splitlines() if ":" in line)
    fifo = []
    for stat in Path(f"/proc/{pid}/task").glob("*/stat"):
        after_comm = stat.read_text().rsplit(")", 1)[1].split()  # fields 3.. of proc(5); comm may hold spaces
        rt_priority, policy = int(after_comm[37]), int(after_comm[38])  # fields 40 and 41
        if policy == os.SCHED_FIFO:
            fifo.append(rt_priority)
    return {"no_new_privs": fields["NoNewPrivs"].strip(), "seccomp": fields["Seccomp"].strip(),
            "cap_bnd": fields["CapBnd"].strip(), "cap_eff": fields["CapEff"].strip(),
            "fifo_threads": sorted(fifo)}  # fmt: skip


def show(*props: str) -> dict[str, str]:
    out = sh("systemctl", "show", UNIT, *(f"--property={p}" for p in props)).stdout
    return dict(line.partition("=")[::2] for line in out.splitlines() if "=" in line)


def journal() -> str:
    return sh("journalctl", "--no-pager", "-o", "short-monotonic", f"--unit={UNIT}", check=False).stdout


def wait_until(predicate: Callable[[], bool], timeout: float, poll: float = 1.0) -> float | None:
    """Seconds until predicate() held, or None after timeout."""
    t0 = time.monotonic()
    while True:
        if predicate():
            return time.monotonic() - t0
        if time.monotonic() - t0 > timeout:
            return None
        time.sleep(poll)


@functools.cache
def has_ctl() -> bool:
    """Whether this checkout's `hil` has the `ctl` command (issue 11's control interface)."""
    return subprocess.run([str(ROOT / ".venv/bin/hil"), "ctl", "--help"], capture_output=True).returncode == 0


def ctl(*args: str) -> subprocess.CompletedProcess[str]:
    # --wait: finding the service over Zenoh takes longer than the default 3 s on the emulated CPU
    hil = str(ROOT / ".venv/bin/hil")
    return sh(hil, "ctl", "--connect", ZENOH, "--json", "--wait", "30", *args, check=False, timeout=120.0)


# ---- the run ---------------------------------------------------------------------------------------------------
@dataclass
class Verdict:
    problems: list[str] = field(default_factory=list)
    figures: dict[str, Any] = field(default_factory=dict)
    skipped: list[str] = field(default_factory=list)

    def check(self, ok: bool, what: str, seen: str) -> bool:
        print(f"  {'ok  ' if ok else 'FAIL'} {what}: {seen}", flush=True)
        if not ok:
            self.problems.append(f"{what}: {seen}")
        return ok


def firmware_command() -> list[str]:
    """firmware-sim as in ops/rig-scenario: feedback at 3x the control rate, slow motion when the guest is late."""
    feedback_hz = 3 * RATE_HZ
    return [str(ROOT / ".venv/bin/firmware-sim"), "--interface", "socketcan", "--channel", CHANNEL,
            "--rate", f"{feedback_hz:g}", "--command-timeout", f"{5 / RATE_HZ:g}", "--plant-step", "1e-4",
            "--when-late", "slow", "--tick", f"{1 / feedback_hz - 1e-9:.9f}"]  # fmt: skip


def progress(what: str) -> None:
    uptime = float(Path("/proc/uptime").read_text().split()[0])
    print(f"systemd scenario [{uptime:6.1f} s since boot]: {what}", flush=True)


def run(out: Path) -> int:
    out.mkdir(parents=True, exist_ok=True)
    v = Verdict()
    progress("installing the unit (ops/eiknn-hil.service + drop-in), starting firmware-sim and the bus logger")
    install()
    with open(out / "firmware.log", "w") as firmware_log:
        firmware = subprocess.Popen(firmware_command(), stdout=subprocess.DEVNULL, stderr=firmware_log)
    bus = BusLog()
    bus.start()
    try:
        scenario(v, bus, firmware)
        progress("checks done")
    except StepError as exc:
        v.problems.append(str(exc))
        print(f"  FAIL {exc}", flush=True)
    except Exception as exc:  # a defect of this script: still collect the evidence and say so
        traceback.print_exc()
        v.problems.append(f"systemd_check.py itself failed: {type(exc).__name__}: {exc}")
    finally:
        sh("systemctl", "stop", UNIT, check=False)
        firmware.send_signal(signal.SIGTERM)
        try:
            firmware.wait(10)
        except subprocess.TimeoutExpired:
            firmware.kill()
        bus.stop(out / "bus.log")
        (out / "journal.txt").write_text(journal())
        if (STATE_DIR / "logs").is_dir():
            shutil.copytree(STATE_DIR / "logs", out / "logs", dirs_exist_ok=True)
    print("systemd scenario figures:")
    for key, value in v.figures.items():
        print(f"  {key:<22} {value}")
    for what in v.skipped:
        print(f"  not run: {what}")
    (out / "figures.json").write_text(json.dumps({"figures": v.figures, "problems": v.problems,
                                                  "skipped": v.skipped}, indent=1))  # fmt: skip
    if bus.error:
        v.problems.append(f"the bus logger died: {bus.error}")
    if v.problems:
        print("systemd scenario FAILED:", file=sys.stderr)
        for p in v.problems:
            print(f"  - {p}", file=sys.stderr)
        return 1
    print("systemd scenario passed")
    return 0


def scenario(v: Verdict, bus: BusLog, firmware: subprocess.Popen[bytes]) -> None:
    # 1. READY: for Type=notify, `systemctl start` returns once READY=1 came (or the start failed)
    progress("systemctl enable --now eiknn-hil")
    t0 = time.monotonic()
    start = sh("systemctl", "enable", "--now", UNIT, check=False, timeout=START_TIMEOUT_S + 10)
    v.figures["start_s"] = round(time.monotonic() - t0, 1)
    state = show("ActiveState", "SubState", "NRestarts", "MainPID", "WatchdogUSec", "Result")
    v.figures["watchdog_s"] = (
        int(state.get("WatchdogUSec", "0") or 0) / 1e6
        if state.get("WatchdogUSec", "").isdigit()
        else state.get("WatchdogUSec")
    )
    ok = v.check(start.returncode == 0 and (state["ActiveState"], state["SubState"]) == ("active", "running")
                 and state["NRestarts"] == "0",
                 "READY reached", f"systemctl enable --now exited {start.returncode} in {v.figures['start_s']} s; "
                 f"ActiveState={state['ActiveState']} SubState={state['SubState']} NRestarts={state['NRestarts']}"
                 + (f" ({start.stderr.strip()})" if start.returncode else ""))  # fmt: skip
    if not ok:
        raise StepError("the service never became ready: the journal (journal.txt) says why")
    if firmware.poll() is not None:
        raise StepError(f"firmware-sim exited {firmware.returncode} (firmware.log)")
    first_pid = int(state["MainPID"])
    check_sandbox(v, first_pid)
    if not bus.listening.wait(START_TIMEOUT_S):
        raise StepError(f"the bus logger is not listening on {CHANNEL}: {bus.error or 'still importing python-can'}")

    # 2. the operator's commands, from another process over Zenoh
    if has_ctl():
        progress("hil ctl status, hil ctl arm")
        check_status(v, "hil ctl status answers", "inactive")
        from hil.codec import HduDisplacement, ValveCommand

        armed_at = time.time()
        # a refusal for stale feedback is the service's rule working on a rig the busy host starves: an operator
        # tries again, and so does this check (the refusals are counted in the figures)
        refusals = []
        for _ in range(ARM_TRIES):
            r = ctl("arm")
            reply = _json(r.stdout)
            if r.returncode == 1 and "fresh feedback" in str(reply.get("reason")):
                refusals.append(str(reply.get("reason")))
                time.sleep(2.0)
                continue
            break
        v.figures["arm_refused_stale"] = len(refusals)
        v.check(
            r.returncode == 0 and reply.get("state") == "active",
            "hil ctl arm accepted",
            f"exit {r.returncode}, state after {reply.get('state')!r} (expected active){_err(r)}",
        )

        def displacement_change() -> float:
            frames = bus.decoded(HduDisplacement, since=armed_at)
            if len(frames) < 2:
                return 0.0
            first = frames[0][1].dx
            return max(abs(a - b) for _, f in frames for a, b in zip(f.dx, first, strict=True))

        moved_after = wait_until(lambda: displacement_change() >= MOVED_M, MOVE_WITHIN_S)
        enabled = [f for _, f in bus.decoded(ValveCommand, since=armed_at) if f.enable]
        v.figures["moved_after_arm_s"] = None if moved_after is None else round(moved_after, 1)
        v.check(moved_after is not None and bool(enabled), "hil ctl arm moves the leg",
                f"displacement changed {displacement_change() * 1e3:.2f} mm (need {MOVED_M * 1e3:g}) within "
                f"{MOVE_WITHIN_S:g} s of arm; {len(enabled)} enabled VALVE_CMD frames on the bus")  # fmt: skip
    else:
        v.skipped.append("hil ctl status / arm (this checkout has no `hil ctl`: issue 11 items 1 and 4)")

    # 3. a stalled service: the watchdog kills it, Restart=on-failure starts it again
    state = show("ActiveState", "NRestarts", "MainPID")
    if (state["ActiveState"], state["NRestarts"]) != ("active", "0") or state["MainPID"] != str(first_pid):
        raise StepError(f"the service restarted before the stall test (NRestarts={state['NRestarts']}, "
                        f"MainPID {state['MainPID']}, was {first_pid}): journal.txt says why")  # fmt: skip
    progress(f"SIGSTOP to the service (pid {first_pid})")
    os.kill(first_pid, signal.SIGSTOP)
    stalled_at = time.monotonic()

    def restarted() -> bool:
        s = show("ActiveState", "SubState", "NRestarts", "MainPID")
        return (s["NRestarts"] == "1" and (s["ActiveState"], s["SubState"]) == ("active", "running")
                and s["MainPID"] not in ("0", str(first_pid)))  # fmt: skip

    back = wait_until(restarted, RESTART_WITHIN_S)
    state = show("ActiveState", "SubState", "NRestarts", "MainPID")
    log = journal()
    v.figures["stall_to_ready_s"] = None if back is None else round(back, 1)
    timeout_at = _monotonic_of(log, "Watchdog timeout")
    v.figures["stall_to_watchdog_s"] = None if timeout_at is None else round(timeout_at - stalled_at, 2)
    v.check(back is not None, "a stalled service is restarted",
            f"after SIGSTOP of pid {first_pid}: NRestarts={state['NRestarts']} ActiveState={state['ActiveState']} "
            f"SubState={state['SubState']} MainPID={state['MainPID']} within {RESTART_WITHIN_S:g} s")  # fmt: skip
    v.check(
        "Watchdog timeout" in log and "Failed with result 'watchdog'" in log,
        "the journal says watchdog",
        _lines(log, ("Watchdog timeout", "result 'watchdog'", "Scheduled restart")) or "no watchdog lines",
    )
    if back is None:
        raise StepError("the service did not come back after the watchdog: journal.txt")
    if has_ctl():
        check_status(v, "restarted inactive (hil ctl status)", "inactive")

    # 4. systemctl stop: SIGTERM, the null command last on the bus, the MCAP finished
    progress("systemctl stop eiknn-hil")
    stop_t = time.time()
    t0 = time.monotonic()
    stop = sh("systemctl", "stop", UNIT, check=False, timeout=STOP_WITHIN_S + 10)
    v.figures["stop_s"] = round(time.monotonic() - t0, 2)
    state = show("ActiveState", "Result", "ExecMainStatus", "ExecMainCode")
    v.check(stop.returncode == 0 and state["ActiveState"] == "inactive" and state["Result"] == "success"
            and state["ExecMainStatus"] == "0",
            "systemctl stop is clean", f"exit {stop.returncode} in {v.figures['stop_s']} s; ActiveState="
            f"{state['ActiveState']} Result={state['Result']} ExecMainStatus={state['ExecMainStatus']}")  # fmt: skip
    time.sleep(0.5)  # the logger's last reads
    from hil.codec import ValveCommand

    commands = bus.decoded(ValveCommand)
    last = commands[-1][1] if commands else None
    v.figures["valve_cmd_frames"] = len(commands)
    v.check(last is not None and not last.enable and all(u == 0.0 for u in last.u)
            and commands[-1][0] >= stop_t, "the last VALVE_CMD on the bus is the null command",
            f"last of {len(commands)}: {last} at {commands[-1][0] - stop_t:+.2f} s from stop" if last
            else "no VALVE_CMD frame seen")  # fmt: skip
    check_logs(v)
    log = journal()
    lines = ("running on socketcan:vcan0", "Started", "Stopping", "stopped (", "Deactivated successfully")
    missing = [s for s in lines if s not in log]
    v.check(not missing, "the journal has the lifecycle lines", f"missing {missing}" if missing else _lines(log, lines))


def check_sandbox(v: Verdict, pid: int) -> None:
    """systemd applied every line of the hardened unit, and the service runs under it with what it needs."""
    warnings = unit_warnings(boot_journal())
    v.check(not warnings, "systemd applied every line of the unit", "; ".join(warnings[:4]) or "no warning from PID 1")
    v.figures["exposure"] = exposure(UNIT)  # the installed unit with the drop-in, as the manager loaded it
    v.check(
        v.figures["exposure"] <= MAX_EXPOSURE,
        "the installed unit's exposure",
        f"systemd-analyze security {UNIT}: {v.figures['exposure']} (at most {MAX_EXPOSURE})",
    )
    s = sandbox(pid)
    v.figures["sandbox"] = s
    v.check(s["no_new_privs"] == "1" and s["seccomp"] == "2" and int(s["cap_bnd"], 16) == 0
            and int(s["cap_eff"], 16) == 0, "the sandbox is on the running service",
            f"pid {pid}: NoNewPrivs {s['no_new_privs']}, Seccomp {s['seccomp']} (2: filter), CapBnd {s['cap_bnd']}, "
            f"CapEff {s['cap_eff']}")  # fmt: skip
    refusals = _lines(journal(), ("real-time scheduling:",))
    v.check(s["fifo_threads"] == [REALTIME_PRIORITY] and not refusals, "the cycle thread has SCHED_FIFO and its CPUs",
            f"SCHED_FIFO threads at priorities {s['fifo_threads']} (expected one at {REALTIME_PRIORITY})"
            + (f"; {refusals}" if refusals else "; no refusal in the journal"))  # fmt: skip


def check_status(v: Verdict, what: str, state: str) -> None:
    r = ctl("status")
    seen = _json(r.stdout).get("state")
    v.check(
        r.returncode == 0 and seen == state, what, f"exit {r.returncode}, state {seen!r} (expected {state}){_err(r)}"
    )


def check_logs(v: Verdict, logs: Path = STATE_DIR / "logs") -> None:
    """The instance stopped by systemctl finished its file; the one the watchdog killed was recovered at restart."""
    from mcap.reader import make_reader

    from hil.service.mcap_log import is_finished, read_log

    files = sorted(logs.glob("*.mcap")) if logs.is_dir() else []
    finished = [p for p in files if is_finished(p) and not p.name.endswith(".recovered.mcap")]
    v.figures["log_files"] = sorted(p.name for p in logs.iterdir()) if logs.is_dir() else []
    if not finished:
        v.check(False, "systemctl stop leaves a finished MCAP", f"none among {v.figures['log_files']}")
        return
    newest = max(finished, key=lambda p: p.stat().st_mtime)
    try:
        with open(newest, "rb") as f:
            summary = make_reader(f).get_summary()
        records = read_log(newest)
        seen = f"{newest.name}: no summary"
        if summary is not None:
            messages = sum(summary.statistics.channel_message_counts.values()) if summary.statistics else 0
            seen = (f"{newest.name}: summary with {len(summary.channels)} channels, {messages} messages, "
                    f"{len(records.get('/health', []))} /health records")  # fmt: skip
        v.check(summary is not None and bool(records.get("/health")), "systemctl stop leaves a finished MCAP", seen)
    except Exception as exc:  # any reader error is the verdict, with its text
        v.check(False, "systemctl stop leaves a finished MCAP", f"{newest.name}: {type(exc).__name__}: {exc}")
    recovered = [p for p in files if p.name.endswith(".recovered.mcap")]
    v.check(
        bool(recovered),
        "the killed instance's MCAP was recovered at restart",
        ", ".join(p.name for p in recovered) or f"no .recovered.mcap among {v.figures['log_files']}",
    )


def _json(text: str) -> dict[str, Any]:
    try:
        value = json.loads(text)
    except ValueError:
        return {}
    return value if isinstance(value, dict) else {}


def _err(r: subprocess.CompletedProcess[str]) -> str:
    text = (r.stderr or "").strip().splitlines()
    return f" ({text[-1]})" if r.returncode and text else ""


def _monotonic_of(log: str, needle: str) -> float | None:
    """CLOCK_MONOTONIC of the first journal line with needle (-o short-monotonic: "[  123.456789] host ...")."""
    for line in log.splitlines():
        if needle in line and line.startswith("["):
            try:
                return float(line[1 : line.index("]")])
            except ValueError:
                return None
    return None


def _lines(log: str, needles: tuple[str, ...]) -> str:
    hits = [line.split(": ", 1)[-1] for line in log.splitlines() if any(n in line for n in needles)]
    return "; ".join(hits[:8])


def main(argv: list[str]) -> int:
    if argv == ["dropin"]:
        print(dropin(), end="")
        return 0
    if argv == ["exposure"]:
        score = exposure("--offline=true", str(ROOT / "ops" / UNIT))
        print(f"exposure of ops/{UNIT}: {score} (systemd-analyze security --offline=true; at most {MAX_EXPOSURE})")
        return 0 if score <= MAX_EXPOSURE else 1
    if len(argv) == 2 and argv[0] == "run":
        if Path("/proc/1/comm").read_text().strip() != "systemd":
            print("systemd_check.py run: systemd is not PID 1 here (run it through ops/systemd-scenario)",
                  file=sys.stderr)  # fmt: skip
            return 2
        return run(Path(argv[1]))
    print("usage: systemd_check.py run OUT | systemd_check.py dropin | systemd_check.py exposure", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
