"""Tests of the LeRobot GAF policy plugin on synthetic batches (no dataset, no simulator)."""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).parent))
import _gaf_synthetic as syn
from lerobot_policy_gaf import GafConfig, GafPolicy, make_gaf_pre_post_processors
from lerobot_policy_gaf.modeling_gaf import WorldModelNotFoundError

from gafdata.profile import calibration_layout

SIZE = 32


def _config(**kw) -> GafConfig:
    inp, out, names = syn.features(SIZE)
    base = dict(
        input_features=inp,
        output_features=out,
        calibration_names=names,
        device="cpu",
        lpips_weight=0.0,
        n_action_steps=4,
        dt_frames=4,
    )
    return GafConfig(**{**base, **kw})


@pytest.fixture(scope="module")
def world_model_dir(tmp_path_factory) -> Path:
    torch.manual_seed(0)
    policy = GafPolicy(_config(stage="world_model"))
    out = tmp_path_factory.mktemp("gaf") / "wm"
    policy.save_pretrained(out)
    return out


def test_config_registered_and_validated():
    from lerobot.configs.policies import PreTrainedConfig

    assert PreTrainedConfig.get_choice_class("gaf") is GafConfig
    cfg = _config(stage="world_model")
    assert cfg.observation_delta_indices == [0, 4] and cfg.action_delta_indices is None
    cfg_r = _config(stage="refiner", use_world_model=False)
    assert cfg_r.observation_delta_indices is None and cfg_r.action_delta_indices == [0, 1, 2, 3]
    with pytest.raises(ValueError, match=r"policy\.stage"):
        _config(stage="both")
    with pytest.raises(ValueError, match=r"policy\.loss_pyramid"):
        _config(loss_pyramid=[1, 0])
    assert _config(loss_pyramid=[1, 2, 4, 8]).loss_pyramid == [1, 2, 4, 8]
    with pytest.raises(ValueError, match="n_action_steps"):
        _config(n_action_steps=9, dt_frames=8)
    policy = GafPolicy(_config(stage="world_model"))
    # dataset-only features (masks, extra cameras) are dropped from the rollout inputs
    assert "masks.front_left" not in policy.config.input_features
    assert "observation.images.novel_0" not in policy.config.input_features
    with pytest.raises(ValueError, match="input_cameras"):
        GafPolicy(_config(stage="world_model", input_cameras=["top"]))


def test_calibration_layout_selects_cameras_by_name():
    names = syn.features(SIZE)[2]
    lay = calibration_layout(names)
    assert list(lay) == syn.CAMERAS
    k, t = lay["wrist"]
    assert names[k[0]] == "wrist.K00" and names[t[-1]] == "wrist.T33"


def test_world_model_stage_trains_and_masks_padded_futures():
    torch.manual_seed(0)
    policy = GafPolicy(_config(stage="world_model"))
    b = syn.batch(2, SIZE, time_steps=2)
    for c in syn.CAMERAS:
        b[f"observation.images.{c}_is_pad"][1, 1] = True
    loss, info = policy.forward(b)
    assert torch.isfinite(loss) and info["future_valid_fraction"] == 0.5
    loss.backward()
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in policy.gaf.parameters())
    # the padded future of sample 1 does not change the loss
    b2 = {k: v.clone() for k, v in b.items()}
    for c in syn.CAMERAS:
        b2[f"observation.images.{c}"][1, 1] = 1.0 - b2[f"observation.images.{c}"][1, 1]
    policy.eval()
    with torch.no_grad():
        assert torch.allclose(policy.forward(b)[0], policy.forward(b2)[0])
    with pytest.raises(Exception, match="t and t\\+dt"):
        policy.forward(syn.batch(2, SIZE))


