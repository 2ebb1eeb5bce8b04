"""Bare ``.mcap`` files of any profile (``ros2``, Foxglove protobuf or JSON, ROS 1) through the ``mcap`` library.

Rosbags' CDR / ROS 1 deserialisers are built from the embedded schemas (:class:`~.typestore.Typestore`)
and ``mcap_protobuf``'s decoder reads protobuf channels. A truncated file or one without a summary is
a one-line error that says to run ``mcap recover``.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

from converters.ros.recording import Recording, TopicInfo, TopicTable, normalize_type, remedy
from converters.ros.typestore import Typestore
from gafdata.errors import RecordingError, one_line

__all__ = ["McapRecording"]

_ROS_SCHEMAS = ("ros2msg", "ros2idl", "ros1msg")
_RECOVER = "recover it with `mcap recover` and convert the recovered file"


def _check_magic(path: Path) -> None:
    """Refuse a file without the MCAP magic at its start or its end (cut off: no summary)."""
    with open(path, "rb") as fh:
        head = fh.read(8)
        fh.seek(max(0, path.stat().st_size - 8))
        tail = fh.read(8)
    if head[:5] != b"\x89MCAP":
        raise RecordingError(f"{path}: not an MCAP file (no MCAP magic at its start)")
    if tail[:5] != b"\x89MCAP":
        raise RecordingError(
            f"{path}: truncated MCAP (no magic at its end, so no summary: the recording was cut off); {_RECOVER}"
        )


class McapRecording(Recording):
    """A bare ``.mcap`` file of any profile."""

    def __init__(self, path: Path):
        from mcap.reader import make_reader

        _check_magic(path)
        try:
            self._fh = open(path, "rb")  # noqa: SIM115 - closed in close()
            self._reader = make_reader(self._fh)
            header = self._reader.get_header()
            summary = self._reader.get_summary()
        except Exception as e:
            raise RecordingError(
                f"{path}: cannot open as MCAP ({type(e).__name__}: {one_line(str(e))}); {remedy()}"
            ) from e
        if summary is None:
            self._fh.close()
            raise RecordingError(f"{path}: MCAP without a summary section (the recorder did not finish it); {_RECOVER}")
        self._decoders: dict[str, Callable[[Any], Any]] = {}
        self._channel_topic: dict[int, str] = {}
        self._ros1_types = Typestore(ros1=True)
        self._cdr_types = Typestore(ros1=False)
        self._proto: Any = None
        counts = summary.statistics.channel_message_counts if summary.statistics else {}
        table = TopicTable()
        for cid, ch in sorted(summary.channels.items()):
            info, layout, decoder = self._channel(ch, summary.schemas.get(ch.schema_id), int(counts.get(cid, 0)))
            self._channel_topic[cid] = ch.topic
            if table.add(info, layout) and decoder is not None and info.problem is None:
                self._decoders[ch.topic] = decoder
        stats = summary.statistics
        profile = header.profile or ""
        label = {"ros2": "ROS 2", "ros1": "ROS 1", "": "no profile"}.get(profile, profile)
        super().__init__(
            path=path,
            container=f"MCAP ({label})",
            topics=table.topics,
            warnings=table.warnings(path),
            start_ns=int(stats.message_start_time) if stats else 0,
            end_ns=int(stats.message_end_time) if stats else 0,
        )

    def _channel(self, ch: Any, schema: Any, count: int) -> tuple[TopicInfo, str, Callable[[Any], Any] | None]:
        """One channel as a topic, its wire layout (encoding and definition) and its decoder."""
        sname = schema.name if schema else ""
        senc = schema.encoding if schema else ""
        menc = ch.message_encoding
        text = schema.data.decode("utf-8", "replace") if schema and senc in _ROS_SCHEMAS else ""
        msgtype = normalize_type(sname) if senc in _ROS_SCHEMAS else sname
        problem: str | None = None
        decoder: Callable[[Any], Any] | None = None
        if menc == "cdr" and senc in ("ros2msg", "ros2idl"):
            problem = self._cdr_types.add(msgtype, "idl" if senc == "ros2idl" else "msg", text)
            decoder = _deserializer(self._cdr_types, msgtype)
        elif menc == "ros1" and senc == "ros1msg":
            problem = self._ros1_types.add(msgtype, "msg", text)
            decoder = _deserializer(self._ros1_types, msgtype)
        elif menc == "protobuf" and senc == "protobuf":
            try:
                if self._proto is None:
                    from mcap_protobuf.decoder import DecoderFactory

                    self._proto = DecoderFactory()
                decoder = self._proto.decoder_for(menc, schema)
            except Exception as e:
                problem = f"cannot parse protobuf schema {sname}: {one_line(str(e))}"
        elif menc == "json":
            decoder = json.loads
        else:
            problem = f"message encoding {menc!r} with schema encoding {senc!r} is not supported"
        enc = {"cdr": "cdr", "ros1": "ros1", "protobuf": "protobuf", "json": "json"}.get(menc, menc)
        layout = f"{menc}:{text.strip()}" if text.strip() else ""
        return TopicInfo(ch.topic, msgtype, count, enc, problem), layout, decoder

    def messages(self, topics: Iterable[str]) -> Iterator[tuple[str, int, bytes]]:
        names = self._check(topics)
        if not names:
            return iter(())
        it = (
            (channel.topic, int(message.log_time), message.data)
            for _schema, channel, message in self._reader.iter_messages(topics=names, log_time_order=True)
        )
        return self._wrap_read(it)

    def decode(self, topic: str, raw: bytes | memoryview) -> Any:
        self._usable(topic)
        return self._decoders[topic](raw)

    def close(self) -> None:
        self._fh.close()


def _deserializer(types: Typestore, msgtype: str) -> Callable[[Any], Any]:
    """``raw bytes -> message`` of one type of ``types``."""
    return lambda raw: types.deserialize(raw, msgtype)
