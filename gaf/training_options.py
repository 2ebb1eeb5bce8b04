"""Command-line options shared by the world-model scripts (``scripts/overfit_world_model.py``,
``scripts/eval_world_model.py``): the start, the targets per step and the loss.

Each ``add_*`` function adds its options to a parser; :func:`loss_config` and :func:`start_plane_height`
turn the parsed options into the arguments of :mod:`gafmodel.training`. The loss's defaults are
:class:`gafmodel.training.WorldModelLossConfig`'s, except the pyramid (:data:`gafmodel.training.SCRIPT_PYRAMID`).
"""

from __future__ import annotations

import argparse

from gafmodel.robot_motion import ROBOT_MOTION_ANCHORS
from gafmodel.training import SCRIPT_PYRAMID, WorldModelLossConfig

_DEFAULT = WorldModelLossConfig()


def parse_sizes(text: str) -> tuple[int, ...]:
    """``"1,2,4,8"`` -> ``(1, 2, 4, 8)`` (for ``--pyramid``)."""
    try:
        sizes = tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers such as 1,2,4,8, got {text!r}") from None
    if not sizes or min(sizes) < 1:
        raise argparse.ArgumentTypeError(f"box sizes must be >= 1, got {text!r}")
    return sizes


def add_start_arguments(ap: argparse.ArgumentParser) -> None:
    """Targets per step, backbone rate, the starting geometry and the MSE pyramid."""
    ap.add_argument(
        "--views-per-step", type=int, default=99, help="random targets rendered per time step (default all)"
    )
    ap.add_argument("--backbone-lr-scale", type=float, default=1.0, help="backbone lr relative to the heads")
    ap.add_argument("--plane-height", type=float, default=0.0, help="table plane z (m, world) of the start")
    ap.add_argument("--no-plane", action="store_true", help="start from a constant depth, not the table plane")
    ap.add_argument(
        "--scale-max-px", type=float, default=None,
        help="cap of the Gaussian scales in source-view pixels (default: the preset's, tiny 1; 0 = none)",
    )  # fmt: skip
    sizes = ",".join(map(str, SCRIPT_PYRAMID))
    ap.add_argument(
        "--pyramid", type=parse_sizes, default=SCRIPT_PYRAMID,
        help=f"box sizes (px) at which the MSE is summed, comma-separated (default {sizes}; 1 = plain MSE)",
    )  # fmt: skip


def add_loss_arguments(ap: argparse.ArgumentParser) -> None:
    """The motion-supervision options (see :mod:`gafmodel.motion_supervision`), defaults from
    :class:`gafmodel.training.WorldModelLossConfig`; ``--paper-loss`` sets them all to 0."""
    f, d, u = _DEFAULT.gripper_flow, _DEFAULT.gripper_depth, _DEFAULT.gripper_future
    ap.add_argument("--gripper-flow", type=float, default=f, help=f"gripper flow weight (default {f})")
    ap.add_argument("--gripper-depth", type=float, default=d, help=f"gripper depth weight (default {d})")
    ap.add_argument("--gripper-future", type=float, default=u, help=f"gripper-masked future MSE weight (default {u})")
    n = _DEFAULT.gripper_now
    ap.add_argument("--gripper-now", type=float, default=n, help=f"gripper-masked current MSE weight (default {n})")
    r = _DEFAULT.robot_now
    ap.add_argument(
        "--robot-now", type=float, default=r,
        help=f"robot-masked current MSE weight (needs a dataset with robot masks; default {r})",
    )  # fmt: skip
    dw, rw = _DEFAULT.depth, _DEFAULT.depth_render
    ap.add_argument(
        "--depth", type=float, default=dw,
        help=f"weight of the input views' Gaussians against their depth maps (needs depth.<cam>; default {dw})",
    )  # fmt: skip
    ap.add_argument(
        "--depth-render", type=float, default=rw,
        help=f"weight of the targets' rendered depth at t and t+dt (needs depth.<cam>; default {rw})",
    )  # fmt: skip
    s = _DEFAULT.silhouette
    ap.add_argument(
        "--silhouette", type=float, default=s,
        help=f"weight of the targets' alpha against their surface masks at t and t+dt (needs depth.<cam>; default {s})",
    )  # fmt: skip
    ap.add_argument(
        "--silhouette-now-only", action="store_true", help="the silhouette term at t only, not at t+dt",
    )  # fmt: skip
    m = _DEFAULT.robot_motion
    ap.add_argument(
        "--robot-motion", type=float, default=m,
        help=f"weight of the robot's chamfer distance at t+dt (needs robot masks and depth.<cam>; default {m})",
    )  # fmt: skip
    ap.add_argument(
        "--robot-motion-anchor", default=_DEFAULT.robot_motion_anchor, choices=list(ROBOT_MOTION_ANCHORS),
        help="the points --robot-motion moves: the robot's Gaussians, or its surface at t from the inputs' depth "
        f"(only the motion counts; default {_DEFAULT.robot_motion_anchor})",
    )  # fmt: skip
    ap.add_argument("--paper-loss", action="store_true", help="no motion supervision: the paper's loss only")
    tw, mw = _DEFAULT.gripper_token, _DEFAULT.gripper_mask
    ap.add_argument(
        "--gripper-token", default="off", choices=["off", "images", "images+state"],
        help="the gripper's motion as one rigid transform (gafmodel.gripper_motion; default off)",
    )  # fmt: skip
    ap.add_argument("--gripper-token-weight", type=float, default=tw, help=f"gripper token weight (default {tw})")
    ap.add_argument("--gripper-mask-weight", type=float, default=mw, help=f"gripper mask BCE weight (default {mw})")


