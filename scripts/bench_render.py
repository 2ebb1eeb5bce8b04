"""Benchmark of gafmodel.render's torch tile rasterizer against a naive padded-tile baseline.

Scenes look like GAF's per-pixel predicted clouds: one Gaussian per input pixel of 2 or 3 cameras at
128x128 (32768 / 49152 Gaussians) lying on a table with a bump, 0.5-1.6 m in front of the cameras, scales
log-uniform in 1 mm - 2 cm, random rotations, opacities in (0.01, 0.99). Rendered into 2 or 3 of the
cameras at 128x128. Forward = the rasterize call; backward = ``loss.backward()`` for a random linear loss on
rgb, alpha and depth. Medians over ``--reps`` runs (the baseline over ``--baseline-reps``). ``speed-up`` is
the ratio of wall-clock fwd+bwd times, ``cpu x`` the ratio of the process CPU times (with ``--threads 1``
the latter is the figure that survives a machine shared with other jobs; on an oversubscribed machine
torch's intra-op threads wait on each other, which penalises the many-op tile path more than the few
big ops of the baseline).

The baseline (kept here, not in the library) is the plain padded-tile pure-torch rasterizer: 16x16
tiles binned by bounding box, processed 16 tiles at a time with every depth-sorted list padded to the
longest of the chunk, all (pixel, Gaussian) alphas as one dense tensor, cumprod transmittance, plain
autograd for the backward. It applies the same rules as the
library (same projection, 1/255 skip, 1e-4 early stop, 0.99 cap), so both give the same images (to
1e-15 in float64); in float32 a few pixels differ where an alpha or a transmittance sits within rounding
of a threshold. The script prints the largest difference and the share of pixels off by more than 1e-4.

Usage: ``.venv/bin/python scripts/bench_render.py [--reps 3] [--baseline-reps 1] [--quick] [--threads N]``
"""

from __future__ import annotations

import argparse
import functools
import math
import os
import statistics
import time

import torch

from gafmodel.geometry import look_at
from gafmodel.render import rasterize
from gafmodel.render.projection import ALPHA_MAX, ALPHA_MIN, T_MIN, project_gaussians


def make_scene(n_input_views: int, n_render_views: int, size: int = 128, seed: int = 0):
    """A per-pixel Gaussian cloud of ``n_input_views`` cameras and ``n_render_views`` cameras to render.

    Returns means, quats (xyzw), scales, opacities, colors, K ``(C, 3, 3)``, T_cam_from_world ``(C, 4, 4)``.
    """
    g = torch.Generator().manual_seed(seed)
    f = 0.5 * size / math.tan(math.radians(30.0))  # 60 deg field of view
    K = torch.tensor([[f, 0.0, (size - 1) / 2], [0.0, f, (size - 1) / 2], [0.0, 0.0, 1.0]])
    cams = []
    for az_deg in (-40.0, 0.0, 40.0):
        az, el = math.radians(az_deg), math.radians(50.0)
        eye = 0.8 * torch.tensor([math.cos(el) * math.sin(az), -math.cos(el) * math.cos(az), math.sin(el)])
        cams.append(look_at(eye, torch.zeros(3)))
    T_all = torch.stack(cams)
    v, u = torch.meshgrid(
        torch.arange(size, dtype=torch.float32), torch.arange(size, dtype=torch.float32), indexing="ij"
    )
    pts = []
    for c in range(n_input_views):
        rays_cam = torch.stack([(u - K[0, 2]) / f, (v - K[1, 2]) / f, torch.ones_like(u)], -1).reshape(-1, 3)
        T_world_from_cam = torch.linalg.inv(T_all[c])
        rays = rays_cam @ T_world_from_cam[:3, :3].T
        origin = T_world_from_cam[:3, 3]
        p = origin + (-origin[2] / rays[:, 2])[:, None] * rays  # table plane z = 0
        p[:, 2] += 0.08 * torch.exp(-((p[:, 0] - 0.1) ** 2 + (p[:, 1] + 0.05) ** 2) / 0.005)  # an object
        pts.append(p)
    means = torch.cat(pts) + 0.003 * torch.randn(n_input_views * size * size, 3, generator=g)
    n = means.shape[0]
    quats = torch.randn(n, 4, generator=g)
    scales = torch.exp(torch.empty(n, 3).uniform_(math.log(1e-3), math.log(2e-2), generator=g))
    opacities = torch.rand(n, generator=g) * 0.98 + 0.01
    colors = torch.rand(n, 3, generator=g)
    Ks = K.expand(n_render_views, 3, 3).clone()
    return means, quats, scales, opacities, colors, Ks, T_all[:n_render_views].clone()


