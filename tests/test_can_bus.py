"""Back-to-back tests of the CAN buses the service can run on.

The same test class runs over python-can's in-process ``virtual`` bus (always) and over SocketCAN on ``vcan0``
(only where vcan0 exists, i.e. inside ``ops/vcan-vm``; the host kernel has no CAN). A two-process echo test
covers the path the rig uses (simulator and controller as separate processes), and the error-path tests pin the
exceptions the service turns into clear messages.

Run the SocketCAN cases with:  ops/vcan-vm -- .venv/bin/python -m pytest tests/test_can_bus.py -q
"""

from __future__ import annotations

import errno
import os
import socket
import subprocess
import sys
import textwrap
import uuid
from collections.abc import Iterator

import can
import pytest

VCAN = "vcan0"
HAS_VCAN0 = os.path.exists(f"/sys/class/net/{VCAN}")
NO_VCAN_REASON = f"no {VCAN} here (the host kernel has no CAN): run inside the VM rig, ops/vcan-vm"
# Generous: the VM runs Python under TCG several times slower than the host. Nothing waits this long on success.
RECV_TIMEOUT_S = 10.0
# An idle-bus wait: long enough that a frame in flight would have arrived, short enough to keep the suite quick.
QUIET_TIMEOUT_S = 0.05

vcan_only = [pytest.mark.vcan, pytest.mark.skipif(not HAS_VCAN0, reason=NO_VCAN_REASON)]


def kernel_has_af_can() -> bool:
    """Whether this kernel can open a raw CAN socket at all (the host's cannot: errno 97)."""
    try:
        socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
    except OSError:
        return False
    return True


def open_bus(interface: str, channel: str, **kwargs: object) -> can.BusABC:
    return can.Bus(interface=interface, channel=channel, **kwargs)


@pytest.fixture(params=["virtual", pytest.param("socketcan", marks=vcan_only)])
def interface(request: pytest.FixtureRequest) -> str:
    return request.param


@pytest.fixture
def channel(interface: str) -> str:
    # virtual buses meet by channel name: a fresh name keeps tests from hearing each other.
    return f"b2b-{uuid.uuid4().hex[:8]}" if interface == "virtual" else VCAN


@pytest.fixture
def sender(interface: str, channel: str) -> Iterator[can.BusABC]:
    with open_bus(interface, channel) as bus:
        yield bus


@pytest.fixture
def receiver(interface: str, channel: str) -> Iterator[can.BusABC]:
    with open_bus(interface, channel) as bus:
        yield bus


def assert_same_frame(got: can.Message | None, sent: can.Message) -> None:
    # Field by field rather than Message.equals: is_rx differs by backend (on vcan every frame is local, so
    # python-can marks it is_rx=False) and timestamps are the receiver's.
    assert got is not None, f"frame 0x{sent.arbitration_id:x} never arrived"
    assert got.arbitration_id == sent.arbitration_id
    assert got.is_extended_id == sent.is_extended_id
    assert got.is_remote_frame == sent.is_remote_frame
    assert got.is_error_frame is False
    assert got.dlc == sent.dlc
    assert bytes(got.data) == bytes(sent.data)


class TestBackToBack:
    @pytest.mark.parametrize("length", [0, 1, 3, 8])
    def test_standard_frame_arrives_intact(self, sender: can.BusABC, receiver: can.BusABC, length: int) -> None:
        sent = can.Message(arbitration_id=0x123, data=bytes(range(0xA0, 0xA0 + length)), is_extended_id=False)
        sender.send(sent)
        assert_same_frame(receiver.recv(RECV_TIMEOUT_S), sent)

    def test_eight_byte_payload_extremes(self, sender: can.BusABC, receiver: can.BusABC) -> None:
        for payload in (b"\x00" * 8, b"\xff" * 8, bytes([0x55, 0xAA] * 4)):
            sent = can.Message(arbitration_id=0x7FF, data=payload, is_extended_id=False)
            sender.send(sent)
            assert_same_frame(receiver.recv(RECV_TIMEOUT_S), sent)

    def test_many_frames_arrive_in_order(self, sender: can.BusABC, receiver: can.BusABC) -> None:
        # 100 frames fit the default SocketCAN receive buffer, so sending them all first loses none.
        frames = [
            can.Message(arbitration_id=0x100 + i % 16, data=i.to_bytes(2, "big") + bytes(6), is_extended_id=False)
            for i in range(100)
        ]
        for frame in frames:
            sender.send(frame)
        for frame in frames:
            assert_same_frame(receiver.recv(RECV_TIMEOUT_S), frame)
        assert receiver.recv(QUIET_TIMEOUT_S) is None

    def test_recv_returns_none_on_a_quiet_bus(self, receiver: can.BusABC) -> None:
        assert receiver.recv(0) is None
        assert receiver.recv(QUIET_TIMEOUT_S) is None

    def test_sender_does_not_hear_itself(self, sender: can.BusABC, receiver: can.BusABC) -> None:
        sent = can.Message(arbitration_id=0x321, data=b"\x01", is_extended_id=False)
        sender.send(sent)
        assert_same_frame(receiver.recv(RECV_TIMEOUT_S), sent)
        assert sender.recv(QUIET_TIMEOUT_S) is None

    def test_receive_filter_passes_only_matching_ids(self, interface: str, channel: str, sender: can.BusABC) -> None:
        only_0x200 = [{"can_id": 0x200, "can_mask": 0x7FF, "extended": False}]
        with open_bus(interface, channel, can_filters=only_0x200) as filtered:
            frames = [can.Message(arbitration_id=i, data=bytes([i >> 8]), is_extended_id=False)
                      for i in (0x100, 0x200, 0x201, 0x300, 0x200)]
            for frame in frames:
                sender.send(frame)
            assert_same_frame(filtered.recv(RECV_TIMEOUT_S), frames[1])
            assert_same_frame(filtered.recv(RECV_TIMEOUT_S), frames[4])
            assert filtered.recv(QUIET_TIMEOUT_S) is None


