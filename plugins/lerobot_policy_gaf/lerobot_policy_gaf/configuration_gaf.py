"""Configuration of the GAF policy (``--policy.type=gaf``)."""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs import NormalizationMode, PreTrainedConfig
from lerobot.configs.types import FeatureType
from lerobot.optim import AdamWConfig, DiffuserSchedulerConfig

from gafdata.profile import CALIBRATION_KEY, STATE_KEY, image_key
from gafmodel.config import GRIPPER_TOKENS, GafModelConfig
from gafmodel.gripper import MESH_KINDS
from gafmodel.refiner.diffusion import REFINER_PRESETS, X0_SOURCES, RefinerConfig
from gafmodel.robot_motion import ROBOT_MOTION_ANCHORS
from gafmodel.training import WorldModelLossConfig

STAGES = ("world_model", "refiner")
SIZES = ("tiny", "base", "large")
_LOSS = WorldModelLossConfig()
_REFINER = RefinerConfig()
_WORLD_MODEL = GafModelConfig()

REFINER_FLAGS: dict[str, str] = {
    "translation_range": "translation_range",
    "rotation_range": "rotation_range",
    "num_train_timesteps": "num_train_timesteps",
    "num_inference_steps": "num_inference_steps",
    "init_noise_level": "init_noise_level",
    "guidance_mesh": "mesh",
    "refiner_x0_source": "x0_source",
}
"""``GafConfig`` fields handed unchanged to the :class:`RefinerConfig` field they name (their defaults are
read from it); :meth:`GafConfig.refiner_config` derives the others from the cameras, horizon and size."""


