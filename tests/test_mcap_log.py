"""MCAP logger against real files: read back with the mcap library, chunks closed by time, crash + recovery,
rotation, write errors (a real full tmpfs where mount works, a failing file for EIO), a stuck writer thread."""

from __future__ import annotations

import errno
import io
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from host_speed import scaled, slowdown
from mcap.reader import make_reader
from mcap.writer import Writer

from hil.service import schemas
from hil.service.mcap_log import (
    LogSettings,
    LogSetupError,
    McapLogger,
    is_finished,
    read_log,
    recover_unfinished,
    run_id_at,
)

REPO = Path(__file__).resolve().parents[1]
S = 1_000_000_000  # ns per s


def _logger(tmp_path: Path, **overrides: object) -> McapLogger:
    settings = LogSettings(dir=tmp_path, **{"fsync": False, **overrides})  # type: ignore[arg-type]
    logger = McapLogger(settings, run_id="t", metadata={"leg": "digest"})
    logger.start()
    return logger


def test_every_channel_reads_back_with_the_mcap_library(tmp_path: Path) -> None:
    logger = McapLogger(LogSettings(dir=tmp_path), run_id="t", metadata={"leg": "abc123"})
    logger.start()
    for i, (channel, record) in enumerate(schemas.EXAMPLES.items()):
        assert logger.submit(channel, 1_000 + i, dict(record))
    assert logger.stop()
    assert logger.stop()  # idempotent
    [path] = logger.stats().files
    assert is_finished(path)
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count == len(schemas.EXAMPLES)
        got = {}
        for schema, channel, message in reader.iter_messages():
            assert schema is not None and schema.encoding == "jsonschema"
            assert json.loads(schema.data) == schemas.CHANNELS[channel.topic]
            assert channel.message_encoding == "json"
            got[channel.topic] = json.loads(message.data)
    with open(path, "rb") as f:
        assert next(m.metadata for m in make_reader(f).iter_metadata())["leg"] == "abc123"
    assert got == schemas.EXAMPLES
    stats = logger.stats()
    assert (stats.written, stats.dropped, stats.degraded) == (len(schemas.EXAMPLES), 0, False)
    assert stats.bytes == path.stat().st_size


def test_non_finite_values_become_null_and_bad_records_are_counted(tmp_path: Path) -> None:
    logger = _logger(tmp_path)
    logger.submit("/foot", 1, {"desired": [float("nan"), 0.0], "actual": [0.0, 0.0]})
    logger.submit("/nonsense", 2, {"x": 1})
    logger.submit("/foot", 3, {"desired": object(), "actual": [0.0, 0.0]})
    assert logger.stop()
    stats = logger.stats()
    assert (stats.written, stats.rejected) == (1, 2)
    assert read_log(stats.files[0])["/foot"] == [(1, {"desired": [None, 0.0], "actual": [0.0, 0.0]})]


def test_chunk_is_closed_once_it_spans_max_loss_of_log_time(tmp_path: Path) -> None:
    # max_loss_s is 30 s of *log* time; the wall-clock idle close (also 30 s) cannot happen during this test
    logger = _logger(tmp_path, max_loss_s=30.0)
    for t in (0, 10, 20):
        logger.submit("/state", t * S, schemas.EXAMPLES["/state"])
    assert logger.wait_idle(10)
    path = logger.stats().files[0]
    assert read_log(path) == {}  # all three are in the open chunk, in memory
    logger.submit("/state", 30 * S, schemas.EXAMPLES["/state"])
    assert logger.wait_idle(10)
    assert [t for t, _ in read_log(path)["/state"]] == [0, 10 * S, 20 * S]  # on disk before finish()
    assert not is_finished(path)
    assert logger.stop()
    assert [t for t, _ in read_log(path)["/state"]] == [0, 10 * S, 20 * S, 30 * S]


_CHILD = """
import sys, time
from pathlib import Path
from hil.service.mcap_log import LogSettings, McapLogger
from hil.service.schemas import EXAMPLES
logger = McapLogger(LogSettings(dir=Path(sys.argv[1]), max_loss_s=float(sys.argv[2]), fsync=False), run_id="crash")
logger.start()
start, cycle = time.monotonic(), 0
while True:
    logger.submit("/state", time.time_ns(), {**EXAMPLES["/state"], "cycle": cycle})
    cycle += 1
    if cycle == 2000:
        print("running", flush=True)
    time.sleep(0.0005)
"""


