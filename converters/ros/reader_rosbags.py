"""ROS 1 bags, ROS 2 bag folders and bare ``.db3`` files through rosbags' low-level readers.

- ROS 1 ``.bag`` (plain, lz4, bz2 chunks): ``rosbags.rosbag1.Reader``.
- ROS 2 bag folders (``metadata.yaml``; sqlite3 or mcap storage, split files) and bare ``.db3``:
  ``rosbags.rosbag2.Reader``; messages are read from each storage file directly, matched to topics
  by name and type only, so a QoS mismatch between ``metadata.yaml`` and the storage (which makes
  rosbags' directory reader yield nothing) is detected, reported and worked around.
"""

from __future__ import annotations

import contextlib
import heapq
import importlib
import logging
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any, ClassVar

from converters.ros.recording import Recording, TopicInfo, TopicTable, normalize_type, remedy
from converters.ros.typestore import Typestore
from gafdata.errors import RecordingError, one_line

log = logging.getLogger(__name__)

__all__ = ["Rosbag1Recording", "Rosbag2Recording"]


class _RosbagsRecording(Recording):
    """What both rosbags readers share: opening, the topic table, merged reading and decoding."""

    ROS1: ClassVar[bool]
    WHAT: ClassVar[str]  # the container in words, for the open error
    READER: ClassVar[str]  # the rosbags module whose ``Reader`` opens it

    def __init__(self, path: Path):
        try:
            reader = self._reader_class()(path)
            reader.open()
        except Exception as e:
            raise RecordingError(
                f"{path}: cannot open as a {self.WHAT} ({type(e).__name__}: {one_line(str(e))}); {remedy()}"
            ) from e
        self._reader = reader
        self._types = Typestore(self.ROS1)
        self._zstd_messages = False
        self._fallback: dict[str, Any] = {}
        # The readers to read and the storage connections of each; one entry per storage file.
        self._storages: list[tuple[Any, list[Any]]] = []
        warnings: list[str] = []
        container, conns = self._connections(path, reader, warnings)
        table = TopicTable()
        for c in conns:
            table.add(*self._topic_info(path, c))
        super().__init__(path=path, container=container, topics=table.topics, warnings=warnings + table.warnings(path))
        try:
            self.start_ns = int(reader.start_time) if reader.message_count else 0
            self.end_ns = int(reader.end_time) if reader.message_count else 0
        except Exception:
            self.start_ns = self.end_ns = 0

    def _reader_class(self) -> Any:
        """The rosbags ``Reader`` of :attr:`READER` (imported on first use: rosbags costs a second)."""
        return importlib.import_module(self.READER).Reader

    def _connections(self, path: Path, reader: Any, warnings: list[str]) -> tuple[str, list[Any]]:
        """The container in words and the connections that list the topics; fills ``_storages``."""
        raise NotImplementedError

    def _topic_info(self, path: Path, c: Any) -> tuple[TopicInfo, str]:
        """One connection as a topic (its type registered) and its wire layout (md5 or definition)."""
        msgtype = normalize_type(c.msgtype)
        fmt = c.msgdef.format.name.lower()
        enc = "ros1" if self.ROS1 else getattr(c.ext, "serialization_format", "cdr")
        problem = self._types.add(msgtype, fmt, c.msgdef.data, c.digest if self.ROS1 else "")
        if not self.ROS1 and not problem and c.digest and c.digest.startswith("RIHS01_"):
            try:
                if self._types.store.hash_rihs01(msgtype) != c.digest:
                    log.debug("%s: %s: RIHS01 hash differs from the file's", path, c.topic)
            except Exception:  # hashing is advisory only
                pass
        if enc != "cdr" and not self.ROS1:
            problem = f"serialization format {enc!r} is not supported"
        layout = (c.digest if self.ROS1 else "") or c.msgdef.data.strip()
        return TopicInfo(c.topic, msgtype, int(c.msgcount), enc, problem), layout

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
        info = self._usable(topic)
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


class Rosbag1Recording(_RosbagsRecording):
    """A ROS 1 ``.bag`` (plain, lz4 or bz2 chunks)."""

    ROS1 = True
    WHAT = "ROS 1 bag"
    READER = "rosbags.rosbag1"

    def _connections(self, path: Path, reader: Any, warnings: list[str]) -> tuple[str, list[Any]]:
        conns = list(reader.connections)
        self._storages.append((reader, conns))
        return "ROS 1 bag", conns


class Rosbag2Recording(_RosbagsRecording):
    """A ROS 2 bag folder (sqlite3 or mcap storage, split files) or a bare ``.db3`` storage file."""

    ROS1 = False
    WHAT = "ROS 2 bag"
    READER = "rosbags.rosbag2"

    def _connections(self, path: Path, reader: Any, warnings: list[str]) -> tuple[str, list[Any]]:
        storage = reader.storage
        sub = getattr(storage, "storages", None)
        if sub is None:  # a bare .db3
            conns = list(storage.connections)
            self._storages.append((storage, conns))
            return "ROS 2 storage file (sqlite3)", conns
        kind = "mcap" if any(p.suffix == ".mcap" for p in path.iterdir()) else "sqlite3"
        container = f"ROS 2 bag folder ({kind}, {len(sub)} file{'s' if len(sub) != 1 else ''})"
        self._zstd_messages = storage.metadata.compression_mode == "message"
        # metadata.yaml's connections hold the counts to check against; read each storage file's own.
        meta = {(c.topic, c.msgtype): c for c in storage.connections}
        for st in sub:
            self._storages.append((st, list(st.connections)))
            for sc in st.connections:
                _match_storage(path, meta, sc, warnings)
        return container, list(meta.values())


def _match_storage(path: Path, meta: dict[tuple[str, str], Any], sc: Any, warnings: list[str]) -> None:
    """Check one storage connection ``sc`` against metadata.yaml's (``meta``, by topic and type): warn
    once about a QoS mismatch; take the storage's definition where metadata.yaml has none."""
    mc = meta.get((sc.topic, sc.msgtype))
    if mc is None:
        return
    if mc.ext != sc.ext and mc.msgcount:
        msg = (
            f"{path}: topic {sc.topic}: the QoS in metadata.yaml differs from the storage file's; reading the "
            "storage directly (a plain rosbags reader sees 0 messages)"
        )
        if msg not in warnings:
            warnings.append(msg)
    if sc.msgdef.format.name != "NONE" and mc.msgdef.format.name == "NONE":
        meta[(sc.topic, sc.msgtype)] = mc._replace(msgdef=sc.msgdef)
