"""The reader protocol every recording container implements, and the topic table the readers share.

:class:`Recording` is the protocol (rosbags' ``ReaderProtocol``): the topics of one open recording,
its warnings, time-ordered raw messages and a per-topic decoder. The readers (:mod:`.reader_rosbags`,
:mod:`.reader_mcap`) subclass it; :mod:`.sources` picks one by container. Times are integer ns.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gafdata.errors import RecordingError, one_line

__all__ = ["Recording", "TopicInfo", "TopicTable", "normalize_type", "remedy", "same_layout"]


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


def same_layout(a: str, b: str) -> bool:
    """Whether two message types of one topic share their wire layout (same ROS 1 md5, or the same
    definition text), so that one decoder reads both: ``tf/tfMessage`` and ``tf2_msgs/TFMessage``."""
    return bool(a) and a == b


def remedy() -> str:
    """What to do about a file that cannot be opened or read."""
    return "check that the file is complete (re-copy it) or re-record it"


class TopicTable:
    """The topics of a recording, built one connection (channel) at a time.

    A topic recorded on several connections sums their counts; one that carries two types of different
    wire layouts gets a problem and is skipped.
    """

    def __init__(self) -> None:
        self.topics: dict[str, TopicInfo] = {}
        self._layouts: dict[str, str] = {}  # topic -> its first type's wire layout (md5 or definition)

    def add(self, info: TopicInfo, layout: str) -> bool:
        """Add one connection of ``info.name``; False when the topic was already known (merged)."""
        known = self.topics.get(info.name)
        if known is None:
            self._layouts[info.name] = layout
            self.topics[info.name] = info
            return True
        known.count += info.count
        if known.msgtype != info.msgtype and not same_layout(self._layouts[info.name], layout):
            known.problem = f"carries two types ({known.msgtype}, {info.msgtype})"
        return False

    def warnings(self, path: Path) -> list[str]:
        """One line per skipped topic, naming why."""
        return [f"{path}: topic {t.name} skipped: {t.problem}" for t in self.topics.values() if t.problem]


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
                raise RecordingError(f"{self.path}: no topic {name!r} (run `gafdata inspect {self.path}` to list them)")
        return names

    def _usable(self, topic: str) -> TopicInfo:
        """The topic's info; a one-line error when the topic cannot be decoded."""
        info = self.topics[topic]
        if info.problem:
            raise RecordingError(f"{self.path}: topic {topic}: {info.problem}")
        return info

    def _wrap_read(self, it: Iterator[tuple[str, int, bytes]]) -> Iterator[tuple[str, int, bytes]]:
        try:
            yield from it
        except RecordingError:
            raise
        except Exception as e:
            raise RecordingError(
                f"{self.path}: read failed ({type(e).__name__}: {one_line(str(e))}); the file is truncated "
                f"or corrupt: {remedy()}"
            ) from e
