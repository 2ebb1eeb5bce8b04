"""One reader facade over every recording container, robust per topic.

:func:`open_recording` hides which library reads a file:

- ROS 1 ``.bag`` (plain, lz4, bz2 chunks): ``rosbags.rosbag1.Reader``.
- ROS 2 bag folders (``metadata.yaml``; sqlite3 or mcap storage, split files) and bare ``.db3``:
  ``rosbags.rosbag2.Reader``; messages are read from each storage file directly, matched to topics
  by name and type only, so a QoS mismatch between ``metadata.yaml`` and the storage (which makes
  rosbags' directory reader yield nothing) is detected, reported and worked around.
- bare ``.mcap`` (any profile: ``ros2``, Foxglove protobuf or JSON, ROS 1): the ``mcap`` library,
  with rosbags' CDR / ROS 1 deserialisers built from the embedded schemas and ``mcap_protobuf``'s
  decoder for protobuf channels.

Unlike ``rosbags.highlevel.AnyReader``, a type that cannot be parsed (a service definition with
``---``, an empty definition, no definition at all) disables only its own topic, with a warning that
names it. Type names lacking ``/msg/`` are normalised. Times are integer nanoseconds.
"""

from __future__ import annotations

import contextlib
import hashlib
import heapq
import json
import logging
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gafdata.errors import RecordingError, one_line

log = logging.getLogger(__name__)

__all__ = ["Recording", "TopicInfo", "is_recording_path", "normalize_type", "open_recording"]


@dataclass
class TopicInfo:
    """One topic of a recording.

    ``msgtype`` is normalised (``pkg/msg/Name`` for ROS, ``foxglove.Name`` for Foxglove schemas);
    ``count`` is what the file's own summary or metadata lists; ``encoding`` is ``ros1``, ``cdr``,
    ``protobuf`` or ``json``; ``problem`` says why the topic cannot be decoded (``None`` when it can).
    """

    name: str
    msgtype: str
    count: int
    encoding: str
    problem: str | None = None

    @property
    def usable(self) -> bool:
        return self.problem is None


def normalize_type(name: str) -> str:
    """``pkg/Name`` -> ``pkg/msg/Name``; ROS 2 and Foxglove names are returned unchanged."""
    name = name.strip().strip("/")
    parts = name.split("/")
    if len(parts) == 2:
        return f"{parts[0]}/msg/{parts[1]}"
    return name


def is_recording_path(path: Path) -> bool:
    """Cheap check: a ``.bag`` / ``.mcap`` / ``.db3`` file or a folder holding ``metadata.yaml``."""
    path = Path(path)
    if path.is_dir():
        return (path / "metadata.yaml").is_file()
    return path.suffix.lower() in (".bag", ".mcap", ".db3")


def same_layout(a: str, b: str) -> bool:
    """Whether two message types of one topic share their wire layout (same ROS 1 md5, or the same
    definition text), so that one decoder reads both: ``tf/tfMessage`` and ``tf2_msgs/TFMessage``."""
    return bool(a) and a == b


def _remedy() -> str:
    return "check that the file is complete (re-copy it) or re-record it"


