"""load_mast3r with a synthetic checkpoint that has MASt3R's real key names and shapes (reduced size).

The key list is built here from the layout in ``shared/reference/notes.md`` section 2, independently of
our modules, so the test checks the mapping rather than echoing the model's own state dict.
"""

from __future__ import annotations

import argparse

import pytest
import torch

from gafdata.errors import MissingWeightsError
from gafmodel.config import GafModelConfig
from gafmodel.mast3r import MAST3R_FILE, CheckpointError, load_mast3r
from gafmodel.world_model import GaussianActionField

# Reduced sizes (the real file: enc 24 x 1024, dec 12 x 768, DPT 256, layer dims 96/192/384/768).
ENC, DEC, ENC_D, DEC_D = 2, 4, 32, 16
LAYER_DIMS, FEAT, LAST = (4, 8, 8, 16), 8, 8
PATCH = 16


def mast3r_state_dict(gen: torch.Generator, with_dec_blocks2: bool) -> dict[str, torch.Tensor]:
    sd: dict[str, torch.Tensor] = {}

    def add(key: str, *shape: int) -> None:
        sd[key] = torch.randn(*shape, generator=gen) * 0.05

    def linear(key: str, n_out: int, n_in: int) -> None:
        add(f"{key}.weight", n_out, n_in)
        add(f"{key}.bias", n_out)

    def norm(key: str, d: int) -> None:
        add(f"{key}.weight", d)
        add(f"{key}.bias", d)

    def conv(key: str, n_out: int, n_in: int, k: int, bias: bool = True, transposed: bool = False) -> None:
        add(f"{key}.weight", *((n_in, n_out) if transposed else (n_out, n_in)), k, k)
        if bias:
            add(f"{key}.bias", n_out)

    conv("patch_embed.proj", ENC_D, 3, PATCH)
    for i in range(ENC):
        p = f"enc_blocks.{i}"
        norm(f"{p}.norm1", ENC_D)
        linear(f"{p}.attn.qkv", 3 * ENC_D, ENC_D)
        linear(f"{p}.attn.proj", ENC_D, ENC_D)
        norm(f"{p}.norm2", ENC_D)
        linear(f"{p}.mlp.fc1", 4 * ENC_D, ENC_D)
        linear(f"{p}.mlp.fc2", ENC_D, 4 * ENC_D)
    norm("enc_norm", ENC_D)
    linear("decoder_embed", DEC_D, ENC_D)
    for stack in ("dec_blocks", "dec_blocks2") if with_dec_blocks2 else ("dec_blocks",):
        for i in range(DEC):
            p = f"{stack}.{i}"
            norm(f"{p}.norm1", DEC_D)
            linear(f"{p}.attn.qkv", 3 * DEC_D, DEC_D)
            linear(f"{p}.attn.proj", DEC_D, DEC_D)
            for name in ("projq", "projk", "projv", "proj"):
                linear(f"{p}.cross_attn.{name}", DEC_D, DEC_D)
            for name in ("norm2", "norm3", "norm_y"):
                norm(f"{p}.{name}", DEC_D)
            linear(f"{p}.mlp.fc1", 4 * DEC_D, DEC_D)
            linear(f"{p}.mlp.fc2", DEC_D, 4 * DEC_D)
    norm("dec_norm", DEC_D)
    dims = (ENC_D, DEC_D, DEC_D, DEC_D)
    for h in (1, 2):
        p = f"downstream_head{h}.dpt"
        conv(f"{p}.act_postprocess.0.0", LAYER_DIMS[0], dims[0], 1)
        conv(f"{p}.act_postprocess.0.1", LAYER_DIMS[0], LAYER_DIMS[0], 4, transposed=True)
        conv(f"{p}.act_postprocess.1.0", LAYER_DIMS[1], dims[1], 1)
        conv(f"{p}.act_postprocess.1.1", LAYER_DIMS[1], LAYER_DIMS[1], 2, transposed=True)
        conv(f"{p}.act_postprocess.2.0", LAYER_DIMS[2], dims[2], 1)
        conv(f"{p}.act_postprocess.3.0", LAYER_DIMS[3], dims[3], 1)
        conv(f"{p}.act_postprocess.3.1", LAYER_DIMS[3], LAYER_DIMS[3], 3)
        for i in range(4):
            conv(f"{p}.scratch.layer{i + 1}_rn", FEAT, LAYER_DIMS[i], 3, bias=False)
            sd[f"{p}.scratch.layer_rn.{i}.weight"] = sd[f"{p}.scratch.layer{i + 1}_rn.weight"]  # alias
            r = f"{p}.scratch.refinenet{i + 1}"
            conv(f"{r}.out_conv", FEAT, FEAT, 1)
            for unit in ("resConfUnit1", "resConfUnit2"):
                conv(f"{r}.{unit}.conv1", FEAT, FEAT, 3)
                conv(f"{r}.{unit}.conv2", FEAT, FEAT, 3)
        conv(f"{p}.head.0", FEAT // 2, FEAT, 3)
        conv(f"{p}.head.2", LAST, FEAT // 2, 3)
        conv(f"{p}.head.4", 4, LAST, 1)  # xyz + confidence
        linear(f"downstream_head{h}.head_local_features.fc1", 64, ENC_D + DEC_D)
        linear(f"downstream_head{h}.head_local_features.fc2", 32, 64)
    return sd


def reduced_config(separate: bool = True) -> GafModelConfig:
    return GafModelConfig(
        patch_size=PATCH, enc_depth=ENC, enc_dim=ENC_D, enc_heads=2, dec_depth=DEC, dec_dim=DEC_D,
        dec_heads=1,
        dpt_feature_dim=FEAT, dpt_layer_dims=LAYER_DIMS, dpt_last_dim=LAST, separate_view_heads=separate,
        center_ray_skip=False, view_pose_head=False,  # as in the large preset
    )  # fmt: skip


def save(tmp_path, sd, wrap: bool = True):
    path = tmp_path / MAST3R_FILE
    obj = {"model": sd, "args": argparse.Namespace(model="AsymmetricMASt3R(...)")} if wrap else sd
    torch.save(obj, path)
    return path


def test_load_reports_exactly_and_copies_values(tmp_path) -> None:
    gen = torch.Generator().manual_seed(0)
    sd = mast3r_state_dict(gen, with_dec_blocks2=False)
    path = save(tmp_path, sd)
    model = GaussianActionField(reduced_config())
    fresh = {k: v.clone() for k, v in model.state_dict().items()}
    report = load_mast3r(model, path)  # MASt3R's argparse.Namespace loads with weights_only=True
    state = model.state_dict()

    aliases = {k for k in sd if ".scratch.layer_rn." in k}
    local = {k for k in sd if ".head_local_features." in k}
    assert set(report.skipped) == aliases | local
    for k in aliases:
        i = int(k.split("layer_rn.")[1].split(".")[0])
        assert report.skipped[k] == f"alias of {k.replace(f'layer_rn.{i}', f'layer{i + 1}_rn')}"
    assert all("local-feature" in report.skipped[k] for k in local)

    expected_loaded = {}
    for k in sd:
        if k in aliases or k in local:
            continue
        if k.startswith("downstream_head"):
            head = int(k[len("downstream_head")]) - 1
            expected_loaded[f"heads.center_heads.{head}." + k.split(".dpt.", 1)[1]] = k
        else:
            expected_loaded["backbone." + k] = k
    copied = {"backbone.dec_blocks2." + k[len("dec_blocks.") :]: k for k in sd if k.startswith("dec_blocks.")}
    expected_loaded.update(copied)
    assert report.loaded == expected_loaded
    assert sorted(report.copied) == sorted(copied)
    assert sorted(report.sliced) == sorted(
        f"heads.center_heads.{h}.head.4.{p}" for h in (0, 1) for p in ("weight", "bias")
    )
    assert report.missing == sorted(set(state) - set(expected_loaded))
    assert report.missing  # motion heads, parameter heads, intrinsics token stay fresh
    fresh_prefixes = ("heads.motion_heads.", "heads.param_heads.", "backbone.intrinsics_embed.")
    assert all(k.startswith(fresh_prefixes) for k in report.missing), report.missing
    assert all(any(k.startswith(p) for k in report.missing) for p in fresh_prefixes)
    for k in report.missing:
        assert torch.equal(state[k], fresh[k]), k
    # Values really landed, with the confidence channel dropped.
    for dst, src in report.loaded.items():
        val = sd[src][:3] if dst in report.sliced else sd[src]
        assert torch.equal(state[dst], val), dst
    assert "dec_blocks2" in report.summary()
    # The loaded model runs.
    images = torch.rand(1, 2, 3, 32, 32)
    K = torch.tensor([[30.0, 0, 15.5], [0, 30.0, 15.5], [0, 0, 1]]).expand(1, 2, 3, 3)
    assert torch.isfinite(model(images, K).means).all()


def test_shared_heads_skip_head2_and_existing_dec_blocks2_is_used(tmp_path) -> None:
    gen = torch.Generator().manual_seed(1)
    sd = mast3r_state_dict(gen, with_dec_blocks2=True)
    path = save(tmp_path, sd, wrap=False)  # a bare state dict also loads with weights_only
    model = GaussianActionField(reduced_config(separate=False))
    report = load_mast3r(model, path)
    assert report.copied == []
    assert torch.equal(
        model.state_dict()["backbone.dec_blocks2.0.attn.qkv.weight"], sd["dec_blocks2.0.attn.qkv.weight"]
    )
    head2 = {k for k in sd if k.startswith("downstream_head2.dpt.") and ".layer_rn." not in k}
    assert head2 and all("separate_view_heads=False" in report.skipped[k] for k in head2)


def test_shape_mismatch_is_skipped_not_forced(tmp_path) -> None:
    gen = torch.Generator().manual_seed(2)
    sd = mast3r_state_dict(gen, with_dec_blocks2=True)
    sd["enc_norm.weight"] = torch.randn(ENC_D + 1, generator=gen)
    model = GaussianActionField(reduced_config())
    report = load_mast3r(model, save(tmp_path, sd))
    assert "does not match" in report.skipped["enc_norm.weight"]
    assert "backbone.enc_norm.weight" in report.missing


class TrainingState:
    """A pickled object beyond tensors and containers: only weights_only=False reads it."""

    def __init__(self) -> None:
        self.step = 3


class RunsCode:
    """Unpickling this opens (creates) ``marker``: the kind of code a malicious checkpoint runs."""

    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __reduce__(self):
        return (open, (self.marker, "w"))


def test_pickled_code_needs_the_explicit_flag_missing_file_and_garbage(tmp_path) -> None:
    gen = torch.Generator().manual_seed(3)
    sd = mast3r_state_dict(gen, with_dec_blocks2=True)
    path = tmp_path / "state.pth"
    torch.save({"model": sd, "state": TrainingState()}, path)
    model = GaussianActionField(reduced_config())
    with pytest.raises(
        CheckpointError, match=r"pickles the Python object .*TrainingState.*allow_pickle_code_execution=True"
    ):
        load_mast3r(model, path)
    assert load_mast3r(model, path, allow_pickle_code_execution=True).loaded
    marker = tmp_path / "code-ran"
    torch.save({"model": sd, "payload": RunsCode(str(marker))}, tmp_path / "evil.pth")
    with pytest.raises(CheckpointError, match=r"pickles the Python object _io\.open"):
        load_mast3r(model, tmp_path / "evil.pth")
    assert not marker.exists()  # the default load never runs the file's code
    with pytest.raises(MissingWeightsError, match=rf"not found at .*nope\.pth: download {MAST3R_FILE} from https://"):
        load_mast3r(model, tmp_path / "nope.pth")
    bad = tmp_path / "bad.pth"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match=r"bad\.pth"):
        load_mast3r(model, bad)
    torch.save({"model": [1, 2, 3]}, tmp_path / "odd.pth")
    with pytest.raises(CheckpointError, match="state dict"):
        load_mast3r(model, tmp_path / "odd.pth")
