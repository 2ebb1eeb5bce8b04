"""GPU check: gsplat parity, rasterizer speed, world-model training throughput, chunk latency, peak memory.

One call on a CUDA machine (sized for one H100 and at most 8 minutes, nothing downloaded) writes
``--out`` (default ``./gpu_check.json``) and prints one table per section:

- ``gsplat_parity``: ``rasterize(..., backend="gsplat")`` against ``backend="torch"`` (float32) on random
  scenes of 2 batched scenes x 20k Gaussians at 128² and 256², 2 and 8 views: rgb, alpha, depth and the
  gradients of means, quats, scales, opacities, colors and background under a random linear loss. For
  each: ``max_abs`` = max |a - b|, ``max_rel`` = max |a - b| / max |b|, ``rel_l2`` = ||a - b|| / ||b||.
  Pass (:data:`TOLERANCES`): ``rel_l2 <= 1e-3`` and ``max_rel <= 2e-2`` for the outputs (a Gaussian
  whose alpha sits at the 1/255 skip changes one pixel by about 0.004), ``rel_l2 <= 1e-2`` for the gradients.
- ``rasterizer_speed``: forward and backward (ms, medians) of both backends at 128² x 2 views x 32768
  Gaussians and at 256² x 8 views x 131072 Gaussians (one Gaussian per input pixel of 2 views at 256²).
- ``training_throughput``: world-model training steps (forward, render of 5 target views at t and
  t + dt, the paper's loss, backward, AdamW) per second at batch 16, 2 input views at 128², for ``base``
  and ``large``, in three precisions of the network: ``float32``, ``bf16-backbone`` (bf16 autocast over
  the ViT encoder and decoder, the DPT heads in float32) and ``bf16-network`` (autocast over both). In
  every precision the Gaussians are cast to float32 and rendered, and the loss taken, outside autocast:
  the rasterizer stays float32 (the torch backend would run its projection matmuls in bf16, gsplat's
  kernels are float32 only). Whether bf16 is correct is checked on the same batch and weights: the loss
  within 1e-2 (relative) of float32's and a gradient cosine similarity of at least 0.99. On CPU (tiny)
  ``bf16-backbone`` passes (2e-5, 0.99999) and ``bf16-network`` does not (6e-3, 0.988): under autocast the
  heads give bf16 centres, 0.5 % off, about half a pixel at 128². LPIPS is used when its VGG16 weights
  are in the local torch cache (nothing is downloaded).
- ``chunk_latency``: one 8-step chunk with 3 DDIM steps (``GafPolicy.predict_action_chunk``, the refiner
  stage with random weights on a PyBullet ``push_button`` observation at 128², the path of
  ``scripts/bench_latency.py``), median of 20 after 2 warm-ups, for ``tiny``, ``base`` and ``large``;
  the paper's figure is under 0.3 s. The per-part seconds are host-side (not synchronised) on CUDA.
- ``gpu_memory``: the peak of each section and case, ``torch.cuda.max_memory_allocated`` reset before each.

Each section has a time box (:data:`FULL`'s ``budgets_s``, 400 s in all) inside the whole run's
``--budget-s`` (450 s); cases and steps that do not fit are cut, and the JSON says so. The JSON is
rewritten after every section, so a run cut short still leaves what it measured.

Without CUDA the script stops with a one-line error (exit 2) unless ``--dry-run``. Without gsplat (it does
not import) the sections still run on the torch backend and the gsplat parity and gsplat speed rows are
recorded as ``"skipped: <reason>"``; so is a section whose packages are missing (the chunk latency needs
LeRobot and PyBullet). On a fresh machine gsplat may compile its CUDA kernels on its first
call (minutes): ``first_call_s`` shows it, and the later sections shrink to fit the budget. Exit status 1
when a section failed with an error or the parity did not pass, else 0.

``--dry-run`` runs the same code on CPU at tiny sizes (:data:`DRY`: 16-32 px, a few hundred Gaussians,
the ``tiny`` preset only) in well under a minute on 2 cores. There the parity and speed sections compare
the torch backend with the dense reference (``backend="dense"``) in place of gsplat, and memory is the
process's peak RSS (not reset between cases). ``tests/test_gpu_check.py`` runs it.

    python scripts/gpu_check.py [--out gpu_check.json] [--budget-s 450]
    .venv/bin/python scripts/gpu_check.py --dry-run
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import functools
import gc
import importlib
import json
import math
import platform
import resource
import statistics
import sys
import tempfile
import time
import traceback
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from gafmodel.geometry import look_at
from gafmodel.render import rasterize

SECTIONS = ("gsplat_parity", "rasterizer_speed", "training_throughput", "chunk_latency", "gpu_memory")
OUTPUTS = ("rgb", "alpha", "depth")
INPUTS = ("means", "quats", "scales", "opacities", "colors", "background")
#: Pass bounds of the parity check (see the module docstring for the error measures).
TOLERANCES = {"output_rel_l2": 1e-3, "output_max_rel": 2e-2, "grad_rel_l2": 1e-2}
#: bf16 autocast counts as correct when the loss is within this relative error of float32's ...
BF16_LOSS_RTOL = 1e-2
#: ... and the gradients (all parameters as one vector) have at least this cosine similarity.
BF16_GRAD_COSINE = 0.99
PAPER_CHUNK_S = 0.3
#: The network's precisions of the training section (see :func:`precision_scope`).
PRECISIONS = ("float32", "bf16-backbone", "bf16-network")


@dataclass(frozen=True)
class Sizes:
    """Every size of a run. Image sides in px; ``speed_cases`` are (side px, views, Gaussians)."""

    parity_sides: tuple[int, ...]
    parity_views: tuple[int, ...]
    parity_gaussians: int
    parity_batch: int
    speed_cases: tuple[tuple[int, int, int], ...]
    speed_reps: int
    train_presets: tuple[str, ...]
    train_batch: int
    train_side: int
    train_targets: int
    train_warmup: int
    train_steps: int
    latency_presets: tuple[str, ...]
    latency_side: int
    latency_warmup: int
    latency_runs: int
    budgets_s: tuple[tuple[str, float], ...]


FULL = Sizes(
    parity_sides=(128, 256), parity_views=(2, 8), parity_gaussians=20_000, parity_batch=2,
    speed_cases=((128, 2, 32_768), (256, 8, 131_072)), speed_reps=10,
    train_presets=("base", "large"), train_batch=16, train_side=128, train_targets=5, train_warmup=2,
    train_steps=10,
    latency_presets=("tiny", "base", "large"), latency_side=128, latency_warmup=2, latency_runs=20,
    budgets_s=(("gsplat_parity", 50.0), ("rasterizer_speed", 60.0), ("training_throughput", 170.0),
               ("chunk_latency", 120.0)),
)  # fmt: skip
DRY = Sizes(
    parity_sides=(16, 32), parity_views=(2, 3), parity_gaussians=300, parity_batch=2,
    speed_cases=((32, 2, 512), (32, 4, 1024)), speed_reps=2,
    train_presets=("tiny",), train_batch=2, train_side=32, train_targets=2, train_warmup=1, train_steps=2,
    latency_presets=("tiny",), latency_side=64, latency_warmup=1, latency_runs=3,
    budgets_s=(("gsplat_parity", 20.0), ("rasterizer_speed", 20.0), ("training_throughput", 40.0),
               ("chunk_latency", 60.0)),
)  # fmt: skip


class SkipSection(Exception):
    """A section cannot run here; its message is the reason recorded in the JSON."""


@dataclass
class Run:
    """What every section needs: the device, the sizes, the backends and the run's deadline
    (``time.monotonic()`` s)."""

    device: torch.device
    sizes: Sizes
    dry_run: bool
    deadline: float
    candidate: str  # the backend checked against "torch": "gsplat" on CUDA, "dense" in a dry run
    gsplat_reason: str | None  # why gsplat cannot run (None: it can)
    first_call_s: float | None = None  # the candidate's first call (:func:`probe_candidate`)

    @property
    def render_backend(self) -> str:
        """The backend training and the policy use: gsplat when it runs, else torch."""
        return "gsplat" if self.gsplat_reason is None else "torch"

    def section_deadline(self, name: str) -> float:
        """The end of section ``name``'s time box, never past the run's deadline."""
        return min(self.deadline, time.monotonic() + dict(self.sizes.budgets_s)[name])


# --------------------------------------------------------------------------------------------------
# Device helpers


def sync(device: torch.device) -> None:
    """Wait for the device's queued work (CUDA), so that wall-clock times include it."""
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def reset_peak(device: torch.device) -> None:
    """Free cached blocks and restart the peak-memory counter (CUDA; the CPU's peak RSS cannot reset)."""
    gc.collect()
    if device.type == "cuda":
        torch.cuda.synchronize(device)
        torch.cuda.empty_cache()
        torch.cuda.reset_peak_memory_stats(device)


