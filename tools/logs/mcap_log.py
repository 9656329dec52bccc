"""Run logs as MCAP files: one JSON-schema channel per topic, plus Foxglove well-known schema views.

The Foxglove SDK writes the file (and, with `--live`, streams the same channels to viewers). Messages are
written unchunked and flushed every few hundred, so a run that dies (fault, Ctrl-C, crash) leaves a file
that the streaming reader still reads up to the last flush. `read_log` / `load_topics` read the JSON
channels of both log formats (`LOG_FORMAT`); `log_info` counts every channel.
"""

from __future__ import annotations

import json
import math
import struct
from collections import Counter, defaultdict
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from mcap.exceptions import EndOfFile, McapError, UnsupportedCompressionError
from mcap.reader import make_reader
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

if TYPE_CHECKING:
    from tools.logs.foxglove_scene import RobotScene, SceneStreams
    from tools.logs.live import LiveAddress, LiveServer

_NUMBER_ARRAY = {"type": "array", "items": {"type": "number"}}

# Schemas of the topics the stack writes; other topics get a generic object schema.
TOPIC_SCHEMAS: dict[str, dict[str, Any]] = {
    "/arm/state": {
        "type": "object",
        "properties": {
            "names": {"type": "array", "items": {"type": "string"}},
            "position": _NUMBER_ARRAY,
            "velocity": _NUMBER_ARRAY,
            "effort": _NUMBER_ARRAY,
        },
    },
    "/controller/step": {
        "type": "object",
        "properties": {"phase": {"type": "string"}, "step_ms": {"type": "number"}, "q_d": _NUMBER_ARRAY},
    },
    "/sim/object": {
        "type": "object",
        "properties": {"position": _NUMBER_ARRAY, "quaternion": _NUMBER_ARRAY},
    },
}
TOPIC_SCHEMAS["/hand/state"] = TOPIC_SCHEMAS["/arm/state"]


