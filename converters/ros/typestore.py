"""A rosbags typestore filled per connection from the definitions a recording embeds.

A definition that cannot be parsed (a service with ``---``, an empty text, none at all, a broken
md5) disables its own type only: :meth:`Typestore.add` returns the problem in one line.
"""

from __future__ import annotations

import hashlib
from typing import Any

from converters.ros.recording import normalize_type
from gafdata.errors import one_line

__all__ = ["Typestore"]


class Typestore:
    """Message types of one recording (ROS 1 or CDR); failures disable one type, not the file."""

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
        """Register ``msgtype`` from its definition (``fmt`` ``msg``, ``idl`` or ``none``); returns a
        problem string or ``None``."""
        if msgtype in self.ok:
            return None
        if msgtype in self.problems:
            return self.problems[msgtype]
        problem: str | None = None
        try:
            self.store.register({normalize_type(k): v for k, v in self._parse(msgtype, fmt, text, digest).items()})
            if msgtype not in self.store.types:
                raise ValueError("the definition does not define this type")
            if self.ros1 and digest:
                have = self.store.generate_msgdef(msgtype)[1]
                if have != digest:
                    raise ValueError(f"definition does not match its md5 ({digest}); the definition is broken")
        except Exception as e:  # rosbags raises several families here; any of them disables the type
            problem = f"cannot parse type {msgtype}: {one_line(str(e)) or type(e).__name__}"
        if problem:
            self.problems[msgtype] = problem
        else:
            self.ok.add(msgtype)
        return problem

    def _parse(self, msgtype: str, fmt: str, text: str, digest: str) -> dict[str, Any]:
        """The rosbags type definitions of ``msgtype`` and the types it uses; raises on a bad one."""
        from rosbags.typesys import get_types_from_idl, get_types_from_msg

        if fmt == "none" or (not text.strip() and not self._known_empty(digest)):
            if msgtype in self.default.fielddefs:
                return self._default_closure(msgtype)
            what = "no message definition" if fmt == "none" else "an empty message definition"
            raise ValueError(f"{what} in the file and the type is not a standard one")
        if fmt == "idl":
            typs: dict[str, Any] = {}
            sep = "=" * 80 + "\n"
            chunks = text.split(sep)[1:] if text.startswith(sep + "IDL: ") else [text]
            for chunk in chunks:
                typs.update(get_types_from_idl(chunk.split("\n", 1)[1] if chunk.startswith("IDL: ") else chunk))
            return typs
        if "\n---" in "\n" + text and msgtype.split("/")[1:2] == ["srv"]:
            raise ValueError("a service definition (with '---'), not a message")
        return get_types_from_msg(text, msgtype)

    def _known_empty(self, digest: str) -> bool:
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
