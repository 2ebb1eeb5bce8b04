"""The GAF policy for LeRobot: a thin wrapper around :mod:`gafmodel` (world model, init action, refiner).

Batches (after the pre-processor): training in stage ``world_model`` has every ``observation.*`` key at
t and t + dt, ``(B, 2, ...)``, with ``<key>_is_pad (B, 2)``; stage ``refiner`` has observations at t
``(B, ...)`` and ``action (B, S, 8)`` with ``action_is_pad (B, S)``; rollouts give ``(B, ...)`` at t.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import logging
import threading
import time
from collections import deque
from collections.abc import Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import torch
from lerobot.policies.pretrained import PreTrainedPolicy
from torch import Tensor

from gafdata.errors import GafDataError
from gafdata.profile import (
    ACTION_KEY,
    CALIBRATION_KEY,
    ROBOT_MASK_CHANNEL,
    STATE_KEY,
    GafMeta,
    calibration_layout,
    image_key,
    mask_key,
    unpack_calibration_by_name,
)
from gafmodel.distributed import from_rank0
from gafmodel.geometry import invert_transform, pose8_from_matrix, pose8_to_matrix
from gafmodel.gripper import render_gripper_in_views
from gafmodel.init_action import MIN_GRIPPER_GAUSSIANS, gripper_gaussians, init_action, predicted_opening
from gafmodel.motion_supervision import ee_from_state
from gafmodel.refiner.diffusion import (
    ActionRefiner,
    RefinerInputs,
    absolute_from_relative,
    relative_from_absolute,
)
from gafmodel.robot_motion import RobotMotionTargets
from gafmodel.world_model import GaussianActionField, split_pair

from .configuration_gaf import GafConfig

log = logging.getLogger(__name__)


class WorldModelNotFoundError(GafDataError):
    """``world_model_path`` names no loadable world-model checkpoint."""


def _resolve_checkpoint(path: str) -> Path:
    """A local folder holding ``model.safetensors`` + ``config.json`` for ``path`` (folder or Hub repo id)."""
    p = Path(path)
    for cand in (p, p / "pretrained_model"):
        if (cand / "model.safetensors").is_file() and (cand / "config.json").is_file():
            return cand
    if p.exists():
        raise WorldModelNotFoundError(
            f"policy.world_model_path={path}: no model.safetensors + config.json there; point it at a "
            "world-model stage checkpoint folder (.../checkpoints/last/pretrained_model)"
        )
    try:
        from huggingface_hub import snapshot_download

        return Path(snapshot_download(repo_id=path, allow_patterns=["model.safetensors", "config.json"]))
    except Exception as e:  # any Hub/network failure becomes one clear line
        raise WorldModelNotFoundError(
            f"policy.world_model_path={path}: not a local checkpoint and the Hub repo could not be fetched "
            f"({type(e).__name__}); train stage world_model first or download the checkpoint"
        ) from None


def _require_depth(ds: Any, cameras: Sequence[str] | None, inputs: Sequence[str] = ()) -> None:
    """:class:`GafDataError` unless the gaf dataset ``ds`` (:class:`gafdata.reader.GafDataset`) stores depth
    maps of ``cameras`` (None: of every camera but ``inputs``, the default targets; ``loss_depth``,
    ``loss_depth_render``, ``loss_silhouette``)."""
    want = list(cameras) if cameras is not None else [c for c in ds.camera_names if c not in inputs]
    missing = [c for c in want if c not in ds.depth_cameras]
    if missing:
        raise GafDataError(
            f"{ds.root}: {_DEPTH_TERMS} need depth maps (depth.<cam>) of {missing}, but the dataset has them "
            f"for {ds.depth_cameras or 'no camera'}; convert the PyBullet demos again with this gafdata (masks "
            "on), or set them to 0"
        )


#: The options whose terms read the dataset's depth maps, as the refusals name them.
_DEPTH_TERMS = "policy.loss_depth / loss_depth_render / loss_silhouette > 0"


def _targets_depth(config: GafConfig) -> bool:
    """Whether a loss term reads the target views' depth maps (``loss_depth_render``, ``loss_silhouette``)."""
    return config.loss_depth_render > 0 or config.loss_silhouette > 0


def _require_robot_masks(root: Path, option: str = "loss_robot_now") -> None:
    """:class:`GafDataError` unless the gaf dataset at ``root`` stores robot masks (``loss_robot_now``,
    ``loss_robot_motion``: ``option`` names it in the error)."""
    meta = GafMeta.read(root)
    if not meta.has_robot_masks:
        raise GafDataError(
            f"{root}: policy.{option} > 0 needs robot masks, but meta/gaf.json has_robot_masks is false; "
            f"convert the PyBullet demos again with this gafdata (masks on), or set {option}=0"
        )