def peak_mib(device: torch.device) -> float:
    """Peak memory (MiB) since :func:`reset_peak`: CUDA allocations, or on CPU the process's peak RSS."""
    if device.type == "cuda":
        return torch.cuda.max_memory_allocated(device) / 2**20
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux


def gsplat_unavailable(device: torch.device) -> str | None:
    """Why gsplat cannot run on ``device`` (one line), or None when it imports on a CUDA device."""
    if device.type != "cuda":
        return "no CUDA (dry run): the torch backend is compared with the dense reference instead"
    try:
        importlib.import_module("gsplat")
    except Exception as e:  # ImportError, or a broken CUDA extension build
        return f"gsplat does not import ({type(e).__name__}: {e})".splitlines()[0]
    return None


def guarded(row: dict[str, Any], measure: Callable[[], dict[str, Any]]) -> dict[str, Any]:
    """``row`` updated with ``measure()``, or with ``error: <exception>`` when it raises (its traceback goes
    to stderr), so that one failing case leaves the others' figures."""
    try:
        return {**row, **measure()}
    except Exception as e:
        traceback.print_exc()
        return {**row, "error": f"{type(e).__name__}: {e}".splitlines()[0]}


# --------------------------------------------------------------------------------------------------
# Scenes


def ring_cameras(n_views: int, side: int, radius: float = 1.0) -> tuple[Tensor, Tensor]:
    """``K (n, 3, 3)`` with a 60 deg field of view for ``side`` x ``side`` px and ``T_cam_from_world
    (n, 4, 4)`` of cameras on a ring ``radius`` m from the world origin (elevation 35 / 55 deg in turn),
    looking at it."""
    f = 0.5 * side / math.tan(math.radians(30.0))
    c = (side - 1) / 2
    K = torch.tensor([[f, 0.0, c], [0.0, f, c], [0.0, 0.0, 1.0]]).expand(n_views, 3, 3).clone()
    Ts = []
    for i in range(n_views):
        az, el = 2 * math.pi * i / n_views, math.radians(35.0 if i % 2 == 0 else 55.0)
        eye = radius * torch.tensor([math.cos(el) * math.sin(az), -math.cos(el) * math.cos(az), math.sin(el)])
        Ts.append(look_at(eye, torch.zeros(3)))
    return K, torch.stack(Ts)


