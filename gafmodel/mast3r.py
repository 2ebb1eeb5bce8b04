"""Load a MASt3R checkpoint into a :class:`~gafmodel.world_model.GaussianActionField` (the paper's init).

The file is ``MASt3R_ViTLarge_BaseDecoder_512_catmlpdpt_metric.pth``; ``torch.load`` gives
``{"model": state_dict, "args": argparse.Namespace}``. It is read with ``torch.load(weights_only=True)``
and ``argparse.Namespace`` allowed (a plain attribute bag: rebuilding one runs no code from the file).
A file that pickles any other object is refused unless the caller passes
``allow_pickle_code_execution=True``, which reads it with ``weights_only=False``: unpickling then runs
whatever code the file holds, so pass it only for a file from a source you trust.

Key mapping (MASt3R -> GAF):

- ``patch_embed.*``, ``enc_blocks.*``, ``enc_norm.*``, ``decoder_embed.*``, ``dec_blocks.*``,
  ``dec_blocks2.*``, ``dec_norm.*`` -> ``backbone.<same>``. Without ``dec_blocks2`` in the file,
  ``dec_blocks`` is copied into it.
- ``downstream_head1.dpt.*`` -> ``heads.center_heads.0.*`` (view 1); ``downstream_head2.dpt.*`` ->
  ``heads.center_heads.1.*`` (other views) when the model has separate view heads, else skipped.
  The last conv ``head.4`` has 4 output channels (xyz + confidence): the first 3 are kept.
  ``scratch.layer_rn.{0..3}`` are aliases of ``scratch.layer{1..4}_rn`` (used only if the latter lack).
- ``downstream_head{1,2}.head_local_features.*`` (MASt3R's descriptor head) and anything else with no
  counterpart are skipped. Motion heads, parameter heads and the intrinsics token stay fresh.
"""

from __future__ import annotations

import argparse
import pickle
import re
from dataclasses import dataclass, field
from pathlib import Path

import torch
from torch import Tensor, nn

from gafdata.errors import GafDataError, MissingWeightsError, one_line

MAST3R_FILE = "MASt3R_ViTLarge_BaseDecoder_512_catmlpdpt_metric.pth"
MAST3R_URL = f"https://download.europe.naverlabs.com/ComputerVision/MASt3R/{MAST3R_FILE}"

_BACKBONE_PREFIXES = ("patch_embed.", "enc_blocks.", "enc_norm.", "decoder_embed.", "dec_blocks.",
                      "dec_blocks2.", "dec_norm.")  # fmt: skip
_ALIAS = re.compile(r"^(downstream_head[12]\.dpt\.scratch\.)layer_rn\.([0-3])\.(.+)$")


class CheckpointError(GafDataError):
    """A checkpoint file exists but cannot be read or does not hold the expected state dict."""


@dataclass
class Mast3rLoadReport:
    """Exactly what :func:`load_mast3r` did, key by key.

    loaded: model key -> checkpoint key it was set from (``copied`` and ``sliced`` ones included).
    copied: model keys of ``dec_blocks2`` filled from ``dec_blocks`` (file had no ``dec_blocks2``).
    sliced: model keys set from part of a checkpoint tensor (``head.4``: xyz of xyz + confidence).
    skipped: checkpoint key -> why it was not used.
    missing: model keys left at their initialisation (motion/parameter heads, intrinsics token, ...).
    """

    loaded: dict[str, str] = field(default_factory=dict)
    copied: list[str] = field(default_factory=list)
    sliced: list[str] = field(default_factory=list)
    skipped: dict[str, str] = field(default_factory=dict)
    missing: list[str] = field(default_factory=list)

    def summary(self) -> str:
        """One line: counts of loaded, copied, sliced, skipped and missing keys."""
        return (
            f"MASt3R: loaded {len(self.loaded)} tensors "
            f"({len(self.copied)} dec_blocks2 copied from dec_blocks, "
            f"{len(self.sliced)} sliced), skipped {len(self.skipped)}, left fresh {len(self.missing)}"
        )