def naive_padded_tiles(
    means,
    quats,
    scales,
    opacities,
    colors,
    K,
    T_cam_from_world,
    width,
    height,
    tile: int = 16,
    chunk_tiles: int = 16,
):
    """The plain padded-tile baseline (unbatched inputs, black background, autograd backward)."""
    C, N = K.shape[0], means.shape[0]
    proj = project_gaussians(
        means[None],
        quats[None],
        scales[None],
        opacities[None],
        K[None],
        T_cam_from_world[None],
        width,
        height,
    )
    ntx, nty = -(-width // tile), -(-height // tile)
    n_tiles = C * ntx * nty
    with torch.no_grad():
        vis = proj.visible[0].reshape(-1)
        idx = vis.nonzero().squeeze(1)
        img = idx // N
        bb = proj.bbox[0].reshape(-1, 4)[idx]
        tiles_g, gauss_g = [], []
        tx0, tx1, ty0, ty1 = bb[:, 0] // tile, bb[:, 1] // tile, bb[:, 2] // tile, bb[:, 3] // tile
        for dy in range(int((ty1 - ty0).max()) + 1 if idx.numel() else 0):
            for dx in range(int((tx1 - tx0).max()) + 1):
                m = (ty0 + dy <= ty1) & (tx0 + dx <= tx1)
                tiles_g.append((img[m] * nty + ty0[m] + dy) * ntx + tx0[m] + dx)
                gauss_g.append(idx[m])
        tid = torch.cat(tiles_g)
        gsel = torch.cat(gauss_g)
        depth = proj.depths[0].reshape(-1)[gsel]
        order = torch.argsort(depth)
        order = order[torch.argsort(tid[order], stable=True)]
        tid, gsel = tid[order], gsel[order]
        counts = torch.bincount(tid, minlength=n_tiles)
        starts = torch.cumsum(counts, 0) - counts
        M = int(counts.max())
        ar = torch.arange(M)
        valid = ar[None] < counts[:, None]
        slot = torch.where(valid, gsel[(starts[:, None] + ar[None]).clamp_max(gsel.numel() - 1)], 0)
    m2d = proj.means2d[0].reshape(-1, 2)
    con = proj.conics[0].reshape(-1, 3)
    z = proj.depths[0].reshape(-1)
    opac = opacities.repeat(C)
    col = colors.repeat(C, 1)
    pv, pu = torch.meshgrid(torch.arange(tile, dtype=means.dtype), torch.arange(tile, dtype=means.dtype), indexing="ij")
    pu, pv = pu.reshape(-1), pv.reshape(-1)
    out = []
    for t0 in range(0, n_tiles, chunk_tiles):
        t = torch.arange(t0, min(n_tiles, t0 + chunk_tiles))
        mc = max(int(counts[t].max()), 1)  # pad the chunk's tiles to its longest list
        s, ok = slot[t, :mc], valid[t, :mc]
        lt = t % (ntx * nty)
        ou, ov = (lt % ntx) * tile, (lt // ntx) * tile
        dx = (ou[:, None, None] + pu[None, :, None]) - m2d[s][:, None, :, 0]
        dy = (ov[:, None, None] + pv[None, :, None]) - m2d[s][:, None, :, 1]
        c = con[s][:, None]
        q = c[..., 0] * dx * dx + 2 * c[..., 1] * dx * dy + c[..., 2] * dy * dy
        a = torch.clamp(opac[s][:, None] * torch.exp(-0.5 * q), max=ALPHA_MAX)
        a = torch.where((a >= ALPHA_MIN) & ok[:, None], a, torch.zeros_like(a))
        with torch.no_grad():
            inc = torch.cumprod(1 - a, -1) > T_MIN
        a = a * inc
        T_after = torch.cumprod(1 - a, -1)
        T_before = torch.cat([torch.ones_like(T_after[..., :1]), T_after[..., :-1]], -1)
        w = a * T_before
        rgb = torch.einsum("tpk,tkc->tpc", w, col[s])
        dep = torch.einsum("tpk,tk->tp", w, z[s])
        out.append(torch.cat([rgb, dep[..., None], 1 - T_after[..., -1:]], -1))
    o = torch.cat(out).reshape(C, nty, ntx, tile, tile, 5).transpose(2, 3).reshape(C, nty * tile, ntx * tile, 5)
    o = o[:, :height, :width]
    return o[..., :3], o[..., 4], o[..., 3]


def time_fwd_bwd(fn, params, reps: int):
    """Median wall-clock forward and backward times (s), median CPU time of both (s, this process,
    all threads), and the last run's outputs and gradients."""
    fwd, bwd, cpu, result = [], [], [], None
    for r in range(reps):
        for p in params:
            p.grad = None
        c0 = time.process_time()
        t0 = time.perf_counter()
        rgb, alpha, depth = fn()
        t1 = time.perf_counter()
        gen = torch.Generator().manual_seed(r)
        loss = (
            (rgb * torch.rand(rgb.shape, generator=gen)).sum()
            + (alpha * torch.rand(alpha.shape, generator=gen)).sum()
            + (depth * torch.rand(depth.shape, generator=gen)).sum()
        )
        t2 = time.perf_counter()
        loss.backward()
        t3 = time.perf_counter()
        cpu.append(time.process_time() - c0)
        fwd.append(t1 - t0)
        bwd.append(t3 - t2)
        result = (rgb.detach(), alpha.detach(), depth.detach(), [p.grad.clone() for p in params])
    return statistics.median(fwd), statistics.median(bwd), statistics.median(cpu), result


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=3, help="runs of the tile rasterizer per case (median)")
    ap.add_argument("--baseline-reps", type=int, default=1, help="runs of the naive baseline per case")
    ap.add_argument("--quick", action="store_true", help="only the 2-view, 32k case")
    ap.add_argument("--threads", type=int, default=0, help="torch threads (default: torch's choice)")
    args = ap.parse_args()
    size = 128
    cases = [(2, 2), (2, 3), (3, 2), (3, 3)]  # (input views -> Gaussians, rendered views)
    if args.quick:
        cases = cases[:1]
    if args.threads:
        torch.set_num_threads(args.threads)
    print(
        f"torch {torch.__version__}, {torch.get_num_threads()} threads, {os.cpu_count()} cores, "
        f"load average {os.getloadavg()[0]:.2f} (on a shared machine timings are noisy)"
    )
    header = (
        f"{'views':>5} {'gaussians':>9} | {'tile fwd':>8} {'tile bwd':>8} {'tile sum':>8} | "
        f"{'naive fwd':>9} {'naive bwd':>9} {'naive sum':>9} | {'speed-up':>8} "
        f"{'cpu x':>6} | {'max |diff|':>10} {'px >1e-4':>8}"
    )
    print(header)
    print("-" * len(header))
    for n_in, n_views in cases:
        scene = make_scene(n_in, n_views, size)
        params = [t.clone().requires_grad_() for t in scene[:5]]
        K, T = scene[5], scene[6]
        tf, tb, tc, tres = time_fwd_bwd(
            functools.partial(rasterize, *params, K, T, size, size, backend="torch"), params, args.reps
        )
        nf, nb, nc, nres = time_fwd_bwd(
            functools.partial(naive_padded_tiles, *params, K, T, size, size), params, args.baseline_reps
        )
        diffs = [
            (a - b).abs().reshape(a.shape[0], a.shape[1], a.shape[2], -1).amax(-1)
            for a, b in zip(tres[:3], nres[:3], strict=True)
        ]
        diff = max(float(d.max()) for d in diffs)
        frac = float(torch.stack(diffs).amax(0).gt(1e-4).float().mean())
        print(
            f"{n_views:>5} {params[0].shape[0]:>9} | {tf:>7.3f}s {tb:>7.3f}s {tf + tb:>7.3f}s | "
            f"{nf:>8.3f}s {nb:>8.3f}s {nf + nb:>8.3f}s | {(nf + nb) / (tf + tb):>7.1f}x "
            f"{nc / tc:>5.1f}x | {diff:>10.2e} {frac:>8.2%}"
        )
    print(f"load average at the end {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
