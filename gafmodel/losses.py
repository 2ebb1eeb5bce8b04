"""The GAF training objective: ``MSE + lambda LPIPS`` on current and future target views, plus the
far-centre regulariser.

``L = sum_{t, t+dt} [MSE + lambda * LPIPS(vgg)] + far``, ``lambda = 0.05`` (the paper's release), with
``far = log(sum of mu^2 over the coordinates where |mu| > 8 m) / 10`` (0 when no coordinate is that
far). With ``pyramid=(1, 2, 4, 8)`` (not in the paper; off by default) the MSE term is summed over the
images and their 2x2, 4x4 and 8x8 box-filtered copies: the coarse levels still see a misplaced
Gaussian a few pixels from where it belongs, which widens the basin of the geometry when training
from scratch. LPIPS needs torchvision's ImageNet VGG16 weights in the local torch cache
(``$TORCH_HOME/hub/checkpoints/vgg16-397923af.pth``, usually ``~/.cache/torch/...``); nothing is ever
downloaded. Without them :func:`load_lpips` warns once and the loss is MSE only.

Motion supervision (not in the paper; all weights 0 by default, i.e. the paper's loss): the gripper
flow, gripper depth and gripper-masked future and current terms of :mod:`gafmodel.motion_supervision`,
added with ``gripper_flow_weight``, ``gripper_depth_weight``, ``gripper_future_weight`` and
``gripper_now_weight`` when a :class:`~gafmodel.motion_supervision.GripperTargets` is passed.

Robot term (not in the paper; 0 by default): ``robot_now_weight`` adds the current MSE again over the
whole robot's pixels (arm, hand and fingers) in the target views at t, from the dataset's robot masks
(``gafdata`` ``robot_masks``, PyBullet's segmentation). The arm's links are thin and a few per cent of
every image, and neither the gripper terms nor the mesh cover them: without it the arm renders as a
faint smear. It needs no end-effector state.

Depth terms (not in the paper; 0 by default): ``depth_weight``, ``depth_render_weight`` and
``silhouette_weight`` add the terms of :mod:`gafmodel.depth_supervision` (the input views' Gaussians
against their depth maps at t; the targets' rendered depth at t and t + dt; the targets' alpha against
their surface masks at t and t + dt), from a dataset's depth maps (``depth.<cam>``).

Robot motion (not in the paper; 0 by default): ``robot_motion_weight`` adds the chamfer distance of
the robot's Gaussians at t + dt (or, with ``robot_motion_anchor="surface"``, of the robot's surface at
t moved by its pixels' motion) to the robot's surface at t + dt (:mod:`gafmodel.robot_motion`), from
a dataset's robot masks and depth maps.
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import TYPE_CHECKING

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from gafmodel.depth_supervision import DepthSupervision, point_map_loss, rendered_depth_loss, silhouette_loss
from gafmodel.motion_supervision import (
    GripperTargets,
    gripper_depth_loss,
    gripper_flow_loss,
    gripper_token_losses,
    masked_mse,
)
from gafmodel.robot_motion import ROBOT_MOTION_ANCHORS, RobotMotionTargets, robot_motion_loss

if TYPE_CHECKING:
    from gafmodel.world_model import Gaussians

VGG16_FILE = "vgg16-397923af.pth"
_WARNED: set[str] = set()


def vgg16_weights_path() -> Path:
    """Where torchvision keeps its VGG16 ImageNet weights: ``<hub dir>/checkpoints/vgg16-397923af.pth``."""
    return Path(torch.hub.get_dir()) / "checkpoints" / VGG16_FILE


def load_lpips(
    weights_path: str | Path | None = None, device: torch.device | str = "cpu"
) -> nn.Module | None:
    """LPIPS (VGG) built without any download, or None (with one warning) when the VGG weights are absent.

    The VGG trunk is created with random weights (so torchvision never fetches anything) and then
    loaded from ``weights_path`` (default :func:`vgg16_weights_path`); LPIPS's linear layers ship inside
    the ``lpips`` wheel. The returned module is frozen and in eval mode; call it on images in [-1, 1].
    """
    path = Path(weights_path) if weights_path is not None else vgg16_weights_path()
    if not path.is_file():
        key = str(path)
        if key not in _WARNED:
            _WARNED.add(key)
            warnings.warn(
                f"LPIPS disabled: VGG16 weights not found at {path}; copy torchvision's {VGG16_FILE} "
                "there to "
                "enable it (nothing is downloaded). Using MSE only.",
                RuntimeWarning,
                stacklevel=2,
            )
        return None
    try:
        import lpips
    except ImportError:  # pragma: no cover - lpips is a project dependency
        warnings.warn(
            "LPIPS disabled: the lpips package is not installed; using MSE only.",
            RuntimeWarning,
            stacklevel=2,
        )
        return None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # torchvision's deprecation notes about `pretrained=`
        net = lpips.LPIPS(net="vgg", pretrained=True, pnet_rand=True, verbose=False)
    state = torch.load(path, map_location="cpu", weights_only=True)
    trunk = net.net
    mapped: dict[str, Tensor] = {}
    for s in range(1, trunk.N_slices + 1):
        for name, module in getattr(trunk, f"slice{s}").named_children():
            for pname, _ in module.named_parameters():
                src = f"features.{name}.{pname}"
                if src not in state:
                    raise RuntimeError(f"{path}: key {src} missing; is this torchvision's VGG16 file?")
                mapped[f"slice{s}.{name}.{pname}"] = state[src]
    trunk.load_state_dict(mapped, strict=True)
    net = net.eval().to(device)
    for p in net.parameters():
        p.requires_grad_(False)
    return net


def far_centre_regulariser(means: Tensor, threshold: float = 8.0) -> Tensor:
    """``log(sum(mu^2 where |mu| > threshold)) / 10`` over the coordinates of ``means (..., 3)``, or 0."""
    far = means.abs() > threshold
    if not bool(far.any()):
        return means.sum() * 0.0  # zero, still in the graph (zero gradient, never NaN)
    return torch.log((means * far).pow(2).sum()) / 10.0


def pyramid_mse(a: Tensor, b: Tensor, sizes: tuple[int, ...] = (1,)) -> Tensor:
    """Sum over ``sizes`` of the MSE between ``a`` and ``b`` ``(..., 3, H, W)`` box-filtered to ``s x s``."""
    H, W = a.shape[-2:]
    bad = [s for s in sizes if H % s or W % s]
    if bad:
        raise ValueError(f"pyramid sizes {bad} do not divide the image size {H}x{W}")
    total = a.new_zeros(())
    for s in sizes:
        if s == 1:
            total = total + (a - b).pow(2).mean()
        else:
            pa = F.avg_pool2d(a.reshape(-1, *a.shape[-3:]), s)
            pb = F.avg_pool2d(b.reshape(-1, *b.shape[-3:]), s)
            total = total + (pa - pb).pow(2).mean()
    return total


class GafLoss(nn.Module):
    """``forward(rendered (B, 2, M, 3, H, W), targets (B, 2, M, 3, H, W), means (B, N, 3)) -> dict``.

    Time axis: t, t + dt. Returns ``loss`` (to backpropagate) and its parts ``mse_now`` (with a
    ``pyramid``: the sum over its levels),
    ``mse_future``, ``lpips_now``, ``lpips_future`` (absent without LPIPS) and ``far``, detached; with
    gripper targets also ``gripper_flow`` (m), ``gripper_depth`` (m), ``gripper_future`` and
    ``gripper_now`` (MSE), each
    computed (and reported) only when its weight is positive; ``robot_now`` (MSE), ``depth`` and
    ``depth_render`` (m), ``silhouette`` (alpha L1) and ``robot_motion`` (m) likewise.

    Args:
        lpips_weight: lambda (paper 0.05); 0 disables LPIPS.
        lpips: an LPIPS module, ``"auto"`` (:func:`load_lpips`, None when absent) or None.
        far_threshold: |coordinate| (m) beyond which a centre is penalised.
        future_weight: weight of the t + dt terms (paper 1).
        pyramid: box-filter sizes (px) at which the MSE is taken and summed; ``(1,)`` is the plain MSE
            (paper). Every size must divide the image size.
        gripper_flow_weight, gripper_depth_weight, gripper_future_weight, gripper_now_weight: weights of
            the motion supervision terms (see the module docstring); 0 leaves the paper's loss.
        gripper_token_weight, gripper_mask_weight: weights of the gripper token's terms
            (:func:`gafmodel.motion_supervision.gripper_token_losses`); used only when :meth:`forward` gets
            Gaussians with a ``gripper_motion``.
        robot_now_weight: weight of the robot-masked current MSE (module docstring); :meth:`forward` then
            needs ``robot_masks``.
        depth_weight, depth_render_weight, silhouette_weight: weights of the depth terms (module
            docstring); :meth:`forward` then needs ``depth``.
        silhouette_future: whether the silhouette term also takes the targets at t + dt (else t only).
        robot_motion_weight: weight of the robot's chamfer distance at t + dt
            (:func:`gafmodel.robot_motion.robot_motion_loss`, m); :meth:`forward` then needs
            ``robot_motion``.
        robot_motion_anchor: the points the robot's motion moves (``"gaussians"`` or ``"surface"``,
            :func:`gafmodel.robot_motion.robot_motion_loss`).
    """

    def __init__(
        self,
        lpips_weight: float = 0.05,
        lpips: nn.Module | str | None = "auto",
        far_threshold: float = 8.0,
        future_weight: float = 1.0,
        pyramid: tuple[int, ...] = (1,),
        gripper_flow_weight: float = 0.0,
        gripper_depth_weight: float = 0.0,
        gripper_future_weight: float = 0.0,
        gripper_now_weight: float = 0.0,
        gripper_token_weight: float = 0.0,
        gripper_mask_weight: float = 0.0,
        robot_now_weight: float = 0.0,
        depth_weight: float = 0.0,
        depth_render_weight: float = 0.0,
        silhouette_weight: float = 0.0,
        silhouette_future: bool = True,
        robot_motion_weight: float = 0.0,
        robot_motion_anchor: str = "gaussians",
    ) -> None:
        super().__init__()
        self.lpips_weight = lpips_weight
        if lpips == "auto":
            lpips = load_lpips() if lpips_weight > 0 else None
        if isinstance(lpips, str):
            raise ValueError(f"lpips must be a module, 'auto' or None, got {lpips!r}")
        self.lpips = lpips
        self.far_threshold = far_threshold
        self.future_weight = future_weight
        self.pyramid = tuple(int(s) for s in pyramid)
        if not self.pyramid or any(s < 1 for s in self.pyramid):
            raise ValueError(f"pyramid must list box sizes >= 1, got {pyramid}")
        self.gripper_weights = {
            "gripper_flow": float(gripper_flow_weight),
            "gripper_depth": float(gripper_depth_weight),
            "gripper_future": float(gripper_future_weight),
            "gripper_now": float(gripper_now_weight),
            "gripper_token": float(gripper_token_weight),
            "gripper_mask": float(gripper_mask_weight),
        }
        bad = {k: w for k, w in self.gripper_weights.items() if not w >= 0}
        if bad:
            raise ValueError(f"gripper loss weights must be >= 0, got {bad}")
        if not robot_now_weight >= 0:
            raise ValueError(f"robot_now_weight must be >= 0, got {robot_now_weight}")
        self.robot_now_weight = float(robot_now_weight)
        if not robot_motion_weight >= 0:
            raise ValueError(f"robot_motion_weight must be >= 0, got {robot_motion_weight}")
        self.robot_motion_weight = float(robot_motion_weight)
        if robot_motion_anchor not in ROBOT_MOTION_ANCHORS:
            raise ValueError(f"robot_motion_anchor must be one of {ROBOT_MOTION_ANCHORS}, got {robot_motion_anchor!r}")
        self.robot_motion_anchor = robot_motion_anchor
        self.depth_weights = {
            "depth": float(depth_weight),
            "depth_render": float(depth_render_weight),
            "silhouette": float(silhouette_weight),
        }
        self.silhouette_future = bool(silhouette_future)
        bad_depth = {k: w for k, w in self.depth_weights.items() if not w >= 0}
        if bad_depth:
            raise ValueError(f"depth loss weights must be >= 0, got {bad_depth}")

    @property
    def uses_gripper(self) -> bool:
        """Whether any motion-supervision term is on (then :meth:`forward` needs ``gripper``)."""
        return any(w > 0 for w in self.gripper_weights.values())

    @property
    def uses_depth(self) -> bool:
        """Whether a depth term is on (then :meth:`forward` needs ``depth``)."""
        return any(w > 0 for w in self.depth_weights.values())

    @property
    def uses_lpips(self) -> bool:
        return self.lpips is not None and self.lpips_weight > 0

    def forward(
        self,
        rendered: Tensor,
        targets: Tensor,
        means: Tensor,
        delta_means: Tensor | None = None,
        gripper: GripperTargets | None = None,
        gaussians: Gaussians | None = None,
        robot_masks: Tensor | None = None,
        depth: DepthSupervision | None = None,
        robot_motion: RobotMotionTargets | None = None,
    ) -> dict[str, Tensor]:
        """``delta_means (B, N, 3)`` and ``gripper`` are needed when a gripper weight is positive;
        ``gaussians`` (the model's output) for the gripper token's terms; ``robot_masks (B, T, M, H, W)``
        (the robot's pixels in the targets at t, T >= 1) when ``robot_now_weight`` is positive; ``depth``
        when a depth weight is; ``delta_means`` and ``robot_motion`` when ``robot_motion_weight`` is."""
        if rendered.shape != targets.shape or rendered.dim() != 6 or rendered.shape[1] != 2:
            raise ValueError(f"rendered and targets must both be (B, 2, M, 3, H, W), got "
                             f"{tuple(rendered.shape)} and {tuple(targets.shape)}")  # fmt: skip
        out: dict[str, Tensor] = {}
        total = rendered.new_zeros(())
        for i, when in enumerate(("now", "future")):
            w = 1.0 if i == 0 else self.future_weight
            mse = pyramid_mse(rendered[:, i], targets[:, i], self.pyramid)
            total = total + w * mse
            out[f"mse_{when}"] = mse.detach()
            if self.uses_lpips:
                assert self.lpips is not None
                a = rendered[:, i].flatten(0, 1) * 2 - 1
                b = targets[:, i].flatten(0, 1) * 2 - 1
                lp = self.lpips(a, b).mean()
                total = total + w * self.lpips_weight * lp
                out[f"lpips_{when}"] = lp.detach()
        far = far_centre_regulariser(means, self.far_threshold)
        out["far"] = far.detach()
        total = total + far
        if self.robot_now_weight > 0:
            if robot_masks is None:
                raise ValueError(
                    "robot_now_weight > 0 needs the robot masks of the targets at t: a dataset with "
                    "has_robot_masks (PyBullet demos converted by this gafdata)"
                )
            robot = masked_mse(rendered[:, 0], targets[:, 0], robot_masks[:, 0])
            total = total + self.robot_now_weight * robot
            out["robot_now"] = robot.detach()
        if self.robot_motion_weight > 0:
            if robot_motion is None or delta_means is None:
                raise ValueError(
                    "robot_motion_weight > 0 needs delta_means and the robot's masks and depth maps at t and "
                    "t + dt (RobotMotionTargets): a dataset with robot masks and depth maps (PyBullet demos "
                    "converted by this gafdata)"
                )
            rm = robot_motion_loss(means, delta_means, robot_motion, anchor=self.robot_motion_anchor)
            total = total + self.robot_motion_weight * rm
            out["robot_motion"] = rm.detach()
        if self.uses_depth:
            for k, v in self._depth_terms(means, depth).items():
                total = total + self.depth_weights[k] * v
                out[k] = v.detach()
        if self.uses_gripper:
            if gripper is None or delta_means is None:
                raise ValueError("gripper loss weights are set: pass delta_means and gripper (GripperTargets)")
            terms: dict[str, Tensor] = {}
            if self.gripper_weights["gripper_flow"] > 0:
                terms["gripper_flow"] = gripper_flow_loss(means, delta_means, gripper)
            if self.gripper_weights["gripper_depth"] > 0:
                terms["gripper_depth"] = gripper_depth_loss(means, gripper)
            if self.gripper_weights["gripper_future"] > 0:
                if gripper.future_masks is None:
                    raise ValueError("gripper_future_weight > 0 needs GripperTargets.future_masks")
                terms["gripper_future"] = masked_mse(rendered[:, 1], targets[:, 1], gripper.future_masks)
            if self.gripper_weights["gripper_now"] > 0:
                if gripper.current_masks is None:
                    raise ValueError("gripper_now_weight > 0 needs GripperTargets.current_masks")
                terms["gripper_now"] = masked_mse(rendered[:, 0], targets[:, 0], gripper.current_masks)
            token = gaussians is not None and gaussians.gripper_motion is not None
            if token and (self.gripper_weights["gripper_token"] > 0 or self.gripper_weights["gripper_mask"] > 0):
                assert gaussians is not None and gaussians.gripper_motion is not None
                if gaussians.opening_change is None or gaussians.gripper_weight is None:
                    raise ValueError(
                        "the gripper token's losses need its opening change: call the world model with the "
                        "current opening (GaussianActionField.predict does)"
                    )
                tok = gripper_token_losses(
                    gaussians.gripper_motion, gaussians.opening_change, gaussians.gripper_weight, gripper
                )
                terms.update({k: v for k, v in tok.items() if self.gripper_weights[k] > 0})
            for k, v in terms.items():
                total = total + self.gripper_weights[k] * v
                out[k] = v.detach()
        out["loss"] = total
        return out

    def _depth_terms(self, means: Tensor, depth: DepthSupervision | None) -> dict[str, Tensor]:
        """The depth terms with a positive weight (:mod:`gafmodel.depth_supervision`)."""
        need = "a dataset with depth maps (depth.<cam>: PyBullet demos converted by this gafdata)"
        terms: dict[str, Tensor] = {}
        if self.depth_weights["depth"] > 0:
            if depth is None or depth.inputs is None:
                raise ValueError(f"depth_weight > 0 needs the input views' depth maps at t: {need}")
            terms["depth"] = point_map_loss(means, depth.inputs, depth.K_inputs, depth.T_cam_from_world_inputs)
        if self.depth_weights["depth_render"] > 0:
            if depth is None or depth.targets is None:
                raise ValueError(f"depth_render_weight > 0 needs the target views' depth maps: {need}")
            terms["depth_render"] = rendered_depth_loss(depth.rendered, depth.alpha, depth.targets)
        if self.depth_weights["silhouette"] > 0:
            if depth is None or depth.targets is None:
                raise ValueError(f"silhouette_weight > 0 needs the target views' depth maps: {need}")
            times = slice(None) if self.silhouette_future else slice(0, 1)  # t and t + dt, or t
            terms["silhouette"] = silhouette_loss(depth.alpha[:, times], depth.targets[:, times])
        return terms
