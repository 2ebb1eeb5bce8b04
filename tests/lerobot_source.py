"""Build small, real LeRobot datasets (``LeRobotDataset.create``) of a PyBullet Panda for the converter tests.

The Panda (``pybullet_data/franka_panda/panda.urdf``) moves along a smooth joint-space path; two cameras
render it with PyBullet's TinyRenderer (headless): ``front`` (static) and ``wrist`` (rigidly attached to
the end effector, ``panda_grasptarget``). The dataset stores the joint states, joint-space actions and
the images, like a recording made with a joint-space robot; the returned :class:`Recording` keeps what
PyBullet itself says (EE poses, camera calibration, gripper segmentation) to check a conversion against.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from gaf_testing import opengl_projection_from_K, opengl_view_from_T_cam_from_world

from gafdata.geometry import invert_transform, make_transform, pose_to_matrix
from gafsim.opengl import K_from_opengl_projection, T_cam_from_world_from_opengl_view

ARM_JOINTS = [f"panda_joint{i}" for i in range(1, 8)]
FINGER_JOINTS = ["panda_finger_joint1", "panda_finger_joint2"]
EE_LINK = "panda_grasptarget"
GRIPPER_LINKS = ("panda_hand", "panda_leftfinger", "panda_rightfinger")
Q_HOME = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785])
Q_END = np.array([0.35, 0.1, -0.2, -1.9, 0.15, 2.1, 0.5])
W, H = 64, 48
#: The wrist camera in the EE frame: behind the fingers, looking along the EE z axis.
T_EE_FROM_WRIST = make_transform(np.eye(3), [0.0, 0.07, -0.11])


def panda_urdf() -> Path:
    import pybullet_data

    return Path(pybullet_data.getDataPath()) / "franka_panda" / "panda.urdf"


@dataclass
class Recording:
    """What PyBullet said while recording (per global frame row)."""

    root: Path
    fps: int
    lengths: list[int]
    T_world_from_ee: np.ndarray  # (F, 4, 4)
    opening: np.ndarray  # (F,) in [0, 1]
    q: np.ndarray  # (F, 9) arm + finger joint positions
    K: dict[str, np.ndarray] = field(default_factory=dict)  # camera -> (3, 3)
    T_cam_from_world: dict[str, np.ndarray] = field(default_factory=dict)  # camera -> (F, 4, 4)
    gripper_seg: dict[str, np.ndarray] = field(default_factory=dict)  # camera -> (F, H, W) bool
    T_ee_from_wrist: np.ndarray = field(default_factory=lambda: T_EE_FROM_WRIST.copy())


def _front_view() -> tuple[np.ndarray, np.ndarray]:
    import pybullet as p

    V = np.asarray(p.computeViewMatrix([1.1, 0.5, 0.9], [0.35, 0.0, 0.45], [0, 0, 1])).reshape(4, 4).T
    P = np.asarray(p.computeProjectionMatrixFOV(50, W / H, 0.05, 5.0)).reshape(4, 4).T
    return K_from_opengl_projection(P, W, H), T_cam_from_world_from_opengl_view(V)


def build_joint_space_dataset(
    root: Path,
    lengths: tuple[int, ...] = (12, 10),
    fps: int = 10,
    video: bool = False,
    state_names: list[str] | None = None,
    front_info: bool = False,
) -> Recording:
    """Write a joint-space LeRobot dataset (9 joint states, 9 joint actions, 2 cameras) at ``root``.

    ``state_names`` renames the 9 state/action elements (default: the URDF joint names).
    ``front_info`` also stores the front camera's calibration in its feature ``info`` (``gaf.K``,
    ``gaf.T_cam_from_world``), as some sources do.
    """
    import pybullet as p
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    names = list(state_names or ARM_JOINTS + FINGER_JOINTS)
    cid = p.connect(p.DIRECT)
    try:
        body = p.loadURDF(str(panda_urdf()), useFixedBase=True, physicsClientId=cid)
        joint_index = {
            p.getJointInfo(body, j, physicsClientId=cid)[1].decode(): j
            for j in range(p.getNumJoints(body, physicsClientId=cid))
        }
        link_index = {
            p.getJointInfo(body, j, physicsClientId=cid)[12].decode(): j
            for j in range(p.getNumJoints(body, physicsClientId=cid))
        }
        K_front, T_front = _front_view()
        K_wrist = np.array([[40.0, 0, (W - 1) / 2], [0, 40.0, (H - 1) / 2], [0, 0, 1]])
        img_feat = {
            "dtype": "video" if video else "image",
            "shape": (H, W, 3),
            "names": ["height", "width", "channels"],
        }
        features = {
            "observation.images.front": dict(img_feat),
            "observation.images.wrist": dict(img_feat),
            "observation.state": {"dtype": "float32", "shape": (9,), "names": names},
            "action": {"dtype": "float32", "shape": (9,), "names": names},
        }
        if front_info:
            features["observation.images.front"]["info"] = {
                "gaf.K": K_front.tolist(),
                "gaf.T_cam_from_world": T_front.tolist(),
            }
        ds = LeRobotDataset.create(
            "local/panda_joint_space",
            fps=fps,
            features=features,
            root=root,
            robot_type="panda",
            use_videos=video,
        )
        rec = Recording(
            root=root,
            fps=fps,
            lengths=list(lengths),
            T_world_from_ee=np.zeros((0, 4, 4)),
            opening=np.zeros(0),
            q=np.zeros((0, 9)),
        )
        rec.K = {"front": K_front, "wrist": K_wrist}
        poses, openings, qs, T_wrist, segs = [], [], [], [], {"front": [], "wrist": []}
        ee = link_index[EE_LINK]
        gripper_links = {link_index[n] for n in GRIPPER_LINKS}
        for e, n in enumerate(lengths):
            for f in range(n):
                s = f / max(n - 1, 1)
                s = 0.5 - 0.5 * np.cos(np.pi * s)
                q_arm = (1 - s) * Q_HOME + s * Q_END + 0.05 * e
                finger = 0.04 * (1 - 0.7 * s)
                q = np.concatenate([q_arm, [finger, finger]])
                for name, value in zip(ARM_JOINTS + FINGER_JOINTS, q, strict=True):
                    p.resetJointState(body, joint_index[name], float(value), physicsClientId=cid)
                ls = p.getLinkState(body, ee, computeForwardKinematics=True, physicsClientId=cid)
                T_w_ee = pose_to_matrix(ls[4], ls[5])
                T_cw = invert_transform(T_w_ee @ T_EE_FROM_WRIST)
                frame = {"task": "reach the target" if e == 0 else "reach further"}
                for cam, K, T in (("front", K_front, T_front), ("wrist", K_wrist, T_cw)):
                    V = opengl_view_from_T_cam_from_world(T)
                    P = opengl_projection_from_K(K, W, H, 0.01, 5.0)
                    _, _, rgba, _, seg = p.getCameraImage(
                        W,
                        H,
                        viewMatrix=V.T.reshape(-1).tolist(),
                        projectionMatrix=P.T.reshape(-1).tolist(),
                        renderer=p.ER_TINY_RENDERER,
                        flags=p.ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX,
                        physicsClientId=cid,
                    )
                    rgb = np.asarray(rgba, dtype=np.uint8).reshape(H, W, 4)[..., :3]
                    seg = np.asarray(seg).reshape(H, W)
                    link = np.where(seg >= 0, (seg >> 24) - 1, -2)
                    segs[cam].append(np.isin(link, list(gripper_links)))
                    frame[f"observation.images.{cam}"] = np.ascontiguousarray(rgb)
                frame["observation.state"] = q.astype(np.float32)
                frame["action"] = q.astype(np.float32)  # position control: the command is the reached state
                ds.add_frame(frame)
                poses.append(T_w_ee)
                openings.append(finger / 0.04)
                qs.append(q)
                T_wrist.append(T_cw)
            ds.save_episode()
        ds.finalize()
    finally:
        p.disconnect(cid)
    F = len(poses)
    rec.T_world_from_ee = np.stack(poses)
    rec.opening = np.asarray(openings)
    rec.q = np.stack(qs)
    rec.T_cam_from_world = {"front": np.broadcast_to(T_front, (F, 4, 4)).copy(), "wrist": np.stack(T_wrist)}
    rec.gripper_seg = {k: np.stack(v) for k, v in segs.items()}
    return rec


def write_calibration_yaml(path: Path, rec: Recording, wrist: bool = True) -> Path:
    """The ``--calibration`` file of a recording: the front camera fixed, the wrist one on the EE."""
    import yaml

    cams = {
        "front": {
            "source": "observation.images.front",
            "role": "static",
            "K": rec.K["front"].tolist(),
            "T_cam_from_world": rec.T_cam_from_world["front"][0].tolist(),
        },
    }
    if wrist:
        cams["wrist"] = {
            "source": "observation.images.wrist",
            "K": rec.K["wrist"].tolist(),
            "T_ee_from_cam": rec.T_ee_from_wrist.tolist(),
        }
    path.write_text(yaml.safe_dump({"cameras": cams}, sort_keys=False))
    return path


#: One joint-space source and its conversion per test process, shared by the test modules that need it.
_SHARED: dict[str, tuple[Recording, Path, Path]] = {}
CONVERT_ARGS = ["--images", "--masks", "--dt-frames", "4"]


def convert_argv(src: str | Path, out: Path, cams: Path) -> list[str]:
    """``gafdata convert`` arguments of the shared conversion (Panda URDF FK, YAML calibration, masks)."""
    return [
        "convert",
        str(src),
        "--out",
        str(out),
        "--calibration",
        str(cams),
        "--urdf",
        str(panda_urdf()),
        *CONVERT_ARGS,
    ]


def shared_conversion(tmp_path_factory) -> tuple[Recording, Path, Path]:
    """``(recording, calibration YAML, converted dataset)``: built once per process (a few seconds)."""
    if "joint" not in _SHARED:
        from gaf.cli import main

        tmp = tmp_path_factory.mktemp("shared_joint_source")
        rec = build_joint_space_dataset(tmp / "panda_joints")
        cams = write_calibration_yaml(tmp / "cams.yaml", rec)
        out = tmp / "panda_pairs"
        if main(convert_argv(rec.root, out, cams)) != 0:
            raise RuntimeError("the shared test conversion failed")
        _SHARED["joint"] = (rec, cams, out)
    return _SHARED["joint"]