def dataset_action_bounds(root: str | Path, horizon: int) -> tuple[list[float], list[float]]:
    """Per-dimension bounds of the refiner's relative actions over every chunk of a gaf dataset.

    For each frame t and step s < ``horizon`` in the same episode: ``inv(T_world_from_ee(t)) @
    T_world_from_target(t + s)`` from ``observation.state`` and ``action``; bounds from
    :func:`gafmodel.refiner.diffusion.relative_action_bounds`.
    """
    from gafdata.reader import GafDataset
    from gafmodel.refiner.diffusion import relative_action_bounds

    ds = GafDataset(root)
    if ds.state is None or ds.action is None:
        raise GafDataError(f"{root}: no observation.state / action columns; use --policy.action_norm=fixed")
    state, action = torch.from_numpy(ds.state).double(), torch.from_numpy(ds.action).double()
    T_state, _ = pose8_to_matrix(state)
    T_action, _ = pose8_to_matrix(action)
    rel = []
    for ep in ds.episodes:
        for s in range(min(horizon, ep.length)):
            i = torch.arange(ep.start, ep.stop - s)
            rel.append(invert_transform(T_state[i]) @ T_action[i + s])
    if not rel:
        raise GafDataError(f"{root}: no frames to compute action bounds from")
    return relative_action_bounds(torch.cat(rel))