def random_scene(
    n: int, n_views: int, side: int, batch: int, seed: int, device: torch.device
) -> tuple[list[Tensor], Tensor, Tensor, Tensor]:
    """A random scene seen by :func:`ring_cameras`: 3/4 of the ``n`` Gaussians on the table plane z = 0
    (0.8 x 0.8 m), 1/4 in a 0.3 m box above it (occlusions), scales log-uniform in 1 mm - 2 cm, opacities
    in (0.05, 0.95) (under gsplat's 0.99 clamp), random rotations and colours.

    Returns ``[means (N, 3), quats (N, 4) xyzw, scales (N, 3), opacities (N,), colors (N, 3)]``, ``K (C, 3,
    3)``, ``T_cam_from_world (C, 4, 4)`` and a random ``background (C, 3)``, each with a leading ``batch``
    dimension when ``batch > 0`` (one scene per batch element); float32 on ``device``.
    """
    g = torch.Generator().manual_seed(seed)
    lead = (batch,) if batch > 0 else ()

    def u(*shape: int) -> Tensor:
        return torch.rand(*lead, *shape, generator=g)

    n_box = n // 4
    plane = torch.cat([(u(n - n_box, 2) - 0.5) * 0.8, torch.zeros(*lead, n - n_box, 1)], -1)
    box = (u(n_box, 3) - 0.5) * 0.3 + torch.tensor([0.0, 0.0, 0.15])
    params = [
        torch.cat([plane, box], -2),
        torch.randn(*lead, n, 4, generator=g),
        torch.exp(math.log(1e-3) + u(n, 3) * math.log(20.0)),
        0.05 + 0.9 * u(n),
        u(n, 3),
    ]
    K, T = ring_cameras(n_views, side)
    K, T = K.expand(*lead, *K.shape).clone(), T.expand(*lead, *T.shape).clone()
    return [p.to(device) for p in params], K.to(device), T.to(device), u(n_views, 3).to(device)


def output_weights(batch: int, n_views: int, side: int, seed: int, device: torch.device) -> list[Tensor]:
    """Random weights of the linear test loss ``sum(w * out)`` for rgb, alpha and depth."""
    g = torch.Generator().manual_seed(seed)
    lead = (batch,) if batch > 0 else ()
    shapes = [(*lead, n_views, side, side, 3), (*lead, n_views, side, side), (*lead, n_views, side, side)]
    return [torch.randn(s, generator=g).to(device) for s in shapes]


# --------------------------------------------------------------------------------------------------
# gsplat parity


def render_with_grads(
    params: list[Tensor], K: Tensor, T: Tensor, bg: Tensor, side: int, backend: str, weights: list[Tensor]
) -> tuple[list[Tensor], list[Tensor]]:
    """rgb, alpha, depth of ``rasterize`` and the gradients of ``sum(w * out)`` in every input
    (:data:`INPUTS`; zeros where the backend gives none)."""
    leaves = [t.detach().clone().requires_grad_() for t in (*params, bg)]
    outs = rasterize(*leaves[:5], K, T, side, side, background=leaves[5], backend=backend)  # type: ignore[arg-type]
    loss = sum((o * w).sum() for o, w in zip(outs, weights, strict=True))
    grads = torch.autograd.grad(loss, leaves, allow_unused=True)
    grads_or_zero = [torch.zeros_like(x) if gr is None else gr for gr, x in zip(grads, leaves, strict=True)]
    return [o.detach() for o in outs], grads_or_zero


def errors(a: Tensor, ref: Tensor) -> dict[str, float]:
    """``max_abs`` = max |a - ref|, ``max_rel`` = that / max |ref|, ``rel_l2`` = ||a - ref|| / ||ref||."""
    d = a.double() - ref.double()
    max_abs = float(d.abs().max())
    return {
        "max_abs": max_abs,
        "max_rel": max_abs / max(float(ref.abs().max()), 1e-30),
        "rel_l2": float(d.norm()) / max(float(ref.double().norm()), 1e-30),
    }


def parity_case(run: Run, side: int, views: int, seed: int) -> dict[str, Any]:
    """One parity case: ``run.candidate`` against the torch backend on one batch of random scenes."""
    s = run.sizes
    params, K, T, bg = random_scene(s.parity_gaussians, views, side, s.parity_batch, seed, run.device)
    weights = output_weights(s.parity_batch, views, side, seed + 1, run.device)
    reset_peak(run.device)
    ref_out, ref_grads = render_with_grads(params, K, T, bg, side, "torch", weights)
    out, grads = render_with_grads(params, K, T, bg, side, run.candidate, weights)
    sync(run.device)
    rows: dict[str, dict[str, Any]] = {}
    for name, a, b in zip(OUTPUTS, out, ref_out, strict=True):
        e = errors(a, b)
        ok = e["rel_l2"] <= TOLERANCES["output_rel_l2"] and e["max_rel"] <= TOLERANCES["output_max_rel"]
        rows[name] = {**e, "passed": ok}
    for name, a, b in zip(INPUTS, grads, ref_grads, strict=True):
        e = errors(a, b)
        rows[f"grad_{name}"] = {**e, "passed": e["rel_l2"] <= TOLERANCES["grad_rel_l2"]}
    return {
        "side_px": side, "views": views, "gaussians": s.parity_gaussians, "batch": s.parity_batch,
        "coverage": float(ref_out[1].mean()), "passed": all(r["passed"] for r in rows.values()),
        "errors": rows, "peak_mib": peak_mib(run.device),
    }  # fmt: skip


