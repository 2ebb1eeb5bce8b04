"""The bad-input corpus: every way an input can be broken that gafdata must answer with one line (exit 1).

Nothing is stored: :class:`Sources` writes the good inputs at run time with the generators the other
tests use (ROS recordings of :mod:`ros_recordings`, ``gafdata sim`` demos, a LeRobot source of
:mod:`lerobot_source`, the tiny gaf datasets of :mod:`gaf_testing`), and each :class:`Case` breaks a copy:
truncations at 10/50/99 %, random bytes, empty files, mutated messages, metadata and tables, a JPEG bomb,
an output that cannot be written or fills the disk (finalising included), an ``--overwrite`` onto an input,
a folder above one or a user's folder, and Hub answers that fail or stall (against the local test Hub of
:mod:`hub_server`). :data:`CASES` lists them; ``test_corpus.py`` runs each one.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import shutil
import socket
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from ros_recordings import Scene, write_mapping, write_mcap_ros2, write_rosbag1, write_rosbag2

#: How much of a file a truncation keeps.
CUTS = (0.10, 0.50, 0.99)
TOKEN = "hf_gafCorpusToken0123456789abcdef"


@dataclass
class Run:
    """One broken invocation: ``argv`` of ``gafdata``; each of ``names`` must appear in its error line; ``inputs``
    must be left byte for byte; ``out`` must not become a valid dataset. ``context`` (given a
    MonkeyPatch) sets up what the case injects; ``subprocess`` runs it in a child whose peak memory must
    stay under ``max_rss_gib``; ``max_seconds`` bounds its time; none of ``absent`` may exist after it."""

    argv: list[str]
    names: tuple[str, ...]
    inputs: list[Path] = field(default_factory=list)
    out: Path | None = None
    context: Callable[[pytest.MonkeyPatch], contextlib.AbstractContextManager] | None = None
    subprocess: bool = False
    max_rss_gib: float | None = None
    max_seconds: float | None = None
    absent: list[Path] = field(default_factory=list)


@dataclass(frozen=True)
class Case:
    """A corpus entry: ``klass`` is its class in the README's count."""

    id: str
    klass: str
    make: Callable[[Sources, Path], Run]


