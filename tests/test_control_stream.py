"""Streamed foot targets across processes: `hil demo --wait-arm --lockstep` (rig and service, paced to the wall clock)
in stream mode, the target publisher of docs/control.md in another process, `hil ctl target` for a bad and a good
target; the following error, the rejection and the stop-and-hold on the silent stream, read from `hil ctl status`
and from the demo's MCAP. No sleeps: every wait polls with a deadline."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
from test_control_process import ctl, demo_waiting_for_arm, poll_status

from hil.service.mcap_log import read_log

DOC = Path(__file__).resolve().parents[1] / "docs" / "control.md"


def _doc_example() -> str:
    text = DOC.read_text()
    start = text.index("```python", text.index("<!-- target-example")) + len("```python\n")
    return text[start:text.index("```", start)]


def test_targets_are_followed_bad_ones_rejected_and_a_silent_stream_holds(tmp_path: Path) -> None:
    script = tmp_path / "targets.py"
    script.write_text(_doc_example())
    with demo_waiting_for_arm(tmp_path, seconds=60) as (endpoint, demo):
        poll_status(endpoint, lambda s: s["state"] == "inactive", 60, demo)
        rc, reply, err = ctl(endpoint, "stream")
        assert rc == 0 and reply["status"]["mode"] == "stream" and reply["status"]["trajectory"] == "stream", err
        rc, reply, err = ctl(endpoint, "arm")
        assert rc == 0 and reply["state"] == "active", (rc, reply, err)
        # the foot first goes where EIKNN puts the foot it found (the approach), then takes targets
        poll_status(endpoint, lambda s: s["phase"] == "track", 30, demo)

        rc, reply, err = ctl(endpoint, "target", "1.5", "-0.66")  # far outside the workspace
        assert rc == 1 and "workspace" in err and reply["status"]["targets"]["rejected"] == 1, (rc, reply, err)

        publisher = subprocess.run([sys.executable, str(script), endpoint], capture_output=True, text=True,
                                   timeout=120)  # fmt: skip
        assert publisher.returncode == 0, publisher.stderr
        # the stream went silent: the foot decelerates and holds on the last target
        # silent, then (after braking from whatever speed the foot had at the timeout) holding
        status = poll_status(endpoint, lambda s: s["targets"].get("silent") and s["holding"], 30, demo)
        assert status["state"] == "active"
        np.testing.assert_allclose(status["targets"]["foot"], [0.14, -0.66], atol=1e-4)
        assert status["targets"]["received"] == 102 and status["targets"]["rejected"] == 1

        rc, reply, err = ctl(endpoint, "target", "0.12", "-0.65")  # resumes
        assert rc == 0 and reply["ok"], (rc, reply, err)
        poll_status(endpoint, lambda s: s["targets"].get("silent"), 30, demo)  # and holds again
        rc, reply, err = ctl(endpoint, "disarm")
        assert rc == 0
    (log,) = sorted((tmp_path / "logs").glob("*.mcap"))
    records = read_log(log)
    foot = [r for _, r in records["/foot"] if r.get("phase") == "track"]
    desired, actual = np.array([r["desired"] for r in foot]), np.array([r["actual"] for r in foot])
    error = np.linalg.norm(desired - actual, axis=1)
    print(f"stream: {len(foot)} tracked records, peak foot error {error.max() * 1e3:.2f} mm")
    assert error.max() < 3e-3  # following the stream, within the HDU limits (lockstep: 1.5 mm measured)
    texts = [r["text"] for _, r in records["/events"]]
    assert any("streamed target rejected" in t for t in texts)
    assert sum("stream silent" in t for t in texts) == 2 and any("stream resumed" in t for t in texts)