def _robot_mask_dataset(out: Path, depth: bool = False) -> Path:
    """One 10-frame episode of the synthetic cameras whose robot mask at frame f is column 0's first
    f + 1 pixels (the gripper mask: none); with ``depth``, depth maps of (f + 1) * 0.1 m everywhere."""
    import numpy as np

    from gafdata.profile import depth_feature, depth_key
    from gafdata.writer import CameraSpec, FramePairWriter

    cams = [CameraSpec(c, "static", SIZE, SIZE) for c in syn.CAMERAS]
    K = syn.batch(1, SIZE)["observation.calibration"][0].reshape(len(cams), 25)
    extra = {depth_key(c.name): depth_feature(SIZE, SIZE) for c in cams} if depth else None
    with FramePairWriter.create(
        out, fps=10, cameras=cams, source={"kind": "test"}, video=False, masks=True, robot_masks=True,
        extra_features=extra,
    ) as w:
        for f in range(10):
            robot = np.zeros((SIZE, SIZE), bool)
            robot[: f + 1, 0] = True
            state = np.array([0.4, 0.0, 0.3, 0.0, 0.0, 0.0, 1.0, 1.0])
            w.add_frame(
                task="t", images={c.name: np.zeros((SIZE, SIZE, 3), np.uint8) for c in cams},
                K={c.name: K[i, :9].reshape(3, 3).double().numpy() for i, c in enumerate(cams)},
                T_cam_from_world={c.name: K[i, 9:].reshape(4, 4).double().numpy() for i, c in enumerate(cams)},
                state=state, action=state, masks={c.name: np.zeros((SIZE, SIZE), bool) for c in cams},
                robot_masks={c.name: robot for c in cams},
                extra={depth_key(c.name): np.full((SIZE, SIZE, 1), (f + 1) * 100, np.uint16) for c in cams}
                if depth else None,
            )  # fmt: skip
        w.save_episode()
    return out


def test_world_model_stage_adds_the_robot_term_from_the_mask_images(tiny_png_dataset, tmp_path):
    from types import SimpleNamespace

    from gafdata.errors import GafDataError

    torch.manual_seed(0)
    policy = GafPolicy(_config(stage="world_model", loss_robot_now=1.0))
    b = syn.batch(2, SIZE, time_steps=2)
    with pytest.raises(GafDataError, match=r"loss_robot_now > 0 but the batch has neither masks"):
        policy.forward(b)
    for c in syn.CAMERAS:  # LeRobot's float mask images at t: the robot in channel 1 only
        m = torch.zeros(2, 3, SIZE, SIZE)
        m[:, 1, 4:12, 6:9] = 1.0
        b[f"masks.{c}"] = m
    loss, info = policy.forward(b)
    assert torch.isfinite(loss) and info["robot_now"] > 0
    masks = policy._robot_masks(b, ["wrist", "novel_0"])
    assert masks.shape == (2, 1, 2, SIZE, SIZE) and int(masks.sum()) == 2 * 2 * 8 * 3
    windowed = {k: v[:, None].expand(-1, 2, -1, -1, -1) if k.startswith("masks.") else v for k, v in b.items()}
    assert torch.equal(policy._robot_masks(windowed, ["wrist", "novel_0"]), masks)
    assert "robot_now" not in GafPolicy(_config(stage="world_model")).forward(b)[1]
    # lerobot-train's batches lack masks.* (LeRobot's processor drops them): read at the frame index.
    data = _robot_mask_dataset(tmp_path / "robot")
    policy = GafPolicy(_config(stage="world_model", loss_robot_now=1.0), dataset_meta=SimpleNamespace(root=data))
    b = syn.batch(2, SIZE, time_steps=2)
    b["index"] = torch.tensor([7, 2])
    masks = policy._robot_masks(b, ["wrist", "novel_0"])
    assert masks.shape == (2, 1, 2, SIZE, SIZE)
    assert [int(masks[i, 0, 1, :, 0].sum()) for i in range(2)] == [7 + 1, 2 + 1]
    loss, info = policy.forward(b)
    assert torch.isfinite(loss) and info["robot_now"] > 0
    # A dataset without robot masks is refused when the policy is made, in one line.
    meta = SimpleNamespace(root=tiny_png_dataset, features={})
    with pytest.raises(GafDataError, match="has_robot_masks is false") as e:
        GafPolicy(_config(stage="world_model", loss_robot_now=1.0), dataset_meta=meta)
    assert "\n" not in str(e.value)