def finite_json(value: Any, found: list[str] | None = None, path: str = "") -> Any:
    """`value` with every NaN/inf float as null (JSON has neither), so every reader can parse it; the dotted
    paths of those it replaced are appended to `found` when given."""
    if isinstance(value, float) and not math.isfinite(value):
        if found is not None:
            found.append(path)
        return None
    if isinstance(value, dict):
        return {k: finite_json(v, found, f"{path}.{k}" if path else str(k)) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [finite_json(v, found, f"{path}[{i}]") for i, v in enumerate(value)]
    return value


KNOWN_TOPICS = (
    "/run/config", "/run/process", "/run/outcome", "/arm/state", "/hand/state", "/controller/step",
    "/controller/outcome", "/contacts",
    "/sim/object", "/sim/contacts", "/sim/grip", "/loop/event", "/loop/fault", "/devices/counters",
)  # fmt: skip
"""Topics the stack writes: their channels exist from the start, so a live viewer can subscribe to all of them
before the first message. Any other topic gets its channel on first use, and live viewers miss its messages
until they have subscribed to it (the log has them all): add new stack topics here."""

LOG_FORMAT = "2"
"""1: JSON channels only, written with the `mcap` package (library "coorgrasp"). 2: the same JSON channels written
with the Foxglove SDK, plus Foxglove well-known schema channels (protobuf) derived from them
(`tools.logs.foxglove_scene`); marked by the metadata record "coorgrasp" {"log_format": "2"}."""

FLUSH_EVERY = 200


class McapRecorder:
    """A `Recorder` writing every record to one MCAP file through the Foxglove SDK; use as a context manager.

    Every record goes to its JSON channel (topic and content as the readers here expect). With `scene`, the
    Foxglove well-known views derived from the records (`SceneStreams`: frames, joint states, contacts, force
    arrows, friction cones, scalars) go on their own topics alongside. With `live`, a Foxglove WebSocket server
    on the same SDK context streams exactly these channels; `live_wait_s` > 0 waits that long at most for a
    viewer to subscribe before returning (dry runs: the viewer sees the run from its first message).
    """

    def __init__(
        self,
        path: str | Path,
        scene: RobotScene | None = None,
        live: LiveAddress | None = None,
        live_wait_s: float = 0.0,
    ) -> None:
        import foxglove
        from foxglove.mcap import MCAPWriteOptions

        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._context = foxglove.Context()
        self.live: LiveServer | None = None
        if live is not None:
            from tools.logs.live import LiveServer, announce

            self.live = LiveServer(self._context, live)
            announce(self.live, live_wait_s)
        # Unchunked and uncompressed, flushed every FLUSH_EVERY messages: a run that dies leaves a file that the
        # streaming reader still reads up to the last flush.
        options = MCAPWriteOptions(compression=None, use_chunks=False, profile="")
        self._writer = foxglove.open_mcap(self.path, allow_overwrite=True, context=self._context,
                                          writer_options=options)  # fmt: skip
        self._writer.write_metadata("coorgrasp", {"log_format": LOG_FORMAT, "writer": "coorgrasp"})
        self._channels: dict[str, Any] = {}
        for topic in KNOWN_TOPICS:
            self._channel(topic)
        self.scene: SceneStreams | None = None
        if scene is not None:
            from tools.logs.foxglove_scene import SceneStreams

            self.scene = SceneStreams(self._context, scene)
        self._sequence = 0
        self.counts: Counter[str] = Counter()
        self._closed = False
        if self.live is not None and live_wait_s > 0:
            self.live.wait_for_viewer(live_wait_s)

    def _channel(self, topic: str) -> Any:
        channel = self._channels.get(topic)
        if channel is None:
            import foxglove

            schema = TOPIC_SCHEMAS.get(topic, {"type": "object"})
            channel = foxglove.Channel(
                topic,
                schema=foxglove.Schema(
                    name=topic.strip("/").replace("/", ".") or "root",
                    encoding="jsonschema",
                    data=json.dumps(schema).encode(),
                ),
                message_encoding="json",
                context=self._context,
            ).base  # the SDK's own channel: no per-call Python wrapper
            self._channels[topic] = channel
        return channel

    def record(self, topic: str, time: float, message: dict) -> None:
        if self._closed:
            return
        stamp = max(0, round(time * 1e9))
        try:  # the common case has no NaN/inf: skip the recursive clean-up
            data = json.dumps(message, separators=(",", ":"), allow_nan=False).encode()
        except ValueError:
            data = json.dumps(finite_json(message), separators=(",", ":"), allow_nan=False).encode()
        self._channel(topic).log(data, stamp)
        if self.scene is not None:
            try:
                self.scene.record(topic, time, message)
            except Exception as exc:  # the views are for people watching: a bug there must never end a run
                self.scene = None
                self._channel("/log/views_error").log(
                    json.dumps({"topic": topic, "error": f"{type(exc).__name__}: {exc}"}).encode(), stamp
                )
        self._sequence += 1
        self.counts[topic] += 1
        if self._sequence % FLUSH_EVERY == 0:
            self._writer.flush()

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._writer.close()
            if self.live is not None:
                self.live.stop()

    def __enter__(self) -> McapRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass(frozen=True)
class LogRecord:
    topic: str
    time: float
    message: dict[str, Any]


class MemoryRecorder:
    """A `Recorder` that keeps records in memory by topic: batch evaluation, where no file is wanted.

    Messages are kept as given (no JSON encoding), so metrics read exactly what an MCAP log holds.
    """

    def __init__(self) -> None:
        self.topics: dict[str, list[LogRecord]] = defaultdict(list)

    def record(self, topic: str, time: float, message: dict) -> None:
        self.topics[topic].append(LogRecord(topic, time, message))

    def close(self) -> None:
        return None


class LogFormatError(ValueError):
    """A file this reader cannot read as a coorgrasp log (says which format it is and why)."""


def _raw_records(path: str | Path) -> Iterator[tuple[Channel, Schema | None, Message]]:
    """Every message of a file with its channel and schema, also from a file cut short by a crash."""
    with open(path, "rb") as f:
        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        try:
            for record in StreamReader(f, skip_magic=False).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Message):
                    channel = channels[record.channel_id]
                    yield channel, schemas.get(channel.schema_id), record
        except UnsupportedCompressionError as exc:
            raise LogFormatError(
                f"{path}: its chunks are compressed ({exc}); coorgrasp writes its logs uncompressed and reads "
                "compressed ones only with that package installed (e.g. a log re-saved by Foxglove)"
            ) from exc
        except (EOFError, EndOfFile, McapError, struct.error, ValueError) as exc:
            if not channels and "magic" in str(exc).lower():
                raise
            return  # a truncated tail (the run died mid-write): keep what was read


