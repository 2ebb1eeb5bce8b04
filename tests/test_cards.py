"""Dataset and model cards: the YAML header parses with huggingface_hub's card classes, the body carries
the real numbers."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gafdata.geometry import make_transform

LENGTHS = (7, 5, 9)
DT = 3


@pytest.fixture(scope="module")
def small_dataset(tmp_path_factory) -> Path:
    from gafdata.writer import CameraSpec, FramePairWriter

    out = tmp_path_factory.mktemp("cards") / "small_pairs"
    cams = [CameraSpec("front", "static", 32, 24), CameraSpec("hand", "wrist", 16, 12)]
    K = {
        "front": np.array([[30.0, 0, 15.5], [0, 30, 11.5], [0, 0, 1]]),
        "hand": np.array([[15.0, 0, 7.5], [0, 15, 5.5], [0, 0, 1]]),
    }
    T = make_transform(np.eye(3), [0.0, 0.0, 1.0])
    src = {"kind": "lerobot", "inputs": ["lerobot/example"], "episodes": [0, 1, 2]}
    with FramePairWriter.create(
        out,
        fps=10,
        cameras=cams,
        source=src,
        dt_frames=DT,
        video=False,
        static_calibration={"front": (K["front"], T)},
    ) as w:
        for e, n in enumerate(LENGTHS):
            for f in range(n):
                pose = [0.01 * f, 0, 0.3, 0, 0, 0, 1, 0.5]
                w.add_frame(
                    images={
                        "front": np.full((24, 32, 3), 10 * f, np.uint8),
                        "hand": np.full((12, 16, 3), 5 * f, np.uint8),
                    },
                    K=K,
                    T_cam_from_world={"front": T, "hand": T},
                    state=pose,
                    action=pose,
                    task=["open the drawer", "close the drawer"][e % 2],
                )
            w.save_episode()
    return out


@pytest.mark.slow
def test_dataset_card_header_and_numbers(small_dataset):
    from huggingface_hub import DatasetCard

    from gaf.cards import render_dataset_card

    text = render_dataset_card(small_dataset, "tester/small-pairs", image_path="media/contact_sheet.png")
    card = DatasetCard(text)
    meta = card.data.to_dict()
    assert meta["license"] == "apache-2.0"
    assert meta["task_categories"] == ["robotics"]
    assert {"lerobot", "gaf"} <= set(meta["tags"])
    assert meta["size_categories"] == ["n<1K"]
    assert meta["configs"][0]["data_files"] == "data/*/*.parquet"
    body = card.text
    pairs = sum(n - DT for n in LENGTHS)  # 12: a pair never crosses an episode
    for row in (
        f"| episodes | {len(LENGTHS)} |",
        f"| frames | {sum(LENGTHS)} |",
        f"| pairs (t, t + Δt) | {pairs} |",
        "| fps | 10 |",
        f"| Δt | {DT} frames = 0.3 s |",
        "| episode length | 5 to 9 frames |",
        "| `front` | static | 32 x 24 | fixed",
        "| `hand` | wrist | 16 x 12 | per frame",
        "- open the drawer",
        "- close the drawer",
        "**lerobot**",
        "`lerobot/example`",
        "![Contact sheet",
        "(media/contact_sheet.png)",
        "gafdata pull tester/small-pairs",
        f"print(len(pairs))  # {pairs}",
    ):
        assert row in body, row


@pytest.mark.slow
def test_dataset_card_pairs_match_the_reader(small_dataset):
    from gaf.cards import dataset_card_context
    from gafdata.pairs import FramePairs

    ctx = dataset_card_context(small_dataset, "tester/x")
    assert ctx["pairs"] == len(FramePairs(small_dataset, cameras=["front"]))
    assert ctx["pairs_args"] == ", cameras=['front']"  # the card's snippet names cameras of one size


def test_model_card_header_and_numbers():
    from huggingface_hub import ModelCard
    from lerobot_policy_gaf.model_card import render_model_card

    config = {
        "type": "gaf",
        "image_size": 128,
        "n_refiner_layers": 4,
        "diffusion_steps": 50,
        "device": "cuda",
        "input_features": {"observation.images.front": {"type": "VISUAL", "shape": [3, 128, 128]}},
    }
    train = {"dataset": {"repo_id": "tester/small-pairs"}, "steps": 20000, "batch_size": 16, "seed": 7}
    metrics = {
        "psnr": 25.31,
        "ssim": 0.8123,
        "lpips": 0.1042,
        "tasks": {"push_button": {"pc_success": 80.0, "n_episodes": 20}},
    }
    card = ModelCard(
        render_model_card(config, train, "tester/gaf-small", metrics=metrics, num_parameters=123456)
    )
    meta = card.data.to_dict()
    assert meta["library_name"] == "lerobot" and meta["pipeline_tag"] == "robotics"
    assert {"lerobot", "gaf", "robotics"} <= set(meta["tags"])
    assert meta["datasets"] == ["tester/small-pairs"] and meta["license"] == "apache-2.0"
    body = card.text
    for row in (
        "| policy type | `gaf` |",
        "| parameters | 123,456 |",
        "| `n_refiner_layers` | `4` |",
        "| steps | 20000 |",
        "| batch size | 16 |",
        "| PSNR (dB) | 25.31 |",
        "| SSIM | 0.8123 |",
        "| LPIPS | 0.1042 |",
        "| push_button: success rate | 80 % (20 episodes) |",
        "Gaussian Action Field",
        "--policy.path=tester/gaf-small",
    ):
        assert row in body, row
    assert "cuda" not in body  # run settings are not architecture


def test_model_card_from_lerobot_eval_and_without_results():
    from huggingface_hub import ModelCard
    from lerobot_policy_gaf.model_card import normalise_metrics, render_model_card

    eval_info = {
        "overall": {"pc_success": 45.0, "n_episodes": 40},
        "per_group": {"pybullet_push": {"pc_success": 50.0, "n_episodes": 20}},
    }
    assert normalise_metrics(eval_info) == [
        {"name": "success rate", "value": "45 % (40 episodes)"},
        {"name": "pybullet_push: success rate", "value": "50 % (20 episodes)"},
    ]
    card = ModelCard(render_model_card({"type": "act"}, None, "tester/act"))
    assert "No evaluation has been recorded" in card.text and "| steps | not recorded |" in card.text
    assert card.data.to_dict()["tags"][:3] == ["robotics", "lerobot", "gaf"]
