"""``firmware-sim``: the simulated rig as its own process on any python-can bus, paced in real time.

    firmware-sim --interface socketcan --channel vcan0 [--rate 1000] [--faults FILE] [--seed N] [--duration S]
                 [--truth-out FILE.json] [--plant-step S] [--when-late skip|slow]

Absolute deadlines (next += period; an overrun is counted and the schedule skips ahead rather than bursting, or,
with ``--when-late slow``, the rig's clock falls behind the wall clock: slow motion on a CPU too slow for real time,
such as the emulated one of ops/vcan-vm). Frames are handled as they arrive while waiting for the next deadline.
A failing bus (an interface taken down) is survived: one line on stderr when it fails and one when it is back;
the rig keeps simulating meanwhile. SIGTERM/SIGINT stop it cleanly: the bus is
shut down and the truth file written. Exit 0 on a clean stop, 2 on bad arguments, a bad fault file or a missing
CAN interface.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path

import can
import numpy as np

from firmware_sim.faults import FaultFileError, FaultSchedule, load_faults
from firmware_sim.firmware import FirmwareConfig, Rig
from firmware_sim.plant import PlantConfig
from firmware_sim.warmup import warm_up_rig
from hil.bus import BusOpenError, open_bus
from hil.leg.drive import joint_angle
from hil.leg.legfile import load_leg
from hil.leg.params import LEG

TICK = 1e-3  # s, the loop's deadline period (the plant is stepped at least this often)
HOME_DISPLACEMENT = np.full(3, 0.035)  # mid-stroke: the rig's pistons at power-up
HOME = LEG.limits.L0 + HOME_DISPLACEMENT  # its pin lengths on the nominal leg


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="firmware-sim", description="Simulated hydraulic leg rig (plant + HDU firmware)")
    p.add_argument("--interface", default="virtual", help="python-can interface (socketcan, virtual, ...)")
    p.add_argument("--channel", default="vcan0")
    p.add_argument("--rate", type=float, default=1000.0, help="feedback frame rate, Hz (5..5000)")
    p.add_argument("--command-timeout", type=float, default=None, help="s without a valid command before null")
    p.add_argument("--faults", type=Path, default=None, help="fault schedule, JSON or TOML")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--duration", type=float, default=None, help="s to run (default: until SIGTERM)")
    p.add_argument("--truth-out", type=Path, default=None, help="write the ground truth JSON here on exit")
    p.add_argument("--truth-period", type=float, default=None,
                   help="s between ground-truth samples (default 1 ms; longer is cheaper on a slow CPU)")
    p.add_argument("--plant-step", type=float, default=None, help="RK4 step of the plant, s (default 20 µs, ≤ 100 µs)")
    p.add_argument("--leg", type=Path, default=None, metavar="FILE",
                   help="the rig's leg: a leg file, TOML (docs/leg-file.md; default: the nominal leg)")
    p.add_argument("--when-late", choices=("skip", "slow"), default="skip",
                   help="a late period: skip ahead to the wall clock (default), or let the rig's clock fall behind")
    p.add_argument("--tick", type=float, default=None,
                   help="s, loop period (default 1 ms, or the frame period above 1 kHz); at most the frame period")
    return p


class BusLink:
    """send/recv that survive a failing interface: errors are counted, reported once per outage, never raised."""

    def __init__(self, bus: can.BusABC, where: str) -> None:
        self.bus, self.where = bus, where
        self.errors = 0
        self.sent = 0
        self._down = False

    def _failed(self, what: str, exc: Exception) -> None:
        self.errors += 1
        if not self._down:
            self._down = True
            print(f"firmware-sim: CAN {self.where}: {what} failed: {exc}; simulating on until the interface is back",
                  file=sys.stderr, flush=True)

    def _ok(self) -> None:
        if self._down:
            self._down = False
            print(f"firmware-sim: CAN {self.where}: interface back", file=sys.stderr, flush=True)

    def recv(self, timeout: float) -> can.Message | None:
        try:
            return self.bus.recv(timeout=timeout)
        except (can.CanError, OSError) as exc:
            self._failed("receive", exc)
            if timeout > 0.0:
                time.sleep(timeout)  # a downed interface may fail at once: do not spin until the deadline
            return None

    def send(self, msg: can.Message) -> None:
        try:
            self.bus.send(msg)
        except (can.CanError, OSError) as exc:
            self._failed("send", exc)
        else:
            self.sent += 1
            self._ok()


def run(rig: Rig, bus: can.BusABC, duration: float | None, stop: threading.Event,
        when_late: str = "skip", tick: float | None = None) -> dict[str, float]:
    """The real-time loop; returns loop statistics.

    Period k: wait for the deadline start + k·tick (tick: TICK, or the frame period when that is shorter), handling
    each frame when it arrives (the plant is first integrated to the arrival time, so a command acts from then on);
    then integrate to k·tick and send the frames due. A period that ends more than one tick late counts as an overrun
    and the schedule skips ahead ("skip"), or the rig's clock is set back by the lateness ("slow": where the CPU
    cannot integrate in real time, catching up would integrate ever longer spans per period and never recover).
    """
    # above 1 kHz the loop follows the frame rate: one feedback sample per tick; a longer tick (a slow CPU) still
    # handles each frame on arrival, only the feedback is sampled on the coarser grid
    tick = min(TICK, rig.frame_period) if tick is None else tick
    link = bus if isinstance(bus, BusLink) else BusLink(bus, str(bus.channel_info))
    begin = start = time.monotonic()
    k = 0
    overruns = handled = 0
    while not stop.is_set() and (duration is None or k * tick < duration):
        k += 1
        deadline = k * tick
        while not stop.is_set():
            remaining = start + deadline - time.monotonic()
            msg = link.recv(timeout=max(remaining, 0.0))
            if msg is None:
                if remaining <= 0.0:
                    break
                continue
            arrival = min(max(time.monotonic() - start, rig.t), deadline)
            rig.step_until(arrival)
            rig.handle_frame(msg, t=arrival)
            handled += 1
        rig.step_until(deadline)
        for out in rig.frames_due(deadline):
            link.send(out)
        late = time.monotonic() - start - deadline
        if late > tick:
            overruns += 1
            if when_late == "slow":
                # the rig falls behind the wall clock instead of integrating the gap at once: the next period
                # starts now, with no wait (waiting a full tick after each late one would halve the rate again)
                start += late - tick
            else:
                k += int(late / tick)  # skip ahead instead of bursting
    wall = time.monotonic() - begin
    return {"overruns": overruns, "frames_handled": handled, "periods": k, "frames_sent": link.sent,
            "bus_errors": link.errors, "wall_s": wall, "rig_s": rig.t,
            # the monotonic time of the rig's t = 0 (with --when-late skip its clock stays on it): aligns the truth
            # with another process's monotonic clock
            "monotonic_origin_s": begin,
            "realtime_factor": rig.t / wall if wall > 0 else 0.0}


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        faults = FaultSchedule(load_faults(args.faults)) if args.faults else FaultSchedule()
        kwargs = {"rate": args.rate, "seed": args.seed}
        if args.command_timeout is not None:
            kwargs["command_timeout"] = args.command_timeout
        if args.truth_period is not None:
            kwargs["truth_period"] = args.truth_period
        config = FirmwareConfig(**kwargs)
        leg = load_leg(args.leg) if args.leg is not None else LEG  # a LegFileError is a ValueError: exit 2
        plant = PlantConfig(leg=leg) if args.plant_step is None else PlantConfig(leg=leg, step=args.plant_step)
        if args.tick is not None and not 0.0 < args.tick <= 1.0 / config.rate + 1e-12:
            raise ValueError(f"--tick {args.tick:g}: must be positive and at most the frame period "
                             f"({1.0 / config.rate:g} s at --rate {config.rate:g})")
    except (FaultFileError, ValueError) as exc:
        print(f"firmware-sim: {exc}", file=sys.stderr)
        return 2
    try:
        bus = open_bus(args.interface, args.channel)
    except BusOpenError as exc:
        print(f"firmware-sim: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGTERM, signal.SIGINT)}
    stats: dict[str, float] = {}
    rig = Rig(joint_angle(HOME_DISPLACEMENT + leg.limits.L0, leg), config, plant, faults=faults)
    warm_up_rig(plant)  # the plant's kernels compiled or loaded before "running on", not in the first frames
    try:
        where = f"{args.interface}:{args.channel}"
        print(f"firmware-sim: running on {where} at {config.rate:g} Hz", file=sys.stderr, flush=True)
        stats = run(rig, bus, args.duration, stop, when_late=args.when_late, tick=args.tick)
    finally:
        bus.shutdown()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        if args.truth_out is not None:
            rig.truth.write(args.truth_out, {"firmware": rig.counters(), "loop": stats, "leg": leg.digest()})
    return 0


if __name__ == "__main__":
    sys.exit(main())
