"""RunLog: one MCAP file per run, written as the run goes so a killed run leaves a readable prefix.

API::

    with open_run_log("bout.mcap", command="demo") as runlog:   # also makes it the active log
        runlog.write("/match/call", t, {"technique": "men"})    # JSON channel, made on first use
        runlog.write("/log", t, foxglove_log_message)          # a protobuf message: its schema
    write("/match/call", t, {...})     # module level: the active log, a no-op when there is none

A topic is made on its first message: a protobuf message (Foxglove's
well-known schemas, ``foxglove_schemas_protobuf``) gets its own schema, a
dict or dataclass a JSON channel whose JSON schema comes from
:data:`shunjun_drake.runlog.topics.SCHEMAS` (or ``{"type": "object"}``;
:meth:`RunLog.add_topic` declares one). ``t`` is the run's time [s]
(simulation or station time). A run of several steps, each with its own
clock from 0 (the demo: collection, the look, the bout), puts each in a
*segment* (:meth:`RunLog.new_segment`): its messages are logged at ``t +
offset_s``, the offset a whole second past the previous segment's end, so
Foxglove's timeline shows the steps one after another; the payloads keep
the step's own times and ``/run/setup`` each segment's offset.

Crash safety: messages collect in a zstd chunk of at most ``chunk_bytes``;
a chunk is written and the file flushed (and fsynced) when it is full or
``flush_period_s`` of wall time has passed since the last flush, so a killed
run loses at most that much. A closed log has MCAP's summary and index; one
cut short is read with :func:`shunjun_drake.runlog.reader.read_log`.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import threading
import time
from pathlib import Path

from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import register_schema

from shunjun_drake.errors import ConfigError
from shunjun_drake.runlog.topics import SCHEMAS, log_message, to_json_bytes

log = logging.getLogger(__name__)

PROFILE = "shunjun"
#: Written into the MCAP header and the /run/info message.
LOG_FORMAT_VERSION = 1


class RunLog:
    """An MCAP file being written (see the module docstring).

    Args:
        path: the .mcap file; it must not exist unless ``overwrite``.
        command: what made it ("demo", "run", "calibrate collect", ...), in /run/info.
        chunk_bytes: uncompressed chunk size; a chunk is written when it is full.
        flush_period_s: wall time between forced flushes (the most a crash loses).
    """

    def __init__(self, path, *, command: str = "", chunk_bytes: int = 256 * 1024,
                 flush_period_s: float = 1.0, overwrite: bool = False, info: dict | None = None):
        self.path = Path(path)
        if self.path.suffix != ".mcap":
            raise ConfigError(f"run log {self.path}: the name must end in .mcap (Foxglove and "
                              f"the mcap tools go by it)")
        if self.path.exists() and not overwrite:
            raise ConfigError(f"run log {self.path} exists; choose another name or pass --force")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb")
        self._writer = Writer(self._file, chunk_size=chunk_bytes,
                              compression=CompressionType.ZSTD)
        self._writer.start(profile=PROFILE, library=f"shunjun_drake runlog {LOG_FORMAT_VERSION}")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._sequence: dict[str, int] = {}
        self._lock = threading.RLock()
        self._flush_period_s = flush_period_s
        self._last_flush = time.monotonic()
        self._closed = False
        #: The newest log time written [s] (error messages from Python logging take it).
        self.time_s = 0.0
        #: The current segment's name and the offset added to its times [s].
        self.segment = ""
        self.offset_s = 0.0
        self.counts: dict[str, int] = {}
        self.write("/run/info", 0.0, {"command": command, "format_version": LOG_FORMAT_VERSION,
                                      "wall_time_unix_s": time.time(), **(info or {})})
        self.flush()

    # ------------------------------------------------------------------
    def add_topic(self, topic: str, schema: dict | None = None) -> None:
        """Declare a JSON topic's schema before its first message (optional)."""
        with self._lock:
            if topic not in self._channels:
                self._json_channel(topic, schema or SCHEMAS.get(topic))

    def new_segment(self, name: str) -> float:
        """Start a segment (see the module docstring); returns its time offset [s]."""
        with self._lock:
            if sum(self.counts.values()) > 1:          # more than /run/info
                self.offset_s = float(math.ceil(self.time_s + 1.0))
            self.segment = name
            return self.offset_s

    def write(self, topic: str, t: float, obj) -> None:
        """Log ``obj`` on ``topic`` at run time ``t`` [s] of the current segment: a protobuf
        message, or anything :func:`shunjun_drake.runlog.topics.to_plain` turns into JSON
        (dict, dataclass, ...)."""
        if self._closed:
            return
        with self._lock:
            if hasattr(obj, "SerializeToString") and hasattr(obj, "DESCRIPTOR"):
                channel = self._channels.get(topic)
                if channel is None:
                    channel = self._proto_channel(topic, type(obj))
                data = obj.SerializeToString()
            else:
                channel = self._channels.get(topic)
                if channel is None:
                    channel = self._json_channel(topic, SCHEMAS.get(topic))
                data = to_json_bytes(obj)
            t = float(t) + self.offset_s
            ns = max(0, int(round(t * 1e9)))
            seq = self._sequence.get(topic, 0)
            self._sequence[topic] = seq + 1
            self._writer.add_message(channel, log_time=ns, publish_time=ns, data=data,
                                     sequence=seq)
            self.counts[topic] = seq + 1
            self.time_s = max(self.time_s, t)
            if time.monotonic() - self._last_flush >= self._flush_period_s:
                self.flush()

    def flush(self) -> None:
        """Write the chunk in progress and push the file to the disk."""
        with self._lock:
            if self._closed:
                return
            self._writer.flush()
            os.fsync(self._file.fileno())
            self._last_flush = time.monotonic()

    def close(self) -> None:
        """Finish the file (summary and index) and close it."""
        with self._lock:
            if self._closed:
                return
            self._writer.finish()
            self._file.flush()
            os.fsync(self._file.fileno())
            self._file.close()
            self._closed = True

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # ------------------------------------------------------------------
    def _proto_channel(self, topic: str, cls) -> int:
        name = cls.DESCRIPTOR.full_name
        if name not in self._schemas:
            self._schemas[name] = register_schema(self._writer, cls)
        self._channels[topic] = self._writer.register_channel(
            topic=topic, message_encoding="protobuf", schema_id=self._schemas[name])
        return self._channels[topic]

    def _json_channel(self, topic: str, schema: dict | None) -> int:
        schema = schema or {"type": "object"}
        name = schema.get("title", topic.strip("/").replace("/", "."))
        key = "json:" + name
        if key not in self._schemas:
            self._schemas[key] = self._writer.register_schema(
                name=name, encoding="jsonschema", data=json.dumps(schema).encode())
        self._channels[topic] = self._writer.register_channel(
            topic=topic, message_encoding="json", schema_id=self._schemas[key])
        return self._channels[topic]


