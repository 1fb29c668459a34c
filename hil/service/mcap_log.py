"""MCAP log of the control cycle, written beside the cycle, never blocking it.

The cycle thread calls `McapLogger.submit(channel, log_time_ns, record)`: one append to a bounded queue, a drop that
is counted when the queue is full or the log is degraded; never an exception, never a wait on I/O. A background
thread encodes the records as JSON (schemas in `hil.service.schemas`) and writes them with the mcap `Writer`.

Crash safety. The mcap `Writer` keeps the open chunk in memory and writes the summary only in `finish()`, so a
crash loses the open chunk. Chunks are therefore closed by time as well as by size: once the open chunk spans
`max_loss_s` of log time (or has been open that long on the wall clock while the cycle is quiet), the thread calls
`Writer.flush()`, which ends the chunk and writes it out, and fsyncs the file. A crash then loses at most about
`max_loss_s` of records, plus the few milliseconds of queue backlog. At the next start, `recover_unfinished()` turns
every unfinished file of the log folder into `<name>.recovered.mcap` and renames the original `<name>.mcap.broken`.

Write errors (ENOSPC, EIO, ...) put the logger in the degraded state: it closes the file, stops writing, records the
reason and counts every later record as dropped. The cycle keeps running.
"""

from __future__ import annotations

import collections
import contextlib
import errno
import fcntl
import json
import logging
import os
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from hil.service import schemas

log = logging.getLogger(__name__)

MAGIC = b"\x89MCAP0\r\n"
_FOOTER_OPCODE = 0x02
_FOOTER_RECORD = 1 + 8 + 20  # opcode, length, (summary_start, summary_offset_start, summary_crc)
_POLL_S = 0.01  # how long the writer thread sleeps when the queue is empty; adds to the worst-case loss
_RECORD_LIMIT = 1 << 30  # a torn tail can carry any length; refuse to allocate more than this
_NAME_TRIES = 1000  # milliseconds after its start a run looks for a free name in (then "File exists")
_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}


@dataclass(frozen=True)
class LogSettings:
    """Where and how the service logs. Sizes in bytes, times in seconds."""

    dir: Path = Path("logs")
    enabled: bool = True
    chunk_size: int = 1 << 20  # upper bound of a chunk; time closes chunks earlier at low data rates
    max_loss_s: float = 1.0  # a chunk is closed once it spans this much log time: what a crash can lose
    rotate_bytes: int = 256 << 20  # start a new file (the old one finished) past this size ...
    rotate_seconds: float = 3600.0  # ... or past this much log time
    queue_size: int = 1 << 16  # records waiting for the writer thread: 8 s of 8 channels at 1 kHz
    compression: str = "zstd"  # "zstd", "lz4" or "none"
    fsync: bool = True  # fsync at each time-based chunk close, so a power loss keeps the same bound

    def __post_init__(self) -> None:
        if self.compression not in _COMPRESSION:
            raise ValueError(f"log compression {self.compression!r}: use one of {', '.join(_COMPRESSION)}")
        for name in ("chunk_size", "rotate_bytes", "queue_size"):
            if getattr(self, name) <= 0:
                raise ValueError(f"log {name} must be a positive number of bytes/records, got {getattr(self, name)}")
        for name in ("max_loss_s", "rotate_seconds"):
            if not getattr(self, name) > 0:
                raise ValueError(f"log {name} must be a positive number of seconds, got {getattr(self, name)}")


@dataclass(frozen=True)
class Recovery:
    """What `recover` did with one unfinished file."""

    source: Path
    recovered: Path | None  # None when no complete chunk was left
    broken: Path
    messages: int
    tail_error: str | None  # what stopped the reading: the torn end of the crashed file


@dataclass(frozen=True)
class LogStats:
    enabled: bool
    written: int  # records handed to the mcap Writer
    dropped: int  # records lost: queue full, logger degraded or stopped
    rejected: int  # records that could not be encoded (not JSON-serialisable)
    bytes: int  # bytes on disk in this run's files
    files: tuple[Path, ...]
    degraded: bool
    reason: str | None
    recovered: tuple[Recovery, ...] = field(default=())


