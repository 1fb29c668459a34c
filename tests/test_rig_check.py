"""ops/rig_check.py's verdict on how the rig scenario operated the service (hil ctl arm, a load while holding, arm
to start it): the evidence of a good run passes, and each way the operation can go wrong is caught. The scenario
itself runs in the VM (.ci/run); these are its assessment's rules on evidence built here."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "ops"))
import rig_check  # noqa: E402

START, END = np.array([0.178, -0.708]), np.array([0.278, -0.758])  # the second path: back along the line


Tracked = list[tuple[float, Any]]


def evidence(progress: float = 0.8, held_off: float = 0.0, load_state: str = "active",
             client: str = "hil ctl root@vcan-vm pid 7") -> tuple[rig_check.Evidence, Tracked]:  # fmt: skip
    """A run: held at the second path's start from t = 20 s (holding_at; loaded at 23), started at 24, followed to
    ``progress`` of its length by the link down at 30 s."""
    env = {"ctl_arm_rc": "0", "ctl_load_rc": "0", "ctl_start_rc": "0", "holding_at": "20", "loaded_at": "23",
           "second_path_at": "24.5"}  # fmt: skip
    ev = rig_check.Evidence(env=env, second_path=np.array([[0.0, *START], [6.0, *(START + END) / 2], [12.0, *END]]))
    events = [("arm", True, "active"), ("load", True, load_state), ("arm", True, "active")]
    ev.log["/events"] = [(0, {"kind": "command", "command": c, "ok": ok, "to_state": s, "client": client})
                         for c, ok, s in events]  # fmt: skip
    tracked = [(t, {"desired": (START + np.array([held_off, 0.0])).tolist()}) for t in np.arange(20.0, 24.0, 0.1)]
    tracked += [(t, {"desired": (START + (END - START) * progress * (t - 24.0) / 6.0).tolist()})
                for t in np.arange(24.0, 30.0, 0.1)]  # fmt: skip
    return ev, tracked


def problems(ev: rig_check.Evidence, tracked: Tracked) -> list[str]:
    return rig_check._operated(ev, {}, tracked, down_at=30.0)


def test_a_run_operated_as_the_scenario_says_passes() -> None:
    assert problems(*evidence()) == []


def test_each_way_the_operation_goes_wrong_is_a_problem() -> None:
    ev, tracked = evidence()
    ev.env["ctl_load_rc"] = "1"  # the load refused
    assert any("hil ctl arm / load" in p for p in problems(ev, tracked))
    assert any("arm, load" in p for p in problems(*evidence(load_state="inactive")))  # not loaded while holding
    assert any("client" in p for p in problems(*evidence(client="unknown")))
    assert any("no hold" in p for p in problems(*evidence(held_off=0.005)))  # held 5 mm off the path's start
    assert any("not followed" in p for p in problems(*evidence(progress=0.3)))
    ev, tracked = evidence()
    ev.second_path = None
    assert any("back.csv" in p for p in problems(ev, tracked))