# ── the good inputs ─────────────────────────────────────────────────────
class Sources:
    """Good inputs, each written once per test session on first use under ``root``."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self._made: dict[str, Any] = {}

    def _once(self, key: str, build: Callable[[Path], Any]) -> Any:
        if key not in self._made:
            folder = self.root / key
            folder.mkdir(parents=True, exist_ok=True)
            self._made[key] = build(folder)
        return self._made[key]

    def scene(self) -> Scene:
        return Scene(n_frames=8)

    def recording(self, kind: str) -> Path:
        """A good 8-frame recording: ``mcap``, ``bag`` (ROS 1) or ``db3`` (a ROS 2 sqlite3 bag folder)."""
        writers = {
            "mcap": lambda d: write_mcap_ros2(self.scene(), d / "rec.mcap"),
            "bag": lambda d: write_rosbag1(self.scene(), d / "rec.bag"),
            "db3": lambda d: write_rosbag2(self.scene(), d / "rec"),
        }
        return self._once(f"rec-{kind}", writers[kind])

    def mapping(self) -> Path:
        return self._once("mapping", lambda d: write_mapping(self.scene(), d / "m.yaml"))

    def demos(self) -> Path:
        """One ``gafdata sim`` push_button episode at 32x32 with no novel views."""

        def build(d: Path) -> Path:
            from gaf.cli import main

            argv = ["sim", "--task", "push_button", "--episodes", "1", "--out", str(d / "demos")]
            assert main([*argv, "--size", "32x32", "--novel", "0"]) == 0
            return d / "demos"

        return self._once("demos", build)

    def lerobot(self) -> tuple[Path, Path]:
        """A joint-space LeRobot dataset (episodes of 6 and 5 frames) and its calibration YAML."""

        def build(d: Path) -> tuple[Path, Path]:
            from lerobot_source import build_joint_space_dataset, write_calibration_yaml

            rec = build_joint_space_dataset(d / "src", lengths=(6, 5))
            return rec.root, write_calibration_yaml(d / "cams.yaml", rec)

        return self._once("lerobot", build)

    def dataset(self, video: bool = False) -> Path:
        """The tiny gaf dataset (3 episodes, 2 cameras): PNG images, or AV1 video."""
        from gaf_testing import write_tiny

        name = "tiny-video" if video else "tiny-png"
        return self._once(name, lambda d: write_tiny(d / "ds", video=video))


def _copy(src: Path, dst: Path) -> Path:
    if src.is_dir():
        return Path(shutil.copytree(src, dst))
    dst.parent.mkdir(parents=True, exist_ok=True)
    return Path(shutil.copy2(src, dst))


def _truncate(path: Path, keep: float) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])


def _random(path: Path, seed: int = 0) -> None:
    size = max(path.stat().st_size, 64) if path.exists() else 4096
    path.write_bytes(np.random.default_rng(seed).integers(0, 256, size, dtype=np.uint8).tobytes())


def _data_file(rec: Path) -> Path:
    """The file of a recording that holds its messages (the .db3 of a ROS 2 bag folder)."""
    return next(rec.glob("*.db3")) if rec.is_dir() else rec


# ── recordings ──────────────────────────────────────────────────────────
def _recording_case(kind: str, breaks: Callable[[Path], None]) -> Callable[[Sources, Path], Run]:
    def make(src: Sources, tmp: Path) -> Run:
        good = src.recording(kind)
        rec = _copy(good, tmp / good.name)
        breaks(_data_file(rec))
        m = src.mapping()
        out = tmp / "ds"
        return Run(["convert", str(rec), "--mapping", str(m), "--out", str(out)], (str(rec),), [rec, m], out)

    return make


class _Mutated(Scene):
    """A scene whose messages pass through ``mutate(topic, fields, k)`` (k: the message's number on its topic)."""

    mutate: Callable[[str, dict[str, Any], int], dict[str, Any]] | None = None

    def events(self):
        count: dict[str, int] = {}
        for t, topic, typ, fields in super().events():
            k = count.get(topic, 0)
            count[topic] = k + 1
            yield t, topic, typ, (self.mutate(topic, fields, k) if self.mutate else fields)


def _claim_size(jpeg: np.ndarray, width: int, height: int) -> np.ndarray:
    """A baseline JPEG whose frame header (SOF0) claims ``width`` x ``height``."""
    b = bytearray(np.asarray(jpeg, np.uint8).tobytes())
    i = b.index(b"\xff\xc0")
    b[i + 5 : i + 9] = bytes([height >> 8, height & 255, width >> 8, width & 255])
    return np.frombuffer(bytes(b), np.uint8)


def _zero_quaternion(topic: str, f: dict[str, Any], k: int) -> dict[str, Any]:
    if topic != "/tf":
        return f
    tfs = [{**t, "transform": {**t["transform"], "rotation": dict.fromkeys("xyzw", 0.0)}} for t in f["transforms"]]
    return {**f, "transforms": tfs}


def _camera_info(fn: Callable[[list[float]], list[float]]) -> Callable[[str, dict[str, Any], int], dict[str, Any]]:
    def mutate(topic: str, f: dict[str, Any], k: int) -> dict[str, Any]:
        return {**f, "k": fn(list(f["k"]))} if topic == "/front/camera_info" else f

    return mutate


def _jpeg_claims(width: int, height: int) -> Callable[[str, dict[str, Any], int], dict[str, Any]]:
    def mutate(topic: str, f: dict[str, Any], k: int) -> dict[str, Any]:
        if topic != "/front/image_raw/compressed":
            return f
        return {**f, "data": _claim_size(f["data"], width, height)}

    return mutate


def _mutated_recording(
    mutate: Callable[[str, dict[str, Any], int], dict[str, Any]] | None = None,
    n_frames: int = 8,
    subprocess: bool = False,
    **scene: Any,
) -> Callable[[Sources, Path], Run]:
    def make(src: Sources, tmp: Path) -> Run:
        sc = _Mutated(n_frames=n_frames, **scene)
        sc.mutate = mutate
        rec = write_mcap_ros2(sc, tmp / "rec.mcap")
        m = write_mapping(sc, tmp / "m.yaml")
        out = tmp / "ds"
        argv = ["convert", str(rec), "--mapping", str(m), "--out", str(out)]
        return Run(argv, (str(rec),), [rec, m], out, subprocess=subprocess, max_rss_gib=2.0 if subprocess else None)

    return make


def _backwards(src: Sources, tmp: Path) -> Run:
    sc = Scene(n_frames=10)
    sc.stamps["side"] = sc.stamps["side"][::-1].copy()
    rec = write_mcap_ros2(sc, tmp / "rec.mcap")
    m = write_mapping(sc, tmp / "m.yaml")
    return Run(["convert", str(rec), "--mapping", str(m), "--out", str(tmp / "ds")], (str(rec),), [rec, m], tmp / "ds")


def _lying_metadata(how: str) -> Callable[[Sources, Path], Run]:
    def make(src: Sources, tmp: Path) -> Run:
        rec = _copy(src.recording("db3"), tmp / "rec")
        meta = rec / "metadata.yaml"
        if how == "random":
            _random(meta)
        else:  # names a storage file that is not there
            text = meta.read_text()
            db3 = _data_file(rec).name
            meta.write_text(text.replace(db3, "missing_0.db3"))
        m = src.mapping()
        out = tmp / "ds"
        return Run(["convert", str(rec), "--mapping", str(m), "--out", str(out)], (str(rec),), [rec, m], out)

    return make


def _mapping_case(how: str) -> Callable[[Sources, Path], Run]:
    def make(src: Sources, tmp: Path) -> Run:
        rec = src.recording("mcap")
        m = tmp / "m.yaml"
        if how == "random":
            _random(m)
        elif how == "empty":
            m.write_bytes(b"")
        else:  # a camera on a topic the recording lacks
            d = src.scene().mapping()
            d["cameras"]["front"]["topic"] = "/nowhere/image_raw"
            m.write_text(json.dumps(d))
        names = (str(rec), "/nowhere/image_raw") if how == "topic" else (str(m),)
        return Run(["convert", str(rec), "--mapping", str(m), "--out", str(tmp / "ds")], names, [rec, m], tmp / "ds")

    return make


# ── outputs ─────────────────────────────────────────────────────────────
def _read_only(folder: Path) -> Callable[[pytest.MonkeyPatch], contextlib.AbstractContextManager]:
    """``folder`` as a read-only folder: chmod 0o555 blocks writes for a user, not for root, so
    ``os.access`` (what gafdata asks) answers for it as a read-only file system would."""

    def context(mp: pytest.MonkeyPatch) -> contextlib.AbstractContextManager:
        real = os.access

        def access(path: Any, mode: int, *a: Any, **k: Any) -> bool:
            if Path(path).absolute() == folder.absolute() and mode & os.W_OK:
                return False
            return real(path, mode, *a, **k)

        mp.setattr(os, "access", access)
        return contextlib.nullcontext()

    return context


def _convert_read_only(src: Sources, tmp: Path) -> Run:
    rec, m = src.recording("mcap"), src.mapping()
    locked = tmp / "locked"
    locked.mkdir()
    out = locked / "ds"
    argv = ["convert", str(rec), "--mapping", str(m), "--out", str(out)]
    return Run(argv, (str(locked), "not writable"), [rec, m], out, context=_read_only(locked))


def _sim_read_only(src: Sources, tmp: Path) -> Run:
    locked = tmp / "locked"
    locked.mkdir()
    out = locked / "demos"
    argv = ["sim", "--task", "push_button", "--episodes", "1", "--out", str(out)]
    return Run(argv, (str(locked), "not writable"), [], out, context=_read_only(locked), max_seconds=10)


def _enospc(target: str) -> Callable[[pytest.MonkeyPatch], contextlib.AbstractContextManager]:
    """Writes of ``target`` (``png``: PIL's image save; ``parquet``: pyarrow's ParquetWriter) fail with
    ENOSPC, as on a full disk."""

    def full(*a: Any, **k: Any) -> None:
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    def context(mp: pytest.MonkeyPatch) -> contextlib.AbstractContextManager:
        if target == "png":
            import PIL.Image

            mp.setattr(PIL.Image.Image, "save", full)
        else:
            import pyarrow.parquet as pq

            mp.setattr(pq.ParquetWriter, "write_table", full)
        return contextlib.nullcontext()

    return context


def _full_disk(target: str) -> Callable[[Sources, Path], Run]:
    def make(src: Sources, tmp: Path) -> Run:
        rec, m = src.recording("mcap"), src.mapping()
        out = tmp / "ds"
        argv = ["convert", str(rec), "--mapping", str(m), "--out", str(out)]
        argv += ["--images"] if target == "png" else []
        names = (str(out), "No space left on device", "needs about")
        return Run(argv, names, [rec, m], out, context=_enospc(target))

    return make


def _little_free_space(src: Sources, tmp: Path) -> Run:
    rec, m = src.recording("mcap"), src.mapping()

    def context(mp: pytest.MonkeyPatch) -> contextlib.AbstractContextManager:
        usage = shutil.disk_usage(tmp)
        mp.setattr(shutil, "disk_usage", lambda p: usage._replace(free=64 * 1024))
        return contextlib.nullcontext()

    out = tmp / "ds"
    argv = ["convert", str(rec), "--mapping", str(m), "--out", str(out), "--images"]
    return Run(argv, (str(out), "needs about"), [rec, m], out, context=context)


def _out_in_a_file(src: Sources, tmp: Path) -> Run:
    rec, m = src.recording("mcap"), src.mapping()
    blocker = tmp / "notes.txt"
    blocker.write_text("keep me")
    out = blocker / "ds"
    return Run(["convert", str(rec), "--mapping", str(m), "--out", str(out)], (str(blocker),), [rec, m, blocker], out)


def _thesis(folder: Path) -> Path:
    """A user's folder that is no gaf dataset: it holds their ``thesis.txt``."""
    folder.mkdir(parents=True)
    (folder / "thesis.txt").write_text("three years")
    return folder


def _overwrite_case(onto: str) -> Callable[[Sources, Path], Run]:
    """``convert --overwrite`` onto what it must never replace: the recording itself (``input``), the folder
    holding it (``parent``), or a user's folder that is not a gaf dataset (``folder``)."""

    def make(src: Sources, tmp: Path) -> Run:
        work = tmp / "work"
        if onto == "folder":
            rec, m, out = src.recording("db3"), src.mapping(), _thesis(work)
        else:
            rec, m = _copy(src.recording("db3"), work / "rec"), _copy(src.mapping(), work / "m.yaml")
            out = rec if onto == "input" else work
        why = {"input": "is the input", "parent": "holds the input", "folder": "not a gaf dataset"}[onto]
        argv = ["convert", str(rec), "--mapping", str(m), "--out", str(out), "--overwrite"]
        return Run(argv, (str(out), why), [rec, m, work], out)

    return make


def _pull_overwrite_folder(src: Sources, tmp: Path) -> Run:
    """``pull --overwrite`` onto a user's folder: refused before any request (the local test Hub answers
    one that a regression would send)."""
    work = _thesis(tmp / "work")
    argv = ["pull", "tester/any", "--out", str(work), "--overwrite"]
    return Run(argv, (str(work), "not a gaf dataset"), [work], work, context=lambda mp: _hub(mp, tmp / "cache"))


def _finalize_enospc(src: Sources, tmp: Path) -> Run:
    """ENOSPC while the writer finalises (LeRobot flushing its files, after the last episode is saved)."""
    rec, m = src.recording("mcap"), src.mapping()
    out = tmp / "ds"

    def context(mp: pytest.MonkeyPatch) -> contextlib.AbstractContextManager:
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        real = LeRobotDataset.finalize

        def finalize(self: Any) -> None:
            real(self)  # its writers are closed; the flush is what the full disk fails
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

        mp.setattr(LeRobotDataset, "finalize", finalize)
        return contextlib.nullcontext()

    argv = ["convert", str(rec), "--mapping", str(m), "--out", str(out), "--images"]
    names = (str(out), "finalising", "No space left on device")
    return Run(argv, names, [rec, m], out, context=context, absent=[out, tmp / ".ds.partial"])


def _view_bad_name(src: Sources, tmp: Path) -> Run:
    ds = src.dataset()
    return Run(["view", str(ds), "--out", str(tmp / "sheet.xyz")], (str(tmp / "sheet.xyz"), ".png"), [ds], None)


# ── PyBullet demos ──────────────────────────────────────────────────────
def _demo_case(file: str, breaks: Callable[[Path], None]) -> Callable[[Sources, Path], Run]:
    def make(src: Sources, tmp: Path) -> Run:
        demos = _copy(src.demos(), tmp / "demos")
        breaks(demos / "episode_000000" / file)
        out = tmp / "ds"
        return Run(["convert", str(demos), "--out", str(out)], (str(demos),), [demos], out)

    return make


# ── LeRobot sources ─────────────────────────────────────────────────────
def _lerobot_case(breaks: Callable[[Path], None]) -> Callable[[Sources, Path], Run]:
    def make(src: Sources, tmp: Path) -> Run:
        from lerobot_source import panda_urdf

        good, cams = src.lerobot()
        root = _copy(good, tmp / "src")
        breaks(root)
        out = tmp / "ds"
        argv = ["convert", str(root), "--out", str(out), "--calibration", str(cams), "--urdf", str(panda_urdf())]
        return Run(argv, (str(root),), [root, cams], out)

    return make


def _first(root: Path, pattern: str) -> Path:
    return next(iter(sorted(root.glob(pattern))))


def _edit_info(**changes: Any) -> Callable[[Path], None]:
    def edit(root: Path) -> None:
        info = root / "meta" / "info.json"
        info.write_text(json.dumps({**json.loads(info.read_text()), **changes}))

    return edit


# ── gaf datasets ────────────────────────────────────────────────────────
def _dataset_case(command: str, breaks: Callable[[Path], None], video: bool = False) -> Callable[[Sources, Path], Run]:
    def make(src: Sources, tmp: Path) -> Run:
        ds = _copy(src.dataset(video), tmp / "ds")
        breaks(ds)
        return Run([command, str(ds)], (str(ds),), [], ds)

    return make


def _partial_case(command: str) -> Callable[[Sources, Path], Run]:
    def make(src: Sources, tmp: Path) -> Run:
        partial = _copy(src.dataset(), tmp / ".ds.partial")
        (partial / "meta" / "gaf.json").unlink()
        (partial / "meta" / "gaf_progress.json").write_text(json.dumps({"completed_sources": []}))
        return Run([command, str(partial)], (str(partial), "--resume", "rm -r"), [partial], partial)

    return make


def _validate_corruptions() -> list[Case]:
    """The 15 corruptions of ``tests/test_validate_corrupt.py``, each a ``validate`` case."""
    from test_validate_corrupt import CORRUPTIONS

    return [
        Case(f"dataset/validate-{name.replace(' ', '-')}", "mutated dataset", _dataset_case("validate", fn, video=True))
        for name, (fn, _line) in CORRUPTIONS.items()
    ]


# ── the Hub ─────────────────────────────────────────────────────────────
@contextlib.contextmanager
def _hub(mp: pytest.MonkeyPatch, cache: Path, setup: Callable[[Any], None] | None = None) -> Iterator[Any]:
    """The local test Hub with a 1 s ``GAF_HUB_TIMEOUT``; ``huggingface_hub``'s documented retries of
    refused connections and 5xx answers (5 tries, 1 to 8 s apart) are kept but not waited for."""
    import huggingface_hub.utils._http as hf_http
    from hub_server import hub_environment

    with hub_environment(cache, token=TOKEN) as hub:
        mp.setenv("GAF_HUB_TIMEOUT", "1")
        mp.setattr(hf_http, "time", _NoSleep())
        if setup:
            setup(hub)
        yield hub


class _NoSleep:
    """``time`` for ``huggingface_hub``'s retry loop: every sleep returns at once."""

    def __getattr__(self, name: str) -> Any:
        import time

        return getattr(time, name)

    @staticmethod
    def sleep(seconds: float) -> None:
        del seconds


def _hub_case(
    argv: Callable[[Path], list[str]], names: tuple[str, ...], setup: Callable[[Any], None] | None = None
) -> Callable[[Sources, Path], Run]:
    def make(src: Sources, tmp: Path) -> Run:
        return Run(argv(tmp), names, [], tmp / "out", context=lambda mp: _hub(mp, tmp / "cache", setup), max_seconds=15)

    return make


def _hub_failures() -> list[Case]:
    """Hub answers that fail or stall, for a ``pull`` and for a ``convert`` of a repo id: each row is the
    case's id, the command, the repo (``tester/NAME``), what the error line names besides the repo, and
    what the test Hub does (``None``: the repo does not exist)."""

    def api_500(hub: Any) -> None:
        hub.answer("GET", r"^/api/datasets/tester/broken", 500)

    def file_500(hub: Any) -> None:
        hub.answer("HEAD", r"tester/broken/resolve/", 500)

    def api_stall(hub: Any) -> None:  # huggingface_hub sends this GET without any timeout of its own
        hub.stall("GET", r"^/api/datasets/tester/slow", 30)

    def file_stall(hub: Any) -> None:
        hub.stall("HEAD", r"tester/slow/resolve/", 30)

    rows: list[tuple[str, str, str, tuple[str, ...], Callable[[Any], None] | None]] = [
        ("pull-missing-repo", "pull", "nothing", ("not found",), None),
        ("pull-http-500", "pull", "broken", ("HTTP 500",), api_500),
        ("pull-stalled", "pull", "slow", ("timed out", "GAF_HUB_TIMEOUT"), api_stall),
        ("convert-missing-repo", "convert", "nothing", ("not found", "--source-revision", "local"), None),
        ("convert-http-500", "convert", "broken", ("HTTP 500", "--source-revision"), file_500),
        ("convert-stalled", "convert", "slow", ("timed out", "GAF_HUB_TIMEOUT"), file_stall),
    ]

    def argv(command: str, repo: str) -> Callable[[Path], list[str]]:
        return lambda t: [command, repo, "--out", str(t / "out")]

    return [
        Case(f"hub/{case_id}", "hub", _hub_case(argv(command, f"tester/{name}"), (f"tester/{name}", *names), setup))
        for case_id, command, name, names, setup in rows
    ]


def _closed_port() -> str:
    """An endpoint nobody listens on: every connection is refused."""
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return f"http://127.0.0.1:{port}"


def _no_network(offline: bool) -> Callable[[Sources, Path], Run]:
    def make(src: Sources, tmp: Path) -> Run:
        @contextlib.contextmanager
        def context(mp: pytest.MonkeyPatch) -> Iterator[None]:
            with _hub(mp, tmp / "cache"):
                from huggingface_hub import constants

                if offline:
                    mp.setattr(constants, "HF_HUB_OFFLINE", True)
                    mp.setenv("HF_HUB_OFFLINE", "1")
                else:
                    url = _closed_port()
                    mp.setattr(constants, "ENDPOINT", url)
                    mp.setattr(
                        constants, "HUGGINGFACE_CO_URL_TEMPLATE", url + "/{repo_id}/resolve/{revision}/{filename}"
                    )
                    mp.setenv("HF_ENDPOINT", url)
                yield

        names = ("tester/robot", "HF_HUB_OFFLINE" if offline else "unreachable", "--source-revision")
        return Run(
            ["convert", "tester/robot", "--out", str(tmp / "out")],
            names,
            [],
            tmp / "out",
            context=context,
            max_seconds=30,
        )

    return make


# ── the corpus ──────────────────────────────────────────────────────────
def _cases() -> list[Case]:
    cases: list[Case] = []
    for kind in ("mcap", "bag", "db3"):
        for cut in CUTS:
            keep = cut
            cases.append(
                Case(
                    f"ros/{kind}-truncated-{round(cut * 100)}",
                    "truncated file",
                    _recording_case(kind, lambda p, keep=keep: _truncate(p, keep)),
                )
            )
        cases.append(Case(f"ros/{kind}-random-bytes", "random bytes", _recording_case(kind, _random)))
        cases.append(Case(f"ros/{kind}-empty", "empty file", _recording_case(kind, lambda p: p.write_bytes(b""))))
    cases += [
        Case("ros/metadata-yaml-random-bytes", "random bytes", _lying_metadata("random")),
        Case("ros/metadata-yaml-names-a-missing-file", "mutated recording", _lying_metadata("missing")),
        Case("ros/tf-zero-length-quaternion", "mutated recording", _mutated_recording(_zero_quaternion)),
        Case(
            "ros/camera-info-nan-fx", "mutated recording", _mutated_recording(_camera_info(lambda k: [np.nan, *k[1:]]))
        ),
        Case(
            "ros/camera-info-negative-fx",
            "mutated recording",
            _mutated_recording(_camera_info(lambda k: [-k[0], *k[1:]])),
        ),
        Case("ros/camera-info-zero-K", "mutated recording", _mutated_recording(info_zero_K=True)),
        Case("ros/every-jpeg-corrupt", "mutated recording", _mutated_recording(corrupt={"front": list(range(8))})),
        Case("ros/jpeg-size-lies", "mutated recording", _mutated_recording(_jpeg_claims(128, 96))),
        Case("ros/stamps-run-backwards", "mutated recording", _backwards),
        Case(
            "ros/jpeg-bomb-30000x30000",
            "mutated recording",
            _mutated_recording(_jpeg_claims(30000, 30000), n_frames=25, subprocess=True),
        ),
        Case("mapping/random-bytes", "random bytes", _mapping_case("random")),
        Case("mapping/empty", "empty file", _mapping_case("empty")),
        Case("mapping/missing-topic", "mutated mapping", _mapping_case("topic")),
        Case("output/convert-read-only", "unwritable or full output", _convert_read_only),
        Case("output/sim-read-only", "unwritable or full output", _sim_read_only),
        Case("output/enospc-png", "unwritable or full output", _full_disk("png")),
        Case("output/enospc-parquet", "unwritable or full output", _full_disk("parquet")),
        Case("output/too-little-free-space", "unwritable or full output", _little_free_space),
        Case("output/out-inside-a-file", "unwritable or full output", _out_in_a_file),
        Case("output/view-unknown-extension", "unwritable or full output", _view_bad_name),
        Case("output/enospc-finalize", "unwritable or full output", _finalize_enospc),
        Case("overwrite/out-is-the-recording", "refused --overwrite", _overwrite_case("input")),
        Case("overwrite/out-holds-the-recording", "refused --overwrite", _overwrite_case("parent")),
        Case("overwrite/convert-onto-a-user-folder", "refused --overwrite", _overwrite_case("folder")),
        Case("overwrite/pull-onto-a-user-folder", "refused --overwrite", _pull_overwrite_folder),
    ]
    for cut in CUTS:
        cases.append(
            Case(
                f"pybullet/state-log-truncated-{round(cut * 100)}",
                "truncated file",
                _demo_case("state.log", lambda p, keep=cut: _truncate(p, keep)),
            )
        )
    cases += [
        Case("pybullet/state-log-random-bytes", "random bytes", _demo_case("state.log", _random)),
        Case("pybullet/scene-json-random-bytes", "random bytes", _demo_case("scene.json", _random)),
        Case("pybullet/scene-json-empty", "empty file", _demo_case("scene.json", lambda p: p.write_bytes(b""))),
        Case("pybullet/urdf-missing", "mutated demo", _demo_case("urdf", shutil.rmtree)),
        Case(
            "lerobot/info-json-random-bytes", "random bytes", _lerobot_case(lambda r: _random(r / "meta" / "info.json"))
        ),
        Case(
            "lerobot/info-json-empty",
            "empty file",
            _lerobot_case(lambda r: (r / "meta" / "info.json").write_bytes(b"")),
        ),
        Case(
            "lerobot/data-truncated-50",
            "truncated file",
            _lerobot_case(lambda r: _truncate(_first(r, "data/*/*.parquet"), 0.5)),
        ),
        Case(
            "lerobot/data-random-bytes", "random bytes", _lerobot_case(lambda r: _random(_first(r, "data/*/*.parquet")))
        ),
        Case(
            "lerobot/episodes-random-bytes",
            "random bytes",
            _lerobot_case(lambda r: _random(_first(r, "meta/episodes/*/*.parquet"))),
        ),
        Case("lerobot/codebase-v2.1", "mutated dataset", _lerobot_case(_edit_info(codebase_version="v2.1"))),
        Case("lerobot/no-data-files", "mutated dataset", _lerobot_case(lambda r: shutil.rmtree(r / "data"))),
        Case(
            "dataset/info-json-random-bytes",
            "random bytes",
            _dataset_case("info", lambda r: _random(r / "meta" / "info.json")),
        ),
        Case(
            "dataset/info-json-empty",
            "empty file",
            _dataset_case("validate", lambda r: (r / "meta" / "info.json").write_bytes(b"")),
        ),
        Case(
            "dataset/gaf-json-missing",
            "mutated dataset",
            _dataset_case("info", lambda r: (r / "meta" / "gaf.json").unlink()),
        ),
        Case(
            "dataset/data-truncated-50",
            "truncated file",
            _dataset_case("validate", lambda r: _truncate(_first(r, "data/*/*.parquet"), 0.5)),
        ),
        Case(
            "dataset/episodes-random-bytes",
            "random bytes",
            _dataset_case("info", lambda r: _random(_first(r, "meta/episodes/*/*.parquet"))),
        ),
        Case("dataset/partial-info", "partial conversion", _partial_case("info")),
        Case("dataset/partial-validate", "partial conversion", _partial_case("validate")),
        *_validate_corruptions(),
        *_hub_failures(),
        Case("hub/convert-connection-refused", "hub", _no_network(offline=False)),
        Case("hub/convert-offline", "hub", _no_network(offline=True)),
    ]
    return cases


CASES: list[Case] = _cases()