class _Types:
    """A rosbags typestore filled per connection; failures disable one type, not the file."""

    def __init__(self, ros1: bool):
        from rosbags.typesys import Stores, get_typestore

        self.ros1 = ros1
        self.store = get_typestore(Stores.EMPTY)
        self._default: Any = None
        self.problems: dict[str, str] = {}
        self.ok: set[str] = set()

    @property
    def default(self) -> Any:
        """The standard typestore (Noetic or Humble), built on first use (it costs a second)."""
        if self._default is None:
            from rosbags.typesys import Stores, get_typestore

            self._default = get_typestore(Stores.ROS1_NOETIC if self.ros1 else Stores.ROS2_HUMBLE)
        return self._default

    def add(self, msgtype: str, fmt: str, text: str, digest: str = "") -> str | None:
        """Register ``msgtype`` from its definition; returns a problem string or ``None``."""
        from rosbags.typesys import get_types_from_idl, get_types_from_msg

        if msgtype in self.ok:
            return None
        if msgtype in self.problems:
            return self.problems[msgtype]
        problem: str | None = None
        try:
            if fmt == "none" or (not text.strip() and not self._known_empty(msgtype, digest)):
                if msgtype in self.default.fielddefs:
                    typs = self._default_closure(msgtype)
                else:
                    what = "no message definition" if fmt == "none" else "an empty message definition"
                    raise ValueError(f"{what} in the file and the type is not a standard one")
            elif fmt == "idl":
                typs = {}
                sep = "=" * 80 + "\n"
                chunks = text.split(sep)[1:] if text.startswith(sep + "IDL: ") else [text]
                for chunk in chunks:
                    typs.update(
                        get_types_from_idl(chunk.split("\n", 1)[1] if chunk.startswith("IDL: ") else chunk)
                    )
            else:
                if "\n---" in "\n" + text and msgtype.split("/")[1:2] == ["srv"]:
                    raise ValueError("a service definition (with '---'), not a message")
                typs = get_types_from_msg(text, msgtype)
            typs = {normalize_type(k): v for k, v in typs.items()}
            self.store.register(typs)
            if msgtype not in self.store.types:
                raise ValueError("the definition does not define this type")
            if self.ros1 and digest:
                have = self.store.generate_msgdef(msgtype)[1]
                if have != digest:
                    raise ValueError(
                        f"definition does not match its md5 ({digest}); the definition is broken"
                    )
        except Exception as e:  # rosbags raises several families here; any of them disables the type
            problem = f"cannot parse type {msgtype}: {one_line(str(e)) or type(e).__name__}"
        if problem:
            self.problems[msgtype] = problem
        else:
            self.ok.add(msgtype)
        return problem

    def _known_empty(self, msgtype: str, digest: str) -> bool:
        # An empty text is a valid definition only for a message with no fields (std_msgs/Empty).
        if self.ros1:
            return digest in ("", hashlib.md5(b"").hexdigest())
        return True

    def _default_closure(self, msgtype: str) -> dict[str, Any]:
        out: dict[str, Any] = {}
        todo = [msgtype]
        while todo:
            name = todo.pop()
            if name in out or name not in self.default.fielddefs:
                continue
            out[name] = self.default.fielddefs[name]
            for _fname, desc in out[name][1]:
                todo.extend(_refs(desc))
        return out

    def deserialize(self, raw: bytes | memoryview, msgtype: str) -> Any:
        if self.ros1:
            return self.store.deserialize_ros1(raw, msgtype)
        return self.store.deserialize_cdr(raw, msgtype)


def _refs(desc: Any) -> list[str]:
    """Type names referenced by a rosbags field description (nested tuples)."""
    out: list[str] = []
    if isinstance(desc, tuple):
        if len(desc) == 2 and isinstance(desc[1], str) and "/" in desc[1]:
            out.append(desc[1])
        for item in desc:
            if isinstance(item, tuple):
                out.extend(_refs(item))
    return out


@dataclass
class Recording:
    """An open recording: topics, warnings, time-ordered raw messages and a per-topic decoder.

    Use as a context manager or call :meth:`close`. ``start_ns`` / ``end_ns`` come from the file's
    summary (receive time, ns); ``container`` names the format in words.
    """

    path: Path
    container: str
    topics: dict[str, TopicInfo]
    warnings: list[str] = field(default_factory=list)
    start_ns: int = 0
    end_ns: int = 0

    def messages(self, topics: Iterable[str]) -> Iterator[tuple[str, int, bytes]]:
        """``(topic, receive time ns, raw bytes)`` of the given topics, in receive-time order."""
        raise NotImplementedError

    def decode(self, topic: str, raw: bytes | memoryview) -> Any:
        """The message object of one raw message of ``topic``."""
        raise NotImplementedError

    def close(self) -> None:
        """Release file handles."""

    def __enter__(self) -> Recording:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _check(self, topics: Iterable[str]) -> list[str]:
        names = list(dict.fromkeys(topics))
        for name in names:
            if name not in self.topics:
                raise RecordingError(
                    f"{self.path}: no topic {name!r} (run `gafdata inspect {self.path}` to list them)"
                )
        return names

    def _wrap_read(self, it: Iterator[tuple[str, int, bytes]]) -> Iterator[tuple[str, int, bytes]]:
        try:
            yield from it
        except RecordingError:
            raise
        except Exception as e:
            raise RecordingError(
                f"{self.path}: read failed ({type(e).__name__}: {one_line(str(e))}); the file is truncated "
                f"or corrupt: {_remedy()}"
            ) from e