def loss_data_problem(args: argparse.Namespace, sample: dict, where: str) -> str | None:
    """Why :func:`add_loss_arguments`' weights cannot train on ``sample`` (a pair of ``where``), or None:
    the depth terms need its ``depth``, the robot term its ``robot_masks``, the robot motion both."""
    if (args.depth > 0 or args.depth_render > 0 or args.silhouette > 0) and "depth" not in sample:
        return (f"{where}: --depth / --depth-render / --silhouette need depth maps of every camera (depth.<cam>); "
                "convert the PyBullet demos again with this gafdata, or set them to 0")  # fmt: skip
    if args.robot_now > 0 and "robot_masks" not in sample:
        return (f"{where}: --robot-now needs robot masks (meta/gaf.json has_robot_masks); convert the "
                "PyBullet demos again with this gafdata, or set it to 0")  # fmt: skip
    if args.robot_motion > 0 and ("robot_masks" not in sample or "depth" not in sample):
        return (f"{where}: --robot-motion needs robot masks (meta/gaf.json has_robot_masks) and depth maps "
                "(depth.<cam>); convert the PyBullet demos again with this gafdata, or set it to 0")  # fmt: skip
    return None


def loss_config(args: argparse.Namespace, motion_supervision: bool = True) -> WorldModelLossConfig:
    """The loss of :func:`add_start_arguments`' ``--pyramid``, :func:`add_loss_arguments`' weights and
    ``--lpips-weight``; no motion supervision with ``--paper-loss`` or ``motion_supervision=False``
    (a sample without states)."""
    return WorldModelLossConfig(
        lpips_weight=args.lpips_weight, pyramid=tuple(args.pyramid),
        motion_supervision=motion_supervision and not args.paper_loss,
        gripper_flow=args.gripper_flow, gripper_depth=args.gripper_depth, gripper_future=args.gripper_future,
        gripper_now=args.gripper_now, robot_now=args.robot_now, depth=args.depth, depth_render=args.depth_render,
        silhouette=args.silhouette, silhouette_future=not args.silhouette_now_only, robot_motion=args.robot_motion,
        robot_motion_anchor=args.robot_motion_anchor,
        gripper_token=args.gripper_token_weight, gripper_mask=args.gripper_mask_weight,
    )  # fmt: skip


def start_plane_height(args: argparse.Namespace) -> float | None:
    """The table plane z (m, world) of the start from :func:`add_start_arguments`' options, None for none."""
    return None if args.no_plane else args.plane_height