@PreTrainedConfig.register_subclass("gaf")
@dataclass
class GafConfig(PreTrainedConfig):
    """GAF: a 4D Gaussian world model (stage 1) and an action-vision-aligned diffusion refiner (stage 2).

    Training runs in two stages on the same gaf-profile dataset, one flag apart::

        lerobot-train --policy.type=gaf --policy.stage=world_model --dataset.root=DS ...
        lerobot-train --policy.type=gaf --policy.stage=refiner \\
            --policy.world_model_path=OUT1/checkpoints/last/pretrained_model --dataset.root=DS ...

    Ablations are flags: ``--policy.stage=world_model`` checkpoints execute the init action directly
    ("without refinement"); ``--policy.use_world_model=false`` trains and runs the same refiner from pure
    noise, with no GAF guidance and no init action ("without GAF").

    Required inputs: ``observation.state`` (8-d: EE position in m (world), quaternion x, y, z, w, gripper
    opening in [0, 1]), ``observation.calibration`` (per camera 9 values of K then 16 of
    ``T_cam_from_world``, row-major, named ``<cam>.K00 .. <cam>.T33``) and
    ``observation.images.<cam>`` for every camera in ``input_cameras``, ``world_model_cameras`` and
    ``token_cameras``.
    Output: ``action``, the absolute 8-d EE command (same layout as the state). Dataset-only features
    (``masks.<cam>``, other cameras) are used for training when present and never needed at rollout.

    Parameters most users change: ``stage``, ``world_model_path``, ``model_size``, ``use_world_model``,
    ``input_cameras``, ``num_inference_steps``, ``optimizer_lr``, ``scheduler_warmup_steps``.

    Fields:
        stage: ``world_model`` (train GAF on frame pairs; rollouts execute the init action) or
            ``refiner`` (freeze GAF, train the refiner; rollouts run GAF -> init action -> refinement).
        world_model_path: checkpoint folder (``.../pretrained_model``) or Hub repo id of a world-model
            stage GAF policy; required for ``stage=refiner`` with ``use_world_model=true``.
        use_world_model: False is the "without GAF" ablation (refiner denoises from pure noise).
        async_inference: predict the next chunk in a background thread while the current one executes.
        model_size: ``tiny`` (CPU), ``base`` or ``large`` (the paper's): presets of both GAF and refiner.
        dt_frames: frames between t and the future frame the world model predicts (paper 8).
        n_action_steps: actions per chunk, the refiner's horizon (paper 8); <= dt_frames.
        input_cameras: cameras whose images carry the refiner's guidance (the gripper rendered at every
            candidate pose). The calibration vector may hold more cameras: selected by feature names.
        world_model_cameras: GAF's input views (>= 2, static), first = the frame of the Gaussians.
        target_cameras: GAF's supervision views at t and t + dt; None = every other camera in the batch.
        calibration_names: element names of ``observation.calibration`` (filled from the dataset).
        num_train_timesteps, num_inference_steps: DDIM schedule (paper 50 / 3).
        init_noise_level: fraction of the schedule at which sampling starts from the init action. 0.1,
            chosen on training episodes (``scripts/eval_chunks.py --episodes 16,17,18,19``): a 36.3 mm mean
            chunk error against 43.8 mm at 0.2 (and 0.2 against 0.5 before); see ``docs/benchmarks.md``.
        action_norm: how the refiner maps relative actions to [-1, 1]: ``dataset`` (per dimension, from
            the 1-99 % quantiles of the training dataset's own chunks, widened by 20 %, computed once when
            the refiner stage starts and stored in ``action_low``/``action_high``; like LeRobot's stats,
            from every episode of the dataset) or ``fixed`` (``translation_range``/``rotation_range``).
        action_low, action_high: the per-dimension bounds (translation m x 3, rotation vector rad x 3);
            filled by ``action_norm=dataset``, or given by hand.
        refiner_ema_decay: decay of the EMA of the refiner's weights that sampling uses (0: no EMA).
        translation_range (m), rotation_range (rad): min/max bounds of the relative action.
        guidance_gaf_render: add a GAF render (3 channels) to every guidance image.
        guidance_gaf_time: which GAF render: ``now`` (the paper: the gripper guidance is painted on
            GAF's current renders) or ``future`` (the predicted scene at t + dt; the previous default).
        guidance_real_cameras: guidance cameras whose GAF channel holds the real image instead of a
            render (the paper uses the real wrist image: GAF's Gaussians come from the static views).
        guidance_mesh: gripper mesh used for guidance (``collision``: fast, ``visual``: detailed).
        refiner_image_size: side (px) of the guidance images; None = the size preset's (tiny 64, base and
            large 128), capped at the camera resolution. A multiple of 16.
        refiner_x0_source: clean-sample estimate of each DDIM step: ``points`` (the paper: rigid fit of
            the rendered gripper points moved by the predicted D) or ``eps`` (from the predicted noise).
        scene_priors: at the first world-model training step, start GAF at the input rig's geometry read
            from that batch's extrinsics (workspace depth, rig pose, and the plane below), standing in
            for MASt3R's weights when training from scratch (see ``GaussianActionField.set_scene_priors``).
            Ignored by ``large`` and by a model that already has them.
        prior_plane_height: world z (m) of the table plane used as the starting surface (our PyBullet
            scenes: 0.0); None starts from a constant depth instead.
        lpips_weight: LPIPS (VGG) weight of the world-model loss (paper 0.05; skipped if weights absent).
        motion_supervision: add the gripper terms of ``gafmodel.motion_supervision`` to the world-model
            loss (not in the paper, which is ``false``): they use the recorded end-effector states at t and
            t + dt, the calibration and the gripper mesh, and teach the motion head the gripper's motion.
        loss_gripper_flow, loss_gripper_depth, loss_gripper_future, loss_gripper_now: their weights (flow
            and depth are L1 in m, future and now an MSE over the gripper's pixels at t + dt and at t).
        loss_robot_now: weight of the current MSE over the whole robot's pixels (arm, hand, fingers) in
            the target views at t, from the dataset's robot masks (``masks.<cam>`` channel 1, written by
            the PyBullet converter; ``gafmodel.losses``). Not in the paper; 0 by default; independent of
            ``motion_supervision``.
        loss_depth, loss_depth_render: weights of the depth terms (``gafmodel.depth_supervision``, L1 in
            m): the input views' Gaussians against their depth maps at t, and the target views' rendered
            depth at t and t + dt, from the dataset's ``depth.<cam>`` (written by the PyBullet converter
            and by ROS conversions with depth streams). Not in the paper; 0 by default.
        loss_silhouette: weight of the target views' rendered alpha against their surface masks (1
            where the depth map has a return) at t and t + dt (``gafmodel.depth_supervision``, L1):
            the arm's outline against a background of its colour, and against floaters over the
            background. Needs complete depth (a simulator's). Not in the paper; 0 by default.
        loss_silhouette_future: whether the silhouette term also takes the targets at t + dt (else
            only at t).
        loss_robot_motion: weight of the robot's chamfer distance at t + dt (``gafmodel.robot_motion``,
            m): the input views' robot Gaussians moved by the motion head against the input cameras' robot
            surface at t + dt (robot masks and depth maps); it teaches the arm to move. Not in the
            paper; 0 by default.
        loss_robot_motion_anchor: the points that term moves: ``gaussians`` (the robot's Gaussians,
            so their placement at t counts too) or ``surface`` (the input views' robot surface at t from
            their depth maps, so only the motion counts).
        gripper_token: the world model's gripper token (``gafmodel.gripper_motion``, not in the paper):
            ``off`` (every motion from the dense head, the paper), ``images`` or ``images+state`` (one
            rigid motion of the gripper over dt, from the decoder tokens and, with ``+state``, the
            current end-effector pose and opening of ``observation.state``).
        token_cameras: cameras the gripper token also reads, not views of the Gaussians (e.g.
            ``["wrist"]``; ``GafModelConfig.token_cameras``); needs a gripper token. Fitted with
            ``scripts/fit_gripper_token.py --token-cameras``; a refiner adopts its world model's.
        loss_gripper_token, loss_gripper_mask: weights of the token's terms (motion error at the EE
            origin in m + rotation error in rad + opening error; BCE of the gripper weight), with
            ``motion_supervision``.
        loss_pyramid: box sizes (px) at which the world-model MSE is summed (``[1]``: the paper's plain
            MSE; ``[1, 2, 4, 8]`` widens the basin of the geometry from scratch, see ``gafmodel.losses``).
        render_backend: renderer backend for GAF (``auto``: gsplat on CUDA, torch otherwise).
        render_background: RGB in [0, 1] composited behind the Gaussians (the simulator's is white).
        optimizer_lr: None = the stage's default (2e-5 world model, 1e-4 refiner).
        backbone_lr_scale: GAF backbone learning rate relative to its heads (paper 0.1).
        optimizer_weight_decay, optimizer_grad_clip_norm, scheduler_warmup_steps: AdamW + cosine.
        seed: seed of the sampling noise at inference (a fixed seed makes rollouts reproducible).
    """

    stage: str = "world_model"
    world_model_path: str | None = None
    use_world_model: bool = True
    async_inference: bool = False
    model_size: str = "tiny"
    dt_frames: int = 8
    n_action_steps: int = 8
    input_cameras: list[str] = field(default_factory=lambda: ["front_left", "front_right", "wrist"])
    world_model_cameras: list[str] = field(default_factory=lambda: ["front_left", "front_right"])
    target_cameras: list[str] | None = None
    calibration_names: list[str] = field(default_factory=list)
    # Refiner flags (_REFINER.*): their defaults are RefinerConfig's, stated there once (see REFINER_FLAGS).
    num_train_timesteps: int = _REFINER.num_train_timesteps
    num_inference_steps: int = _REFINER.num_inference_steps
    init_noise_level: float = _REFINER.init_noise_level
    refiner_ema_decay: float = 0.995
    action_norm: str = "dataset"
    action_low: list[float] | None = None
    action_high: list[float] | None = None
    translation_range: float = _REFINER.translation_range
    rotation_range: float = _REFINER.rotation_range
    guidance_gaf_render: bool = _REFINER.gaf_channels
    guidance_gaf_time: str = "now"
    guidance_real_cameras: list[str] = field(default_factory=lambda: ["wrist"])
    guidance_mesh: str = _REFINER.mesh
    refiner_image_size: int | None = None
    refiner_x0_source: str = _REFINER.x0_source
    scene_priors: bool = True
    prior_plane_height: float | None = None
    # The world-model loss: defaults from gafmodel.training.WorldModelLossConfig (stated there once).
    lpips_weight: float = _LOSS.lpips_weight
    loss_pyramid: list[int] = field(default_factory=lambda: list(_LOSS.pyramid))
    motion_supervision: bool = _LOSS.motion_supervision
    loss_gripper_flow: float = _LOSS.gripper_flow
    loss_gripper_depth: float = _LOSS.gripper_depth
    loss_gripper_future: float = _LOSS.gripper_future
    loss_gripper_now: float = _LOSS.gripper_now
    loss_robot_now: float = _LOSS.robot_now
    loss_depth: float = _LOSS.depth
    loss_depth_render: float = _LOSS.depth_render
    loss_silhouette: float = _LOSS.silhouette
    loss_silhouette_future: bool = _LOSS.silhouette_future
    loss_robot_motion: float = _LOSS.robot_motion
    loss_robot_motion_anchor: str = _LOSS.robot_motion_anchor
    gripper_token: str = _WORLD_MODEL.gripper_token
    token_cameras: list[str] = field(default_factory=list)
    loss_gripper_token: float = _LOSS.gripper_token
    loss_gripper_mask: float = _LOSS.gripper_mask
    render_backend: str = "auto"
    render_background: list[float] = field(default_factory=lambda: [1.0, 1.0, 1.0])
    optimizer_lr: float | None = None
    backbone_lr_scale: float = 0.1
    optimizer_weight_decay: float = 1e-2
    optimizer_grad_clip_norm: float = 10.0
    scheduler_warmup_steps: int = 500
    seed: int = 0

    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            "VISUAL": NormalizationMode.IDENTITY,
            "STATE": NormalizationMode.IDENTITY,
            "ACTION": NormalizationMode.IDENTITY,
        }
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.stage not in STAGES:
            raise ValueError(f"policy.stage must be one of {list(STAGES)}, got {self.stage!r}")
        if not self.loss_pyramid or any(int(s) < 1 for s in self.loss_pyramid):
            raise ValueError(f"policy.loss_pyramid must list box sizes >= 1 (e.g. [1,2,4,8]), got {self.loss_pyramid}")
        if self.model_size not in SIZES:
            raise ValueError(f"policy.model_size must be one of {list(SIZES)}, got {self.model_size!r}")
        if self.dt_frames < 1 or self.n_action_steps < 1:
            raise ValueError("policy.dt_frames and policy.n_action_steps must be >= 1")
        if self.n_action_steps > self.dt_frames:
            raise ValueError(
                f"policy.n_action_steps ({self.n_action_steps}) must be <= policy.dt_frames "
                f"({self.dt_frames}): the init action interpolates GAF's motion over dt_frames"
            )
        if len(self.world_model_cameras) < 2:
            raise ValueError("policy.world_model_cameras needs at least 2 static cameras (GAF is multi-view)")
        if not self.input_cameras:
            raise ValueError("policy.input_cameras must name at least one camera")
        if self.stage == "world_model" and not self.use_world_model:
            raise ValueError("policy.use_world_model=false only makes sense with policy.stage=refiner")
        if self.action_norm not in ("dataset", "fixed"):
            raise ValueError(f"policy.action_norm must be 'dataset' or 'fixed', got {self.action_norm!r}")
        if not 0 <= self.refiner_ema_decay < 1:
            raise ValueError(f"policy.refiner_ema_decay must be in [0, 1), got {self.refiner_ema_decay}")
        if not 0 < self.init_noise_level <= 1:
            raise ValueError(f"policy.init_noise_level must be in (0, 1], got {self.init_noise_level}")
        if not 1 <= self.num_inference_steps <= self.num_train_timesteps:
            raise ValueError("policy.num_inference_steps must be in [1, policy.num_train_timesteps]")
        if self.refiner_x0_source not in X0_SOURCES:
            raise ValueError(f"policy.refiner_x0_source must be 'points' or 'eps', got {self.refiner_x0_source!r}")
        if self.guidance_gaf_time not in ("now", "future"):
            raise ValueError(f"policy.guidance_gaf_time must be 'now' or 'future', got {self.guidance_gaf_time!r}")
        if self.gripper_token not in GRIPPER_TOKENS:
            raise ValueError(
                f"policy.gripper_token must be 'off', 'images' or 'images+state', got {self.gripper_token!r}"
            )
        if self.token_cameras and self.gripper_token == "off":
            raise ValueError(f"policy.token_cameras={self.token_cameras} need policy.gripper_token "
                             "'images' or 'images+state'")  # fmt: skip
        bad = {k: v for k, v in self.gripper_loss_weights().items() if not v >= 0}
        if bad:
            raise ValueError(f"policy gripper loss weights must be >= 0, got {bad}")
        if self.guidance_mesh not in MESH_KINDS:
            raise ValueError(f"policy.guidance_mesh must be 'collision' or 'visual', got {self.guidance_mesh!r}")
        if self.loss_robot_motion_anchor not in ROBOT_MOTION_ANCHORS:
            raise ValueError(f"policy.loss_robot_motion_anchor must be one of {list(ROBOT_MOTION_ANCHORS)}, "
                             f"got {self.loss_robot_motion_anchor!r}")  # fmt: skip

    def world_model_config(self) -> GafModelConfig:
        """The world model's :class:`GafModelConfig`: the ``model_size`` preset with ``gripper_token`` and
        ``token_cameras``."""
        return GafModelConfig.preset(
            self.model_size, gripper_token=self.gripper_token, token_cameras=tuple(self.token_cameras)
        )

    def refiner_config(self) -> RefinerConfig:
        """The refiner's :class:`RefinerConfig`: the ``model_size`` preset, the :data:`REFINER_FLAGS` fields,
        one guidance camera per ``input_cameras``, ``n_action_steps`` as the horizon, the guidance side
        (``refiner_image_size`` or the preset's, capped at the camera's ``(H, W)``), GAF channels only with a
        world model, and the action bounds only with ``action_norm=dataset``. Needs ``input_features``."""
        _, H, W = self.image_shape
        side = self.refiner_image_size or REFINER_PRESETS[self.model_size]["image_size"][0]
        norm = self.action_norm == "dataset" and self.action_low is not None
        return RefinerConfig.preset(
            self.model_size,
            image_size=(min(side, H), min(side, W)),
            n_cameras=len(self.input_cameras),
            horizon=self.n_action_steps,
            gaf_channels=self.guidance_gaf_render and self.use_world_model,
            action_low=tuple(self.action_low) if norm and self.action_low else None,
            action_high=tuple(self.action_high) if norm and self.action_high else None,
            **{dst: getattr(self, src) for src, dst in REFINER_FLAGS.items()},
        )

    def world_model_loss(self) -> WorldModelLossConfig:
        """The world-model stage's loss settings (``lpips_weight``, ``loss_pyramid``, ``loss_gripper_*``)."""
        return WorldModelLossConfig(
            lpips_weight=self.lpips_weight, pyramid=tuple(int(s) for s in self.loss_pyramid),
            motion_supervision=self.motion_supervision, gripper_flow=self.loss_gripper_flow,
            gripper_depth=self.loss_gripper_depth, gripper_future=self.loss_gripper_future,
            gripper_now=self.loss_gripper_now, robot_now=self.loss_robot_now, depth=self.loss_depth,
            depth_render=self.loss_depth_render, silhouette=self.loss_silhouette,
            silhouette_future=self.loss_silhouette_future, robot_motion=self.loss_robot_motion,
            robot_motion_anchor=self.loss_robot_motion_anchor,
            gripper_token=self.loss_gripper_token, gripper_mask=self.loss_gripper_mask,
        )  # fmt: skip

    def gripper_loss_weights(self) -> dict[str, float]:
        """``GafLoss`` keyword arguments of the motion supervision (all 0 without ``motion_supervision``)."""
        return self.world_model_loss().gripper_weights()

    # -- LeRobot hooks -------------------------------------------------------------------------------
    @property
    def observation_delta_indices(self) -> list[int] | None:
        return [0, self.dt_frames] if self.stage == "world_model" else None

    @property
    def action_delta_indices(self) -> list[int] | None:
        return list(range(self.n_action_steps)) if self.stage == "refiner" else None

    @property
    def reward_delta_indices(self) -> None:
        return None

    @property
    def lr(self) -> float:
        if self.optimizer_lr is not None:
            return self.optimizer_lr
        return 2e-5 if self.stage == "world_model" else 1e-4

    def get_optimizer_preset(self) -> AdamWConfig:
        return AdamWConfig(
            lr=self.lr, weight_decay=self.optimizer_weight_decay, grad_clip_norm=self.optimizer_grad_clip_norm
        )

    def get_scheduler_preset(self) -> DiffuserSchedulerConfig:
        return DiffuserSchedulerConfig(name="cosine", num_warmup_steps=self.scheduler_warmup_steps)

    def used_cameras(self) -> list[str]:
        """Cameras needed at rollout: the world model's (when used) and the guidance cameras."""
        cams = list(self.world_model_cameras) + list(self.token_cameras) if self.use_world_model else []
        return cams + [c for c in self.input_cameras if c not in cams]

    def validate_features(self) -> None:
        """Keep only the inputs a rollout needs and check they are all there."""
        feats = dict(self.input_features or {})
        missing = [k for k in (STATE_KEY, CALIBRATION_KEY) if k not in feats]
        cams = self.used_cameras()
        missing += [image_key(c) for c in cams if image_key(c) not in feats]
        if missing:
            have = sorted(feats)
            raise ValueError(
                f"GAF policy inputs {missing} are missing (have {have}); record them, or change "
                "--policy.input_cameras / --policy.world_model_cameras to cameras the dataset has"
            )
        shapes = {tuple(feats[image_key(c)].shape) for c in cams}
        if len(shapes) != 1:
            raise ValueError(f"GAF needs all its cameras at one image size, got {sorted(shapes)}")
        keep = {STATE_KEY, CALIBRATION_KEY, *(image_key(c) for c in cams)}
        self.input_features = {k: v for k, v in feats.items() if k in keep}
        if self.output_features and "action" in self.output_features:
            ft = self.output_features["action"]
            if ft.type is not FeatureType.ACTION or tuple(ft.shape) != (8,):
                raise ValueError(f"GAF outputs the 8-d EE command 'action', got shape {tuple(ft.shape)}")

    @property
    def image_shape(self) -> tuple[int, int, int]:
        """``(3, H, W)`` of the policy's cameras."""
        return tuple(self.input_features[image_key(self.used_cameras()[0])].shape)  # type: ignore[return-value]