def first_call_s(run: Run, backend: str) -> float:
    """Seconds of one small forward + backward of ``backend`` (includes any one-time kernel build)."""
    params, K, T, bg = random_scene(64, 2, 16, 0, 0, run.device)
    t0 = time.perf_counter()
    render_with_grads(params, K, T, bg, 16, backend, output_weights(0, 2, 16, 0, run.device))
    sync(run.device)
    return time.perf_counter() - t0


def probe_candidate(run: Run) -> None:
    """Time the candidate backend's first call into ``run.first_call_s``; when gsplat's fails (a broken
    kernel build), record why in ``run.gsplat_reason`` so that every section falls back to torch."""
    if run.candidate == "gsplat" and run.gsplat_reason is not None:
        return
    try:
        run.first_call_s = first_call_s(run, run.candidate)
    except Exception as e:
        if run.candidate != "gsplat":
            raise
        run.gsplat_reason = f"gsplat's first call failed ({type(e).__name__}: {e})".splitlines()[0]


def section_parity(run: Run) -> dict[str, Any]:
    """:func:`parity_case` for every side x views of the run's sizes, inside the section's time box."""
    if run.candidate == "gsplat" and run.gsplat_reason is not None:
        raise SkipSection(run.gsplat_reason)
    out: dict[str, Any] = {"candidate": run.candidate, "reference": "torch", "dtype": "float32"}
    out["first_call_s"] = run.first_call_s
    out["tolerances"] = dict(TOLERANCES)
    deadline = run.section_deadline("gsplat_parity")
    cases: list[dict[str, Any]] = []
    for i, (side, views) in enumerate((a, b) for a in run.sizes.parity_sides for b in run.sizes.parity_views):
        if time.monotonic() > deadline:
            cases.append({"side_px": side, "views": views, "skipped": "over the section's time box"})
            continue
        measure = functools.partial(parity_case, run, side, views, 10 + i)
        cases.append(guarded({"side_px": side, "views": views}, measure))
    ran = [c for c in cases if "skipped" not in c]
    out["cases"] = cases
    out["complete"] = len(ran) == len(cases)
    out["passed"] = bool(ran) and all(c.get("passed", False) for c in ran)
    if run.dry_run:
        out["note"] = "dry run: the torch backend against the dense reference (no gsplat without CUDA)"
    return out


# --------------------------------------------------------------------------------------------------
# Rasterizer speed


def time_backend(
    run: Run, scene: tuple[list[Tensor], Tensor, Tensor, Tensor], side: int, backend: str, deadline: float
) -> dict[str, Any]:
    """Medians (ms) of forward and backward of ``rasterize(backend=...)`` after one warm-up call, for up
    to ``speed_reps`` runs or until ``deadline``; and the peak memory."""
    params, K, T, bg = scene
    leaves = [p.detach().clone().requires_grad_() for p in params]
    weights = output_weights(0, K.shape[0], side, 0, run.device)
    reset_peak(run.device)

    def once() -> tuple[float, float]:
        sync(run.device)
        t0 = time.perf_counter()
        outs = rasterize(*leaves, K, T, side, side, background=bg, backend=backend)  # type: ignore[arg-type]
        sync(run.device)
        t1 = time.perf_counter()
        sum((o * w).sum() for o, w in zip(outs, weights, strict=True)).backward()  # type: ignore[union-attr]
        sync(run.device)
        for p in leaves:
            p.grad = None
        return t1 - t0, time.perf_counter() - t1

    warm = once()
    fwd, bwd = [], []
    while len(fwd) < run.sizes.speed_reps and (not fwd or time.monotonic() < deadline):
        f, b = once()
        fwd.append(f)
        bwd.append(b)
    fwd_ms, bwd_ms = 1e3 * statistics.median(fwd), 1e3 * statistics.median(bwd)
    return {
        "backend": backend, "first_call_ms": 1e3 * sum(warm), "fwd_ms": fwd_ms, "bwd_ms": bwd_ms,
        "total_ms": fwd_ms + bwd_ms, "reps": len(fwd), "peak_mib": peak_mib(run.device),
    }  # fmt: skip


def section_speed(run: Run) -> dict[str, Any]:
    """:func:`time_backend` for both backends at every speed case, the time box shared among them."""
    deadline = run.section_deadline("rasterizer_speed")
    backends = ("torch", run.candidate)
    n_runs = len(run.sizes.speed_cases) * len(backends)
    cases: list[dict[str, Any]] = []
    for side, views, n in run.sizes.speed_cases:
        scene = random_scene(n, views, side, 0, seed=side + views, device=run.device)
        for backend in backends:
            row: dict[str, Any] = {"side_px": side, "views": views, "gaussians": n}
            if backend == "gsplat" and run.gsplat_reason is not None:
                row.update(backend=backend, skipped=run.gsplat_reason)
            elif time.monotonic() > deadline:
                row.update(backend=backend, skipped="over the section's time box")
            else:
                share = (deadline - time.monotonic()) / max(1, n_runs - len(cases))
                measure = functools.partial(time_backend, run, scene, side, backend, time.monotonic() + share)
                row = guarded({**row, "backend": backend}, measure)
            cases.append(row)
    return {"backends": list(backends), "cases": cases}


# --------------------------------------------------------------------------------------------------
# World-model training throughput


