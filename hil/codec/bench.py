"""Encode/decode cost per frame and per control cycle, fast path vs cantools. `python -m hil.codec.bench`."""

import json
import timeit
from dataclasses import replace

from hil.codec import (
    CODEC,
    CONTROLLER,
    CapPressures,
    FrameCodec,
    FrameReceiver,
    HduDisplacement,
    RodPressures,
    ValveCommand,
)

SAMPLES = {
    ValveCommand: ValveCommand(u=(1.5, -2.25, 9.0), enable=True, counter=0),
    HduDisplacement: HduDisplacement(dx=(0.01, 0.035, 0.069), sensor_fault=(False,) * 3, valves_active=True, counter=0),
    CapPressures: CapPressures(p1=(4.2e6, 5.0e6, 6.1e6), counter=0),
    RodPressures: RodPressures(p2=(2.0e6, 3.3e6, 1.1e6), counter=0),
}


def _us(fn: object, number: int) -> float:
    """Best of 5 repeats, microseconds per call (the minimum is the least disturbed by other load)."""
    return min(timeit.repeat(fn, number=number, repeat=5)) / number * 1e6  # type: ignore[arg-type]


def measure(number: int = 20000) -> dict:
    """Figures in microseconds: per frame (encode, decode) for both paths, the receiver, and one controller cycle
    (encode 1 valve command, validate 3 feedback frames)."""
    results: dict = {"frames": {}}
    paths = {"fast": CODEC, "cantools": FrameCodec(CODEC.database, fast=False)}
    for frame_type, frame in SAMPLES.items():
        entry = {}
        for name, codec in paths.items():
            frame_id, data = codec.encode(frame)
            entry[f"encode_{name}_us"] = _us(lambda c=codec, f=frame: c.encode(f), number)
            entry[f"decode_{name}_us"] = _us(lambda c=codec, i=frame_id, d=data: c.decode(i, d), number)
        results["frames"][frame_type.MESSAGE] = entry

    feedback_types = (HduDisplacement, CapPressures, RodPressures)
    for name, codec in paths.items():
        # Pre-encoded feedback for every counter value, so each cycle's frames are new to the receiver.
        encoded = [[codec.encode(replace(SAMPLES[t], counter=k)) for t in feedback_types] for k in range(16)]
        rx = FrameReceiver(codec, CONTROLLER)
        state = {"cycle": 0}

        def cycle(
            codec: FrameCodec = codec, rx: FrameReceiver = rx, encoded: list = encoded, state: dict = state
        ) -> None:
            n = state["cycle"] = state["cycle"] + 1
            k = n % 16
            codec.encode(replace(SAMPLES[ValveCommand], counter=k))
            for frame_id, data in encoded[k]:
                rx.receive(frame_id, data, n * 0.001)

        results[f"cycle_{name}_us"] = _us(cycle, number // 4)
        if rx.counters.rejected:
            raise RuntimeError(f"benchmark frames were rejected: {rx.counters.as_dict()}")
    return results


if __name__ == "__main__":
    print(json.dumps(measure(), indent=2))
