"""Opening a python-can bus, with the failures an operator can act on turned into one line.

Shared by the service (`hil run`) and the simulated rig (`firmware-sim`): the same interface, the same advice.
"""

from __future__ import annotations

import errno
from typing import Any

import can


class BusOpenError(Exception):
    """The CAN interface could not be opened; the message says what to do."""


def open_bus(interface: str, channel: str | int, *, bitrate: int | None = None,
             receive_own_messages: bool = False) -> can.BusABC:  # fmt: skip
    """``can.Bus(...)``; raises :class:`BusOpenError` naming the interface and the remedy."""
    kwargs: dict[str, Any] = {"interface": interface, "channel": channel, "receive_own_messages": receive_own_messages}
    if bitrate is not None:
        kwargs["bitrate"] = bitrate
    where = f"interface {channel}"
    try:
        return can.Bus(**kwargs)
    except OSError as exc:
        # python-can's socketcan raises a plain OSError here, not a CanInitializationError (tests/test_can_bus.py)
        if exc.errno == errno.EAFNOSUPPORT:
            raise BusOpenError(f"{where}: SocketCAN is not available in this kernel (errno 97); use --interface "
                               "virtual, or run inside the VM rig (ops/vcan-vm)") from None  # fmt: skip
        if exc.errno in (errno.ENODEV, errno.ENXIO):
            raise BusOpenError(f"{where}: no such CAN device; bring it up with ops/can-up {channel}") from None
        raise BusOpenError(f"{where} ({interface}): cannot open the bus ({exc.strerror or exc})") from None
    except (can.CanError, ValueError, ImportError, NotImplementedError) as exc:
        raise BusOpenError(f"{where} ({interface}): cannot open the bus ({exc})") from None