def training_batch(run: Run, seed: int) -> Any:
    """A random :class:`~gafmodel.world_model.PairBatch` of the run's training sizes: 2 input views and
    ``train_targets`` target views (at t and t + dt) on :func:`ring_cameras`, images uniform in [0, 1]."""
    from gafmodel.world_model import PairBatch

    s, dev = run.sizes, run.device
    B, M, H = s.train_batch, s.train_targets, s.train_side
    g = torch.Generator().manual_seed(seed)
    K, T = ring_cameras(2 + M, H)

    def per_sample(x: Tensor, *lead: int) -> Tensor:
        return x.expand(*lead, *x.shape).clone().to(dev)

    return PairBatch(
        inputs=torch.rand(B, 2, 3, H, H, generator=g).to(dev),
        K_inputs=per_sample(K[:2], B),
        T_cam_from_world_inputs=per_sample(T[:2], B),
        targets=torch.rand(B, 2, M, 3, H, H, generator=g).to(dev),
        K_targets=per_sample(K[2:], B, 2),
        T_cam_from_world_targets=per_sample(T[2:], B, 2),
        masks_inputs=None,
        input_names=["in_0", "in_1"],
        target_names=[f"target_{i}" for i in range(M)],
    )


@contextlib.contextmanager
def precision_scope(model: Any, precision: str, device_type: str) -> Iterator[None]:
    """Run the network of ``model`` in ``precision`` (:data:`PRECISIONS`): ``float32``; ``bf16-backbone``, the
    ViT encoder and decoder under bf16 autocast and the DPT heads in float32 on float32 hook maps; or
    ``bf16-network``, backbone and heads under autocast."""
    if precision == "float32":
        yield
    elif precision == "bf16-network":
        with torch.autocast(device_type, dtype=torch.bfloat16):
            yield
    elif precision == "bf16-backbone":
        backbone_forward = model.backbone.forward

        def forward(*args: Any, **kwargs: Any) -> list[Tensor]:
            with torch.autocast(device_type, dtype=torch.bfloat16):
                hooks = backbone_forward(*args, **kwargs)
            return [h.float() for h in hooks]

        model.backbone.forward = forward  # the instance attribute shadows the method for this scope
        try:
            yield
        finally:
            del model.backbone.forward
    else:
        raise ValueError(f"unknown precision {precision!r}; use one of {PRECISIONS}")


def training_loss(model: Any, loss_fn: Any, batch: Any, precision: str, backend: str) -> Tensor:
    """The world-model loss of ``batch``, the network in ``precision`` (:func:`precision_scope`); its
    Gaussians are cast to float32 and rendered, and the loss taken, outside autocast."""
    from gafmodel.world_model import render_targets

    with precision_scope(model, precision, batch.inputs.device.type):
        g = model.predict(batch)
    g = dataclasses.replace(
        g, **{f.name: getattr(g, f.name).float() for f in dataclasses.fields(g) if _is_float(getattr(g, f.name))}
    )
    background = torch.ones(3, device=batch.inputs.device)
    rendered, _ = render_targets(g, batch, background=background, backend=backend)
    return loss_fn(rendered, batch.targets, g.means, g.delta_means, None, gaussians=g)["loss"]


def _is_float(x: object) -> bool:
    return isinstance(x, Tensor) and x.is_floating_point()


def bf16_check(model: Any, loss_fn: Any, batch: Any, backend: str) -> dict[str, dict[str, Any]]:
    """Each bf16 precision against float32 on the same batch and weights: the loss's relative error, the
    gradients' cosine similarity (all parameters as one vector) and whether both are within bounds."""
    losses: dict[str, float] = {}
    grads: dict[str, list[Tensor]] = {}
    for precision in PRECISIONS:
        model.zero_grad(set_to_none=True)
        loss = training_loss(model, loss_fn, batch, precision, backend)
        loss.backward()
        losses[precision] = float(loss.detach())
        grads[precision] = [p.grad.detach() for p in model.parameters() if p.grad is not None]
    model.zero_grad(set_to_none=True)

    def dot(xs: list[Tensor], ys: list[Tensor]) -> float:
        return sum(float(torch.dot(x.flatten().double(), y.flatten().double())) for x, y in zip(xs, ys, strict=True))

    ref = grads["float32"]
    ref_norm = math.sqrt(dot(ref, ref))
    out: dict[str, dict[str, Any]] = {}
    for precision in PRECISIONS[1:]:
        norm = math.sqrt(dot(grads[precision], grads[precision]))
        cosine = dot(ref, grads[precision]) / max(ref_norm * norm, 1e-30)
        rel = abs(losses[precision] - losses["float32"]) / max(abs(losses["float32"]), 1e-30)
        ok = math.isfinite(rel) and math.isfinite(cosine) and rel <= BF16_LOSS_RTOL and cosine >= BF16_GRAD_COSINE
        out[precision] = {"loss_fp32": losses["float32"], "loss": losses[precision], "loss_rel_err": rel,
                          "grad_cosine": cosine, "correct": ok}  # fmt: skip
    return out