def _depth_dataset(out: Path, frames: int = 10) -> Path:
    """One episode of the synthetic cameras whose depth at frame f is (f + 1) * 0.1 m everywhere."""
    import numpy as np

    from gafdata.profile import depth_feature, depth_key
    from gafdata.writer import CameraSpec, FramePairWriter

    cams = [CameraSpec(c, "static", SIZE, SIZE) for c in syn.CAMERAS]
    K = syn.batch(1, SIZE)["observation.calibration"][0].reshape(len(cams), 25)
    extra = {depth_key(c.name): depth_feature(SIZE, SIZE) for c in cams}
    with FramePairWriter.create(
        out, fps=10, cameras=cams, source={"kind": "test"}, video=False, extra_features=extra
    ) as w:
        for f in range(frames):
            state = np.array([0.4, 0.0, 0.3, 0.0, 0.0, 0.0, 1.0, 1.0])
            w.add_frame(
                task="t", images={c.name: np.zeros((SIZE, SIZE, 3), np.uint8) for c in cams},
                K={c.name: K[i, :9].reshape(3, 3).double().numpy() for i, c in enumerate(cams)},
                T_cam_from_world={c.name: K[i, 9:].reshape(4, 4).double().numpy() for i, c in enumerate(cams)},
                state=state, action=state,
                extra={depth_key(c.name): np.full((SIZE, SIZE, 1), (f + 1) * 100, np.uint16) for c in cams},
            )  # fmt: skip
        w.save_episode()
    return out


def test_world_model_stage_reads_depth_maps_at_the_frame_index(tiny_png_dataset, tmp_path):
    from types import SimpleNamespace

    from gafdata.errors import GafDataError

    torch.manual_seed(0)
    data = _depth_dataset(tmp_path / "depth")
    cfg = _config(stage="world_model", loss_depth=1.0, loss_depth_render=1.0)
    policy = GafPolicy(cfg, dataset_meta=SimpleNamespace(root=data))
    b = syn.batch(2, SIZE, time_steps=2)
    with pytest.raises(GafDataError, match=r"loss_depth_render / loss_silhouette > 0 but the batch has neither depth"):
        policy.forward(b)
    b["index"] = torch.tensor([7, 2])
    inputs, targets = cfg.world_model_cameras, ["wrist", "novel_0"]
    d_in, d_tg = policy._depth_maps(b, inputs, targets)
    assert d_in.shape == (2, 2, SIZE, SIZE) and d_tg.shape == (2, 2, 2, SIZE, SIZE)
    assert d_in[:, 0, 0, 0].tolist() == pytest.approx([0.8, 0.3])
    # At t the frame's own depth; at t + dt (dt_frames 4) frame 6's, and none past the episode's end.
    assert d_tg[:, 0, 0, 0, 0].tolist() == pytest.approx([0.8, 0.3])
    assert d_tg[:, 1, 0, 0, 0].tolist() == pytest.approx([0.0, 0.7])
    loss, info = policy.forward(b)
    assert torch.isfinite(loss) and info["depth"] > 0 and info["depth_render"] >= 0
    loss.backward()
    assert "depth" not in GafPolicy(_config(stage="world_model")).forward(b)[1]
    # The silhouette term alone reads the targets' depth maps only.
    sil = GafPolicy(_config(stage="world_model", loss_silhouette=1.0), dataset_meta=SimpleNamespace(root=data))
    d_in, d_tg = sil._depth_maps(b, inputs, targets)
    assert d_in is None and d_tg.shape == (2, 2, 2, SIZE, SIZE)
    loss, info = sil.forward(b)
    assert 0 <= info["silhouette"] <= 1 and "depth_render" not in info and "depth" not in info
    # At t only, the maps at t + dt are not read.
    now_only = _config(stage="world_model", loss_silhouette=1.0, loss_silhouette_future=False)
    d_tg = GafPolicy(now_only, dataset_meta=SimpleNamespace(root=data))._depth_maps(b, inputs, targets)[1]
    assert d_tg[:, 0, 0, 0, 0].tolist() == pytest.approx([0.8, 0.3]) and float(d_tg[:, 1].abs().max()) == 0.0
    # A dataset without depth maps is refused when the policy is made, in one line naming the cameras.
    meta = SimpleNamespace(root=tiny_png_dataset, features={})
    with pytest.raises(GafDataError, match=r"need depth maps \(depth.<cam>\) of \['front_left', 'front_right'\]") as e:
        GafPolicy(_config(stage="world_model", loss_depth=1.0), dataset_meta=meta)
    assert "\n" not in str(e.value)
    with pytest.raises(GafDataError, match=r"need depth maps \(depth.<cam>\) of \['left', 'wrist'\]"):
        GafPolicy(_config(stage="world_model", loss_depth_render=1.0), dataset_meta=meta)
    with pytest.raises(GafDataError, match=r"need depth maps \(depth.<cam>\) of \['left', 'wrist'\]"):
        GafPolicy(_config(stage="world_model", loss_silhouette=1.0), dataset_meta=meta)