class LogSetupError(Exception):
    """The log folder or first file could not be created; the message says what to do."""


def is_finished(path: Path) -> bool:
    """True when the file ends with a Footer and the closing magic, as `Writer.finish()` leaves it."""
    try:
        size = path.stat().st_size
        if size < len(MAGIC) * 2 + _FOOTER_RECORD:
            return False
        with open(path, "rb") as f:
            f.seek(size - len(MAGIC) - _FOOTER_RECORD)
            tail = f.read()
    except OSError:
        return False
    return tail.endswith(MAGIC) and tail[0] == _FOOTER_OPCODE


def _readable_records(stream: IO[bytes]) -> tuple[list[Any], str | None]:
    """Every record of the completed part of an MCAP stream, and what ended the reading when it was not the Footer."""
    records: list[Any] = []
    try:
        for record in StreamReader(stream, validate_crcs=True, record_size_limit=_RECORD_LIMIT).records:
            records.append(record)
    except Exception as exc:  # whatever a torn tail raises (EndOfFile, length limit, CRC, zstd) ends the data
        return records, f"{type(exc).__name__}: {exc}"
    return records, None


def read_log(path: Path | str) -> dict[str, list[tuple[int, dict[str, Any]]]]:
    """Records per channel, `[(log_time_ns, record), ...]` in file order, of a finished or unfinished (crashed) file."""
    with open(path, "rb") as f:
        records, _ = _readable_records(f)
    topics: dict[int, str] = {}
    out: dict[str, list[tuple[int, dict[str, Any]]]] = collections.defaultdict(list)
    for record in records:
        if isinstance(record, Channel):
            topics[record.id] = record.topic
        elif isinstance(record, Message) and record.channel_id in topics:
            out[topics[record.channel_id]].append((record.log_time, json.loads(record.data)))
    return dict(out)


def recover(path: Path, compression: str = "zstd") -> Recovery:
    """Rewrite the completed chunks of an unfinished file into `<stem>.recovered.mcap`; rename it `<name>.broken`."""
    with open(path, "rb") as f:
        records, tail_error = _readable_records(f)
    messages = sum(isinstance(r, Message) for r in records)
    target: Path | None = path.with_name(path.stem + ".recovered.mcap")
    if messages and target is not None:
        with open(target, "wb") as out:
            writer = Writer(out, compression=_COMPRESSION[compression])
            writer.start(profile="", library="eiknn-hil recover")
            schema_ids: dict[int, int] = {}
            channel_ids: dict[int, int] = {}
            for r in records:
                if isinstance(r, Schema):
                    schema_ids[r.id] = writer.register_schema(r.name, r.encoding, r.data)
                elif isinstance(r, Channel):
                    channel_ids[r.id] = writer.register_channel(r.topic, r.message_encoding,
                                                                schema_ids.get(r.schema_id, 0), r.metadata)
                elif isinstance(r, Metadata):
                    writer.add_metadata(r.name, dict(r.metadata))
                elif isinstance(r, Message) and r.channel_id in channel_ids:
                    writer.add_message(channel_ids[r.channel_id], r.log_time, r.data, r.publish_time, r.sequence)
            writer.add_metadata("recovery", {"source": path.name, "messages": str(messages),
                                             "tail_error": tail_error or ""})
            writer.finish()
    else:
        target = None
    broken = path.with_name(path.name + ".broken")
    os.replace(path, broken)
    log.warning("recovered %d messages from unfinished log %s into %s (%s); original kept as %s",
                messages, path, target, tail_error, broken)
    return Recovery(path, target, broken, messages, tail_error)


def recover_unfinished(directory: Path, compression: str = "zstd") -> list[Recovery]:
    """Recover every unfinished `*.mcap` of `directory` (files a crash left behind)."""
    return [recover(p, compression) for p in sorted(directory.glob("*.mcap"))
            if not is_finished(p) and not _in_use(p)]