def time_training(
    run: Run, model: Any, loss_fn: Any, batch: Any, precision: str, deadline: float
) -> dict[str, Any]:
    """Training steps per second (AdamW, grad clip 10) after the warm-up steps, for up to ``train_steps``
    steps or until ``deadline``; and the peak memory."""
    opt = torch.optim.AdamW(model.param_groups(2e-5, 0.1), lr=2e-5, weight_decay=1e-2)
    reset_peak(run.device)

    def step() -> float:
        loss = training_loss(model, loss_fn, batch, precision, run.render_backend)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
        opt.step()
        return float(loss.detach())  # float() synchronises

    for _ in range(run.sizes.train_warmup):
        step()
    sync(run.device)
    t0, n, loss = time.perf_counter(), 0, float("nan")
    while n < run.sizes.train_steps and (n == 0 or time.monotonic() < deadline):
        loss = step()
        n += 1
    elapsed = time.perf_counter() - t0
    return {
        "precision": precision, "steps": n, "it_per_s": n / elapsed,
        "samples_per_s": n * batch.inputs.shape[0] / elapsed, "step_ms": 1e3 * elapsed / n, "last_loss": loss,
        "peak_mib": peak_mib(run.device),
    }  # fmt: skip


def train_preset(
    run: Run, preset: str, row: dict[str, Any], loss_fn: Any, batch: Any, deadline: float, cases: list[dict[str, Any]]
) -> None:
    """One preset: :func:`bf16_check`, then :func:`time_training` in every precision, appended to ``cases``
    (each with a share of the time left before ``deadline``)."""
    from gafmodel.config import GafModelConfig
    from gafmodel.world_model import GaussianActionField

    total = len(PRECISIONS) * len(run.sizes.train_presets)
    torch.manual_seed(0)
    model = GaussianActionField(GafModelConfig.preset(preset)).to(run.device).train()
    row["params_m"] = sum(p.numel() for p in model.parameters()) / 1e6
    checks = bf16_check(model, loss_fn, batch, run.render_backend)
    for precision in PRECISIONS:
        share = (deadline - time.monotonic()) / max(1, total - len(cases))
        timed = time_training(run, model, loss_fn, batch, precision, time.monotonic() + share)
        cases.append({**row, **timed, "bf16_check": checks.get(precision)})


def section_training(run: Run) -> dict[str, Any]:
    """:func:`train_preset` for each training preset; one that runs out of memory records it and the
    next one still runs."""
    from gafmodel.training import WorldModelLossConfig

    deadline = run.section_deadline("training_throughput")
    s = run.sizes
    batch = training_batch(run, seed=0)
    # The paper's loss (no motion supervision), without LPIPS in the dry run.
    paper = WorldModelLossConfig(motion_supervision=False)
    loss_fn = dataclasses.replace(paper, lpips_weight=0.0 if run.dry_run else paper.lpips_weight).build()
    loss_fn = loss_fn.to(run.device)
    cases: list[dict[str, Any]] = []
    for preset in s.train_presets:
        row = {"preset": preset, "batch": s.train_batch, "side_px": s.train_side, "targets": s.train_targets}
        n_before = len(cases)
        if time.monotonic() > deadline:
            cases += [{**row, "precision": p, "skipped": "over the section's time box"} for p in PRECISIONS]
            continue
        try:
            train_preset(run, preset, row, loss_fn, batch, deadline, cases)
        except torch.OutOfMemoryError as e:
            done = {c["precision"] for c in cases[n_before:]}
            why = f"out of memory: {e}".splitlines()[0]
            cases += [{**row, "precision": p, "error": why} for p in PRECISIONS if p not in done]
        reset_peak(run.device)
    return {
        "render_backend": run.render_backend, "lpips": loss_fn.uses_lpips, "cases": cases,
        "bf16_bounds": {"loss_rel_err": BF16_LOSS_RTOL, "grad_cosine": BF16_GRAD_COSINE},
        "note": "Gaussians are cast to float32, rendered and the loss taken outside autocast in every "
        "precision (the rasterizer stays float32)",
    }  # fmt: skip


# --------------------------------------------------------------------------------------------------
# Chunk latency (the path of scripts/bench_latency.py, gaf.latency)


def time_chunks(run: Run, policy: Any, batch: dict[str, Tensor]) -> dict[str, Any]:
    """Median seconds of ``predict_action_chunk`` (synchronised) over ``latency_runs`` after the warm-ups,
    and the medians of its parts."""
    from gaf.latency import PARTS

    for _ in range(run.sizes.latency_warmup):
        policy.predict_action_chunk(batch)
    reset_peak(run.device)
    totals: list[float] = []
    parts: dict[str, list[float]] = {p: [] for p in PARTS}
    chunk = None
    for _ in range(run.sizes.latency_runs):
        tm: dict[str, float] = {}
        sync(run.device)
        t0 = time.perf_counter()
        chunk = policy.predict_action_chunk(batch, timings=tm)
        sync(run.device)
        totals.append(time.perf_counter() - t0)
        for p in PARTS:
            parts[p].append(tm.get(p, 0.0))
    assert chunk is not None and tuple(chunk.shape) == (1, policy.config.n_action_steps, 8), chunk
    median = statistics.median(totals)
    return {
        "median_s": median, "min_s": min(totals), "runs": len(totals), "under_paper_0_3_s": median < PAPER_CHUNK_S,
        **{f"{p}_s": statistics.median(v) for p, v in parts.items()}, "peak_mib": peak_mib(run.device),
    }  # fmt: skip


def section_latency(run: Run) -> dict[str, Any]:
    """:func:`time_chunks` for each latency preset, on one PyBullet observation."""
    from gaf.latency import make_policy, observation

    deadline = run.section_deadline("chunk_latency")
    s = run.sizes
    obs, cams = observation(s.latency_side)
    batch = {k: v.to(run.device) for k, v in obs.items()}
    cases: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory() as tmp:
        for preset in s.latency_presets:
            row: dict[str, Any] = {"preset": preset, "side_px": s.latency_side}
            if time.monotonic() > deadline:
                cases.append({**row, "skipped": "over the section's time box"})
                continue
            torch.manual_seed(0)
            policy = make_policy(preset, s.latency_side, cams, Path(tmp)).to(run.device)
            row["params_m"] = sum(p.numel() for p in policy.parameters()) / 1e6
            row["n_action_steps"] = policy.config.n_action_steps
            row["ddim_steps"] = policy.config.num_inference_steps
            cases.append({**row, **time_chunks(run, policy, batch)})
            del policy
            reset_peak(run.device)
    return {"cameras": cams, "paper_s": PAPER_CHUNK_S, "cases": cases}