def test_world_model_stage_adds_the_robot_motion_term_from_masks_and_depth(tmp_path):
    from types import SimpleNamespace

    from gafdata.errors import GafDataError
    from gafmodel.world_model import split_pair

    torch.manual_seed(0)
    data = _robot_mask_dataset(tmp_path / "robot_depth", depth=True)
    cfg = _config(stage="world_model", loss_robot_motion=1.0)
    policy = GafPolicy(cfg, dataset_meta=SimpleNamespace(root=data))
    b = syn.batch(2, SIZE, time_steps=2)
    b["index"] = torch.tensor([2, 7])
    cams = [c for c in policy._layout if f"observation.images.{c}" in b]
    images, K, T = policy._camera_tensors(b, cams)
    pair = split_pair({"images": images, "K": K, "T_cam_from_world": T}, cams, cfg.world_model_cameras)
    rm = policy._robot_motion(b, pair, K[:, 1, :2], T[:, 1, :2])
    # At t: frame 2's mask (3 pixels) in each input view; at t + dt (dt_frames 4): frame 6's (7 pixels) in
    # each input view at 0.7 m, and nothing past the episode's end (frame 7 + 4).
    assert rm.source.shape == (2, 2, SIZE, SIZE) and rm.source[0].sum(dim=(1, 2)).tolist() == [3, 3]
    assert rm.masks_future.shape == (2, 2, SIZE, SIZE)
    assert torch.equal(rm.T_cam0_from_world, pair.T_cam_from_world_inputs[:, 0])
    assert rm.masks_future[0].sum(dim=(1, 2)).tolist() == [7, 7] and int(rm.masks_future[1].sum()) == 0
    assert float(rm.depth_future[0, 0, 0, 0]) == pytest.approx(0.7) and float(rm.depth_future[1].abs().max()) == 0
    loss, info = policy.forward(b)
    assert torch.isfinite(loss) and info["robot_motion"] > 0
    loss.backward()
    grads = [p.grad for p in policy.gaf.heads.motion_heads.parameters() if p.grad is not None]
    assert grads and max(float(g.abs().max()) for g in grads) > 0
    assert "robot_motion" not in GafPolicy(_config(stage="world_model")).forward(b)[1]
    assert rm.depth_now is None  # read only for the surface anchor
    anchored = GafPolicy(_config(stage="world_model", loss_robot_motion=1.0, loss_robot_motion_anchor="surface"),
                         dataset_meta=SimpleNamespace(root=data))  # fmt: skip
    rm = anchored._robot_motion(b, pair, K[:, 1, :2], T[:, 1, :2])
    assert rm.depth_now is not None and rm.depth_now.shape == (2, 2, SIZE, SIZE)
    assert torch.equal(rm.K_now, pair.K_inputs) and torch.equal(rm.T_cam_from_world_now, pair.T_cam_from_world_inputs)
    # With loss_depth the inputs' depth at t is already on the pair: the same maps, not read again.
    both = GafPolicy(_config(stage="world_model", loss_depth=1.0, loss_robot_motion=1.0,
                             loss_robot_motion_anchor="surface"), dataset_meta=SimpleNamespace(root=data))  # fmt: skip
    pair.depth_inputs = both._depth_maps(b, pair.input_names, pair.target_names)[0]
    assert torch.equal(pair.depth_inputs, rm.depth_now)
    assert both._robot_motion(b, pair, K[:, 1, :2], T[:, 1, :2]).depth_now is pair.depth_inputs
    pair.depth_inputs = None
    loss, info = anchored.forward(b)
    assert torch.isfinite(loss) and info["robot_motion"] >= 0
    with pytest.raises(ValueError, match=r"policy\.loss_robot_motion_anchor must be one of"):
        _config(stage="world_model", loss_robot_motion_anchor="pixels")
    # Refused when the policy is made, in one line: no robot masks, or no depth maps.
    with pytest.raises(GafDataError, match="loss_robot_motion > 0 needs robot masks") as e:
        GafPolicy(cfg, dataset_meta=SimpleNamespace(root=_depth_dataset(tmp_path / "depth_only")))
    assert "\n" not in str(e.value)
    with pytest.raises(GafDataError, match=r"needs depth maps \(depth.<cam>\) of the input cameras") as e:
        GafPolicy(cfg, dataset_meta=SimpleNamespace(root=_robot_mask_dataset(tmp_path / "masks_only")))
    assert "\n" not in str(e.value)