def _open_new(path: Path) -> IO[bytes]:
    stream = open(path, "xb")  # noqa: SIM115 - O_EXCL: never overwrite an earlier run's log nor share one
    # held while this process writes it: a run started beside it in the same folder must not take it for a crash's
    # (recover_unfinished skips a file another process holds)
    fcntl.flock(stream.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    return stream


def _in_use(path: Path) -> bool:
    """Another process (or another logger of this one) holds ``path`` open for writing (its flock)."""
    try:
        with open(path, "rb") as f:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)  # released when f closes
    except BlockingIOError:
        return True
    except OSError:
        return False
    return False


def run_id_at(t: float) -> str:
    """The run id of a run started at ``t`` (s since the epoch, UTC): ISO 8601 basic to the millisecond, so names
    sort by start time, e.g. 20261222T121241.123Z."""
    ms = int(t * 1000)
    return time.strftime("%Y%m%dT%H%M%S", time.gmtime(ms // 1000)) + f".{ms % 1000:03d}Z"


class McapLogger:
    """Logs cycle records to MCAP files in `settings.dir`, named `<run_id>_<NNN>.mcap`.

    Without a `run_id` it is the start's time to the millisecond (:func:`run_id_at`; `started_at`, default now); when
    a run started in the same millisecond holds that name in the folder, the next free millisecond: a restart in
    the same second (or a second process beside it) never fails on "File exists", and names still sort by start.

    `submit` may be called from any thread; the record is not copied, so hand over a fresh dict each time.
    `open_file` is the seam through which tests inject a failing file; the service leaves it alone.
    """

    def __init__(self, settings: LogSettings, run_id: str | None = None, metadata: Mapping[str, str] | None = None,
                 *, open_file: Callable[[Path], IO[bytes]] = _open_new, started_at: float | None = None) -> None:
        self.settings = settings
        self._started_at = time.time() if started_at is None else started_at
        self._own_id = run_id is None  # named by its start: a taken name moves on to the next millisecond
        self.run_id = run_id or run_id_at(self._started_at)
        self.metadata = {str(k): str(v) for k, v in (metadata or {}).items()}
        self._open_file = open_file
        self._queue: collections.deque[tuple[str, int, dict[str, Any]]] = collections.deque()
        self._lock = threading.Lock()  # keeps the queue bound and the drop count exact with several producers
        self._idle = threading.Condition()
        self._stopping = threading.Event()
        self._thread: threading.Thread | None = None
        self._accepting = False
        self._accepted = 0
        self._handled = 0
        self._dropped = 0
        self._written = 0
        self._rejected = 0
        self._bytes_done = 0
        self._bytes = 0
        self._files: list[Path] = []
        self._degraded = False
        self._reason: str | None = None
        self._recovered: tuple[Recovery, ...] = ()
        self._stream: IO[bytes] | None = None
        self._writer: Writer | None = None
        self._channel_ids: dict[str, int] = {}
        self._file_first_ns: int | None = None
        self._chunk_first_ns: int | None = None
        self._chunk_opened = 0.0

    # ---- cycle side --------------------------------------------------------------------------------------------
    def submit(self, channel: str, log_time_ns: int, record: dict[str, Any]) -> bool:
        """Queue one record for `channel` (a key of `schemas.CHANNELS`). False when it was dropped (and counted)."""
        with self._lock:
            if not self._accepting or self._degraded or len(self._queue) >= self.settings.queue_size:
                if self.settings.enabled:  # a disabled log drops by design, not by loss
                    self._dropped += 1
                return False
            self._queue.append((channel, log_time_ns, record))
            self._accepted += 1
            return True

    def stats(self) -> LogStats:
        return LogStats(self.settings.enabled, self._written, self._dropped, self._rejected, self._bytes,
                        tuple(self._files), self._degraded, self._reason, self._recovered)

    # ---- lifecycle ---------------------------------------------------------------------------------------------
    def start(self) -> None:
        """Recover what a crash left in the folder, open the first file and start the writer thread."""
        if not self.settings.enabled or self._thread is not None:
            return
        try:
            self.settings.dir.mkdir(parents=True, exist_ok=True)
            self._recovered = tuple(recover_unfinished(self.settings.dir, self.settings.compression))
            self._open_next()
        except OSError as exc:
            raise LogSetupError(f"MCAP log in {self.settings.dir}: {exc.strerror or exc}; choose a writable, "
                                f"non-full log folder (or a new run id), or disable logging") from exc
        self._accepting = True
        self._thread = threading.Thread(target=self._run, name="mcap-log", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 10.0) -> bool:
        """Write what is queued, finish the file (summary and footer) and stop. Idempotent; False on timeout."""
        with self._lock:
            self._accepting = False
        self._stopping.set()
        if self._thread is not None:
            self._thread.join(timeout)
            return not self._thread.is_alive()
        return True

    def wait_idle(self, timeout: float) -> bool:
        """Wait until every record accepted so far has been handled by the writer thread (for tests and tools)."""
        with self._idle:
            return self._idle.wait_for(lambda: self._handled >= self._accepted, timeout)

    # ---- writer thread -----------------------------------------------------------------------------------------
    def _run(self) -> None:
        while True:
            handled = 0
            while self._queue:
                self._write(*self._queue.popleft())
                handled += 1
            if handled:
                with self._idle:
                    self._handled += handled
                    self._idle.notify_all()
                continue
            if self._stopping.is_set():
                break
            if self._chunk_first_ns is not None and time.monotonic() - self._chunk_opened >= self.settings.max_loss_s:
                self._guarded(self._end_chunk)  # the cycle went quiet: do not keep the open chunk in memory
            self._stopping.wait(_POLL_S)
        self._guarded(self._close_file)

    def _write(self, channel: str, log_time_ns: int, record: dict[str, Any]) -> None:
        if self._degraded or self._writer is None:
            with self._lock:
                self._dropped += 1
            return
        channel_id = self._channel_ids.get(channel)
        if channel_id is None:
            self._reject(f"unknown channel {channel!r}; channels are {', '.join(schemas.CHANNELS)}")
            return
        try:
            data = schemas.encode(record)
        except (TypeError, ValueError) as exc:
            self._reject(f"{channel}: {exc}")
            return
        self._guarded(self._add, channel_id, log_time_ns, data)

    def _add(self, channel_id: int, log_time_ns: int, data: bytes) -> None:
        assert self._writer is not None
        if self._file_first_ns is None:  # the first record fixes the file's start time, for time rotation
            self._file_first_ns = log_time_ns
        if log_time_ns - self._file_first_ns >= self.settings.rotate_seconds * 1e9 or (
                self._bytes - self._bytes_done >= self.settings.rotate_bytes):
            self._close_file()
            self._open_next(log_time_ns)
        if self._chunk_first_ns is None:
            self._chunk_first_ns, self._chunk_opened = log_time_ns, time.monotonic()
        elif log_time_ns - self._chunk_first_ns >= self.settings.max_loss_s * 1e9:
            self._end_chunk()  # the chunk spans max_loss_s: write it before it holds more than a crash may lose
            self._chunk_first_ns, self._chunk_opened = log_time_ns, time.monotonic()
        self._writer.add_message(channel_id, log_time_ns, data, log_time_ns)
        self._written += 1
        if self._stream is not None:
            self._bytes = self._bytes_done + self._stream.tell()  # size-based chunk ends show up here too

    def _end_chunk(self) -> None:
        assert self._writer is not None and self._stream is not None
        self._writer.flush()
        if self.settings.fsync:
            os.fsync(self._stream.fileno())
        self._bytes = self._bytes_done + self._stream.tell()
        self._chunk_first_ns = None

    def _open_next(self, first_ns: int | None = None) -> None:
        path = self.settings.dir / f"{self.run_id}_{len(self._files):03d}.mcap"
        for later_ms in range(1, _NAME_TRIES):
            try:
                stream = self._open_file(path)
                break
            except FileExistsError:
                if not self._own_id or self._files:
                    raise  # a name given by the caller, or a later file of this run: not ours to rename
                self.run_id = run_id_at(self._started_at + later_ms / 1000)
                path = self.settings.dir / f"{self.run_id}_000.mcap"
        else:
            stream = self._open_file(path)
        self._files.append(path)
        self._stream = stream
        writer = Writer(stream, chunk_size=self.settings.chunk_size,
                        compression=_COMPRESSION[self.settings.compression])
        writer.start(profile="", library="eiknn-hil")
        writer.add_metadata("run", {"run_id": self.run_id, "file_index": str(len(self._files) - 1), **self.metadata})
        self._channel_ids = {}
        for topic, schema in schemas.CHANNELS.items():
            schema_id = writer.register_schema(schema["title"], schemas.SCHEMA_ENCODING, schemas.schema_bytes(topic))
            self._channel_ids[topic] = writer.register_channel(topic, schemas.MESSAGE_ENCODING, schema_id)
        self._writer = writer
        self._file_first_ns = first_ns
        self._chunk_first_ns = None
        stream.flush()

    def _close_file(self) -> None:
        writer, stream = self._writer, self._stream
        self._writer = None
        if writer is not None and stream is not None:
            writer.finish()
            stream.flush()
            self._bytes = self._bytes_done + stream.tell()
            self._bytes_done = self._bytes
            self._stream = None
            stream.close()

    def _guarded(self, step: Callable[..., None], *args: Any) -> None:
        """Run one I/O step; an OS error degrades the logger instead of reaching anyone."""
        try:
            step(*args)
        except OSError as exc:
            self._degrade(exc)

    def _degrade(self, exc: OSError) -> None:
        name = errno.errorcode.get(exc.errno or 0, "error")
        self._degraded = True
        self._reason = f"write failed ({name}): {exc.strerror or exc}; logging stopped, the cycle continues"
        log.error("MCAP log %s: %s", self._files[-1] if self._files else self.settings.dir, self._reason)
        stream, self._stream, self._writer = self._stream, None, None
        self._chunk_first_ns = None  # no open chunk any more: the quiet-cycle flush must not touch the closed file
        if stream is not None:
            with contextlib.suppress(OSError):  # the buffered tail cannot be written either; recovered at next start
                stream.close()

    def _reject(self, reason: str) -> None:
        self._rejected += 1
        if self._rejected == 1 or self._rejected % 1000 == 0:  # throttled: a bad record may come every cycle
            log.error("MCAP log rejected %d records; latest: %s", self._rejected, reason)


def measure(n: int = 200_000) -> dict[str, float]:
    """Cost of `submit` on the calling thread, with the writer thread running on a real file (a benchmark)."""
    import tempfile

    record = schemas.EXAMPLES["/state"]
    with tempfile.TemporaryDirectory() as tmp:
        logger = McapLogger(LogSettings(dir=Path(tmp), queue_size=n + 1), run_id="bench")
        logger.start()
        t0_ns = time.time_ns()
        costs = []
        for i in range(n):
            start = time.perf_counter_ns()
            logger.submit("/state", t0_ns + i * 1_000_000, record)
            costs.append(time.perf_counter_ns() - start)
        logger.stop(timeout=120)
        stats = logger.stats()
    costs.sort()
    # The max is set by the interpreter, not by submit: a gen-2 garbage collection or the GIL held by the writer
    # thread (sys.getswitchinterval(), 5 ms by default) stalls whichever thread runs Python at that moment.
    return {"submit_p50_us": costs[n // 2] / 1e3, "submit_p99_us": costs[int(n * 0.99)] / 1e3,
            "submit_p999_us": costs[int(n * 0.999)] / 1e3, "submit_max_us": costs[-1] / 1e3, "messages": n,
            "written": stats.written, "dropped": stats.dropped,
            "bytes_per_message": stats.bytes / max(stats.written, 1)}


if __name__ == "__main__":
    for key, value in measure().items():
        print(f"{key}: {value:.3f}" if isinstance(value, float) else f"{key}: {value}")