# --------------------------------------------------------------------------------------------------
# Report


def section_memory(run: Run, report: dict[str, Any]) -> dict[str, Any]:
    """The peak memory (MiB) of every section (the largest of its cases')."""
    peaks = {name: sec["peak_mib"] for name, sec in report["sections"].items() if "peak_mib" in sec}
    out: dict[str, Any] = {"peak_mib": peaks}
    if run.device.type == "cuda":
        out["source"] = "torch.cuda.max_memory_allocated, reset before each case"
        out["device_total_mib"] = torch.cuda.get_device_properties(run.device).total_memory / 2**20
    else:
        out["source"] = "process peak RSS (CPU dry run; not reset between cases)"
        out["device_total_mib"] = 0.0
    return out


def run_section(name: str, fn: Callable[[], dict[str, Any]], run: Run, report: dict[str, Any], out: Path) -> None:
    """Run one section into ``report["sections"][name]`` (status ``ok``, ``skipped: <reason>``, also for a
    missing package, or ``error: <exception>``), add its elapsed seconds and peak memory, rewrite the JSON."""
    print(f"[gpu_check] {name} ...", flush=True)
    t0 = time.perf_counter()
    if time.monotonic() > run.deadline:
        result: dict[str, Any] = {"status": "skipped: over the run's time budget (--budget-s)"}
    else:
        try:
            result = {"status": "ok", **fn()}
        except SkipSection as e:
            result = {"status": f"skipped: {e}"}
        except ModuleNotFoundError as e:  # the environment, not the code: e.g. no lerobot or pybullet here
            result = {"status": f"skipped: a package is missing ({e})"}
        except Exception as e:  # one broken section must not hide the others' figures
            traceback.print_exc()
            result = {"status": f"error: {type(e).__name__}: {e}".splitlines()[0]}
    result["elapsed_s"] = time.perf_counter() - t0
    peaks = [c["peak_mib"] for c in result.get("cases", []) if "peak_mib" in c]
    if peaks:
        result["peak_mib"] = max(peaks)
    report["sections"][name] = result
    out.write_text(json.dumps(report, indent=2))