def test_sigkill_while_writing_loses_at_most_max_loss(tmp_path: Path) -> None:
    max_loss_s = 0.2
    child = subprocess.Popen([sys.executable, "-c", _CHILD, str(tmp_path), str(max_loss_s)], cwd=REPO,
                             stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout is not None and child.stdout.readline().strip() == "running"
        slow = slowdown()  # the writer thread's latency is CPU time: 0.3 s allowed on the build machine idle
        # wall clock, shared with the child, whose log times are time.time_ns()
        kill_ns = time.time_ns()
        os.kill(child.pid, signal.SIGKILL)
    finally:
        child.kill()
        child.wait(30)
    [broken] = list(tmp_path.glob("*.mcap"))
    assert not is_finished(broken)
    [recovery] = recover_unfinished(tmp_path)
    assert recovery.recovered is not None and recovery.broken.exists() and not broken.exists()
    with open(recovery.recovered, "rb") as f:  # a proper file: the indexed reader opens it
        assert make_reader(f).get_summary() is not None
    states = read_log(recovery.recovered)["/state"]
    assert recovery.messages == len(states) > 0
    assert [r["cycle"] for _, r in states] == list(range(len(states)))  # a gap-free prefix
    # everything older than max_loss_s (+ the writer thread's latency on a busy 2-core machine, times its slowdown)
    assert states[-1][0] >= kill_ns - (max_loss_s + scaled(0.3, slow)) * S, (kill_ns - states[-1][0]) / S
    assert recover_unfinished(tmp_path) == []  # the recovered file is finished; .broken is not looked at again


def test_two_runs_started_in_one_second_into_one_folder_each_get_their_own_log(tmp_path: Path) -> None:
    """A restart (or a second service) within the same second, even the same millisecond, into the same folder: each
    run its own file, named in start order, and neither takes the other's live file for a crash's."""
    started = 1_766_405_561.1234  # both in the same millisecond: the name's resolution alone cannot tell them apart
    first, second = (McapLogger(LogSettings(dir=tmp_path, fsync=False), started_at=started) for _ in range(2))
    first.start()
    second.start()  # recover_unfinished at its start sees first's open file: in use, not a crash's
    for i, logger in enumerate((first, second)):
        assert logger.submit("/events", S, {"cycle": i, "t": 0.0, "kind": "info", "text": f"run {i}"})
    assert first.stop() and second.stop()
    assert first.run_id == run_id_at(started) == "20251222T121241.123Z"
    assert second.run_id == "20251222T121241.124Z"  # the next free millisecond
    files = sorted(tmp_path.iterdir())
    assert [f.name for f in files] == [f"{first.run_id}_000.mcap", f"{second.run_id}_000.mcap"]
    assert [read_log(f)["/events"][0][1]["text"] for f in files] == ["run 0", "run 1"]
    assert all(is_finished(f) for f in files) and not first.stats().recovered and not second.stats().recovered


def test_unfinished_file_is_recovered_at_start(tmp_path: Path) -> None:
    with open(tmp_path / "old_000.mcap", "wb") as f:  # what a crash leaves: chunks written, no summary
        writer = Writer(f)
        writer.start()
        schema = writer.register_schema("x", "jsonschema", b"{}")
        channel = writer.register_channel("/events", "json", schema)
        for i in range(5):
            writer.add_message(channel, i, b'{"kind":"info","text":"x"}', i)
        writer.flush()
        f.write(b"\x05\x40\x00\x00")  # and a torn record
    logger = _logger(tmp_path)
    assert logger.stop()
    [recovery] = logger.stats().recovered
    assert recovery.messages == 5 and recovery.tail_error is not None
    assert recovery.recovered == tmp_path / "old_000.recovered.mcap" and is_finished(recovery.recovered)
    assert (tmp_path / "old_000.mcap.broken").exists()


def test_rotation_by_time_and_by_size_finishes_every_file(tmp_path: Path) -> None:
    by_time = _logger(tmp_path / "time", rotate_seconds=1.0)
    for i in range(25):
        by_time.submit("/timing", i * S // 10, {**schemas.EXAMPLES["/timing"], "cycle": i})
    assert by_time.stop()
    by_size = _logger(tmp_path / "size", rotate_bytes=2_000, chunk_size=500, compression="none")
    for i in range(200):
        by_size.submit("/timing", i * 1000, {**schemas.EXAMPLES["/timing"], "cycle": i})
    assert by_size.stop()
    assert len(by_time.stats().files) == 3
    assert len(by_size.stats().files) > 3
    for logger, n in ((by_time, 25), (by_size, 200)):
        cycles = []
        for path in logger.stats().files:
            assert is_finished(path)
            with open(path, "rb") as f:
                cycles += [json.loads(m.data)["cycle"] for _, _, m in make_reader(f).iter_messages()]
        assert cycles == list(range(n))


def test_bad_log_folder_is_a_clear_setup_error(tmp_path: Path) -> None:
    (tmp_path / "file").write_text("not a folder")
    with pytest.raises(LogSetupError, match="writable"):
        McapLogger(LogSettings(dir=tmp_path / "file" / "logs")).start()


def _fill_until_degraded(logger: McapLogger) -> None:
    for i in range(20_000):
        logger.submit("/state", i * S // 100, {**schemas.EXAMPLES["/state"], "cycle": i})  # 0.01 s apart
        if i % 500 == 0 and logger.wait_idle(10) and logger.stats().degraded:
            return


def test_disk_full_on_a_real_tmpfs_degrades_without_exception(tmp_path: Path) -> None:
    full = tmp_path / "full"
    full.mkdir()
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(full)], capture_output=True)
    if mounted.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({mounted.stderr.decode().strip()}); the EIO test covers the path")
    try:
        logger = _logger(full, max_loss_s=0.05, compression="none")
        _fill_until_degraded(logger)
        stats = logger.stats()
        assert stats.degraded and stats.reason is not None and "ENOSPC" in stats.reason
        assert not logger.submit("/state", 0, schemas.EXAMPLES["/state"])
        assert logger.stats().dropped >= 1
        assert logger.stop()
    finally:
        subprocess.run(["umount", "-l", str(full)], check=False)


class _FailingFile(io.RawIOBase):
    """A real file that starts failing with an OS error on demand (EIO cannot be produced on demand otherwise)."""

    def __init__(self, path: Path, error: int) -> None:
        self._file = open(path, "xb")  # noqa: SIM115 - closed in close()
        self.fail = threading.Event()
        self.error = error

    def writable(self) -> bool:
        return True

    def write(self, data: bytes) -> int:  # type: ignore[override]
        if self.fail.is_set():
            raise OSError(self.error, os.strerror(self.error))
        return self._file.write(data)

    def tell(self) -> int:
        return self._file.tell()

    def fileno(self) -> int:
        return self._file.fileno()

    def close(self) -> None:
        self._file.close()
        super().close()


def test_io_error_degrades_and_the_cycle_never_sees_it(tmp_path: Path) -> None:
    files: list[_FailingFile] = []

    def open_failing(path: Path) -> _FailingFile:
        files.append(_FailingFile(path, errno.EIO))
        return files[-1]

    logger = McapLogger(LogSettings(dir=tmp_path, max_loss_s=0.05, fsync=False), open_file=open_failing)  # type: ignore[arg-type]
    logger.start()
    files[0].fail.set()
    _fill_until_degraded(logger)
    stats = logger.stats()
    assert stats.degraded and stats.reason is not None and "EIO" in stats.reason
    assert logger.stop()


class _StuckFile(_FailingFile):
    def __init__(self, path: Path) -> None:
        super().__init__(path, 0)
        self.release = threading.Event()

    def write(self, data: bytes) -> int:  # type: ignore[override]
        if self.fail.is_set():
            self.release.wait(60)
        return self._file.write(data)


def test_submit_never_blocks_when_the_writer_is_stuck(tmp_path: Path) -> None:
    files: list[_StuckFile] = []

    def open_stuck(path: Path) -> _StuckFile:
        files.append(_StuckFile(path))
        return files[-1]

    logger = McapLogger(LogSettings(dir=tmp_path, queue_size=100, chunk_size=1, fsync=False), open_file=open_stuck)  # type: ignore[arg-type]
    logger.start()
    files[0].fail.set()  # the first chunk write blocks the writer thread
    results = [logger.submit("/state", i, schemas.EXAMPLES["/state"]) for i in range(1_000)]
    accepted = sum(results)
    assert 100 <= accepted <= 102  # the queue bound, plus what the thread took before it blocked
    assert logger.stats().dropped == 1_000 - accepted
    files[0].release.set()
    assert logger.stop()
    assert logger.stats().written == accepted
