"""The LeRobot converter's choices and argument checks: the tool frame as default end effector, one line
for a position-order joint mapping, and argument mistakes that fail in seconds, before LeRobot or torch
is imported, with the file or option named (a missing video file too, not a network error)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gafdata.errors import ConversionError

_LINK = '<link name="{0}"><inertial><mass value="0.1"/><inertia ixx="1e-4" iyy="1e-4" izz="1e-4" ixy="0" ixz="0" iyz="0"/></inertial></link>'  # noqa: E501
_JOINT = (
    '<joint name="{0}" type="{1}"><parent link="{2}"/><child link="{3}"/><origin xyz="0 0 0.1"/>'
    '<axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>'
)


def _urdf(path: Path, tool: str | None) -> Path:
    """base -> link1 -> link2 (revolute) -> flange (fixed) [-> tool (fixed)] -> two jaws (prismatic
    ``gripper_jaw_*`` joints, links without "finger" in their names, last in the file)."""
    links = ["base", "link1", "link2", "flange", "left_jaw", "right_jaw"] + ([tool] if tool else [])
    joints = [
        ("joint1", "revolute", "base", "link1"),
        ("joint2", "revolute", "link1", "link2"),
        ("flange_joint", "fixed", "link2", "flange"),
    ]
    if tool:
        joints.append(("tool_joint", "fixed", "flange", tool))
    joints += [
        ("gripper_jaw_left", "prismatic", "flange", "left_jaw"),
        ("gripper_jaw_right", "prismatic", "flange", "right_jaw"),
    ]
    body = "".join(_LINK.format(n) for n in links) + "".join(_JOINT.format(*j) for j in joints)
    path.write_text(f'<?xml version="1.0"?><robot name="r">{body}</robot>')
    return path


_EE_CASES = [
    ("tool0", "tool0", "named like a tool frame"),
    ("grip_point_tcp", "grip_point_tcp", "named like a tool frame"),
    (None, "flange", "the last fixed link after the arm's last joint"),
]


@pytest.mark.parametrize(("tool", "want", "why"), _EE_CASES)
def test_default_ee_link_is_the_tool_frame_not_a_finger(tmp_path, tool, want, why):
    from converters.lerobot.kinematics import UrdfKinematics

    with UrdfKinematics(_urdf(tmp_path / "r.urdf", tool)) as kin:
        assert (kin.ee_link, kin.ee_link_reason.split(" (")[0]) == (want, why)


def test_panda_default_ee_link_and_position_mapping_note():
    from lerobot_source import panda_urdf

    from converters.lerobot.kinematics import UrdfKinematics
    from converters.lerobot.options import LeRobotOptions
    from converters.lerobot.pose import choice_notes, pose_reader

    feature = {"dtype": "float32", "shape": (8,), "names": [f"motor_{i}" for i in range(8)]}
    options = LeRobotOptions()
    with UrdfKinematics(panda_urdf()) as kin:
        assert kin.ee_link == "panda_grasptarget"
        reader = pose_reader("observation.state", feature, options, kin, np.eye(4), "src")
        notes = choice_notes(kin, reader)
    assert notes[0].startswith("end-effector link panda_grasptarget (the last fixed link")
    assert "mapped by position: observation.state[0]=panda_joint1" in notes[1] and len(notes) == 2


def _fake_source(root: Path) -> Path:
    """A LeRobot v3.0 folder's metadata (2 episodes, one video camera) without its video files."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    (root / "meta" / "episodes" / "chunk-000").mkdir(parents=True)
    info = {
        "codebase_version": "v3.0",
        "fps": 10,
        "total_episodes": 2,
        "video_path": "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4",
        "features": {
            "observation.images.top": {
                "dtype": "video",
                "shape": [48, 64, 3],
                "names": ["height", "width", "channels"],
            },
            "observation.state": {"dtype": "float32", "shape": [8]},
        },
    }
    (root / "meta" / "info.json").write_text(json.dumps(info))
    table = {"episode_index": [0, 1], "videos/observation.images.top/chunk_index": [0, 0],
             "videos/observation.images.top/file_index": [0, 0]}  # fmt: skip
    pq.write_table(pa.table(table), root / "meta" / "episodes" / "chunk-000" / "file-000.parquet")
    return root


def test_argument_mistakes_fail_fast_before_lerobot_and_torch(tmp_path):
    src = _fake_source(tmp_path / "src")
    (tmp_path / "exists").mkdir()
    (tmp_path / "exists" / "x").write_text("x")
    out = str(tmp_path / "out")
    cases = {
        "existing --out": (["--out", str(tmp_path / "exists")], "exists"),
        "missing --calibration": (
            ["--out", out, "--calibration", str(tmp_path / "no.yaml")],
            "no.yaml: file not found",
        ),
        "--lerobot-episodes": (["--out", out, "--lerobot-episodes", "0,5"], "episodes [5] do not exist"),
        "--camera-map": (["--out", out, "--camera-map", "observation.images.side=front"], "no such camera"),
        "missing video": (["--out", out], "videos/observation.images.top/chunk-000/file-000.mp4: video of"),
    }
    script = (
        "import io, json, sys, time, contextlib\n"
        "from gaf.cli import main\n"
        "res = {}\n"
        "for name, argv in json.loads(sys.argv[1]).items():\n"
        "    err = io.StringIO()\n"
        "    t = time.perf_counter()\n"
        "    with contextlib.redirect_stderr(err):\n"
        "        rc = main(['convert', sys.argv[2], *argv])\n"
        "    res[name] = [rc, time.perf_counter() - t, err.getvalue()]\n"
        "res['modules'] = [m for m in ('torch', 'lerobot') if m in sys.modules]\n"
        "print(json.dumps(res))\n"
    )
    argvs = json.dumps({k: v[0] for k, v in cases.items()})
    p = subprocess.run([sys.executable, "-c", script, argvs, str(src)], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    res = json.loads(p.stdout.strip().splitlines()[-1])
    assert res.pop("modules") == []
    for name, (rc, seconds, err) in res.items():
        assert rc == 1 and cases[name][1] in err and "internal error" not in err, (name, err)
        assert seconds < 3.0, (name, seconds)
        assert len(err.strip().splitlines()) == 1, (name, err)


def test_check_arguments_reads_no_video_for_left_out_episodes(tmp_path):
    from converters.lerobot.conversion import check_arguments
    from converters.lerobot.options import LeRobotOptions

    src = _fake_source(tmp_path / "src")
    (src / "videos" / "observation.images.top" / "chunk-000").mkdir(parents=True)
    (src / "videos" / "observation.images.top" / "chunk-000" / "file-000.mp4").write_bytes(b"\0")
    check_arguments(str(src), LeRobotOptions(lerobot_episodes="1", camera_map=("top=front",)))
    with pytest.raises(ConversionError, match="--camera-map 'left'"):
        check_arguments(str(src), LeRobotOptions(camera_map=("left=front",)))