def read_log(path: str | Path) -> Iterator[LogRecord]:
    """Every JSON message of a log in file order, also from a file cut short by a crash.

    Reads both formats (`LOG_FORMAT`): the Foxglove well-known schema channels of format 2 are views derived from
    the JSON channels and are skipped here (`log_info` counts them). A file with messages but no JSON channel at
    all is not a coorgrasp log: `LogFormatError` says which encodings it has.
    """
    other: set[str] = set()
    json_seen = False
    for channel, _, message in _raw_records(path):
        if channel.message_encoding == "json":
            json_seen = True
            yield LogRecord(channel.topic, message.log_time * 1e-9, json.loads(message.data))
        else:
            other.add(channel.message_encoding or "(none)")
    if other and not json_seen:
        raise LogFormatError(
            f"{path}: no JSON channels (message encodings: {', '.join(sorted(other))}): not a coorgrasp run log; "
            f"coorgrasp reads format 1 (JSON channels) and format {LOG_FORMAT} (JSON channels with Foxglove "
            "schema channels alongside)"
        )


def log_format(path: str | Path) -> str:
    """'2' (Foxglove SDK writer, well-known schema channels alongside), '1' (JSON only), else 'foreign'."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        library = reader.get_header().library
        try:
            for metadata in reader.iter_metadata():
                if metadata.name == "coorgrasp":
                    return metadata.metadata.get("log_format", "?")
        except (McapError, EOFError, EndOfFile, struct.error, ValueError):
            pass  # no summary (a crashed run): fall back to the stream below
    if library == "coorgrasp":
        return "1"
    with open(path, "rb") as f:
        try:
            for record in StreamReader(f, skip_magic=False).records:
                if isinstance(record, Metadata) and record.name == "coorgrasp":
                    return record.metadata.get("log_format", "?")
                if isinstance(record, Message):
                    break
        except (McapError, EOFError, EndOfFile, struct.error, ValueError):
            pass
    return "foreign"


def load_topics(path: str | Path) -> dict[str, list[LogRecord]]:
    topics: dict[str, list[LogRecord]] = defaultdict(list)
    for record in read_log(path):
        topics[record.topic].append(record)
    return dict(topics)


def log_info(path: str | Path) -> dict[str, Any]:
    """Channels, message counts, schemas and duration of a log (what `coorgrasp log info` prints).

    Counts every channel, the Foxglove schema channels too; refuses (`LogFormatError`) what `read_log` refuses.
    """
    counts: Counter[str] = Counter()
    schemas: dict[str, str] = {}
    encodings: set[str] = set()
    first, last = math.inf, -math.inf
    with open(path, "rb") as f:
        header = make_reader(f).get_header()
    for channel, schema, message in _raw_records(path):
        counts[channel.topic] += 1
        encodings.add(channel.message_encoding)
        if channel.topic not in schemas:
            schemas[channel.topic] = f"{schema.name} ({schema.encoding})" if schema is not None else "(none)"
        time = message.log_time * 1e-9
        first = min(first, time)
        last = max(last, time)
    if counts and "json" not in encodings:
        raise LogFormatError(
            f"{path}: no JSON channels (message encodings: {', '.join(sorted(encodings))}): not a coorgrasp run log"
        )
    return {
        "file": str(path),
        "library": header.library,
        "format": log_format(path),
        "channels": dict(sorted(counts.items())),
        "schemas": dict(sorted(schemas.items())),
        "messages": sum(counts.values()),
        "start_s": first if counts else None,
        "end_s": last if counts else None,
        "duration_s": (last - first) if counts else 0.0,
    }
