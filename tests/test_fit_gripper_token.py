"""gaf.token_fit (scripts/fit_gripper_token.py): the token is fitted on frozen decoder tokens and
generalises to a held-out episode of a motion that is a function of the end-effector state."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch
from lerobot_policy_gaf import GafPolicy
from test_policy_gaf import _config
from test_world_model import small_config

import gaf.token_fit as fit_gripper_token
from gafmodel.world_model import GaussianActionField


def _dataset(out: Path, episodes: int = 4, length: int = 12, size: int = 32) -> Path:
    """Two static cameras looking at the EE, which moves 2 cm per frame along x from its own start."""
    from gafdata.geometry import intrinsics, make_transform
    from gafdata.writer import CameraSpec, FramePairWriter

    cams = [CameraSpec("front_left", "static", size, size), CameraSpec("front_right", "static", size, size)]
    rng = np.random.default_rng(0)
    with FramePairWriter.create(out, fps=10, cameras=cams, source={"kind": "test"}, masks=False) as w:
        for ep in range(episodes):
            for f in range(length):
                images = {c.name: rng.integers(0, 255, (size, size, 3), dtype=np.uint8) for c in cams}
                K = {c.name: intrinsics(40.0, 40.0, size / 2 - 0.5, size / 2 - 0.5) for c in cams}
                T = {c.name: make_transform(np.eye(3), [0.1 * i - 0.3, 0.0, 1.0]) for i, c in enumerate(cams)}
                state = np.array([0.3 + 0.02 * f + 0.005 * ep, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 1.0])
                w.add_frame(task="t", images=images, K=K, T_cam_from_world=T, state=state, action=state.copy())
            w.save_episode()
    return out


def _checkpoint(tmp_path: Path) -> tuple[GaussianActionField, Path]:
    """A small untrained ``images+state`` world model and its saved checkpoint."""
    torch.manual_seed(0)
    model = GaussianActionField(small_config(gripper_token="images+state"))
    ckpt = tmp_path / "model.pt"
    torch.save({"config": model.config.to_dict(), "state_dict": model.state_dict()}, ckpt)
    return model, ckpt


def test_fitting_the_token_beats_holding_still_on_a_held_out_episode(tmp_path: Path) -> None:
    data = _dataset(tmp_path / "ds")
    model, ckpt = _checkpoint(tmp_path)
    args = ["--checkpoint", str(ckpt), "--dataset", str(data), "--val-episodes", "1", "--steps", "300",
            "--batch-size", "16", "--out", str(tmp_path / "fit.pt")]  # fmt: skip
    out = fit_gripper_token.main(args)
    before, after = out["before"], out["after"]
    assert before["held_out_mm"] > 0.9 * before["held_out_hold_mm"]  # an untrained token does not move
    assert after["held_out_mm"] < 0.3 * after["held_out_hold_mm"]
    assert after["held_out_opening_error"] < 0.05  # the opening stays at 1 in these episodes
    fitted = torch.load(tmp_path / "fit.pt", weights_only=True)["state_dict"]
    changed = [k for k in fitted if not torch.equal(fitted[k], model.state_dict()[k])]
    assert changed and all(k.startswith("gripper_head.") for k in changed)


def test_a_separate_held_out_dataset_trains_on_every_episode_of_the_other(tmp_path: Path) -> None:
    """``--val-dataset``: all episodes of ``--dataset`` train; the held-out ones come from the other."""
    train, held = _dataset(tmp_path / "train", episodes=3), _dataset(tmp_path / "held", episodes=2)
    _, ckpt = _checkpoint(tmp_path)
    args = ["--checkpoint", str(ckpt), "--dataset", str(train), "--val-dataset", str(held), "--val-episodes", "1",
            "--steps", "300", "--batch-size", "16", "--out", str(tmp_path / "fit.pt")]  # fmt: skip
    out = fit_gripper_token.main(args)
    assert out["after"]["held_out_mm"] < 0.3 * out["after"]["held_out_hold_mm"]
    # 3 training episodes against 1 held-out episode, all of the same length
    assert out["n_train"] == 3 * out["n_held_out"]
    # Every episode of the held-out dataset may be held out (it trains nothing); more than it has may not.
    whole = fit_gripper_token.main([*args[:7], "2", "--steps", "1", "--out", str(tmp_path / "fit2.pt")])
    assert whole["n_held_out"] == 2 * out["n_held_out"] and whole["n_train"] == out["n_train"]
    with pytest.raises(SystemExit, match="has 2 episodes; need at least --val-episodes 3"):
        fit_gripper_token.main([*args[:7], "3", "--steps", "1", "--out", str(tmp_path / "fit3.pt")])


def test_the_images_only_ablation_fits_a_fresh_head_without_state(tmp_path: Path) -> None:
    """``--gripper-token images``: the same frozen network, a new head that reads no end-effector state
    (the motion here is the same in every pair, so the images-only head can learn it too)."""
    data = _dataset(tmp_path / "ds")
    model, ckpt = _checkpoint(tmp_path)
    args = ["--checkpoint", str(ckpt), "--dataset", str(data), "--val-episodes", "1", "--steps", "300",
            "--batch-size", "16", "--gripper-token", "images", "--out", str(tmp_path / "fit.pt")]  # fmt: skip
    out = fit_gripper_token.main(args)
    assert out["after"]["held_out_mm"] < 0.3 * out["after"]["held_out_hold_mm"]
    fitted = torch.load(tmp_path / "fit.pt", weights_only=True)
    assert fitted["config"]["gripper_token"] == "images"
    assert not any(k.startswith("gripper_head.state_embed") for k in fitted["state_dict"])
    backbone = [k for k in fitted["state_dict"] if k.startswith("backbone.")]
    assert backbone and all(torch.equal(fitted["state_dict"][k], model.state_dict()[k]) for k in backbone)


def test_into_policy_takes_the_fitted_model_and_its_token_kind(tmp_path) -> None:
    """An images-only token fitted for a refiner trained beside the state-fed one: the saved policy
    carries the new world model, says ``gripper_token=images`` and keeps its refiner's weights."""
    torch.manual_seed(0)
    wm = GafPolicy(_config(stage="world_model", gripper_token="images+state"))
    wm.save_pretrained(tmp_path / "wm")
    refiner = GafPolicy(_config(stage="refiner", world_model_path=str(tmp_path / "wm")))
    refiner.save_pretrained(tmp_path / "rf")
    fitted = GaussianActionField(dataclasses.replace(wm.gaf.config, gripper_token="images"))
    with torch.no_grad():
        fitted.gripper_head.mlp[-1].bias.fill_(0.25)
    fit_gripper_token.into_policy(fitted, tmp_path / "rf", tmp_path / "out")
    out = GafPolicy.from_pretrained(tmp_path / "out")
    assert out.config.gripper_token == "images" and out.gaf.gripper_head.state_embed is None
    assert torch.equal(out.gaf.gripper_head.mlp[-1].bias, fitted.gripper_head.mlp[-1].bias)
    for a, b in zip(out.refiner.parameters(), refiner.refiner.parameters(), strict=True):
        assert torch.equal(a, b)