def test_world_model_stage_starts_at_the_rig_geometry_once():
    torch.manual_seed(0)
    policy = GafPolicy(_config(stage="world_model", prior_plane_height=0.0))
    assert not policy.gaf.has_scene_priors
    b = syn.batch(2, SIZE, time_steps=2)
    policy.train()
    policy.forward(b)
    heads = policy.gaf.heads
    assert policy.gaf.has_scene_priors and bool(heads.plane_prior[:2].abs().sum() > 0)
    assert 0.2 < float(heads.prior_depth) < 10.0
    # Applied once: later steps (and a reload, they are buffers) keep what the model has.
    heads.set_depth_prior(3.0)
    policy.forward(syn.batch(2, SIZE, time_steps=2, seed=1))
    assert float(heads.prior_depth) == pytest.approx(3.0)
    off = GafPolicy(_config(stage="world_model", scene_priors=False))
    off.train()
    off.forward(b)
    assert not off.gaf.has_scene_priors


def test_world_model_stage_executes_the_init_action_from_a_queue(monkeypatch):
    torch.manual_seed(0)
    policy = GafPolicy(_config(stage="world_model")).eval()
    calls = []
    real = policy.predict_action_chunk
    monkeypatch.setattr(policy, "predict_action_chunk", lambda b, **k: calls.append(1) or real(b, **k))
    obs = syn.batch(3, SIZE)
    actions = [policy.select_action(obs) for _ in range(8)]
    assert len(calls) == 2 and all(a.shape == (3, 8) for a in actions)
    chunk = real(obs)
    assert chunk.shape == (3, 4, 8)
    assert torch.allclose(chunk[..., 3:7].norm(dim=-1), torch.ones(3, 4), atol=1e-4)
    # the gripper command is GAF's predicted opening (in [0, 1]); positions stay near the current EE
    # (an untrained GAF moves little)
    assert bool(((chunk[..., 7] >= 0) & (chunk[..., 7] <= 1)).all())
    assert (chunk[..., :3] - obs["observation.state"][:, None, :3]).norm(dim=-1).max() < 0.5


def test_init_action_arm_takes_the_gripper_command_from_the_world_model(monkeypatch):
    """Issue 13 bug 4: the init-action arm used to freeze the gripper at its current opening, so a grasp
    was impossible by construction. It now follows GAF's predicted opening, interpolated over dt."""
    import lerobot_policy_gaf.modeling_gaf as mg

    torch.manual_seed(0)
    policy = GafPolicy(_config(stage="world_model")).eval()
    obs = syn.batch(2, SIZE)
    obs["observation.state"][:, 7] = 1.0  # open now
    monkeypatch.setattr(mg, "predicted_opening", lambda g, part, *a: torch.zeros(g.batch_size))  # GAF: close
    chunk = policy.predict_action_chunk(obs)
    steps = policy.config.dt_frames
    n = policy.config.n_action_steps
    expected = 1.0 - torch.arange(1, steps + 1)[:n] / steps  # from open towards GAF's closed, over dt
    assert torch.allclose(chunk[..., 7], expected.expand(2, n).float(), atol=1e-5)


def test_the_init_action_holds_still_where_the_gripper_pixels_have_no_opaque_gaussians(monkeypatch):
    """A rollout crashed (``lerobot-eval`` exited, the multi-task section of the cpu reproduction lost)
    when the gripper's mesh covered pixels whose Gaussians all had zero opacity: the policy counted
    pixels, ``init_action`` counts Gaussians of non-zero weight, and raised. Such a sample now holds
    still, as one whose gripper is out of view."""
    import dataclasses

    torch.manual_seed(0)
    policy = GafPolicy(_config(stage="world_model")).eval()
    real = policy._gaussians

    def transparent(batch):
        g, *rest = real(batch)
        g = dataclasses.replace(g, opacities=torch.zeros_like(g.opacities))
        return (g, *rest)

    monkeypatch.setattr(policy, "_gaussians", transparent)
    obs = syn.batch(2, SIZE)
    chunk = policy.predict_action_chunk(obs)
    assert torch.allclose(chunk[..., :3], obs["observation.state"][:, None, :3].expand_as(chunk[..., :3]), atol=1e-5)
    assert torch.allclose(chunk[..., 7], obs["observation.state"][:, None, 7].expand_as(chunk[..., 7]), atol=1e-5)


