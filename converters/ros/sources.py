"""One reader facade over every recording container, robust per topic.

:func:`open_recording` hides which library reads a file. The containers sit in one registry,
:data:`CONTAINERS`, keyed by file suffix (a folder holding ``metadata.yaml`` by :data:`BAG_FOLDER`);
each names its storage kind, and :data:`READERS` holds the reader class (a :class:`Recording`) of each
kind, as rosbags' storage plugins do. Detection (:func:`is_recording_path`), ``gafdata inspect``,
``gafdata convert`` and the help texts (:func:`container_names`) all read the registry:

- ROS 1 ``.bag``: :class:`~.reader_rosbags.Rosbag1Recording`.
- ROS 2 bag folders and bare ``.db3``: :class:`~.reader_rosbags.Rosbag2Recording`.
- bare ``.mcap`` (any profile: ``ros2``, Foxglove protobuf or JSON, ROS 1): :class:`~.reader_mcap.McapRecording`.

Unlike ``rosbags.highlevel.AnyReader``, a type that cannot be parsed (a service definition with
``---``, an empty definition, no definition at all) disables only its own topic, with a warning that
names it. Type names lacking ``/msg/`` are normalised. Times are integer nanoseconds.

A new container: write a :class:`Recording` subclass in its own module, add it to :data:`READERS` and
its suffix to :data:`CONTAINERS`.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

from converters.ros.reader_mcap import McapRecording
from converters.ros.reader_rosbags import Rosbag1Recording, Rosbag2Recording
from converters.ros.recording import Recording, TopicInfo, normalize_type, same_layout
from gafdata.errors import RecordingError

log = logging.getLogger(__name__)

__all__ = [
    "BAG_FOLDER",
    "CONTAINERS",
    "READERS",
    "RECORDING_SUFFIXES",
    "Container",
    "Recording",
    "TopicInfo",
    "container_names",
    "is_recording_path",
    "normalize_type",
    "open_recording",
    "same_layout",
]


#: The reader class of each storage kind (rosbags' ``STORAGE_PLUGINS``).
READERS: dict[str, type[Recording]] = {
    "mcap": McapRecording,
    "rosbag1": Rosbag1Recording,
    "rosbag2": Rosbag2Recording,
}


@dataclass(frozen=True)
class Container:
    """One recording container: its storage kind (a key of :data:`READERS`), its name in help texts
    (``.mcap``, or ``a ROS 2 bag folder``), and whether a ROS 2 bag folder holds such files."""

    storage: str
    name: str
    in_bag_folder: bool = False


#: Registry key of a ROS 2 bag folder: the file that marks it.
BAG_FOLDER = "metadata.yaml"

#: Every container, keyed by lower-case file suffix (a bag folder by :data:`BAG_FOLDER`), in the order
#: the help texts list them.
CONTAINERS: dict[str, Container] = {
    ".mcap": Container("mcap", ".mcap", in_bag_folder=True),
    ".bag": Container("rosbag1", ".bag"),
    ".db3": Container("rosbag2", ".db3", in_bag_folder=True),
    BAG_FOLDER: Container("rosbag2", "a ROS 2 bag folder"),
}

#: The file suffixes of recordings (``.mcap``, ``.bag``, ``.db3``).
RECORDING_SUFFIXES: tuple[str, ...] = tuple(k for k in CONTAINERS if k.startswith("."))


def container_names(folder: str | None = None) -> str:
    """The containers in words for help texts and errors: ``.mcap, .bag, .db3 or a ROS 2 bag folder``
    (``folder`` replaces the bag folder's name)."""
    names = [c.name for c in CONTAINERS.values()]
    if folder is not None:
        names[list(CONTAINERS).index(BAG_FOLDER)] = folder
    return ", ".join(names[:-1]) + " or " + names[-1]


def _container_of(path: Path) -> Container | None:
    """The registry entry of ``path`` (a bag folder by its marker file), or None."""
    if path.is_dir():
        return CONTAINERS[BAG_FOLDER] if (path / BAG_FOLDER).is_file() else None
    return CONTAINERS.get(path.suffix.lower())


def is_recording_path(path: Path) -> bool:
    """Cheap check: a file of a registered suffix (``.bag`` / ``.mcap`` / ``.db3``) or a folder holding
    ``metadata.yaml``."""
    return _container_of(Path(path)) is not None


def open_recording(path: str | Path) -> Recording:
    """Open one recording (file or ROS 2 bag folder); raises :class:`RecordingError` with one line."""
    path = Path(path)
    if not path.exists():
        raise RecordingError(f"{path}: no such file or folder")
    container = _container_of(path)
    if container is None and path.is_dir():
        files = "/".join(sorted(s for s in RECORDING_SUFFIXES if CONTAINERS[s].in_bag_folder))
        raise RecordingError(
            f"{path}: a folder without {BAG_FOLDER} is not a ROS 2 bag; pass the bag folder or its {files} files"
        )
    if container is None:
        raise RecordingError(
            f"{path}: unknown recording type {path.suffix.lower()!r} (expected {container_names('a bag folder')})"
        )
    rec = READERS[container.storage](path)
    for w in rec.warnings:
        log.warning("%s", w)
    return rec