def test_into_policy_refuses_a_different_network_in_one_line(tmp_path) -> None:
    torch.manual_seed(0)
    wm = GafPolicy(_config(stage="world_model"))
    wm.save_pretrained(tmp_path / "wm")
    other = GaussianActionField(dataclasses.replace(wm.gaf.config, dec_depth=wm.gaf.config.dec_depth + 1))
    with pytest.raises(SystemExit, match="does not match the checkpoint's"):
        fit_gripper_token.into_policy(other, tmp_path / "wm", tmp_path / "out")
    assert not (tmp_path / "out").exists()


def _wrist_dataset(out: Path, episodes: int = 6, length: int = 12, size: int = 32) -> Path:
    """The EE moves 2 cm per frame along +x in even episodes and -x in odd ones, from the same start; the
    static cameras see noise, and only the wrist camera says which way (bright: +x, dark: -x)."""
    from gafdata.geometry import intrinsics, make_transform
    from gafdata.writer import CameraSpec, FramePairWriter

    cams = [CameraSpec("front_left", "static", size, size), CameraSpec("front_right", "static", size, size),
            CameraSpec("wrist", "wrist", size, size)]  # fmt: skip
    rng = np.random.default_rng(0)
    with FramePairWriter.create(out, fps=10, cameras=cams, source={"kind": "test"}, masks=False) as w:
        for ep in range(episodes):
            sign = 1.0 if ep % 2 == 0 else -1.0
            for f in range(length):
                images = {c.name: rng.integers(0, 255, (size, size, 3), dtype=np.uint8) for c in cams[:2]}
                level = 220 if sign > 0 else 35
                images["wrist"] = np.clip(rng.normal(level, 10, (size, size, 3)), 0, 255).astype(np.uint8)
                K = {c.name: intrinsics(40.0, 40.0, size / 2 - 0.5, size / 2 - 0.5) for c in cams}
                T = {c.name: make_transform(np.eye(3), [0.1 * i - 0.3, 0.0, 1.0]) for i, c in enumerate(cams)}
                state = np.array([0.4 + sign * 0.02 * f, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 1.0])
                w.add_frame(task="t", images=images, K=K, T_cam_from_world=T, state=state, action=state.copy())
            w.save_episode()
    return out