def test_refiner_stage_needs_a_world_model(tmp_path):
    with pytest.raises(WorldModelNotFoundError, match="world_model_path"):
        GafPolicy(_config(stage="refiner"))
    with pytest.raises(WorldModelNotFoundError, match=r"no model\.safetensors"):
        GafPolicy(_config(stage="refiner", world_model_path=str(tmp_path)))
    # a checkpoint of another GAF size (or version) is refused with the reason
    wm = GafPolicy(_config(stage="world_model"))
    from safetensors.torch import save_file

    state = {k: v for k, v in wm.state_dict().items() if not k.endswith("proj.bias")}
    (tmp_path / "other").mkdir()
    save_file(state, str(tmp_path / "other" / "model.safetensors"))
    wm.config._save_pretrained(tmp_path / "other")
    with pytest.raises(WorldModelNotFoundError, match="do not fit"):
        GafPolicy(_config(stage="refiner", world_model_path=str(tmp_path / "other")))


def test_refiner_stage_freezes_the_loaded_world_model(world_model_dir):
    wm = GafPolicy.from_pretrained(world_model_dir)
    policy = GafPolicy(_config(stage="refiner", world_model_path=str(world_model_dir)))
    for (n, a), (_, b) in zip(wm.gaf.state_dict().items(), policy.gaf.state_dict().items(), strict=True):
        assert torch.equal(a, b), n
    assert all(not p.requires_grad for p in policy.gaf.parameters())
    params = list(policy.get_optim_params())
    assert params and all(p.requires_grad for p in params)
    policy.train()
    assert not policy.gaf.training
    loss, info = policy.forward(syn.batch(2, SIZE, chunk=4))
    assert torch.isfinite(loss) and {"loss_D", "loss_eps", "loss_g"} <= set(info)
    loss.backward()
    assert all(p.grad is None for p in policy.gaf.parameters())


@pytest.mark.parametrize("use_world_model", [True, False])
def test_round_trip_gives_identical_actions(world_model_dir, tmp_path, use_world_model):
    torch.manual_seed(1)
    kw = dict(stage="refiner", use_world_model=use_world_model)
    if use_world_model:
        kw["world_model_path"] = str(world_model_dir)
    policy = GafPolicy(_config(**kw)).eval()
    assert (policy.gaf is not None) == use_world_model
    obs = syn.batch(2, SIZE, seed=3)
    policy.reset()
    a = torch.stack([policy.select_action(obs) for _ in range(4)], 1)
    policy.save_pretrained(tmp_path / "ckpt")
    # the world model's checkpoint is no longer needed: the refiner checkpoint carries the frozen GAF
    loaded = GafPolicy.from_pretrained(tmp_path / "ckpt")
    assert loaded.config.stage == "refiner" and loaded.config.use_world_model == use_world_model
    loaded.reset()
    b = torch.stack([loaded.select_action(obs) for _ in range(4)], 1)
    assert a.shape == (2, 4, 8)
    assert torch.equal(a, b)


def test_async_inference_runs_the_next_chunk_in_the_background(world_model_dir):
    policy = GafPolicy(_config(stage="refiner", world_model_path=str(world_model_dir), async_inference=True))
    policy.eval()
    obs = syn.batch(1, SIZE)
    acts = [policy.select_action(obs) for _ in range(10)]
    assert all(a.shape == (1, 8) and torch.isfinite(a).all() for a in acts)
    assert policy._executor is not None
    policy.reset()
    assert policy._pending is None and not policy._queue