# The echo peer runs as its own process, as the rig simulator does: it answers each request frame (id 0x100) with
# the same payload on id 0x101 and exits after `count` frames.
ECHO_PEER = textwrap.dedent(
    """
    import sys
    import can

    channel, count = sys.argv[1], int(sys.argv[2])
    requests = [{"can_id": 0x100, "can_mask": 0x7FF, "extended": False}]
    with can.Bus(interface="socketcan", channel=channel, can_filters=requests) as bus:
        print("ready", flush=True)
        for _ in range(count):
            frame = bus.recv(30.0)
            if frame is None:
                sys.exit("echo peer: no request within 30 s")
            bus.send(can.Message(arbitration_id=0x101, data=frame.data, is_extended_id=False))
    """
)


@pytest.mark.vcan
@pytest.mark.skipif(not HAS_VCAN0, reason=NO_VCAN_REASON)
def test_two_processes_exchange_frames_on_vcan0() -> None:
    count = 20
    replies = [{"can_id": 0x101, "can_mask": 0x7FF, "extended": False}]
    with can.Bus(interface="socketcan", channel=VCAN, can_filters=replies) as bus:
        peer = subprocess.Popen(
            [sys.executable, "-c", ECHO_PEER, VCAN, str(count)], stdout=subprocess.PIPE, text=True
        )
        try:
            # The peer's socket is bound before it says ready, so no request can be sent into the void.
            assert peer.stdout is not None
            assert peer.stdout.readline().strip() == "ready"
            for i in range(count):
                request = can.Message(arbitration_id=0x100, data=bytes([i, 0xC0, 0xFF, 0xEE]), is_extended_id=False)
                bus.send(request)
                reply = bus.recv(RECV_TIMEOUT_S)
                assert_same_frame(reply, can.Message(arbitration_id=0x101, data=request.data, is_extended_id=False))
            assert peer.wait(timeout=30) == 0
        finally:
            if peer.poll() is None:
                peer.kill()
                peer.wait()


@pytest.mark.skipif(kernel_has_af_can(), reason="this kernel has CAN; the errno-97 path exists only without it")
def test_socketcan_without_kernel_can_raises_plain_oserror_97() -> None:
    # The service relies on exactly this (not a CanInitializationError) to print "SocketCAN is not available".
    with pytest.raises(OSError) as caught:
        can.Bus(interface="socketcan", channel=VCAN)
    assert caught.value.errno == errno.EAFNOSUPPORT == 97
    assert not isinstance(caught.value, can.CanError)


@pytest.mark.vcan
@pytest.mark.skipif(not HAS_VCAN0, reason=NO_VCAN_REASON)
def test_socketcan_unknown_channel_raises_plain_oserror_enodev() -> None:
    # A mistyped interface name on a kernel with CAN: the service turns ENODEV into "no such CAN interface".
    with pytest.raises(OSError) as caught:
        can.Bus(interface="socketcan", channel="vcan9")
    assert caught.value.errno == errno.ENODEV
    assert not isinstance(caught.value, can.CanError)


def test_hil_run_says_a_bus_it_cannot_open_before_the_warm_up(caplog: pytest.LogCaptureFixture,
                                                               capsys: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    """A wrong interface or channel is the first thing `hil run` says: the warm-up (a minute in the VM guest, where
    the rig scenario's broken run checks this) comes after the bus opened."""
    from hil.cli import main as cli_main

    with caplog.at_level("INFO", logger="hil"):
        assert cli_main(["run", "--interface", "socketcan", "--channel", "vcan9", "--seconds", "1"]) == 2
    assert "interface vcan9:" in capsys.readouterr().err
    assert not [r for r in caplog.records if "numba kernels ready" in r.getMessage()]


def test_hil_run_opens_the_bus_before_it_imports_the_service_stack() -> None:
    """What `hil run` needs up to its bus check (the command, its configuration, python-can) imports neither the
    compiler nor the filter nor the model (Zenoh, light, comes with the telemetry settings): in the VM guest those
    imports are most of a minute, and the rig scenario's broken run waited that long for its one line. A fresh
    interpreter, as the command starts."""
    heavy = ("numba", "filterpy", "scipy", "torch", "hil.cycle.controller")
    probe = ("import sys, hil.cli, hil.service.run; "
             f"print(','.join(m for m in {heavy!r} if m in sys.modules))")  # fmt: skip
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=60, check=True)
    assert out.stdout.strip() == "", f"imported before the bus check: {out.stdout.strip()}"