class _RosbagsRecording(Recording):
    """ROS 1 bags, ROS 2 bag folders and bare ``.db3`` files through rosbags' low-level readers."""

    def __init__(self, path: Path):
        from rosbags.rosbag1 import Reader as Reader1
        from rosbags.rosbag2 import Reader as Reader2

        ros1 = path.suffix.lower() == ".bag"
        try:
            reader = Reader1(path) if ros1 else Reader2(path)
            reader.open()
        except Exception as e:
            what = "ROS 1 bag" if ros1 else "ROS 2 bag"
            raise RecordingError(
                f"{path}: cannot open as a {what} ({type(e).__name__}: {one_line(str(e))}); {_remedy()}"
            ) from e
        self._reader = reader
        self._types = _Types(ros1)
        self._zstd_messages = False
        warnings: list[str] = []
        # (topic, msgtype) -> storage connections to read; one entry per storage file.
        self._storages: list[tuple[Any, list[Any]]] = []
        topics: dict[str, TopicInfo] = {}
        if ros1:
            container = "ROS 1 bag"
            conns = list(reader.connections)
            self._storages.append((reader, conns))
        else:
            storage = reader.storage
            sub = getattr(storage, "storages", None)
            if sub is None:  # a bare .db3
                container = "ROS 2 storage file (sqlite3)"
                conns = list(storage.connections)
                self._storages.append((storage, conns))
            else:
                kind = "mcap" if any(p.suffix == ".mcap" for p in path.iterdir()) else "sqlite3"
                container = f"ROS 2 bag folder ({kind}, {len(sub)} file{'s' if len(sub) != 1 else ''})"
                conns = list(storage.connections)  # from metadata.yaml: the counts to check against
                self._zstd_messages = storage.metadata.compression_mode == "message"
                meta = {(c.topic, c.msgtype): c for c in conns}
                for st in sub:
                    self._storages.append((st, list(st.connections)))
                    for sc in st.connections:
                        mc = meta.get((sc.topic, sc.msgtype))
                        if mc is not None and mc.ext != sc.ext and mc.msgcount:
                            msg = (
                                f"{path}: topic {sc.topic}: the QoS in metadata.yaml differs from the "
                                "storage file's; reading the storage directly (a plain rosbags reader "
                                "sees 0 messages)"
                            )
                            if msg not in warnings:
                                warnings.append(msg)
                        if (
                            mc is not None
                            and sc.msgdef.format.name != "NONE"
                            and mc.msgdef.format.name == "NONE"
                        ):
                            meta[(sc.topic, sc.msgtype)] = mc._replace(msgdef=sc.msgdef)
                conns = list(meta.values())
        self._fallback: dict[str, Any] = {}
        layouts: dict[str, str] = {}  # topic -> its first type's wire layout (md5, or definition text)
        for c in conns:
            msgtype = normalize_type(c.msgtype)
            fmt = c.msgdef.format.name.lower()
            enc = "ros1" if ros1 else getattr(c.ext, "serialization_format", "cdr")
            problem = self._types.add(msgtype, fmt, c.msgdef.data, c.digest if ros1 else "")
            if not ros1 and not problem and c.digest and c.digest.startswith("RIHS01_"):
                try:
                    if self._types.store.hash_rihs01(msgtype) != c.digest:
                        log.debug("%s: %s: RIHS01 hash differs from the file's", path, c.topic)
                except Exception:  # hashing is advisory only
                    pass
            if enc != "cdr" and not ros1:
                problem = f"serialization format {enc!r} is not supported"
            layout = (c.digest if ros1 else "") or c.msgdef.data.strip()
            if c.topic in topics:
                t = topics[c.topic]
                t.count += c.msgcount
                if t.msgtype != msgtype and not same_layout(layouts[c.topic], layout):
                    t.problem = f"carries two types ({t.msgtype}, {msgtype})"
                continue
            layouts[c.topic] = layout
            topics[c.topic] = TopicInfo(c.topic, msgtype, int(c.msgcount), enc, problem)
        for t in topics.values():
            if t.problem:
                warnings.append(f"{path}: topic {t.name} skipped: {t.problem}")
        super().__init__(path=path, container=container, topics=topics, warnings=warnings)
        try:
            self.start_ns = int(reader.start_time) if reader.message_count else 0
            self.end_ns = int(reader.end_time) if reader.message_count else 0
        except Exception:
            self.start_ns = self.end_ns = 0

    def messages(self, topics: Iterable[str]) -> Iterator[tuple[str, int, bytes]]:
        wanted = set(self._check(topics))
        gens = []
        for owner, conns in self._storages:
            sel = [c for c in conns if c.topic in wanted]
            if sel:
                gens.append(((c.topic, t, d) for c, t, d in owner.messages(sel)))
        it: Iterator[tuple[str, int, bytes]] = (
            heapq.merge(*gens, key=lambda m: m[1]) if len(gens) > 1 else (gens[0] if gens else iter(()))
        )
        if self._zstd_messages:
            import zstandard

            dec = zstandard.ZstdDecompressor()
            it = ((tp, t, dec.decompress(d)) for tp, t, d in it)
        return self._wrap_read(it)

    def decode(self, topic: str, raw: bytes | memoryview) -> Any:
        info = self.topics[topic]
        if info.problem:
            raise RecordingError(f"{self.path}: topic {topic}: {info.problem}")
        if topic in self._fallback:
            return self._fallback[topic](raw)
        try:
            return self._types.deserialize(raw, info.msgtype)
        except Exception as e:
            # An embedded definition that does not match the data (seen in old sqlite3 bags): retry
            # with the standard definition of the same type, once per topic.
            default = self._types.default
            if info.msgtype not in default.fielddefs:
                raise
            des = default.deserialize_ros1 if self._types.ros1 else default.deserialize_cdr
            msg = des(raw, info.msgtype)
            log.warning(
                "%s: topic %s: the embedded definition of %s does not match the data (%s); using the "
                "standard definition",
                self.path,
                topic,
                info.msgtype,
                one_line(str(e)),
            )
            self._fallback[topic] = lambda r: des(r, info.msgtype)
            return msg

    def close(self) -> None:
        with contextlib.suppress(Exception):  # closing a half-open reader must not hide the real error
            self._reader.close()