def test_processor_keeps_standard_names_and_passes_calibration_through():
    cfg = _config(stage="world_model")
    GafPolicy(cfg)
    pre, post = make_gaf_pre_post_processors(cfg)
    names = [type(s).__name__ for s in pre.steps]
    assert names == [
        "RenameObservationsProcessorStep",
        "AddBatchDimensionProcessorStep",
        "DeviceProcessorStep",
        "NormalizerProcessorStep",
    ]
    assert "observation.calibration" not in pre.steps[-1].features
    obs = syn.batch(1, SIZE)
    obs = {k: v[0] for k, v in obs.items()}
    out = pre(obs)
    assert torch.equal(out["observation.calibration"].reshape(-1), obs["observation.calibration"])
    assert torch.equal(out["observation.images.wrist"][0], obs["observation.images.wrist"])
    act = torch.rand(1, 8)
    assert torch.equal(post(act), act)
    # the policy accepts the processed (partly unbatched) observation
    policy = GafPolicy(cfg).eval()
    assert policy.select_action(out).shape == (1, 8)


def test_gaf_renders_can_join_the_guidance(world_model_dir):
    policy = GafPolicy(
        _config(stage="refiner", world_model_path=str(world_model_dir), guidance_gaf_render=True)
    )
    assert policy.refiner.net.embed.in_channels == 10  # guidance RGB, mask, candidate points, GAF render
    loss, _ = policy.forward(syn.batch(2, SIZE, chunk=4))
    assert torch.isfinite(loss)
    chunk = policy.eval().predict_action_chunk(syn.batch(1, SIZE))
    assert chunk.shape == (1, 4, 8) and torch.isfinite(chunk).all()


def test_gaf_channel_is_the_current_render_and_the_real_wrist_image(world_model_dir, monkeypatch):
    """Issue 13 bug 5: the paper paints the guidance on GAF's current renders (and the real wrist image);
    the channel used to be the future render. ``guidance_gaf_time=future`` keeps the old behaviour."""
    torch.manual_seed(0)
    policy = GafPolicy(
        _config(stage="refiner", world_model_path=str(world_model_dir), guidance_gaf_render=True)
    ).eval()
    assert policy.config.guidance_gaf_time == "now" and policy.config.guidance_real_cameras == ["wrist"]
    batch = syn.batch(1, SIZE)
    inp = policy._refiner_inputs(batch)
    g = policy._gaussians(batch)
    with torch.no_grad():
        now = policy._gaf_renders(batch, inp, g)
        moved = dataclasses.replace(g[0], delta_means=g[0].delta_means + 0.05)  # a visible future motion
        now_moved = policy._gaf_renders(batch, inp, (moved, *g[1:]))
    cams = policy.config.input_cameras
    wrist = cams.index("wrist")
    static = [i for i in range(len(cams)) if i != wrist]
    assert torch.equal(now[:, wrist], inp.images[:, wrist])  # the real wrist image
    assert torch.equal(now[:, static], now_moved[:, static])  # current render: the motion does not show
    policy.config.guidance_gaf_time = "future"
    with torch.no_grad():
        fut = policy._gaf_renders(batch, inp, (moved, *g[1:]))
    assert not torch.equal(fut[:, static], now[:, static])
    with pytest.raises(ValueError, match="guidance_gaf_time"):
        _config(guidance_gaf_time="later")


def test_refiner_ema_trails_the_weights_and_samples(world_model_dir):
    torch.manual_seed(0)
    policy = GafPolicy(_config(stage="refiner", world_model_path=str(world_model_dir), refiner_ema_decay=0.9))
    assert policy.refiner_ema is not None and policy.sampling_refiner is policy.refiner_ema
    w0 = next(policy.refiner_ema.parameters()).clone()
    opt = torch.optim.SGD(policy.get_optim_params(), lr=0.5)
    policy.train()
    for seed in range(3):
        loss, _ = policy.forward(syn.batch(2, SIZE, chunk=4, seed=seed))
        opt.zero_grad()
        loss.backward()
        opt.step()
    w_train = next(policy.refiner.parameters())
    w_ema = next(policy.refiner_ema.parameters())
    assert int(policy.ema_updates) == 3
    assert not torch.equal(w_ema, w0) and not torch.equal(w_ema, w_train)  # it moved, and it trails
    assert not any(p.requires_grad for p in policy.refiner_ema.parameters())
    off = GafPolicy(_config(stage="refiner", world_model_path=str(world_model_dir), refiner_ema_decay=0.0))
    assert off.refiner_ema is None and off.sampling_refiner is off.refiner


