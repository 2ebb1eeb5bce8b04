"""scripts/eval_world_model.py on a saved world model: a GAF policy checkpoint folder is evaluated on a
dataset that is held out whole, and the gripper region's paired gain is written with its interval."""

from __future__ import annotations

import json
import runpy
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).parent))
from lerobot_policy_gaf import GafPolicy
from test_policy_gaf import _config

REPO = Path(__file__).resolve().parents[1]
_script = runpy.run_path(str(REPO / "scripts" / "eval_world_model.py"), run_name="gaf_eval_world_model")
SIZE = 32


def _dataset(out: Path, episodes: int = 2, length: int = 10, robot: bool = False, depth: bool = False) -> Path:
    """Two input cameras and one target camera looking down at the end effector, which moves along x;
    with ``robot``, masks too: an arm (a band of columns) and a gripper (a square inside it); with
    ``depth``, depth maps of a floor 0.5 m below the cameras, without depth in the first 4 rows (sky)."""
    from gafdata.geometry import intrinsics, make_transform
    from gafdata.profile import depth_feature, depth_key
    from gafdata.writer import CameraSpec, FramePairWriter

    names = ("front_left", "front_right", "novel_0")
    cams = [CameraSpec(n, "static", SIZE, SIZE) for n in names]
    rng = np.random.default_rng(0)
    down = np.diag([1.0, -1.0, -1.0])  # camera z along world -z
    grip = np.zeros((SIZE, SIZE), bool)
    grip[10:14, 4:8] = True
    arm = np.zeros((SIZE, SIZE), bool)
    arm[:, 2:10] = True
    masks = {"masks": {c.name: grip for c in cams}, "robot_masks": {c.name: arm for c in cams}} if robot else {}
    floor = np.full((SIZE, SIZE, 1), 500, np.uint16)
    floor[:4] = 0
    if depth:
        masks["extra"] = {depth_key(c.name): floor for c in cams}
    extra = {depth_key(c.name): depth_feature(SIZE, SIZE) for c in cams} if depth else None
    with FramePairWriter.create(
        out, fps=10, cameras=cams, source={"kind": "test"}, masks=robot, robot_masks=robot, extra_features=extra
    ) as w:
        for _ in range(episodes):
            for f in range(length):
                images = {c.name: rng.integers(0, 255, (SIZE, SIZE, 3), dtype=np.uint8) for c in cams}
                K = {c.name: intrinsics(30.0, 30.0, SIZE / 2 - 0.5, SIZE / 2 - 0.5) for c in cams}
                T = {c.name: np.linalg.inv(make_transform(down, [0.4 + 0.05 * i, 0.0, 0.8]))
                     for i, c in enumerate(cams)}  # fmt: skip
                state = np.array([0.4 + 0.01 * f, 0.0, 0.3, 1.0, 0.0, 0.0, 0.0, 1.0])
                w.add_frame(task="t", images=images, K=K, T_cam_from_world=T, state=state, action=state.copy(),
                            **masks)  # fmt: skip
            w.save_episode()
    return out


def test_a_policy_checkpoint_is_evaluated_on_a_dataset_held_out_whole(tmp_path: Path) -> None:
    torch.manual_seed(0)
    wm = GafPolicy(_config(stage="world_model"))
    wm.save_pretrained(tmp_path / "wm")
    data = _dataset(tmp_path / "ds")
    out = tmp_path / "eval"
    result = _script["main"](["--checkpoint", str(tmp_path / "wm"), "--dataset", str(data), "--val-episodes", "2",
                              "--lpips-weight", "0", "--threads", "1", "--out", str(out)])  # fmt: skip
    assert result["train_pairs"] == 0 and result["val_pairs"] > 0
    saved = json.loads((out / "metrics.json").read_text())
    assert saved["mean"]["psnr_now"] > 0 and len(saved["pairs"]) == result["val_pairs"]
    gain = saved["gripper_gain"]  # the gripper's mesh is in the target view at t + dt
    assert 0 < gain["n"] <= result["val_pairs"] and gain["ci95_pairs"][0] <= gain["mean"] <= gain["ci95_pairs"][1]
    assert set(gain["episodes"]) == {"0", "1"}


def test_the_arm_is_scored_and_a_baseline_is_compared_on_the_same_pairs(tmp_path: Path) -> None:
    torch.manual_seed(0)
    GafPolicy(_config(stage="world_model")).save_pretrained(tmp_path / "a")
    torch.manual_seed(1)
    GafPolicy(_config(stage="world_model")).save_pretrained(tmp_path / "b")
    data = _dataset(tmp_path / "ds", robot=True)
    out = tmp_path / "eval"
    result = _script["main"](["--checkpoint", str(tmp_path / "a"), "--dataset", str(data), "--val-episodes", "1",
                              "--baseline-checkpoint", str(tmp_path / "b"), "--lpips-weight", "0",
                              "--threads", "1", "--out", str(out)])  # fmt: skip
    rows, base = result["pairs"], result["baseline"]["pairs"]
    assert all(r["psnr_now_arm"] > 0 and r["psnr_future_arm_static"] > 0 for r in rows)
    assert [(r["episode"], r["frame"]) for r in rows] == [(r["episode"], r["frame"]) for r in base]
    diffs = result["baseline"]["differences"]
    expected = np.mean([a["psnr_now_arm"] - b["psnr_now_arm"] for a, b in zip(rows, base, strict=True)])
    assert diffs["psnr_now_arm"]["mean"] == pytest.approx(expected)
    assert diffs["psnr_now_arm"]["n"] == len(rows) and {"psnr_now", "psnr_future_arm"} <= set(diffs)
    lo, hi = diffs["psnr_now"]["ci95_pairs"]
    assert lo <= diffs["psnr_now"]["mean"] <= hi
    saved = json.loads((out / "metrics.json").read_text())
    assert saved["baseline"]["checkpoint"] == str(tmp_path / "b")


