"""``python -m firmware_sim.relay``: a CAN relay that holds the rig's frames and releases them together.

    python -m firmware_sim.relay --rig-netns A --service-netns B --channel 239.74.0.1 [--hold 0.04] [--every 1.5]

What a USB-CAN adapter's latency timer or a loaded PC does to the feedback: every ``--every`` s the rig's frames are
held for ``--hold`` s, then released at once, in order, while the plant moves on; the controller's frames pass
straight through. ``--hold 0`` forwards everything at once (the same path without holds, for comparison).

python-can ``udp_multicast`` binds every bus to one UDP port, so two groups in one network namespace cross-talk: the
rig and the service each live in their own namespace, and the relay opens one bus in each (``setns(2)`` before
creating the bus: a socket stays in the namespace it was created in). Each bus reads its own sends back, so frames
are forwarded by their sender in the CAN database (rig → service: the firmware's frames only), or they would loop.
Prints "relaying" on stderr once both buses are open; SIGTERM/SIGINT stop it, with the counts on stderr.
"""

from __future__ import annotations

import argparse
import ctypes
import os
import signal
import sys
import threading
import time
from collections.abc import Sequence

import can

from hil.codec import CODEC, CONTROLLER, FIRMWARE

CLONE_NEWNET = 0x40000000
POLL_S = 0.05  # s, receive timeout: how soon a stop is noticed


def open_in_netns(netns: str, channel: str) -> can.BusABC:
    """A udp_multicast bus whose socket lives in network namespace ``netns`` (``ip netns`` name)."""
    libc = ctypes.CDLL(None, use_errno=True)
    own = os.open("/proc/self/ns/net", os.O_RDONLY)
    target = os.open(f"/var/run/netns/{netns}", os.O_RDONLY)
    try:
        if libc.setns(target, CLONE_NEWNET) != 0:
            raise OSError(ctypes.get_errno(), f"setns into network namespace {netns!r} failed")
        try:
            return can.Bus(interface="udp_multicast", channel=channel)
        finally:
            if libc.setns(own, CLONE_NEWNET) != 0:
                raise OSError(ctypes.get_errno(), "setns back into the relay's own network namespace failed")
    finally:
        os.close(own)
        os.close(target)


def frame_ids(node: str) -> frozenset[int]:
    """Arbitration ids of the frames ``node`` sends (from the CAN database)."""
    return frozenset(fid for fid, layout in CODEC.layouts.items() if node in layout.senders)


class Hold:
    """The holding schedule: held during the last ``hold`` s of every ``every`` s since ``t0``."""

    def __init__(self, hold: float, every: float, t0: float) -> None:
        self.hold, self.every, self.t0 = hold, every, t0

    def release_at(self, t: float) -> float | None:
        """When a frame received at t may go on (None: now)."""
        if self.hold <= 0.0:
            return None
        phase = (t - self.t0) % self.every
        return t - phase + self.every if phase >= self.every - self.hold else None


def forward(src: can.BusABC, dst: can.BusABC, ids: frozenset[int], stop: threading.Event,
            hold: Hold | None, counts: dict[str, int], name: str) -> None:  # fmt: skip
    """Forward the frames with ``ids`` from src to dst, holding them per ``hold``; until ``stop``."""
    held: list[can.Message] = []
    release: float | None = None
    while not stop.is_set():
        timeout = POLL_S if release is None else max(min(POLL_S, release - time.monotonic()), 0.0)
        msg = src.recv(timeout=timeout)
        now = time.monotonic()
        if release is not None and now >= release:
            for m in held:  # released together, in order
                dst.send(m)
            counts[f"{name}_released"] += len(held)
            held, release = [], None
        if msg is None or msg.arbitration_id not in ids or msg.is_error_frame:
            continue
        out = can.Message(arbitration_id=msg.arbitration_id, data=bytes(msg.data), is_extended_id=False)
        until = hold.release_at(now) if hold is not None else None
        if release is not None or until is not None:
            held.append(out)
            release = until if release is None else release
            counts[f"{name}_held"] += 1
        else:
            dst.send(out)
            counts[f"{name}_forwarded"] += 1


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="firmware_sim.relay", description=__doc__.split("\n")[0])
    p.add_argument("--rig-netns", required=True, help="network namespace of the rig (ip netns name)")
    p.add_argument("--service-netns", required=True, help="network namespace of the service")
    p.add_argument("--channel", required=True, help="udp_multicast IPv4 group, the same on both sides")
    p.add_argument("--hold", type=float, default=0.04, help="s the rig's frames are held (0: never)")
    p.add_argument("--every", type=float, default=1.5, help="s from one hold to the next")
    args = p.parse_args(argv)
    if args.hold < 0 or not args.every > args.hold:
        print(f"firmware_sim.relay: --hold {args.hold:g} --every {args.every:g}: need 0 <= hold < every",
              file=sys.stderr)
        return 2
    try:
        rig = open_in_netns(args.rig_netns, args.channel)
        service = open_in_netns(args.service_netns, args.channel)
    except OSError as exc:
        print(f"firmware_sim.relay: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    counts = {f"{d}_{k}": 0 for d in ("feedback", "command") for k in ("forwarded", "held", "released")}
    hold = Hold(args.hold, args.every, time.monotonic())
    threads = [threading.Thread(target=forward, args=(rig, service, frame_ids(FIRMWARE), stop, hold, counts,
                                                      "feedback")),
               threading.Thread(target=forward, args=(service, rig, frame_ids(CONTROLLER), stop, None, counts,
                                                      "command"))]  # fmt: skip
    for t in threads:
        t.start()
    print(f"firmware_sim.relay: relaying {args.rig_netns} <-> {args.service_netns} on {args.channel}, "
          f"holding the rig's frames {args.hold:g} s every {args.every:g} s", file=sys.stderr, flush=True)
    try:
        while not stop.wait(0.2):
            pass
    finally:
        stop.set()
        for t in threads:
            t.join()
        rig.shutdown()
        service.shutdown()
        print("firmware_sim.relay: " + ", ".join(f"{k} {v}" for k, v in counts.items()), file=sys.stderr, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