def meta(run: Run) -> dict[str, Any]:
    """Versions and the device of this run."""
    dev = torch.cuda.get_device_name(run.device) if run.device.type == "cuda" else platform.processor() or "cpu"
    gsplat = sys.modules.get("gsplat")
    return {
        "device": dev, "dry_run": run.dry_run, "torch": torch.__version__, "cuda": torch.version.cuda,
        "gsplat": getattr(gsplat, "__version__", None) if gsplat else None, "gsplat_unavailable": run.gsplat_reason,
        "candidate_first_call_s": run.first_call_s,
        "python": platform.python_version(), "tf32_matmul": torch.backends.cuda.matmul.allow_tf32,
        "torch_threads": torch.get_num_threads(), "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }  # fmt: skip


def _fmt(v: Any) -> str:
    """A table cell: floats with 3 significant digits (whole numbers from 1000 on), the rest as str."""
    if isinstance(v, float):
        return f"{v:.0f}" if abs(v) >= 1000 else f"{v:.3g}"
    return str(v)


def print_table(title: str, header: Sequence[str], rows: Sequence[Sequence[Any]]) -> None:
    """One section's table: a title line, the header and right-aligned columns."""
    cells = [list(header)] + [[_fmt(v) for v in r] for r in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(header))]
    print(f"\n== {title}")
    for i, r in enumerate(cells):
        print("  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)))
        if i == 0:
            print("  ".join("-" * w for w in widths))


def _parity_rows(sec: dict[str, Any]) -> tuple[str, list[str], list[list[Any]]]:
    tol = ", ".join(f"{k} <= {v:g}" for k, v in TOLERANCES.items())
    title = f"{sec['candidate']} vs {sec['reference']} ({tol}; first call {sec['first_call_s']:.2f} s)"
    header = ["px", "views", "gaussians", "worst out rel_l2", "worst grad rel_l2", "coverage", "passed"]
    rows = [[c["side_px"], c["views"], c.get("gaussians", ""), _worst(c, False), _worst(c, True),
             c.get("coverage", ""), c.get("passed", _why(c))] for c in sec["cases"]]  # fmt: skip
    return title, header, rows


def _speed_rows(sec: dict[str, Any]) -> tuple[str, list[str], list[list[Any]]]:
    header = ["px", "views", "gaussians", "backend", "fwd ms", "bwd ms", "total ms", "reps", "peak MiB"]
    rows = [[c["side_px"], c["views"], c["gaussians"], c["backend"], c.get("fwd_ms", _why(c)),
             c.get("bwd_ms", ""), c.get("total_ms", ""), c.get("reps", ""), c.get("peak_mib", "")]
            for c in sec["cases"]]  # fmt: skip
    return "forward + backward, medians", header, rows


def _training_rows(sec: dict[str, Any]) -> tuple[str, list[str], list[list[Any]]]:
    title = f"render {sec['render_backend']}, LPIPS {sec['lpips']}"
    header = ["preset", "precision", "batch", "px", "it/s", "samples/s", "steps", "bf16 correct", "peak MiB"]
    rows = [[c["preset"], c["precision"], c["batch"], c["side_px"], c.get("it_per_s", _why(c)),
             c.get("samples_per_s", ""), c.get("steps", ""), (c.get("bf16_check") or {}).get("correct", "-"),
             c.get("peak_mib", "")] for c in sec["cases"]]  # fmt: skip
    return title, header, rows


def _latency_rows(sec: dict[str, Any]) -> tuple[str, list[str], list[list[Any]]]:
    header = ["preset", "median s", "gaf s", "init s", "guidance s", "denoise s", "< 0.3 s", "peak MiB"]
    rows = [[c["preset"], c.get("median_s", _why(c)), c.get("gaf_s", ""), c.get("init_action_s", ""),
             c.get("guidance_s", ""), c.get("denoise_s", ""), c.get("under_paper_0_3_s", ""),
             c.get("peak_mib", "")] for c in sec["cases"]]  # fmt: skip
    return "8-step chunk, 3 DDIM steps, median of the runs", header, rows


def _memory_rows(sec: dict[str, Any]) -> tuple[str, list[str], list[list[Any]]]:
    return sec["source"], ["section", "peak MiB"], [list(kv) for kv in sec["peak_mib"].items()]


TABLES: dict[str, Callable[[dict[str, Any]], tuple[str, list[str], list[list[Any]]]]] = {
    "gsplat_parity": _parity_rows,
    "rasterizer_speed": _speed_rows,
    "training_throughput": _training_rows,
    "chunk_latency": _latency_rows,
    "gpu_memory": _memory_rows,
}


def print_report(report: dict[str, Any]) -> None:
    """The tables of every section (a skipped or failed section prints its status line)."""
    m = report["meta"]
    print(f"\ngpu_check on {m['device']} (torch {m['torch']}, CUDA {m['cuda']}, gsplat {m['gsplat']}), "
          f"{report['total_s']:.0f} s")  # fmt: skip
    for name in SECTIONS:
        sec = report["sections"].get(name, {"status": "missing"})
        if sec["status"] != "ok":
            print(f"\n== {name}: {sec['status']}")
            continue
        title, header, rows = TABLES[name](sec)
        print_table(f"{name} ({title})", header, rows)


def _why(case: dict[str, Any]) -> str:
    """Why a case has no figures: its ``skipped`` or ``error`` entry."""
    return str(case.get("skipped") or case.get("error") or "-")


def _worst(case: dict[str, Any], grads: bool) -> Any:
    """The largest ``rel_l2`` of a parity case's outputs (or gradients)."""
    errs = case.get("errors")
    if not errs:
        return ""
    return max(e["rel_l2"] for k, e in errs.items() if k.startswith("grad_") == grads)


def failed(report: dict[str, Any]) -> list[str]:
    """The sections that ended in an error, the cases that did (out of memory), and the parity when it did
    not pass."""
    bad = [n for n, s in report["sections"].items() if s["status"].startswith("error")]
    keys = ("preset", "precision", "backend", "side_px", "views")
    bad += [f"{n} ({' '.join(str(c[k]) for k in keys if k in c)}: {c['error']})"
            for n, s in report["sections"].items() for c in s.get("cases", []) if "error" in c]  # fmt: skip
    parity = report["sections"].get("gsplat_parity", {})
    if parity.get("status") == "ok" and not parity.get("passed"):
        bad.append("gsplat_parity (did not pass)")
    return bad


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("gpu_check.json"), help="JSON report (default ./gpu_check.json)")
    ap.add_argument("--dry-run", action="store_true", help="CPU, tiny sizes: the same code in under a minute")
    ap.add_argument("--budget-s", type=float, default=None, help="time budget of the whole run (default 450; dry 150)")
    args = ap.parse_args(argv)
    if not args.dry_run and not torch.cuda.is_available():
        print("gpu_check: no CUDA device (torch.cuda.is_available() is False); run it on a CUDA machine, "
              "or pass --dry-run for the CPU smoke run", file=sys.stderr)  # fmt: skip
        return 2
    t_start = time.monotonic()
    device = torch.device("cpu") if args.dry_run else torch.device("cuda", torch.cuda.current_device())
    budget = args.budget_s if args.budget_s is not None else (150.0 if args.dry_run else 450.0)
    reason = gsplat_unavailable(device)
    run = Run(device, DRY if args.dry_run else FULL, args.dry_run, t_start + budget,
              "dense" if args.dry_run else "gsplat", reason)  # fmt: skip
    probe_candidate(run)
    report: dict[str, Any] = {"meta": meta(run), "budget_s": budget, "sizes": dataclasses.asdict(run.sizes)}
    report["sections"] = {}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    sections: dict[str, Callable[[], dict[str, Any]]] = {
        "gsplat_parity": lambda: section_parity(run),
        "rasterizer_speed": lambda: section_speed(run),
        "training_throughput": lambda: section_training(run),
        "chunk_latency": lambda: section_latency(run),
        "gpu_memory": lambda: section_memory(run, report),
    }
    for name, fn in sections.items():
        run_section(name, fn, run, report, args.out)
    report["total_s"] = time.monotonic() - t_start
    bad = failed(report)
    report["failed"] = bad
    args.out.write_text(json.dumps(report, indent=2))
    print_report(report)
    print(f"\nwrote {args.out}" + (f"; FAILED: {', '.join(bad)}" if bad else ""))
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