def read_checkpoint(path: str | Path, allow_pickle_code_execution: bool = False) -> dict[str, Tensor]:
    """The state dict inside a MASt3R checkpoint (``{"model": ...}`` or a bare state dict).

    By default the file is read with ``torch.load(weights_only=True)`` (tensors, containers and
    ``argparse.Namespace`` only; nothing in the file can run) and a file that pickles other objects
    raises :class:`CheckpointError` naming the flag. ``allow_pickle_code_execution=True`` reads it with
    ``weights_only=False``, which executes any code the file carries: only for files you trust.
    """
    p = Path(path)
    if not p.is_file():
        raise MissingWeightsError(
            f"MASt3R checkpoint not found at {p}: download {MAST3R_FILE} from {MAST3R_URL} "
            "(or the MASt3R GitHub README) on a machine with internet, copy it here and pass its path"
        )
    try:
        if allow_pickle_code_execution:  # the caller accepted that the file's pickle may run code
            obj = torch.load(p, map_location="cpu", weights_only=False)
        else:
            with torch.serialization.safe_globals([argparse.Namespace]):
                obj = torch.load(p, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        pickled = re.search(r"Unsupported global: GLOBAL (\S+)", str(exc))
        if allow_pickle_code_execution or not pickled:
            raise CheckpointError(f"{p}: not a readable torch checkpoint ({one_line(str(exc))[:200]})") from exc
        raise CheckpointError(
            f"{p}: pickles the Python object {pickled.group(1)}, which only torch.load(weights_only=False) "
            "reads, and that runs any code inside the file; pass allow_pickle_code_execution=True only if "
            "you trust where the file came from"
        ) from exc
    except (RuntimeError, EOFError, OSError) as exc:
        raise CheckpointError(f"{p}: not a readable torch checkpoint ({str(exc).splitlines()[0]})") from exc
    state = obj.get("model", obj) if isinstance(obj, dict) else None
    if not isinstance(state, dict) or not all(isinstance(v, Tensor) for v in state.values()):
        raise CheckpointError(
            f"{p}: expected a state dict or {{'model': state_dict}}, got {type(obj).__name__}"
        )
    return state


def map_mast3r_key(key: str, separate_view_heads: bool) -> tuple[str | None, str]:
    """The GAF model key for a MASt3R key, or ``(None, reason)``."""
    if key.startswith(_BACKBONE_PREFIXES):
        return "backbone." + key, ""
    m = re.match(r"^downstream_head([12])\.(.+)$", key)
    if m:
        head, rest = m.group(1), m.group(2)
        if rest.startswith("head_local_features."):
            return None, "MASt3R local-feature (descriptor) head: unused by GAF"
        if not rest.startswith("dpt."):
            return None, "no counterpart in GAF"
        if head == "2" and not separate_view_heads:
            return None, "model shares one head set across views (separate_view_heads=False)"
        return f"heads.center_heads.{int(head) - 1}.{rest[len('dpt.') :]}", ""
    return None, "no counterpart in GAF"


def load_mast3r(
    model: nn.Module, path: str | Path, allow_pickle_code_execution: bool = False
) -> Mast3rLoadReport:
    """Load MASt3R weights into ``model`` (a GaussianActionField, normally the ``large`` preset).

    Returns a :class:`Mast3rLoadReport`. Raises :class:`~gafdata.errors.MissingWeightsError` when the
    file is absent (saying where to get it) and :class:`CheckpointError` when it cannot be read, or
    when it pickles objects that only an unsafe load reads (see :func:`read_checkpoint` for
    ``allow_pickle_code_execution``). Tensors whose shapes do not match the model are skipped (and
    reported), never forced.
    """
    ckpt = read_checkpoint(path, allow_pickle_code_execution=allow_pickle_code_execution)
    separate = bool(getattr(getattr(model, "config", None), "separate_view_heads", False))
    target = model.state_dict()
    report = Mast3rLoadReport()
    new_state: dict[str, Tensor] = {}

    # Aliases are only used when their canonical key is absent.
    for key in sorted(ckpt):
        m = _ALIAS.match(key)
        src_key = key
        if m:
            canonical = f"{m.group(1)}layer{int(m.group(2)) + 1}_rn.{m.group(3)}"
            if canonical in ckpt:
                report.skipped[key] = f"alias of {canonical}"
                continue
            src_key = canonical  # map as if it were the canonical key
        dst, reason = map_mast3r_key(src_key, separate)
        if dst is None:
            report.skipped[key] = reason
            continue
        if dst not in target:
            report.skipped[key] = f"no counterpart in GAF ({dst} not in the model)"
            continue
        value = ckpt[key]
        want = target[dst].shape
        if dst.endswith(("head.4.weight", "head.4.bias")) and value.shape[0] == 4 and want[0] == 3:
            value = value[:3]
            report.sliced.append(dst)
        if value.shape != want:
            report.skipped[key] = f"shape {tuple(value.shape)} does not match the model's {tuple(want)}"
            if dst in report.sliced:
                report.sliced.remove(dst)
            continue
        new_state[dst] = value
        report.loaded[dst] = key

    if not any(k.startswith("dec_blocks2.") for k in ckpt):
        for key in sorted(ckpt):
            if not key.startswith("dec_blocks."):
                continue
            dst = "backbone.dec_blocks2." + key[len("dec_blocks.") :]
            if dst in target and ckpt[key].shape == target[dst].shape:
                new_state[dst] = ckpt[key]
                report.loaded[dst] = key
                report.copied.append(dst)

    report.missing = sorted(k for k in target if k not in new_state)
    model.load_state_dict({**target, **{k: v.to(target[k].dtype) for k, v in new_state.items()}}, strict=True)
    return report
