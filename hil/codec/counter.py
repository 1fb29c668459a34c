"""Sender side of the rolling counter: one RollingCounter per frame id."""


class RollingCounter:
    """0, 1, ..., modulus-1, 0, ... Take the modulus from the DBC: `codec.layout(ValveCommand).counter_modulus`."""

    def __init__(self, modulus: int = 16, start: int = 0) -> None:
        if modulus < 2 or not 0 <= start < modulus:
            raise ValueError(f"rolling counter needs modulus >= 2 and 0 <= start < modulus (got {modulus}, {start})")
        self.modulus = modulus
        self._next = start

    def next(self) -> int:
        value = self._next
        self._next = (value + 1) % self.modulus
        return value