class GafPolicy(PreTrainedPolicy):
    """GAF as a LeRobot policy (see :class:`GafConfig` for stages and ablations)."""

    config_class = GafConfig
    name = "gaf"
    _loading_pretrained = threading.local()

    def __init__(self, config: GafConfig, dataset_stats: Any = None, dataset_meta: Any = None, **kwargs: Any):
        super().__init__(config)
        if not config.calibration_names and dataset_meta is not None:
            ft = dataset_meta.features.get(CALIBRATION_KEY, {})
            config.calibration_names = list(ft.get("names") or [])
        config.validate_features()
        #: The training dataset, where the robot and depth terms read their masks and depth maps (LeRobot's
        #: batches lack them; opened once, when the depth check or the first step needs it).
        self._targets_root: Path | None = None
        self._targets_dataset: Any = None
        world_model_stage = config.stage == "world_model" and dataset_meta is not None
        reads = config.loss_robot_now > 0 or config.loss_depth > 0 or _targets_depth(config)
        if world_model_stage and (reads or config.loss_robot_motion > 0):
            self._targets_root = Path(dataset_meta.root)
        if world_model_stage and config.loss_robot_now > 0:
            _require_robot_masks(Path(dataset_meta.root))
        if world_model_stage and config.loss_robot_motion > 0:
            _require_robot_masks(Path(dataset_meta.root), "loss_robot_motion")
            ds = self._training_dataset()
            missing = [c for c in config.world_model_cameras if c not in ds.depth_cameras]
            if missing:
                raise GafDataError(
                    f"{ds.root}: policy.loss_robot_motion > 0 needs depth maps (depth.<cam>) of the input cameras, "
                    f"but {missing} have none; convert the PyBullet demos again with this gafdata, or set it to 0"
                )
        if world_model_stage and config.loss_depth > 0:
            _require_depth(self._training_dataset(), config.world_model_cameras)
        if world_model_stage and _targets_depth(config):
            _require_depth(self._training_dataset(), config.target_cameras, config.world_model_cameras)
        self.config: GafConfig = config
        self._layout = calibration_layout(config.calibration_names) if config.calibration_names else {}
        self.gaf: GaussianActionField | None = None
        if config.use_world_model:
            self.gaf = GaussianActionField(config.world_model_config())
        self.refiner: ActionRefiner | None = None
        if config.stage == "refiner":
            if config.action_norm == "dataset" and config.action_low is None and dataset_meta is not None:
                config.action_low, config.action_high = dataset_action_bounds(
                    dataset_meta.root, config.n_action_steps
                )
                log.info("refiner action bounds from %s: low %s, high %s", dataset_meta.root,
                         config.action_low, config.action_high)  # fmt: skip
            self.refiner = ActionRefiner(config.refiner_config())
            # EMA of the refiner's weights, used for sampling (saved with the checkpoint).
            self.refiner_ema: ActionRefiner | None = None
            if config.refiner_ema_decay > 0:
                self.refiner_ema = copy.deepcopy(self.refiner).requires_grad_(False)
                self.register_buffer("ema_updates", torch.zeros((), dtype=torch.long))
            if self.gaf is not None:
                if not getattr(self._loading_pretrained, "active", False):
                    self._load_world_model()
                self.gaf.requires_grad_(False)
        self._loss_fn: Any = None
        self._generator = torch.Generator()
        self._executor: ThreadPoolExecutor | None = None
        self.reset()

    # -- Hub ----------------------------------------------------------------------------------------
    def generate_model_card(
        self,
        dataset_repo_id: str,
        model_type: str,
        license: str | None,
        tags: list[str] | None,
        cfg: Any = None,
        dataset_meta: Any = None,
    ) -> Any:
        """The gaf model card (``cards/model_card.md``) for ``lerobot-train --policy.push_to_hub``.

        LeRobot's default validates the card against huggingface.co; ours is rendered offline and
        carries the architecture, training data and steps.
        """
        from lerobot_policy_gaf.model_card import policy_model_card

        return policy_model_card(self, cfg, repo_id=getattr(self.config, "repo_id", None))

    # -- loading -------------------------------------------------------------------------------------
    @classmethod
    def from_pretrained(cls, pretrained_name_or_path: str | Path, **kwargs: Any) -> GafPolicy:  # type: ignore[override]
        """Load a checkpoint; a refiner checkpoint carries its frozen GAF, so world_model_path is not read."""
        cls._loading_pretrained.active = True
        try:
            return super().from_pretrained(pretrained_name_or_path, **kwargs)  # type: ignore[return-value]
        finally:
            cls._loading_pretrained.active = False

    def adopt_gripper_token(self, token: str, token_cameras: Sequence[str] = ()) -> None:
        """Set ``gripper_token`` and ``token_cameras`` and rebuild GAF (untrained) with that token head, for
        the weights of a world model whose token differs from this config's to be loaded next."""
        self.config.gripper_token = token
        self.config.token_cameras = list(token_cameras)
        self.gaf = GaussianActionField(self.config.world_model_config())

    def _load_world_model(self) -> None:
        path = self.config.world_model_path
        if not path:
            raise WorldModelNotFoundError(
                "policy.stage=refiner needs --policy.world_model_path=<world-model checkpoint or repo id> "
                "(or --policy.use_world_model=false for the without-GAF ablation)"
            )
        from safetensors.torch import load_file

        ckpt = _resolve_checkpoint(path)
        cfg = json.loads((ckpt / "config.json").read_text())
        if cfg.get("type") != "gaf":
            raise WorldModelNotFoundError(f"policy.world_model_path={path}: config.json is not a GAF policy")
        if cfg.get("model_size") != self.config.model_size:
            raise WorldModelNotFoundError(
                f"policy.world_model_path={path}: world model size {cfg.get('model_size')!r} != "
                f"policy.model_size {self.config.model_size!r}; "
                f"pass --policy.model_size={cfg.get('model_size')}"
            )
        token, token_cams = cfg.get("gripper_token", "off"), list(cfg.get("token_cameras") or [])
        if (token, token_cams) != (self.config.gripper_token, list(self.config.token_cameras)):
            # the refiner's GAF is the world model's: adopt its token
            log.info("GAF world model %s has gripper_token=%s, token_cameras=%s: using it", ckpt, token, token_cams)
            self.adopt_gripper_token(token, token_cams)
        state = load_file(str(ckpt / "model.safetensors"))
        sub = {k[len("gaf.") :]: v for k, v in state.items() if k.startswith("gaf.")}
        if not sub:
            raise WorldModelNotFoundError(f"policy.world_model_path={path}: the checkpoint holds no GAF weights")
        assert self.gaf is not None
        own = self.gaf.state_dict()
        missing = sorted(set(own) - set(sub))
        unexpected = sorted(set(sub) - set(own))
        bad_shape = sorted(k for k in set(own) & set(sub) if own[k].shape != sub[k].shape)
        if missing or unexpected or bad_shape:
            raise WorldModelNotFoundError(
                f"policy.world_model_path={path}: its GAF weights do not fit this GAF (missing "
                f"{missing[:3]}, unexpected {unexpected[:3]}, shape mismatch {bad_shape[:3]}); retrain stage "
                "world_model with this version of gaf"
            )
        self.gaf.load_state_dict(sub, strict=True)
        log.info("GAF world model loaded from %s", ckpt)

    # -- LeRobot API ---------------------------------------------------------------------------------
    def get_optim_params(self) -> Any:
        if self.config.stage == "world_model":
            assert self.gaf is not None
            return self.gaf.param_groups(self.config.lr, self.config.backbone_lr_scale)
        assert self.refiner is not None
        return self.refiner.parameters()

    def train(self, mode: bool = True) -> GafPolicy:
        super().train(mode)
        if self.config.stage == "refiner" and self.gaf is not None:
            self.gaf.eval()  # frozen
        return self

    def reset(self) -> None:
        """Clear the action queue (and any pending background prediction). Call on env.reset()."""
        pending = getattr(self, "_pending", None)
        if pending is not None:
            pending.result()  # let the background prediction finish before the generator is reseeded
        self._queue: deque[Tensor] = deque(maxlen=self.config.n_action_steps)
        self._pending: Future[Tensor] | None = None
        self._pending_step = 0
        self._step = 0
        self._generator.manual_seed(self.config.seed)

    # -- batch parsing -------------------------------------------------------------------------------
    def _camera_tensors(self, batch: dict[str, Tensor], cams: list[str]) -> tuple[Tensor, Tensor, Tensor]:
        """``images (*, C, 3, H, W)``, ``K (*, C, 3, 3)``, ``T_cam_from_world (*, C, 4, 4)`` for ``cams``."""
        if not self._layout:
            raise GafDataError("observation.calibration has no element names; set policy.calibration_names")
        missing = [c for c in cams if c not in self._layout or image_key(c) not in batch]
        if missing:
            raise GafDataError(
                f"cameras {missing}: no image or calibration in the batch (calibration has {sorted(self._layout)})"
            )
        calib = batch[CALIBRATION_KEY].float()
        if calib.shape[-1] != len(self.config.calibration_names):
            raise GafDataError(
                f"observation.calibration has {calib.shape[-1]} values but the policy expects "
                f"{len(self.config.calibration_names)} (cameras {list(self._layout)}); give it the dataset's "
                "cameras in the dataset's order (gaf_pybullet: --env.cameras=all --env.n_novel=<dataset's>)"
            )
        images = torch.stack([batch[image_key(c)].float() for c in cams], dim=-4)
        if calib.dim() < images.dim() - 3:  # LeRobot's batching step leaves unknown 1-D keys unbatched
            calib = calib.expand(*images.shape[:-4], calib.shape[-1])
        K, T = unpack_calibration_by_name(calib, self._layout, cams)
        return images, K, T

    @staticmethod
    def _ee(state: Tensor) -> tuple[Tensor, Tensor]:
        """``T_world_from_ee (*, 4, 4)`` and opening ``(*)`` from 8-d states."""
        return ee_from_state(state)

    # -- training ------------------------------------------------------------------------------------
    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict[str, Any]]:
        if self.config.stage == "world_model":
            return self._forward_world_model(batch)
        return self._forward_refiner(batch)

    def _forward_world_model(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict[str, Any]]:
        from gafmodel.training import pair_loss, render_pair

        assert self.gaf is not None
        cfg = self.config
        all_cams = [c for c in self._layout if image_key(c) in batch]
        images, K, T = self._camera_tensors(batch, all_cams)
        if images.dim() != 6 or images.shape[1] != 2:
            raise GafDataError(
                f"stage world_model needs observations at t and t+dt (B, 2, ...); got "
                f"{tuple(images.shape)}: is policy.observation_delta_indices in use?"
            )
        pair = split_pair(
            {"images": images, "K": K, "T_cam_from_world": T, "state": batch[STATE_KEY]},
            all_cams,
            cfg.world_model_cameras,
            cfg.target_cameras,
            cfg.token_cameras,
        )
        if cfg.scene_priors and self.training and not self.gaf.has_scene_priors:
            # Under DDP every rank starts from rank 0's first sample (that of one process at the global
            # batch): the priors set weights, which DDP does not synchronise after its first broadcast.
            self.gaf.set_scene_priors(from_rank0(pair.T_cam_from_world_inputs[0]), cfg.prior_plane_height)
        background = torch.tensor(cfg.render_background, dtype=pair.targets.dtype, device=pair.targets.device)
        pad = batch.get(image_key(cfg.world_model_cameras[0]) + "_is_pad")
        future_ok = (~pad[:, 1].bool()) if pad is not None else torch.ones(images.shape[0], dtype=torch.bool)
        future_ok = future_ok.to(pair.targets.device)
        if cfg.loss_robot_now > 0:
            pair.robot_masks_targets = self._robot_masks(batch, pair.target_names).to(pair.targets.device)
        if cfg.loss_depth > 0 or _targets_depth(cfg):
            d_in, d_tg = self._depth_maps(batch, pair.input_names, pair.target_names)
            pair.depth_inputs = None if d_in is None else d_in.to(pair.targets.device)
            pair.depth_targets = None if d_tg is None else d_tg.to(pair.targets.device)
        if cfg.loss_robot_motion > 0:
            ii = [all_cams.index(c) for c in pair.input_names]
            pair.robot_motion = self._robot_motion(batch, pair, K[:, 1, ii], T[:, 1, ii]).to(pair.targets.device)
        # Padded futures (past the episode's end) contribute nothing: neither their render nor their motion.
        rendered = render_pair(self.gaf, pair, background, cfg.render_backend, future_ok)
        if self._loss_fn is None:
            # Built at the first step, after the policy has moved: LPIPS's VGG goes to the batch's device.
            self._loss_fn = cfg.world_model_loss().build().to(rendered.rgb.device)
        out = pair_loss(self._loss_fn, rendered, pair, future_ok, mesh=cfg.guidance_mesh)
        info = {k: float(v) for k, v in out.items() if k != "loss"}
        info["future_valid_fraction"] = float(future_ok.float().mean())
        return out["loss"], info

    def _robot_masks(self, batch: dict[str, Tensor], cameras: list[str]) -> Tensor:
        """The robot's pixels in ``cameras`` at t, ``(B, 1, M, H, W)`` bool: from the batch's mask images
        (``masks.<cam>``, channel 1) where it has them, else read from the training dataset at the
        batch's frame ``index`` (LeRobot's processor keeps only ``observation.*``, the action and a few
        metadata keys, so ``lerobot-train`` batches lack the masks)."""
        if all(mask_key(c) in batch for c in cameras):
            per_cam = []
            for c in cameras:
                m = batch[mask_key(c)]
                m = m[:, 0] if m.dim() == 5 else m  # (B, 3, H, W) float in [0, 1], or uint8
                per_cam.append(m[:, ROBOT_MASK_CHANNEL] > (0.5 if m.is_floating_point() else 127))
            return torch.stack(per_cam, 1)[:, None]
        ds, rows = self._training_rows(batch, "policy.loss_robot_now > 0", "masks.<cam>")
        masks = np.stack([ds.robot_masks(c, rows) for c in cameras], 1)  # (B, M, H, W)
        return torch.from_numpy(masks)[:, None]

    def _robot_motion(
        self, batch: dict[str, Tensor], pair: Any, K_future: Tensor, T_cam_from_world_future: Tensor
    ) -> RobotMotionTargets:
        """The robot motion term's targets (:class:`gafmodel.robot_motion.RobotMotionTargets`) of a
        :class:`~gafmodel.world_model.PairBatch`: its input views' robot masks at t, and their robot masks
        and depth maps at t + dt (calibrated by ``K_future (B, V, 3, 3)``, ``T_cam_from_world_future
        (B, V, 4, 4)``), and with ``loss_robot_motion_anchor="surface"`` their depth maps at t (the pair's
        ``depth_inputs`` where ``loss_depth`` has read them), read from the training dataset at the batch's
        frame ``index``; no surface past the episode's end."""
        ds, rows = self._training_rows(batch, "policy.loss_robot_motion > 0", "masks.<cam> and depth.<cam>")
        later, ok = ds.later_rows(rows, self.config.dt_frames)
        cams = pair.input_names
        source = np.stack([ds.robot_masks(c, rows) for c in cams], 1)  # (B, V, H, W)
        masks = np.stack([ds.robot_masks(c, later) for c in cams], 1) & ok[:, None, None, None]
        depth = np.stack([ds.depth(c, later) for c in cams], 1) * ok[:, None, None, None]
        H, W = pair.inputs.shape[-2:]
        if source.shape[-2:] != (H, W):
            raise GafDataError(
                f"{ds.root}: robot masks are {source.shape[-2:]} but the input images {(H, W)}; "
                "policy.loss_robot_motion needs masks at the images' size"
            )
        now = None
        if self.config.loss_robot_motion_anchor == "surface":
            now = pair.depth_inputs  # already read for loss_depth (the same maps), else read here
            if now is None:
                now = torch.from_numpy(np.stack([ds.depth(c, rows) for c in cams], 1))
        return RobotMotionTargets(
            source=torch.from_numpy(source), depth_future=torch.from_numpy(depth), masks_future=torch.from_numpy(masks),
            K_future=K_future.float(), T_cam_from_world_future=T_cam_from_world_future.float(),
            T_cam0_from_world=pair.T_cam_from_world_inputs[:, 0].float(),
            depth_now=now, K_now=pair.K_inputs.float(), T_cam_from_world_now=pair.T_cam_from_world_inputs.float(),
        )  # fmt: skip

    def _depth_maps(
        self, batch: dict[str, Tensor], inputs: list[str], targets: list[str]
    ) -> tuple[Tensor | None, Tensor | None]:
        """The depth maps (camera z, m; 0 without a return) of the ``inputs`` at t ``(B, V, H, W)`` (with
        ``loss_depth``) and of the ``targets`` at t and t + dt ``(B, 2, M, H, W)`` (with
        ``loss_depth_render`` or ``loss_silhouette``; 0 past the episode's end, and at t + dt when no term
        reads it), else None, read from the training dataset at the batch's frame ``index`` (LeRobot's
        batches lack ``depth.*``)."""
        ds, rows = self._training_rows(batch, _DEPTH_TERMS, "depth.<cam>")
        d_in = d_tg = None
        if self.config.loss_depth > 0:
            d_in = torch.from_numpy(np.stack([ds.depth(c, rows) for c in inputs], 1))
        if _targets_depth(self.config):
            now = np.stack([ds.depth(c, rows) for c in targets], 1)
            fut = np.zeros_like(now)  # no return: read by no term (the silhouette at t only)
            if self.config.loss_depth_render > 0 or self.config.loss_silhouette_future:
                later, ok = ds.later_rows(rows, self.config.dt_frames)
                fut = np.stack([ds.depth(c, later) for c in targets], 1) * ok[:, None, None, None]
            d_tg = torch.from_numpy(np.stack([now, fut], 1))
        return d_in, d_tg

    def _training_dataset(self) -> Any:
        """The training dataset at ``_targets_root`` (:class:`gafdata.reader.GafDataset`), opened once."""
        if self._targets_dataset is None:
            from gafdata.reader import GafDataset

            assert self._targets_root is not None
            self._targets_dataset = GafDataset(self._targets_root)
        return self._targets_dataset

    def _training_rows(self, batch: dict[str, Tensor], what: str, key: str) -> tuple[Any, np.ndarray]:
        """The training dataset (:class:`gafdata.reader.GafDataset`) and the global rows ``(B,)`` of the
        batch's frames at t, from its ``index`` (``what`` and ``key`` name the caller in the error)."""
        if self._targets_root is None or "index" not in batch:
            raise GafDataError(
                f"{what} but the batch has neither {key} nor the frame index of a dataset that stores them: "
                "train with lerobot-train on PyBullet demos converted with masks, or set the weight to 0"
            )
        ds = self._training_dataset()
        index = batch["index"]
        return ds, ds.rows_of(index.reshape(index.shape[0], -1)[:, 0].cpu().numpy())

    def _refiner_inputs(self, batch: dict[str, Tensor]) -> RefinerInputs:
        """Refiner inputs at t: the guidance cameras and the current EE pose and opening."""
        images, K, T = self._camera_tensors(batch, list(self.config.input_cameras))
        T_world_from_ee, opening = self._ee(batch[STATE_KEY])
        return RefinerInputs(images, K, T, T_world_from_ee, opening)

    @torch.no_grad()
    def update_ema(self) -> None:
        """Move the EMA refiner towards the trained one: ``decay = min(refiner_ema_decay, (1 + n) / (10 + n))``
        after ``n`` updates (a short warm-up, as diffusion policies do). Called by each training forward,
        so the EMA trails the optimizer by one step."""
        if self.refiner_ema is None or self.refiner is None:
            return
        n = int(self.ema_updates)
        decay = min(self.config.refiner_ema_decay, (1 + n) / (10 + n))
        for p_ema, p in zip(self.refiner_ema.parameters(), self.refiner.parameters(), strict=True):
            p_ema.lerp_(p.detach(), 1.0 - decay)
        for b_ema, b in zip(self.refiner_ema.buffers(), self.refiner.buffers(), strict=True):
            b_ema.copy_(b)
        self.ema_updates += 1

    @property
    def sampling_refiner(self) -> ActionRefiner | None:
        """The refiner used at inference: its EMA when there is one."""
        return self.refiner_ema if self.refiner_ema is not None else self.refiner

    def _forward_refiner(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict[str, Any]]:
        assert self.refiner is not None
        if self.training:
            self.update_ema()
        inp = self._refiner_inputs(batch)
        if inp.images.dim() != 5:
            raise GafDataError(f"stage refiner takes observations at t only, got images {tuple(inp.images.shape)}")
        if self.config.guidance_gaf_render and self.gaf is not None:
            with torch.no_grad():
                inp.gaf_renders = self._gaf_renders(batch, inp)
        action = batch[ACTION_KEY].float()
        if action.dim() != 3:
            raise GafDataError(f"stage refiner needs action chunks (B, S, 8), got {tuple(action.shape)}")
        T_world_from_target, _ = pose8_to_matrix(action)
        T_rel = relative_from_absolute(inp.T_world_from_ee, T_world_from_target)
        pad = batch.get(ACTION_KEY + "_is_pad")
        valid = None if pad is None else ~pad.bool()
        out = self.refiner.loss(inp, T_rel, action[..., 7], valid)
        return out["loss"], {k: float(v) for k, v in out.items() if k != "loss"}

    # -- inference -----------------------------------------------------------------------------------
    def _gaussians(self, batch: dict[str, Tensor]) -> tuple[Any, Tensor, Tensor, Tensor, Any]:
        """GAF on the world-model cameras: Gaussians, their K, T_cam_from_world, images and, with a gripper
        token, the gripper mesh rendered at the current state into those views (``guidance_mesh``, the
        mesh GAF's gripper terms were trained with; its mask replaces the learned gripper weight, and
        :meth:`_init_action` reuses it), else None. Either kind of token gets the current end-effector
        pose and opening: ``images+state`` reads them; for ``images`` they only place the pivot of its
        motion (as in :meth:`GaussianActionField.predict`, where the token was fitted) and turn its
        predicted opening into a change."""
        assert self.gaf is not None
        images, K, T = self._camera_tensors(batch, list(self.config.world_model_cameras))
        tok: dict[str, Tensor] = {}
        if self.config.token_cameras:
            tok["token_images"] = self._camera_tensors(batch, list(self.config.token_cameras))[0]
        if self.gaf.gripper_head is None:
            return self.gaf(images, K, **tok), K, T, images, None
        state = batch[STATE_KEY]
        state = state[:, 0] if state.dim() == 3 else state
        T_world_from_ee, opening = self._ee(state)
        H, W = images.shape[-2:]
        gripper = render_gripper_in_views(K, T, T_world_from_ee, opening, W, H, self.config.guidance_mesh)
        T_cam0_from_ee = T[:, 0].float() @ T_world_from_ee
        return self.gaf(images, K, T_cam0_from_ee, opening, gripper.mask, **tok), K, T, images, gripper

    def _gaf_renders(self, batch: dict[str, Tensor], inp: RefinerInputs, gauss: Any = None) -> Tensor:
        """The guidance's GAF channel, ``(B, C, 3, H, W)``: GAF's scene rendered into each guidance camera,
        at t (``guidance_gaf_time=now``, the paper) or t + dt (``future``), and the real image for the
        cameras in ``guidance_real_cameras`` (the paper's wrist camera).

        ``gauss``: the output of :meth:`_gaussians` when already computed for this batch.
        """
        cfg = self.config
        g, _, T_wm = (gauss if gauss is not None else self._gaussians(batch))[:3]
        T_cam_from_cam0 = inp.T_cam_from_world @ invert_transform(T_wm[:, 0])[:, None]
        H, W = inp.images.shape[-2:]
        background = torch.tensor(cfg.render_background, dtype=inp.K.dtype, device=inp.K.device)
        scene = g if cfg.guidance_gaf_time == "now" else g.future()
        rgb, _, _ = scene.render(inp.K, T_cam_from_cam0, H, W, background=background, backend=cfg.render_backend)
        out = rgb.permute(0, 1, 4, 2, 3).clamp(0, 1)
        real = [i for i, c in enumerate(cfg.input_cameras) if c in cfg.guidance_real_cameras]
        if real:
            out[:, real] = inp.images[:, real].to(out.dtype)
        return out

    def _init_action(
        self, g: Any, K: Tensor, T: Tensor, T_world_from_ee: Tensor, opening: Tensor, gripper: Any = None
    ) -> tuple[Tensor, Tensor]:
        """GAF's init action: ``(B, n_action_steps, 4, 4)`` world-frame targets and the gripper command
        ``(B, n_action_steps)`` in [0, 1], both interpolated from now to GAF's predicted motion over
        ``dt_frames`` (the opening from the fingers' future Gaussians,
        :func:`gafmodel.init_action.predicted_opening`). Hold still, keeping the opening, where the
        gripper is not seen: fewer than :data:`~gafmodel.init_action.MIN_GRIPPER_GAUSSIANS` Gaussians of
        non-zero opacity on its mesh's pixels, as :func:`~gafmodel.init_action.init_action` counts them.
        ``gripper``: the mesh at the current pose in these views, when :meth:`_gaussians` already rendered
        it."""
        B = K.shape[0]
        r = gripper
        if r is None:
            r = render_gripper_in_views(K, T, T_world_from_ee, opening, g.width, g.height, self.config.guidance_mesh)
        mask = r.mask
        steps = self.config.dt_frames
        out = T_world_from_ee[:, None].expand(B, steps, 4, 4).clone()
        open_end = opening.clone()
        seen = gripper_gaussians(g, mask).count() >= MIN_GRIPPER_GAUSSIANS
        if bool(seen.any()):
            idx = seen.nonzero()[:, 0]
            T_world_from_cam0 = invert_transform(T[:, 0])
            g_seen = _take(g, idx)
            init = init_action(g_seen, mask[idx], T_world_from_ee[idx], T_world_from_cam0[idx], steps)
            out[idx] = init.to(out.dtype)
            open_end[idx] = predicted_opening(
                g_seen, r.part[idx], T_world_from_ee[idx], init[:, -1], T_world_from_cam0[idx], opening[idx]
            ).to(open_end.dtype)
        if not bool(seen.all()):
            log.warning(
                "GAF init action: gripper not seen (under %d Gaussians on it) for %d of %d samples; holding pose",
                MIN_GRIPPER_GAUSSIANS,
                int((~seen).sum()),
                B,
            )
        frac = torch.arange(1, steps + 1, dtype=opening.dtype, device=opening.device) / steps
        grip = opening[:, None] + (open_end - opening)[:, None] * frac
        n = self.config.n_action_steps
        return out[:, :n], grip[:, :n]

    @torch.no_grad()
    def predict_action_chunk(
        self, batch: dict[str, Tensor], timings: dict[str, float] | None = None, **kwargs: Any
    ) -> Tensor:
        """One chunk of absolute 8-d EE commands ``(B, n_action_steps, 8)`` from observations at t.

        ``timings`` (optional) receives seconds spent in ``gaf``, ``init_action``, ``guidance`` and
        ``denoise``.
        """
        tm = timings if timings is not None else {}
        state = batch[STATE_KEY]
        if state.dim() == 3:  # (B, T, 8) windows: keep the current frame
            batch = {
                k: (v[:, 0] if isinstance(v, Tensor) and v.dim() > 1 and k.startswith("observation.") else v)
                for k, v in batch.items()
            }
            state = batch[STATE_KEY]
        T_world_from_ee, opening = self._ee(state)
        T_init, grip_init, gauss = None, None, None
        if self.gaf is not None:
            t0 = time.perf_counter()
            gauss = self._gaussians(batch)
            g, K, T, _, gripper = gauss
            tm["gaf"] = tm.get("gaf", 0.0) + time.perf_counter() - t0
            t0 = time.perf_counter()
            T_init, grip_init = self._init_action(g, K, T, T_world_from_ee, opening, gripper)
            tm["init_action"] = tm.get("init_action", 0.0) + time.perf_counter() - t0
        if self.refiner is None:  # the init-action arm: GAF's motion and GAF's predicted opening
            assert T_init is not None and grip_init is not None
            T_target, grip = T_init, grip_init
        else:
            T_target, grip = self._refine(batch, T_world_from_ee, T_init, gauss, tm)
        return pose8_from_matrix(T_target, grip).float()

    def _refine(
        self,
        batch: dict[str, Tensor],
        T_world_from_ee: Tensor,
        T_init: Tensor | None,
        gauss: Any = None,
        timings: dict[str, float] | None = None,
    ) -> tuple[Tensor, Tensor]:
        """The refiner's chunk from ``T_init (B, S, 4, 4)`` world-frame targets (None: pure noise):
        ``T_world_from_target (B, S, 4, 4)`` and gripper-open probabilities ``(B, S)``."""
        cfg = self.config
        inp = self._refiner_inputs(batch)
        if cfg.guidance_gaf_render and self.gaf is not None:
            inp.gaf_renders = self._gaf_renders(batch, inp, gauss)
        T_rel_init = None if T_init is None else relative_from_absolute(T_world_from_ee, T_init)
        refiner = self.sampling_refiner
        assert refiner is not None
        T_rel, grip = refiner.sample(inp, T_rel_init, generator=self._generator, timings=timings)
        return absolute_from_relative(T_world_from_ee, T_rel), grip

    @torch.no_grad()
    def refine_chunk(self, batch: dict[str, Tensor], init_chunk: Tensor | None) -> Tensor:
        """Refine a given chunk ``init_chunk (B, S, 8)`` of absolute commands (None: from pure noise),
        for offline evaluation (``scripts/eval_chunks.py``: e.g. from the recorded chunk). ``(B, S, 8)``."""
        if self.refiner is None:
            raise GafDataError("refine_chunk needs a refiner-stage GAF checkpoint")
        T_world_from_ee, _ = self._ee(batch[STATE_KEY])
        T_init = None
        if init_chunk is not None:
            T_init, _ = pose8_to_matrix(init_chunk.float())
        T_target, grip = self._refine(batch, T_world_from_ee, T_init)
        return pose8_from_matrix(T_target, grip).float()

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs: Any) -> Tensor:
        """The next action ``(B, 8)``: chunks are predicted ``n_action_steps`` at a time and queued.

        With ``async_inference`` the next chunk is predicted in a background thread from the observation
        at mid-chunk; when it is needed, the actions for the steps already executed since that
        observation are skipped.
        """
        if not self.config.async_inference:
            if not self._queue:
                chunk = self.predict_action_chunk(batch)
                self._queue.extend(chunk.transpose(0, 1))
            return self._queue.popleft()
        self._step += 1
        if not self._queue and self._pending is None:
            self._queue.extend(self.predict_action_chunk(batch).transpose(0, 1))
        if self._pending is None and len(self._queue) <= max(1, self.config.n_action_steps // 2):
            snapshot = {k: (v.clone() if isinstance(v, Tensor) else v) for k, v in batch.items()}
            if self._executor is None:
                self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="gaf-predict")
            self._pending = self._executor.submit(self.predict_action_chunk, snapshot)
            self._pending_step = self._step
        if not self._queue:
            assert self._pending is not None
            chunk = self._pending.result()
            self._pending = None
            elapsed = min(self._step - self._pending_step, chunk.shape[1] - 1)
            self._queue.extend(chunk[:, elapsed:].transpose(0, 1))
        return self._queue.popleft()


def _take(g: Any, idx: Tensor) -> Any:
    """The Gaussians of batch elements ``idx``."""
    return dataclasses.replace(
        g,
        **{f.name: getattr(g, f.name)[idx] for f in dataclasses.fields(g) if isinstance(getattr(g, f.name), Tensor)},
    )