def test_depth_terms_train_and_the_geometry_is_scored(tmp_path: Path, capsys) -> None:
    torch.manual_seed(0)
    data = _dataset(tmp_path / "ds", robot=True, depth=True)
    out = tmp_path / "eval"
    result = _script["main"](["--dataset", str(data), "--val-episodes", "1", "--steps", "2", "--depth", "1",
                              "--depth-render", "1", "--silhouette", "1", "--lpips-weight", "0",
                              "--threads", "1", "--out", str(out)])  # fmt: skip
    assert {"depth", "depth_render", "silhouette"} <= set(result["curve"][-1])
    for r in result["pairs"]:
        assert r["depth_mm_now"] >= 0 and 0 <= r["covered_now"] <= 1 and r["inputs_point_mm"] > 0
    assert "depth (rendered against the dataset's depth maps" in capsys.readouterr().out
    from PIL import Image

    assert Image.open(out / "heldout.png").size[1] == 16 + 8 * SIZE  # colour and depth rows, t and t+dt
    # Without depth maps the depth terms are refused in one line, before any training.
    plain = _dataset(tmp_path / "plain")
    with pytest.raises(SystemExit, match=r"--depth / --depth-render / --silhouette need depth maps") as e:
        _script["main"](["--dataset", str(plain), "--val-episodes", "1", "--steps", "2", "--depth", "1",
                         "--lpips-weight", "0", "--threads", "1", "--out", str(out)])  # fmt: skip
    assert "\n" not in str(e.value)


def test_robot_motion_trains_and_the_arm_motion_is_scored(tmp_path: Path, capsys) -> None:
    torch.manual_seed(0)
    data = _dataset(tmp_path / "ds", robot=True, depth=True)
    result = _script["main"](["--dataset", str(data), "--val-episodes", "1", "--steps", "2", "--robot-motion", "1",
                              "--robot-motion-anchor", "surface", "--lpips-weight", "0", "--threads", "1",
                              "--out", str(tmp_path / "eval")])  # fmt: skip
    assert "robot_motion" in result["curve"][-1] and result["args"]["robot_motion_anchor"] == "surface"
    rows = [r for r in result["pairs"] if "robot_chamfer_mm" in r]
    assert rows and all(r["robot_chamfer_mm"] >= 0 and r["robot_chamfer_static_mm"] >= 0 for r in rows)
    gain = result["robot_chamfer_mm_gain"]
    assert gain["n"] == len(rows)
    want = sum(r["robot_chamfer_mm"] - r["robot_chamfer_static_mm"] for r in rows) / len(rows)
    assert gain["mean"] == pytest.approx(want)
    flows = [r for r in rows if "robot_flow_mm" in r]  # the surface at t moved: every pair with depth at t
    assert flows and all(r["robot_flow_mm"] >= 0 and r["robot_flow_static_mm"] >= 0 for r in flows)
    assert result["robot_flow_mm_gain"]["n"] == len(flows)
    printed = capsys.readouterr().out
    assert "robot's chamfer to its surface at t+dt, render - static copy" in printed
    assert "robot's true surface at t moved by its motion, chamfer at t+dt, render - static copy" in printed
    # The benchmark splits the chamfer into placement at t and motion, on the saved model.
    bench = runpy.run_path(str(REPO / "scripts" / "bench_robot_motion.py"), run_name="gaf_bench_robot_motion")
    figs = bench["main"](["--checkpoint", str(tmp_path / "eval" / "model.pt"), "--dataset", str(data),
                          "--val-episodes", "1", "--threads", "1"])  # fmt: skip
    assert figs["pairs"] == len(rows) and 0 <= figs["far_share"]["mean"] <= 1
    for key in ("static", "moved"):  # the same figures as the evaluation's, from the same pairs
        want = np.mean([r[f"robot_chamfer_{key}_mm" if key == "static" else "robot_chamfer_mm"] for r in rows])
        assert figs[key]["mean"] == pytest.approx(want, rel=1e-4)
    for key, name in (("surface_static", "robot_flow_static_mm"), ("surface_moved", "robot_flow_mm")):
        assert figs[key]["mean"] == pytest.approx(np.mean([r[name] for r in flows]), rel=1e-4)
    lo, hi = figs["placement"]["ci95"]
    assert 0 <= lo <= figs["placement"]["mean"] <= hi <= 100 + 1e-3  # capped at 100 mm
    assert figs["ee_motion"]["mean"] > 0
    # Without robot masks it is refused in one line, before any training.
    with pytest.raises(SystemExit, match=r"--robot-motion needs robot masks") as e:
        _script["main"](["--dataset", str(_dataset(tmp_path / "plain", depth=True)), "--val-episodes", "1",
                         "--steps", "2", "--robot-motion", "1", "--lpips-weight", "0", "--threads", "1",
                         "--out", str(tmp_path / "e2")])  # fmt: skip
    assert "\n" not in str(e.value)