# --------------------------------------------------------------------------
# The active log: what tools and systems deep in a run write to without passing it around.
_active: list[RunLog] = []


def active_log() -> RunLog | None:
    """The innermost log opened with :func:`open_run_log`, or None."""
    return _active[-1] if _active else None


def write(topic: str, t: float, obj) -> None:
    """``active_log().write(topic, t, obj)``, or nothing when no log is open."""
    runlog = active_log()
    if runlog is not None:
        runlog.write(topic, t, obj)


class _ErrorsToLog(logging.Handler):
    """Python log records at WARNING and above of shunjun_drake into /log (foxglove.Log)."""

    def __init__(self, runlog: RunLog):
        super().__init__(logging.WARNING)
        self._runlog = runlog

    def emit(self, record):
        try:
            t = self._runlog.time_s
            self._runlog.write("/log", t - self._runlog.offset_s, log_message(record, t))
        except Exception:  # a log record must never break the run
            self.handleError(record)


@contextlib.contextmanager
def open_run_log(path, *, command: str = "", overwrite: bool = False, info: dict | None = None,
                 **kw):
    """Open a RunLog, make it the active log (and route warnings and errors into /log), yield
    it, and close it whatever happens -- a run that fails still leaves a whole file."""
    runlog = RunLog(path, command=command, overwrite=overwrite, info=info, **kw)
    handler = _ErrorsToLog(runlog)
    logger = logging.getLogger("shunjun_drake")
    logger.addHandler(handler)
    _active.append(runlog)
    try:
        yield runlog
    except BaseException as e:
        runlog.write("/run/error", runlog.time_s - runlog.offset_s,
                     {"error": type(e).__name__, "message": str(e)})
        raise
    finally:
        _active.remove(runlog)
        logger.removeHandler(handler)
        runlog.close()
