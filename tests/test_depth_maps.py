"""Depth maps in a gaf dataset (``depth.<cam>``, uint16 mm): stored exactly, read in metres, rows dt frames
later, FramePairs' ``depth``, and the refusals."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from gafdata.errors import GafDataError
from gafdata.geometry import intrinsics
from gafdata.pairs import FramePairs
from gafdata.profile import depth_feature, depth_key
from gafdata.reader import GafDataset
from gafdata.writer import CameraSpec, FramePairWriter

SIZE = 16


def _write(
    out: Path, depth_cameras: tuple[str, ...], lengths: tuple[int, ...] = (6, 5), unit: str = "mm",
    depth: Callable[[int, int], np.ndarray] | None = None,
) -> Path:  # fmt: skip
    cams = [CameraSpec(n, "static", SIZE, SIZE) for n in ("front_left", "front_right")]
    rng = np.random.default_rng(0)
    extra = {depth_key(c): depth_feature(SIZE, SIZE, unit) for c in depth_cameras}
    with FramePairWriter.create(out, fps=10, cameras=cams, source={"kind": "test"}, video=False,
                                extra_features=extra, dt_frames=2) as w:  # fmt: skip
        for ep, n in enumerate(lengths):
            for f in range(n):
                state = np.array([0.4, 0.0, 0.3, 0.0, 0.0, 0.0, 1.0, 1.0])
                w.add_frame(
                    task="t", images={c.name: rng.integers(0, 255, (SIZE, SIZE, 3), dtype=np.uint8) for c in cams},
                    K={c.name: intrinsics(20.0, 20.0, 7.5, 7.5) for c in cams},
                    T_cam_from_world={c.name: np.eye(4) for c in cams}, state=state, action=state,
                    extra={depth_key(c): (depth or _depth)(ep, f) for c in depth_cameras},
                )  # fmt: skip
            w.save_episode()
    return out


def _depth(ep: int, f: int) -> np.ndarray:
    d = np.full((SIZE, SIZE, 1), 1000 * (ep + 1) + 10 * f, np.uint16)
    d[0, :5] = 0  # no return
    d[1, 0] = 65535  # the format's largest depth
    return d


def test_depth_maps_are_stored_exactly_and_read_in_metres(tmp_path):
    d = GafDataset(_write(tmp_path / "ds", ("front_left", "front_right")))
    assert d.depth_cameras == ["front_left", "front_right"]
    rows = [0, 7]  # episode 0 frame 0, episode 1 frame 1
    got = d.depth("front_right", rows)
    assert got.dtype == np.float32 and got.shape == (2, SIZE, SIZE)
    np.testing.assert_array_equal(got[1], _depth(1, 1)[..., 0] / np.float32(1000.0))
    assert (got[:, 0, :5] == 0).all() and got[0, 1, 0] == pytest.approx(65.535)
    from gafdata.summary import dataset_summary, format_summary

    assert "depth all cameras" in format_summary(dataset_summary(d.root))
    one = _write(tmp_path / "one", ("front_left",))
    assert dataset_summary(one)["depth_cameras"] == ["front_left"]
    assert "masks no   depth front_left" in format_summary(dataset_summary(one))
    from gaf.cards import render_dataset_card

    card = render_dataset_card(d.root, "tester/depth")
    assert "| depth maps (`depth.<cam>`: camera z, uint16 mm, 0 = no return) | all cameras |" in card
    assert "| masks (`masks.<cam>`) | no |" in card


def test_later_rows_stay_inside_the_episode(tmp_path):
    d = GafDataset(_write(tmp_path / "ds", ("front_left",)))
    later, ok = d.later_rows([0, 3, 4, 5, 6, 8], 2)
    assert later.tolist() == [2, 5, 4, 5, 8, 10] and ok.tolist() == [True, True, False, False, True, True]
    pairs = FramePairs(d)
    assert not pairs.with_depth and "depth" not in pairs[0]  # front_right has none
    pair = FramePairs(d, cameras=["front_left"])[1]
    assert pair["depth"].shape == (2, 1, SIZE, SIZE)
    assert float(pair["depth"][1, 0, 5, 5]) == pytest.approx(1.0 + 0.01 * 3)  # frame 1 + dt 2


def test_missing_or_foreign_depth_is_refused_in_one_line(tmp_path):
    d = GafDataset(_write(tmp_path / "ds", ("front_left",)))
    with pytest.raises(GafDataError, match=r"camera 'front_right' has no depth map \(depth.front_right\)") as e:
        d.depth("front_right", [0])
    assert "\n" not in str(e.value)
    m = GafDataset(_write(tmp_path / "m", ("front_left",), unit="m"))
    with pytest.raises(GafDataError, match=r"depth.front_left is stored as uint16 in 'm'"):
        m.depth("front_left", [0])


def test_float_metre_depth_of_ros_streams_is_read(tmp_path):
    def metres(ep: int, f: int) -> np.ndarray:
        d = np.full((SIZE, SIZE, 1), 1.25 + 0.5 * ep + 0.01 * f, np.float32)
        d[0, 0], d[0, 1] = np.nan, np.inf  # 32FC1's "no return"
        return d

    d = GafDataset(_write(tmp_path / "m32", ("front_left",), unit="m", depth=metres))
    got = d.depth("front_left", [7])
    assert got.dtype == np.float32 and got[0, 5, 5] == pytest.approx(1.76)
    assert got[0, 0, 0] == 0 and got[0, 0, 1] == 0
