"""What a `hil view` costs the demo: deadline misses of `hil demo --seconds N` alone and with a view and a client.

`python -m hil.view.bench [--seconds 30] [--rounds 2]` runs, per round, the real-time demo alone, then the demo with
`hil view` subscribed to its telemetry and a Foxglove client (hil.view.client, in this process) subscribed to every
topic the view serves; each demo on its own free Zenoh port. Prints one markdown row per run: deadline misses,
cycles, achieved rate, the state at the end, the messages the client got and the view's CPU time. Needs the test
extra (websockets, protobuf). A benchmark, not a test: on a shared machine the figures follow the machine's load.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from hil.view.client import FoxgloveClient

HIL = str(Path(sys.executable).with_name("hil"))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _demo(seconds: float, port: int, log_dir: Path) -> subprocess.Popen[str]:
    return subprocess.Popen([HIL, "demo", "--seconds", str(seconds), "--port", str(port), "--log-dir", str(log_dir),
                             "--json"], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)  # fmt: skip


def _result(demo: subprocess.Popen[str]) -> dict[str, Any]:
    out, _ = demo.communicate()
    r = json.loads(out)
    return {"misses": r["deadline_misses"], "cycles": r["cycles"], "achieved_hz": r["achieved_hz"],
            "state": r["state"] + (f" ({r['fault']})" if r.get("fault") else "")}  # fmt: skip


def _count(url: str, stop: threading.Event, counts: dict[str, int]) -> None:
    deadline = time.monotonic() + 30
    while True:  # the view may still be starting on a loaded machine
        try:
            client = FoxgloveClient(url)
            break
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.5)
    with client:
        client.subscribe()
        while not stop.is_set():
            if (got := client.receive(0.5)) is not None:
                counts[got.topic] = counts.get(got.topic, 0) + 1


def with_view(seconds: float, log_dir: Path) -> dict[str, Any]:
    port, ws_port = _free_port(), _free_port()
    view = subprocess.Popen([HIL, "view", "--connect", f"tcp/127.0.0.1:{port}", "--port", str(ws_port)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
    demo = _demo(seconds, port, log_dir)
    counts: dict[str, int] = {}
    stop = threading.Event()
    time.sleep(3.0)  # the view's server is up long before the demo's warm-up ends
    client = threading.Thread(target=_count, args=(f"ws://127.0.0.1:{ws_port}", stop, counts), daemon=True)
    client.start()
    try:
        result = _result(demo)
    finally:
        stop.set()
        client.join(5)
        view.send_signal(signal.SIGTERM)
        _, _, usage = os.wait4(view.pid, 0)
    return {**result, "tf": counts.get("/tf", 0), "scene": counts.get("/scene", 0),
            "view_cpu_s": usage.ru_utime + usage.ru_stime}  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m hil.view.bench", description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=30.0)
    parser.add_argument("--rounds", type=int, default=2)
    args = parser.parse_args()
    print(f"load average at the start: {', '.join(f'{v:.1f}' for v in os.getloadavg())}")
    print("| run | view | deadline misses | cycles | achieved Hz | state | client /tf, /scene | view CPU s |")
    print("|---|---|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.rounds):
            alone = _result(_demo(args.seconds, _free_port(), Path(tmp) / f"alone{i}"))
            print(f"| {i + 1} | no | {alone['misses']} | {alone['cycles']} | {alone['achieved_hz']:.1f} | "
                  f"{alone['state']} | - | - |", flush=True)
            r = with_view(args.seconds, Path(tmp) / f"view{i}")
            print(f"| {i + 1} | yes | {r['misses']} | {r['cycles']} | {r['achieved_hz']:.1f} | {r['state']} | "
                  f"{r['tf']}, {r['scene']} | {r['view_cpu_s']:.1f} |", flush=True)
    print(f"load average at the end: {', '.join(f'{v:.1f}' for v in os.getloadavg())}")


if __name__ == "__main__":
    main()