def test_token_cameras_let_an_images_only_token_read_where_to_go(tmp_path: Path) -> None:
    """``--token-cameras wrist``: with the wrist camera the images-only token learns each held-out
    episode's direction; on the static cameras alone it cannot (they carry no sign of it)."""
    data = _wrist_dataset(tmp_path / "ds")
    _, ckpt = _checkpoint(tmp_path)
    base = ["--checkpoint", str(ckpt), "--dataset", str(data), "--val-episodes", "2", "--steps", "300",
            "--batch-size", "16", "--gripper-token", "images"]  # fmt: skip
    blind = fit_gripper_token.main([*base, "--out", str(tmp_path / "blind.pt")])["after"]
    seeing = fit_gripper_token.main([*base, "--token-cameras", "wrist", "--out", str(tmp_path / "wrist.pt")])
    after = seeing["after"]
    assert blind["held_out_mm"] > 0.7 * blind["held_out_hold_mm"]
    assert after["held_out_mm"] < 0.3 * after["held_out_hold_mm"]
    assert after["held_out_first_mm"] < 0.3 * after["held_out_first_hold_mm"]  # at frame 0 as well
    fitted = torch.load(tmp_path / "wrist.pt", weights_only=True)
    assert fitted["config"]["token_cameras"] == ["wrist"]
    with pytest.raises(SystemExit, match="lacks the token cameras"):
        fit_gripper_token.main([*base, "--token-cameras", "top", "--out", str(tmp_path / "x.pt")])


def test_into_policy_carries_the_token_cameras_and_the_policy_reads_them(tmp_path) -> None:
    """A token fitted on the wrist camera, put into a refiner: the saved policy names the token camera,
    and its init action changes with the wrist image alone."""
    import test_policy_gaf as tp

    torch.manual_seed(0)
    wm = GafPolicy(_config(stage="world_model", gripper_token="images"))
    wm.save_pretrained(tmp_path / "wm")
    refiner = GafPolicy(_config(stage="refiner", world_model_path=str(tmp_path / "wm")))
    refiner.save_pretrained(tmp_path / "rf")
    fitted = GaussianActionField(dataclasses.replace(wm.gaf.config, token_cameras=("wrist",)))
    fitted.load_state_dict(wm.gaf.state_dict(), strict=False)
    with torch.no_grad():
        fitted.gripper_head.mlp[-1].weight.normal_(0.0, 0.5)
    fit_gripper_token.into_policy(fitted, tmp_path / "rf", tmp_path / "out")
    out = GafPolicy.from_pretrained(tmp_path / "out")
    assert out.config.token_cameras == ["wrist"] and "wrist" in out.config.used_cameras()
    out.eval()
    obs = tp.syn.batch(1, tp.SIZE, seed=2)
    other = dict(obs, **{"observation.images.wrist": 1.0 - obs["observation.images.wrist"]})
    with torch.no_grad():
        a, b = out._gaussians(obs)[0], out._gaussians(other)[0]
    assert torch.equal(a.means, b.means)
    assert float((a.gripper_motion - b.gripper_motion).abs().max()) > 1e-5  # exactly 0 if ignored
    # a refiner trained on that world model adopts its token cameras
    wm2 = GafPolicy(_config(stage="world_model", gripper_token="images", token_cameras=["wrist"]))
    loss, _ = wm2.forward(tp.syn.batch(2, tp.SIZE, time_steps=2))  # the world-model stage trains with it
    assert torch.isfinite(loss)
    wm2.save_pretrained(tmp_path / "wm2")
    rf2 = GafPolicy(_config(stage="refiner", world_model_path=str(tmp_path / "wm2")))
    assert rf2.config.token_cameras == ["wrist"]


def test_a_lerobot_train_checkpoint_folder_is_fitted_like_a_model_file(tmp_path) -> None:
    """``--checkpoint`` takes a GAF policy folder (what ``lerobot-train`` writes) as well as a ``model.pt``;
    a missing path is one line."""
    torch.manual_seed(0)
    wm = GafPolicy(_config(stage="world_model", gripper_token="images+state"))
    wm.save_pretrained(tmp_path / "wm")
    data = _dataset(tmp_path / "ds")
    args = ["--checkpoint", str(tmp_path / "wm"), "--dataset", str(data), "--val-episodes", "1", "--steps", "100",
            "--batch-size", "16", "--out", str(tmp_path / "fit.pt")]  # fmt: skip
    out = fit_gripper_token.main(args)
    assert out["after"]["held_out_mm"] < 0.5 * out["after"]["held_out_hold_mm"]
    fitted = torch.load(tmp_path / "fit.pt", weights_only=True)
    assert fitted["config"] == wm.gaf.config.to_dict()
    with pytest.raises(SystemExit, match="no such file"):
        fit_gripper_token.main([*args[:1], str(tmp_path / "missing.pt"), *args[2:]])


def test_the_fit_writes_into_folders_that_do_not_exist_yet(tmp_path: Path) -> None:
    data = _dataset(tmp_path / "ds", episodes=2, length=10)
    _, ckpt = _checkpoint(tmp_path)
    out, js = tmp_path / "new" / "token" / "model.pt", tmp_path / "other" / "fit.json"
    args = ["--checkpoint", str(ckpt), "--dataset", str(data), "--val-episodes", "1", "--steps", "2",
            "--out", str(out), "--json", str(js)]  # fmt: skip
    fit_gripper_token.main(args)
    assert out.is_file() and js.is_file()
