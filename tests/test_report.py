"""`hil report` on real MCAP files written by the service's logger: a finished one and a torn (crashed) one."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import matplotlib.image
import pytest

from hil import cli
from hil.service import schemas
from hil.service.mcap_log import LogSettings, McapLogger, is_finished
from hil.service.report import load, summarise

pytestmark = pytest.mark.compute  # nothing here is timed by the wall clock (tests/conftest.py)

MS = 1_000_000
CYCLES = 2000


@pytest.fixture(scope="module")
def log_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """2 s of a 1 kHz run: known energies, one 2 mm tracking error at 1.234 s, slow cycles, a fault."""
    folder = tmp_path_factory.mktemp("log")
    logger = McapLogger(LogSettings(dir=folder, fsync=False, max_loss_s=0.25), run_id="run")
    logger.start()
    t0 = 5_000 * MS
    logger.submit("/events", t0, {"kind": "transition", "text": "activated", "from_state": "inactive",
                                  "to_state": "active"})
    for i in range(CYCLES):
        t = t0 + i * MS
        desired = [0.15 + 0.01 * math.sin(i / 100), -0.62]
        actual = [desired[0] + (0.002 if i == 1234 else 0.0), desired[1]]
        logger.submit("/foot", t, {"cycle": i, "desired": desired, "actual": actual})
        e = {k: [scale * i * 1e-3 for scale in (1.0, 2.0, 3.0)] for k in ("e_valve", "e_pipe", "e_fric")}
        logger.submit("/energy", t, {**schemas.EXAMPLES["/energy"], "cycle": i, **e,
                                     "e_hyd_meas": [0.1 * i, 0.1 * i, 0.1 * i], "e_drawn": [0.3 * i] * 3})
        logger.submit("/timing", t, {**schemas.EXAMPLES["/timing"], "cycle": i, "period_us": 1000.0,
                                     "compute_us": 500.0 if i % 50 == 0 else 100.0, "overruns": i // 1000})
        logger.submit("/health", t, {**schemas.EXAMPLES["/health"], "cycle": i,
                                     "fault": "feedback stale" if i >= 1500 else None})
    logger.submit("/events", t0 + 1500 * MS, {"kind": "fault", "text": "feedback stale for 20 ms"})
    assert logger.stop()
    [path] = logger.stats().files
    return path


def test_report_prints_the_figures_and_writes_plots(log_file: Path, tmp_path: Path, capsys) -> None:
    assert cli.main(["report", str(log_file), "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert f"duration 1.999 s, {CYCLES} cycles" in out
    assert f"/foot {CYCLES}" in out and "/events 2" in out
    # energy gained between the first and last record: 1.999 J x (1, 2, 3) per part and HDU
    assert "hip       1.999   1.999     1.999           5.997               199.900            599.700" in out
    assert "total loss 35.982 J, drawn from the supply 1799.100 J" in out
    assert "ankle     5.997   5.997     5.997          17.991               199.900" in out
    assert "peak 2.000 mm at 1.234 s" in out
    assert "compute  p50     100.0 us  p99     500.0 us  max     500.0 us" in out
    assert "overruns 1" in out
    assert "faults: feedback stale; feedback stale for 20 ms" in out
    for name in ("tracking.png", "energy.png", "path_energy.png", "timing.png"):  # path_model_P: in the records
        image = matplotlib.image.imread(tmp_path / name)
        assert image.shape[0] > 100 and image.shape[1] > 100


def test_report_reads_a_torn_file(log_file: Path, tmp_path: Path, capsys) -> None:
    torn = tmp_path / "torn.mcap"
    shutil.copy(log_file, torn)
    with open(torn, "r+b") as f:  # what a crash leaves: the tail of the data and the summary missing
        f.truncate(log_file.stat().st_size * 6 // 10)
    assert not is_finished(torn)
    summary = summarise(load([torn]))
    assert 0 < summary["messages"]["/foot"] < CYCLES
    assert cli.main(["report", str(torn), "--no-plots"]) == 0
    assert "unfinished file" in capsys.readouterr().out


def test_bad_input_is_a_usage_error(tmp_path: Path, capsys) -> None:
    assert cli.main(["report", str(tmp_path / "missing.mcap")]) == 2
    (tmp_path / "text.mcap").write_text("hello")
    assert cli.main(["report", str(tmp_path / "text.mcap")]) == 2
    assert "not an MCAP file" in capsys.readouterr().err


def test_the_approach_and_holding_are_not_tracking_error(tmp_path: Path, capsys) -> None:
    """A demo log starts with the leg away from the path's start (hold), then moves there (approach): neither is
    tracking error (a 320 mm "peak" at t = 0 before)."""
    logger = McapLogger(LogSettings(dir=tmp_path, fsync=False), run_id="phases")
    logger.start()
    for i, (phase, error) in enumerate([("hold", 0.32)] * 5 + [("approach", 0.003)] * 20 + [("track", 0.001)] * 50):
        logger.submit("/foot", (1 + i) * MS, {"cycle": i, "desired": [0.1, -0.6], "actual": [0.1 + error, -0.6],
                                              "tracking": phase == "track", "phase": phase})  # fmt: skip
    assert logger.stop()
    summary = summarise(load(list(logger.stats().files)))
    assert summary["tracking_mm"]["peak"] == pytest.approx(1.0) and summary["tracking_mm"]["cycles"] == 50
    assert summary["approach_mm"]["peak"] == pytest.approx(3.0) and summary["approach_mm"]["cycles"] == 20
    assert cli.main(["report", *map(str, logger.stats().files), "--no-plots"]) == 0
    out = capsys.readouterr().out
    assert "foot tracking error (50 cycles): peak 1.000 mm" in out and "approach to the path's start (20 cycles)" in out
