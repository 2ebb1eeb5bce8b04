"""Push/pull of frame-pair datasets and policy checkpoints, through the real ``huggingface_hub`` client
talking HTTP to the local Hub in ``tests/hub_server.py`` (Xet disabled: the server speaks LFS)."""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))

from hub_server import hub_environment
from lerobot_source import convert_argv, shared_conversion

TOKEN = "hf_gafTestToken0123456789abcdef"


def cli(argv: list[str], capsys) -> tuple[int, str, str]:
    from gaf.cli import main

    capsys.readouterr()
    rc = main(argv)
    cap = capsys.readouterr()
    # Keep what gafdata itself prints; drop the Hub client's and LeRobot's progress bars.
    err = "".join(ln + "\n" for ln in cap.err.splitlines() if ln.startswith("gafdata"))
    return rc, cap.out, err


def tree_digest(root: Path) -> dict[str, str]:
    return {
        p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    rec, cams, _ = shared_conversion(tmp_path_factory)
    return rec, cams


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    """A frame-pair dataset converted from a joint-space LeRobot dataset (with masks)."""
    return shared_conversion(tmp_path_factory)[2]


@pytest.fixture()
def hub(tmp_path):
    with hub_environment(tmp_path / "cache", token=TOKEN) as server:
        yield server


@pytest.mark.slow
def test_dataset_round_trip(dataset, hub, tmp_path, capsys, caplog):
    """convert -> push -> pull into another folder: the same files and the same values."""
    from gafdata.reader import GafDataset

    before = tree_digest(dataset)
    caplog.set_level("DEBUG")
    rc, out, err = cli(["-v", "push", str(dataset), "--repo-id", "tester/panda-pairs"], capsys)
    assert rc == 0, err
    assert tree_digest(dataset) == before  # pushing only reads the dataset
    remote = hub.files("dataset", "tester/panda-pairs")
    assert {"README.md", "media/contact_sheet.png", "meta/gaf.json", "meta/info.json"} <= set(remote)
    assert hub.repos[("dataset", "tester/panda-pairs")].tags.keys() == {"v3.0"}  # LeRobot's version tag
    # The token reached the server but no output, log record or card.
    assert all(
        authed for method, path, authed in hub.requests if method == "POST" and path.startswith("/api/")
    )
    logs = out + err + "\n".join(r.getMessage() for r in caplog.records)
    assert TOKEN not in logs and TOKEN not in remote["README.md"].decode()

    pulled = tmp_path / "pulled"
    rc, out, err = cli(["pull", "tester/panda-pairs", "--out", str(pulled)], capsys)
    assert rc == 0, err
    got = tree_digest(pulled)
    assert set(got) - set(before) == {"README.md", "media/contact_sheet.png"}
    assert {k: got[k] for k in before} == before  # every file byte for byte
    a, b = GafDataset(dataset), GafDataset(pulled)
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    as_lerobot = LeRobotDataset("tester/panda-pairs", root=tmp_path / "via_lerobot")  # finds the v3.0 tag
    assert as_lerobot.num_frames == a.num_frames and as_lerobot.num_episodes == len(a.episodes)
    assert a.meta.to_json() == b.meta.to_json()
    for col in ("state", "action", "calibration", "timestamp", "episode_index", "frame_index"):
        np.testing.assert_array_equal(getattr(a, col), getattr(b, col))
    rows = np.arange(a.num_frames)
    for cam in a.camera_names:
        np.testing.assert_array_equal(a.images(cam, rows), b.images(cam, rows))


@pytest.mark.slow
def test_cli_in_a_fresh_process_reads_hf_endpoint_and_hf_token(dataset, hub, tmp_path):
    """`gafdata push`/`pull` as users run them: the client finds the Hub and the token in the environment."""
    import os
    import subprocess

    env = dict(os.environ)  # HF_ENDPOINT, HF_TOKEN, HF_HUB_DISABLE_XET, HF_HOME set by hub_environment
    assert env["HF_ENDPOINT"] == hub.url and env["HF_TOKEN"] == TOKEN and "HF_HUB_OFFLINE" not in env
    run = [sys.executable, "-m", "gaf.cli", "-v"]
    push = subprocess.run([*run, "push", str(dataset), "--repo-id", "tester/from-env"], env=env,
                          capture_output=True, text=True, timeout=300)  # fmt: skip
    assert push.returncode == 0, push.stderr
    pull = subprocess.run([*run, "pull", "tester/from-env", "--out", str(tmp_path / "p")], env=env,
                          capture_output=True, text=True, timeout=300)  # fmt: skip
    assert pull.returncode == 0, pull.stderr
    assert TOKEN not in push.stdout + push.stderr + pull.stdout + pull.stderr
    got, want = tree_digest(tmp_path / "p"), tree_digest(dataset)
    assert {k: got[k] for k in want} == want


@pytest.mark.slow
def test_interrupted_push_then_retry(dataset, hub, tmp_path, capsys):
    """A push whose commit request dies halfway: one clear line, local data untouched, nothing committed;
    the same command again completes (the LFS files uploaded the first time are not sent twice)."""
    before = tree_digest(dataset)
    hub.fail("POST", r"/api/datasets/tester/flaky/commit/")
    rc, _, err = cli(["push", str(dataset), "--repo-id", "tester/flaky"], capsys)
    assert rc == 1
    line = err.strip()
    assert "\n" not in line and line.startswith("gafdata push: error: push to tester/flaky failed"), err
    assert "nothing was committed" in line and "run the same `gafdata push` again" in line
    assert tree_digest(dataset) == before
    repo = hub.repos[("dataset", "tester/flaky")]
    assert hub.files("dataset", "tester/flaky") == {} and len(repo.commits) == 1  # only the initial commit
    uploads = sum(1 for m, p, _ in hub.requests if m == "PUT")
    assert uploads > 0

    rc, _, err = cli(["push", str(dataset), "--repo-id", "tester/flaky"], capsys)
    assert rc == 0, err
    assert sum(1 for m, p, _ in hub.requests if m == "PUT") == uploads  # nothing uploaded twice
    pulled = tmp_path / "pulled"
    rc, _, err = cli(["pull", "tester/flaky", "--out", str(pulled)], capsys)
    assert rc == 0, err
    got = tree_digest(pulled)
    assert {k: got[k] for k in before} == before


@pytest.mark.slow
def test_lfs_upload_dropped_halfway_is_retried(dataset, hub, capsys):
    hub.fail("PUT", r"^/_lfs/")
    rc, _, err = cli(["push", str(dataset), "--repo-id", "tester/retried"], capsys)
    assert rc == 0, err
    assert "meta/gaf.json" in hub.files("dataset", "tester/retried")


@pytest.mark.slow
def test_branch_revision_and_pull_errors(dataset, hub, tmp_path, capsys):
    from gaf.hub import pull_dataset, push_dataset

    push_dataset(dataset, "tester/branchy", branch="v1")
    with pytest.raises(Exception, match="revision not found"):
        pull_dataset("tester/branchy", tmp_path / "x", revision="nope")
    assert not (tmp_path / "x").exists() and not (tmp_path / ".x.pull-partial").exists()
    assert (pull_dataset("tester/branchy", tmp_path / "v1", revision="v1") / "meta" / "gaf.json").is_file()
    rc, _, err = cli(["pull", "tester/missing", "--out", str(tmp_path / "m")], capsys)
    assert rc == 1 and "repository not found" in err and err.count("\n") == 1
    rc, _, err = cli(["pull", "tester/branchy", "--out", str(tmp_path / "v1")], capsys)
    assert rc == 1 and "already exists" in err


@pytest.mark.slow
def test_plain_lerobot_repo_converts_by_repo_id_and_is_no_gaf_dataset(source, dataset, hub, tmp_path, capsys):
    """A plain LeRobot dataset on the Hub: `pull` says to convert it; `convert USER/NAME` does."""
    from huggingface_hub import HfApi

    from gafdata.reader import GafDataset

    rec, cams = source
    api = HfApi()
    api.create_repo("tester/panda-joints", repo_type="dataset")
    api.upload_folder(repo_id="tester/panda-joints", folder_path=str(rec.root), repo_type="dataset")
    api.create_tag("tester/panda-joints", tag="v3.0", repo_type="dataset")
    rc, _, err = cli(["pull", "tester/panda-joints", "--out", str(tmp_path / "p")], capsys)
    assert rc == 1 and "without the gaf profile" in err and "gafdata convert tester/panda-joints" in err
    assert not (tmp_path / "p").exists()
    out = tmp_path / "from_hub"
    rc, _, err = cli(convert_argv("tester/panda-joints", out, cams), capsys)
    assert rc == 0, err
    a, b = GafDataset(dataset), GafDataset(out)
    np.testing.assert_array_equal(a.state, b.state)
    np.testing.assert_array_equal(a.calibration, b.calibration)
    np.testing.assert_array_equal(a.masks("wrist", [0, 5]), b.masks("wrist", [0, 5]))
    assert b.meta.source["repo_id"] == "tester/panda-joints"


@pytest.mark.slow
def test_bad_token_is_reported_without_the_token(dataset, hub, monkeypatch, capsys):
    monkeypatch.setenv("HF_TOKEN", "hf_wrongWrongWrong000000000000")
    rc, out, err = cli(["push", str(dataset), "--repo-id", "tester/denied"], capsys)
    assert rc == 1 and "refused the credentials (HTTP 401)" in err and "HF_TOKEN" in err
    assert "hf_wrongWrongWrong" not in out + err


@pytest.mark.slow
def test_private_repo_needs_the_token(dataset, hub, monkeypatch, tmp_path, capsys):
    rc, _, err = cli(["push", str(dataset), "--repo-id", "tester/secret", "--private"], capsys)
    assert rc == 0, err
    assert hub.repos[("dataset", "tester/secret")].private
    monkeypatch.delenv("HF_TOKEN")
    rc, _, err = cli(["pull", "tester/secret", "--out", str(tmp_path / "s")], capsys)
    assert rc == 1 and "repository not found" in err and "or private: set HF_TOKEN" in err
    monkeypatch.setenv("HF_TOKEN", TOKEN)
    rc, _, err = cli(["pull", "tester/secret", "--out", str(tmp_path / "s")], capsys)
    assert rc == 0, err


def _tiny_policy():
    """A small real LeRobot policy (ACT, state-only, random weights): nothing downloaded."""
    import torch
    from lerobot.configs.types import FeatureType, PolicyFeature
    from lerobot.policies.act.configuration_act import ACTConfig
    from lerobot.policies.act.modeling_act import ACTPolicy

    torch.manual_seed(0)
    cfg = ACTConfig(
        input_features={
            "observation.state": PolicyFeature(type=FeatureType.STATE, shape=(8,)),
            "observation.environment_state": PolicyFeature(type=FeatureType.ENV, shape=(4,)),
        },
        output_features={"action": PolicyFeature(type=FeatureType.ACTION, shape=(8,))},
        dim_model=16,
        n_heads=2,
        dim_feedforward=32,
        n_encoder_layers=1,
        n_decoder_layers=1,
        chunk_size=4,
        n_action_steps=4,
        use_vae=False,
        device="cpu",
        pretrained_backbone_weights=None,
        push_to_hub=False,
    )
    return ACTPolicy(cfg).eval(), ACTPolicy


@pytest.mark.slow
def test_checkpoint_round_trip(hub, tmp_path, capsys):
    """push-model, then from_pretrained by repo id: the same outputs on the same batch."""
    import torch

    policy, cls = _tiny_policy()
    ckpt = tmp_path / "outputs" / "train" / "run" / "checkpoints" / "last" / "pretrained_model"
    policy.save_pretrained(ckpt)
    (ckpt / "train_config.json").write_text(
        json.dumps({"dataset": {"repo_id": "tester/panda-pairs"}, "steps": 1234, "batch_size": 8, "seed": 1})
    )
    metrics = tmp_path / "eval_info.json"
    metrics.write_text(json.dumps({"overall": {"pc_success": 62.5, "n_episodes": 8}, "psnr": 24.1}))
    rc, _, err = cli(
        [
            "push-model",
            str(tmp_path / "outputs" / "train" / "run"),
            "--repo-id",
            "tester/act-tiny",
            "--metrics",
            str(metrics),
        ],
        capsys,
    )
    assert rc == 0, err
    files = hub.files("model", "tester/act-tiny")
    assert {"config.json", "model.safetensors", "train_config.json", "README.md"} <= set(files)
    card = files["README.md"].decode()
    assert "62.5 %" in card and "1234" in card and "24.1" in card and TOKEN not in card

    loaded = cls.from_pretrained("tester/act-tiny")
    batch = {"observation.state": torch.randn(3, 8), "observation.environment_state": torch.randn(3, 4)}
    with torch.no_grad():
        want = policy.predict_action_chunk(batch)
        got = loaded.predict_action_chunk(batch)
    torch.testing.assert_close(got, want, rtol=0, atol=0)
    for k, v in policy.state_dict().items():
        torch.testing.assert_close(loaded.state_dict()[k], v, rtol=0, atol=0)


@pytest.mark.slow
def test_gaf_checkpoint_round_trip(hub, tmp_path, capsys):
    """The same for the GAF policy itself (world-model stage, tiny preset, synthetic batch)."""
    import torch

    gaf = pytest.importorskip("lerobot_policy_gaf")
    import _gaf_synthetic as syn

    size = 32
    inp, out, names = syn.features(size)
    torch.manual_seed(0)
    cfg = gaf.GafConfig(input_features=inp, output_features=out, calibration_names=names, device="cpu",
                        lpips_weight=0.0, n_action_steps=4, dt_frames=4, stage="world_model")  # fmt: skip
    policy = gaf.GafPolicy(cfg).eval()
    policy.save_pretrained(tmp_path / "pretrained_model")
    rc, _, err = cli(
        ["push-model", str(tmp_path / "pretrained_model"), "--repo-id", "tester/gaf-tiny"], capsys
    )
    assert rc == 0, err
    assert "| policy type | `gaf` |" in hub.files("model", "tester/gaf-tiny")["README.md"].decode()
    loaded = gaf.GafPolicy.from_pretrained("tester/gaf-tiny").eval()
    batch = syn.batch(1, size, seed=3)  # one sample: a tiny GAF forward still takes ~1-5 s on 2 CPU cores
    torch.testing.assert_close(
        loaded.predict_action_chunk(batch), policy.predict_action_chunk(batch), rtol=0, atol=0
    )


@pytest.mark.slow
def test_policy_model_card_for_the_lerobot_push():
    """What a policy's generate_model_card override returns for `lerobot-train --policy.push_to_hub`."""
    from lerobot_policy_gaf.model_card import policy_model_card

    policy, _ = _tiny_policy()
    card = policy_model_card(policy, repo_id="tester/act-tiny", metrics={"lpips": 0.2})
    n = sum(p.numel() for p in policy.parameters())
    assert f"| parameters | {n:,} |" in card.text and "| policy type | `act` |" in card.text
    assert "| `dim_model` | `16` |" in card.text and "| LPIPS | 0.2 |" in card.text
    assert {"lerobot", "gaf", "act"} <= set(card.data.to_dict()["tags"])


@pytest.mark.slow
def test_push_rejects_what_is_no_frame_pair_dataset(source, tmp_path, capsys):
    rec, _ = source
    rc, _, err = cli(["push", str(rec.root), "--repo-id", "tester/x"], capsys)
    assert rc == 1 and "meta/gaf.json" in err and err.count("\n") == 1
    rc, _, err = cli(["push", str(rec.root), "--repo-id", "not a repo"], capsys)
    assert rc == 1 and "use USER/NAME" in err
    rc, _, err = cli(["push-model", str(tmp_path), "--repo-id", "tester/x"], capsys)
    assert rc == 1 and "no config.json" in err