class _McapRecording(Recording):
    """Bare ``.mcap`` files of any profile through the ``mcap`` library."""

    def __init__(self, path: Path):
        from mcap.reader import make_reader

        with open(path, "rb") as fh:
            head = fh.read(8)
            fh.seek(max(0, path.stat().st_size - 8))
            tail = fh.read(8)
        if head[:5] != b"\x89MCAP":
            raise RecordingError(f"{path}: not an MCAP file (no MCAP magic at its start)")
        if tail[:5] != b"\x89MCAP":
            raise RecordingError(
                f"{path}: truncated MCAP (no magic at its end, so no summary: the recording was cut off); "
                "recover it with `mcap recover` and convert the recovered file"
            )
        try:
            self._fh = open(path, "rb")  # noqa: SIM115 - closed in close()
            self._reader = make_reader(self._fh)
            header = self._reader.get_header()
            summary = self._reader.get_summary()
        except Exception as e:
            raise RecordingError(
                f"{path}: cannot open as MCAP ({type(e).__name__}: {one_line(str(e))}); {_remedy()}"
            ) from e
        warnings: list[str] = []
        if summary is None:
            self._fh.close()
            raise RecordingError(
                f"{path}: MCAP without a summary section (the recorder did not finish it); "
                "recover it with `mcap recover` and convert the recovered file"
            )
        profile = header.profile or ""
        self._decoders: dict[str, Any] = {}
        self._channel_topic: dict[int, str] = {}
        counts = summary.statistics.channel_message_counts if summary.statistics else {}
        topics: dict[str, TopicInfo] = {}
        ros1_types = _Types(ros1=True)
        cdr_types = _Types(ros1=False)
        proto = None
        layouts: dict[str, str] = {}  # topic -> its first schema's definition text
        for cid, ch in sorted(summary.channels.items()):
            schema = summary.schemas.get(ch.schema_id)
            sname = schema.name if schema else ""
            senc = schema.encoding if schema else ""
            menc = ch.message_encoding
            text = (
                schema.data.decode("utf-8", "replace")
                if schema and senc in ("ros2msg", "ros2idl", "ros1msg")
                else ""
            )
            problem: str | None = None
            decoder = None
            msgtype = normalize_type(sname) if senc in ("ros2msg", "ros2idl", "ros1msg") else sname
            enc = {"cdr": "cdr", "ros1": "ros1", "protobuf": "protobuf", "json": "json"}.get(menc, menc)
            if menc == "cdr" and senc in ("ros2msg", "ros2idl"):
                problem = cdr_types.add(msgtype, "idl" if senc == "ros2idl" else "msg", text)
                decoder = (lambda tp: lambda raw: cdr_types.deserialize(raw, tp))(msgtype)
            elif menc == "ros1" and senc == "ros1msg":
                problem = ros1_types.add(msgtype, "msg", text)
                decoder = (lambda tp: lambda raw: ros1_types.deserialize(raw, tp))(msgtype)
            elif menc == "protobuf" and senc == "protobuf":
                try:
                    if proto is None:
                        from mcap_protobuf.decoder import DecoderFactory

                        proto = DecoderFactory()
                    decoder = proto.decoder_for(menc, schema)
                except Exception as e:
                    problem = f"cannot parse protobuf schema {sname}: {one_line(str(e))}"
            elif menc == "json":
                decoder = json.loads
            else:
                problem = f"message encoding {menc!r} with schema encoding {senc!r} is not supported"
            n = int(counts.get(cid, 0))
            self._channel_topic[cid] = ch.topic
            layout = f"{menc}:{text.strip()}" if text.strip() else ""
            if ch.topic in topics:
                topics[ch.topic].count += n
                if topics[ch.topic].msgtype != msgtype and not same_layout(layouts[ch.topic], layout):
                    topics[ch.topic].problem = f"carries two types ({topics[ch.topic].msgtype}, {msgtype})"
                continue
            layouts[ch.topic] = layout
            topics[ch.topic] = TopicInfo(ch.topic, msgtype, n, enc, problem)
            if decoder is not None and problem is None:
                self._decoders[ch.topic] = decoder
        for t in topics.values():
            if t.problem:
                warnings.append(f"{path}: topic {t.name} skipped: {t.problem}")
        stats = summary.statistics
        label = {"ros2": "ROS 2", "ros1": "ROS 1", "": "no profile"}.get(profile, profile)
        super().__init__(
            path=path,
            container=f"MCAP ({label})",
            topics=topics,
            warnings=warnings,
            start_ns=int(stats.message_start_time) if stats else 0,
            end_ns=int(stats.message_end_time) if stats else 0,
        )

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
        info = self.topics[topic]
        if info.problem:
            raise RecordingError(f"{self.path}: topic {topic}: {info.problem}")
        return self._decoders[topic](raw)

    def close(self) -> None:
        self._fh.close()


def open_recording(path: str | Path) -> Recording:
    """Open one recording (file or ROS 2 bag folder); raises :class:`RecordingError` with one line."""
    path = Path(path)
    if not path.exists():
        raise RecordingError(f"{path}: no such file or folder")
    if path.is_dir():
        if not (path / "metadata.yaml").is_file():
            raise RecordingError(
                f"{path}: a folder without metadata.yaml is not a ROS 2 bag; pass the bag folder or its "
                ".db3/.mcap files"
            )
        rec: Recording = _RosbagsRecording(path)
    else:
        suffix = path.suffix.lower()
        if suffix == ".mcap":
            rec = _McapRecording(path)
        elif suffix in (".bag", ".db3"):
            rec = _RosbagsRecording(path)
        else:
            raise RecordingError(
                f"{path}: unknown recording type {suffix!r} (expected .mcap, .bag, .db3 or a bag folder)"
            )
    for w in rec.warnings:
        log.warning("%s", w)
    return rec