def test_dataset_action_bounds_cover_the_datasets_chunks(tiny_png_dataset):
    from lerobot_policy_gaf.modeling_gaf import dataset_action_bounds

    from gafdata.reader import GafDataset
    from gafmodel.geometry import invert_transform, matrix_to_rotvec, pose_to_matrix

    low, high = dataset_action_bounds(tiny_png_dataset, 4)
    ds = GafDataset(tiny_png_dataset)
    st, ac = torch.from_numpy(ds.state).double(), torch.from_numpy(ds.action).double()
    rel = invert_transform(pose_to_matrix(st[:, :3], st[:, 3:7])) @ pose_to_matrix(ac[:, :3], ac[:, 3:7])
    v = torch.cat([rel[:, :3, 3], matrix_to_rotvec(rel[:, :3, :3])], -1)  # the s = 0 step of every chunk
    inside = (v >= torch.tensor(low, dtype=v.dtype)) & (v <= torch.tensor(high, dtype=v.dtype))
    assert float(inside.double().mean()) > 0.95
    assert all(h - lo >= 0.02 - 1e-9 for lo, h in zip(low[:3], high[:3], strict=True))


def test_gripper_token_trains_acts_and_carries_into_the_refiner(tmp_path):
    """``--policy.gripper_token=images+state``: the world-model loss has the token's terms, the init
    action reads the token (from the current state only), and a refiner adopts its world model's token."""
    torch.manual_seed(0)
    with pytest.raises(ValueError, match="gripper_token"):
        _config(stage="world_model", gripper_token="yes")
    policy = GafPolicy(_config(stage="world_model", gripper_token="images+state"))
    assert policy.gaf.gripper_head is not None
    loss, info = policy.forward(syn.batch(2, SIZE, time_steps=2))
    assert torch.isfinite(loss) and {"gripper_token", "gripper_mask"} <= set(info)
    loss.backward()
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in policy.gaf.gripper_head.parameters())
    policy.eval()
    with torch.no_grad():  # a token that moves the EE 10 cm along camera 1's x axis
        policy.gaf.gripper_head.mlp[-1].bias.copy_(torch.tensor([1.0, 0, 0, 0, 0, 0, 0]))
    obs = syn.batch(1, SIZE, seed=2)
    chunk = policy.predict_action_chunk(obs)
    lay = calibration_layout(policy.config.calibration_names)
    T_cam0_from_world = obs["observation.calibration"][0, lay["front_left"][1]].reshape(4, 4)
    x_cam0_in_world = T_cam0_from_world[0, :3]
    step = chunk[0, -1, :3] - obs["observation.state"][0, :3]
    assert torch.allclose(step, 0.1 * x_cam0_in_world, atol=2e-3)
    policy.save_pretrained(tmp_path / "wm")
    refiner = GafPolicy(_config(stage="refiner", world_model_path=str(tmp_path / "wm")))
    assert refiner.config.gripper_token == "images+state" and refiner.gaf.gripper_head is not None
    assert torch.equal(refiner.gaf.gripper_head.mlp[-1].bias, policy.gaf.gripper_head.mlp[-1].bias)


@pytest.mark.parametrize("token", ["images+state", "images"])
def test_the_init_action_turns_the_token_about_the_end_effector_for_either_kind(token):
    """The token's motion pivots at the end effector, as where it was fitted (``GaussianActionField.predict``).
    The images-only policy once got no end-effector pose at rollout, so its motion turned about camera 1's
    origin: a 0.05 rad turn then moved the hand by centimetres it never commanded."""
    torch.manual_seed(0)
    policy = GafPolicy(_config(stage="world_model", gripper_token=token)).eval()
    with torch.no_grad():  # 10 cm along camera 1's x and a 0.05 rad turn about its z, about the EE
        policy.gaf.gripper_head.mlp[-1].bias.copy_(torch.tensor([1.0, 0, 0, 0, 0, 0.5, 0]))
    obs = syn.batch(1, SIZE, seed=2)
    chunk = policy.predict_action_chunk(obs)
    lay = calibration_layout(policy.config.calibration_names)
    T_cam0_from_world = obs["observation.calibration"][0, lay["front_left"][1]].reshape(4, 4)
    step = chunk[0, -1, :3] - obs["observation.state"][0, :3]
    assert torch.allclose(step, 0.1 * T_cam0_from_world[0, :3], atol=2e-3)
