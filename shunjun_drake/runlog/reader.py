"""Read a run log, whole or cut short: every message up to the last complete chunk.

``read_log(path) -> RunLogData``: the messages in log-time order (JSON topics
decoded to dicts, protobuf topics to their message classes), and ``end``:
whether the file was finished, and if not how far it could be read (the byte,
the last message's time) and why it stops there. The reader walks the
records from the start (the summary at the end of a finished file is not
needed), checking each chunk's CRC, so a file killed mid-write reads as the
prefix it has.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

from mcap.exceptions import EndOfFile
from mcap.records import Channel, Footer, Message, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import MCAP0_MAGIC as MCAP_MAGIC
from mcap_protobuf.decoder import DecoderFactory

from shunjun_drake.camera.frames import Intrinsics
from shunjun_drake.errors import ConfigError
from shunjun_drake.runlog.images import decode_frame
from shunjun_drake.runlog.topics import FRAME_TOPICS


@dataclass
class LogEnd:
    """Where reading stopped."""
    complete: bool                 # the file has MCAP's footer: closed properly
    bytes_read: int                # bytes up to the end of the last whole record
    file_bytes: int
    last_time_s: float             # log time of the last message read [s] (nan: none)
    reason: str = ""               # why a cut-short file stops where it does

    def describe(self) -> str:
        if self.complete:
            return f"complete ({self.file_bytes} bytes, to t = {self.last_time_s:.3f} s)"
        return (f"cut short: read {self.bytes_read} of {self.file_bytes} bytes, up to "
                f"t = {self.last_time_s:.3f} s ({self.reason})")


@dataclass
class LogMessage:
    topic: str
    t: float          # log time [s]
    data: object      # dict (JSON topics) or a protobuf message


@dataclass
class RunLogData:
    path: Path
    messages: list[LogMessage]
    end: LogEnd
    _by_topic: dict = field(default_factory=dict, repr=False)

    def __post_init__(self):
        for m in self.messages:
            self._by_topic.setdefault(m.topic, []).append(m)

    def topic(self, name: str) -> list[LogMessage]:
        return self._by_topic.get(name, [])

    def counts(self) -> dict[str, int]:
        return {k: len(v) for k, v in sorted(self._by_topic.items())}

    def first(self, name: str):
        """The data of the first message on `name`, or None."""
        msgs = self.topic(name)
        return msgs[0].data if msgs else None

    def segments(self, kind: str | None = None) -> list["Segment"]:
        """The log's segments (one per /run/setup), of `kind` when given, in time order."""
        setups = self.topic("/run/setup")
        out = []
        for i, m in enumerate(setups):
            end = setups[i + 1].t if i + 1 < len(setups) else math.inf
            if kind is None or m.data.get("kind") == kind:
                out.append(Segment(self, m.data, m.t, end))
        return out


@dataclass
class Segment:
    """One step of a run, with its own clock: messages in [start_s, end_s) of log time,
    their times made the step's own again (log time - the segment's offset)."""
    log: RunLogData
    setup: dict
    start_s: float
    end_s: float

    @property
    def offset_s(self) -> float:
        return float(self.setup.get("time_offset_s", 0.0))

    def topic(self, name: str) -> list[LogMessage]:
        return [LogMessage(m.topic, m.t - self.offset_s, m.data) for m in self.log.topic(name)
                if self.start_s - 1e-9 <= m.t < self.end_s - 1e-9]

    def camera(self) -> tuple[Intrinsics, Intrinsics, list]:
        """(depth intrinsics, colour intrinsics, scale) from the setup's camera."""
        cam = self.setup.get("camera")
        if not cam:
            raise ConfigError(f"{self.log.path}: the {self.setup.get('kind')!r} segment's "
                              f"/run/setup has no camera, so its frames cannot be decoded")
        return Intrinsics(**cam["depth"]), Intrinsics(**cam["color"]), cam["scale"]

    def frames(self) -> list:
        """Every whole camera frame of the segment, as CameraFrame, in time order."""
        depth, color, scale = self.camera()
        groups: dict[float, dict] = {}
        for name in FRAME_TOPICS:
            for m in self.topic(name):
                groups.setdefault(m.t, {})[name] = m.data
        return [decode_frame(t, g, depth, color, scale) for t, g in sorted(groups.items())
                if "/camera/depth" in g and "/camera/color_registered" in g]


def read_log(path) -> RunLogData:
    """Every message of the MCAP at `path` that can be read (see the module docstring).

    Raises:
        ConfigError: the file does not exist or is not an MCAP file at all.
    """
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"run log {path} does not exist")
    size = path.stat().st_size
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    decoders: dict[int, object] = {}
    factory = DecoderFactory()
    messages: list[LogMessage] = []
    complete, reason, good = False, "", 0
    with open(path, "rb") as f:
        if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            raise ConfigError(f"{path} is not an MCAP run log (it does not start with MCAP's "
                              f"magic bytes)")
        f.seek(0)
        reader = StreamReader(f, validate_crcs=True)
        records = reader.records
        try:
            for record in records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Message) and record.channel_id in channels:
                    channel = channels[record.channel_id]
                    messages.append(LogMessage(channel.topic, record.log_time * 1e-9,
                                               _decode(channel, schemas, decoders, factory,
                                                       record.data)))
                elif isinstance(record, Footer):
                    complete = True
                good = f.tell()
        except EndOfFile:
            reason = "the file ends inside a record"
        except Exception as e:  # a torn chunk: bad CRC, zstd or struct errors
            if good <= 8:
                raise ConfigError(f"{path} is not an MCAP run log: {e}") from None
            reason = f"a damaged record ({type(e).__name__}: {e})"
        if complete:
            good = f.tell()                 # and the closing magic
    if good == 0 and not messages:
        raise ConfigError(f"{path} is not an MCAP run log (no MCAP header)")
    messages.sort(key=lambda m: m.t)
    last = messages[-1].t if messages else math.nan
    return RunLogData(path, messages, LogEnd(complete, good, size, last, reason))


def _decode(channel: Channel, schemas, decoders, factory, data: bytes):
    if channel.message_encoding == "json":
        return json.loads(data)
    decoder = decoders.get(channel.id)
    if decoder is None:
        decoder = factory.decoder_for(channel.message_encoding, schemas.get(channel.schema_id))
        decoders[channel.id] = decoder
    return decoder(data) if decoder else data
