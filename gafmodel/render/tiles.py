"""Fast pure-PyTorch tile rasterizer (CPU or any device), forward and analytic backward.

Pipeline, vectorised (Python loops only over a handful of tile groups, never over Gaussians):

1. Project (``projection.py``, analytic backward) and keep the visible Gaussian-views, ordered by (image,
   depth).
2. Bin them to small screen tiles (the shape, 2x2 to 16x16 px, is picked per call from the footprints):
   per tile row, a Gaussian meets the run of tiles that its exact ``alpha >= 1/255`` ellipse reaches.
   One stable sort of the intersections by tile id gives per-tile lists in depth order.
3. Tiles are sorted by list length and processed in padded groups of similar length. In a group the
   exponent ``log(o) - q/2`` of every (tile pixel, listed Gaussian) pair is one small matmul (it is a
   quadratic polynomial in the pixel coordinates), then alpha, the 3DGS skip / cap / early-stop rules, the
   front-to-back transmittance (cumulative product) and colours/depth (batched matmul).
4. :class:`_TileRasterize` has an analytic backward: it keeps (or, for very large scenes, recomputes)
   the per-group weights, gets the compositing suffix sums by a reverse cumulative sum and reduces pixel
   gradients to per-Gaussian ones with one small matmul per group (moments of the pixel coordinates), so
   nothing of size pixels x Gaussians goes through autograd.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor

from gafmodel.render.projection import ALPHA_MAX, ALPHA_MIN, T_MIN, Projected, project_gaussians

# Tile shapes (width, height) the planner chooses from.
_TILE_SHAPES = ((2, 2), (4, 2), (4, 4), (8, 4), (8, 8), (16, 8), (16, 16))
# Relative cost of one Gaussian-tile intersection against one dense (pixel, Gaussian) evaluation.
_ISECT_COST = 16.0
# Dense elements (tile pixels x padded list length x tiles) per processed group.
_GROUP_BUDGET = 1 << 21
# Above this many dense elements in one call the backward recomputes alphas instead of keeping them.
_SAVE_BUDGET = 1 << 26
# Stand-in log-opacity of empty list slots (exp gives exactly 0 in float32 and float64).
_EMPTY_LOGO = -1.0e4
# Rows of the packed per-Gaussian parameters (_ONE: a row of ones, for sum_k w in the same matmul).
_MX, _MY, _CA, _CB, _CC, _LOGO, _R, _G, _B, _Z, _ONE = range(11)


@dataclass
class _Group:
    tiles: Tensor  # (nt,) global tile ids
    slots: Tensor  # (nt, Kp) packed-Gaussian column per slot (G = empty slot)
    centre: Tensor  # (2, nt, 1) tile centre (u, v) in px


@dataclass
class _Plan:
    tile_w: int
    tile_h: int
    n_tiles: int  # over all images
    n_gauss: int
    groups: list[_Group]
    basis: Tensor  # (P, 6) [1, u, v, u^2, u v, v^2] of the tile pixels, centred on the tile centre
    save: bool


def _choose_tile(bbox: Tensor) -> tuple[int, int]:
    """Pick the tile shape with the lowest estimated cost for these pixel boxes ``(G, 4)``.

    A box ``L`` px wide meets on average ``(L - 1) / tw + 1`` tile columns, so the expected intersection
    count of every shape follows from three sums over the boxes.
    """
    if bbox.shape[0] == 0:
        return _TILE_SHAPES[2]
    lw = (bbox[:, 1] - bbox[:, 0]).double()
    lh = (bbox[:, 3] - bbox[:, 2]).double()
    s_xy, s_x, s_y, n = float((lw * lh).sum()), float(lw.sum()), float(lh.sum()), bbox.shape[0]
    best, best_cost = _TILE_SHAPES[0], math.inf
    for tw, th in _TILE_SHAPES:
        n_isect = s_xy / (tw * th) + s_x / tw + s_y / th + n
        cost = n_isect * (_ISECT_COST + tw * th)
        if cost < best_cost:
            best, best_cost = (tw, th), cost
    return best


def _ellipse_row_runs(
    bbox: Tensor, means2d: Tensor, cov2d: Tensor, opacities: Tensor, tw: int, th: int
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """For each Gaussian and each tile row its bounding box spans, the run of tiles that the
    ``alpha >= 1/255`` ellipse ``d^T Sigma^-1 d <= 2 ln(255 o)`` actually reaches.

    Returns ``(gauss (R,), tile_row (R,), tx_first (R,), n_tiles (R,))``; ``n_tiles`` may be 0.
    Exact up to a small safety margin: the ellipse cut by a horizontal band is convex, its x extent is
    reached at the band's point closest to the ellipse's leftmost / rightmost point.
    """
    device, dt = bbox.device, means2d.dtype
    G = bbox.shape[0]
    sh = th.bit_length() - 1  # th is a power of two
    ty0 = bbox[:, 2] >> sh
    nrows = (bbox[:, 3] >> sh) - ty0 + 1
    gauss = torch.repeat_interleave(torch.arange(G, device=device), nrows)
    row_start = torch.cumsum(nrows, 0) - nrows
    ty = (ty0 - row_start).index_select(0, gauss).add_(torch.arange(gauss.numel(), device=device))

    # Per-Gaussian constants, gathered per row in one go (columns of one packed table).
    sxx, sxy, syy = cov2d.unbind(-1)
    qm = 2.0 * torch.log((opacities * 255.0).clamp_min(1.0)) * (1.0 + 1e-4) + 1e-4
    table = torch.stack(
        [
            means2d[:, 0],
            means2d[:, 1],
            torch.sqrt(qm * syy),  # y half-extent
            sxy / syy,  # x of the chord midpoint per unit y
            (sxx * syy - sxy * sxy) / syy,  # conditional variance of x given y
            sxy * torch.sqrt(qm / sxx),  # y of the rightmost point (leftmost: minus)
            qm,
            1.0 / syy,
            *bbox.to(dt).unbind(-1),
        ]
    )  # (12, G)
    mx, my, ry, k, cond, dy_ext, qm_r, inv_syy, u0, u1, v0, v1 = table.index_select(1, gauss).unbind(0)
    tyf = ty.to(dt)
    vl = torch.maximum(tyf * th, v0).sub_(my).clamp_min_(-ry)  # band of pixel-centre rows, relative
    vh = torch.minimum(tyf * th + (th - 1), v1).sub_(my).clamp_max_(ry)
    dy_l = torch.minimum(torch.maximum(-dy_ext, vl), vh)
    dy_r = torch.minimum(torch.maximum(dy_ext, vl), vh)
    half_l = (qm_r - dy_l * dy_l * inv_syy).mul_(cond).clamp_min_(0.0).sqrt_()
    half_r = (qm_r - dy_r * dy_r * inv_syy).mul_(cond).clamp_min_(0.0).sqrt_()
    margin = 1e-3
    ua = torch.maximum(torch.ceil((mx - margin).add_(k * dy_l).sub_(half_l)), u0)
    ub = torch.minimum(torch.floor((mx + margin).add_(k * dy_r).add_(half_r)), u1)
    # (float arithmetic instead of bool masks and floor division: several times faster on CPU)
    tx_first = torch.floor(ua * (1.0 / tw))  # tile sizes are powers of two: exact
    n = torch.floor(ub * (1.0 / tw)).sub_(tx_first).add_(1.0)
    n.mul_((ub - ua + 1.0).clamp_(0.0, 1.0)).mul_((vh - vl).sign_().add_(1.0).clamp_(0.0, 1.0))  # empty runs
    return gauss, ty, tx_first.to(torch.int64), n.to(torch.int64)


def _make_plan(
    img: Tensor,
    bbox: Tensor,
    means2d: Tensor,
    cov2d: Tensor,
    opacities: Tensor,
    n_images: int,
    width: int,
    height: int,
) -> _Plan:
    """Bin depth-ordered Gaussian-views to tiles and group the tiles (no autograd).

    ``img (G,)`` image id, ``bbox (G, 4)`` inclusive pixel box, ``means2d (G, 2)``, ``cov2d (G, 3)``
    (dilated, ``xx, xy, yy``), ``opacities (G,)``; the Gaussians must be sorted by (image, depth).
    """
    device, dt = bbox.device, means2d.dtype
    G = bbox.shape[0]
    tw, th = _choose_tile(bbox)
    ntx, nty = -(-width // tw), -(-height // th)
    n_tiles = n_images * ntx * nty
    tile_px = tw * th
    pv_, pu_ = torch.meshgrid(torch.arange(th, device=device), torch.arange(tw, device=device), indexing="ij")
    pu = pu_.reshape(-1).to(dt) - (tw - 1) / 2
    pv = pv_.reshape(-1).to(dt) - (th - 1) / 2
    basis = torch.stack([torch.ones_like(pu), pu, pv, pu * pu, pu * pv, pv * pv], dim=-1)  # (P, 6)

    gauss, ty, tx_first, n_run = _ellipse_row_runs(bbox, means2d, cov2d, opacities, tw, th)
    run = torch.repeat_interleave(torch.arange(gauss.numel(), device=device), n_run)
    run_start = torch.cumsum(n_run, 0) - n_run
    first_tile = (img.index_select(0, gauss) * nty + ty) * ntx + tx_first
    tile = (first_tile - run_start).index_select(0, run).add_(torch.arange(run.numel(), device=device))
    del run_start, first_tile

    key = tile.to(torch.int32) if n_tiles < 2**31 else tile
    _, perm = torch.sort(key, stable=True)  # the runs are Gaussian-major: (tile, depth) order
    gid_sorted = gauss.index_select(0, run.index_select(0, perm))
    del run, perm
    tcount = torch.bincount(tile, minlength=n_tiles)
    tstart = torch.cumsum(tcount, 0) - tcount

    order = torch.argsort(tcount, descending=True, stable=True)
    counts_sorted = tcount[order].tolist()
    n_nonempty = sum(1 for k in counts_sorted if k > 0)
    groups: list[_Group] = []
    i = 0
    n_dense = 0
    last = max(gid_sorted.numel() - 1, 0)
    while i < n_nonempty:
        kp = counts_sorted[i]
        j = min(n_nonempty, i + max(1, _GROUP_BUDGET // (kp * tile_px)))
        tiles = order[i:j]
        ar = torch.arange(kp, device=device)
        valid = ar[None, :] < tcount[tiles][:, None]
        slot_idx = (tstart[tiles][:, None] + ar[None, :]).clamp_max(last)
        slots = torch.where(valid, gid_sorted[slot_idx], torch.full_like(slot_idx, G))
        local = tiles % (ntx * nty)
        centre = torch.stack([(local % ntx) * tw, torch.div(local, ntx, rounding_mode="floor") * th]).to(dt)
        centre[0] += (tw - 1) / 2
        centre[1] += (th - 1) / 2
        groups.append(_Group(tiles, slots, centre[:, :, None]))
        n_dense += (j - i) * kp * tile_px
        i = j
    return _Plan(tw, th, n_tiles, G, groups, basis, save=n_dense <= _SAVE_BUDGET)


def _group_forward(prm: Tensor, grp: _Group, basis: Tensor) -> tuple[Tensor, Tensor, Tensor | None]:
    """Compositing weights of one tile group from its packed parameters ``prm (11, nt, Kp)``.

    Returns ``w (nt, P, Kp)`` = alpha x transmittance before (0 where skipped or after the early stop),
    ``r = alpha / (1 - alpha)`` (same shape, 0 where w is) and a bool mask of capped alphas (None when
    there is none). The final transmittance is ``1 - sum_k w``.
    """
    mx = prm[_MX] - grp.centre[0]  # (nt, Kp), relative to the tile centre
    my = prm[_MY] - grp.centre[1]
    a, b, c = prm[_CA], prm[_CB], prm[_CC]
    # log(o) - q/2, q = a dx^2 + 2 b dx dy + c dy^2 with dx = u - mx, as a polynomial in the centred pixel
    # coordinates (u, v) with basis [1, u, v, u^2, u v, v^2]: one small matmul per group
    nt, kp = mx.shape
    coef = torch.empty(nt, 6, kp, dtype=mx.dtype, device=mx.device)
    c1 = torch.mul(a, mx, out=coef[:, 1]).addcmul_(b, my)
    c2 = torch.mul(c, my, out=coef[:, 2]).addcmul_(b, mx)
    torch.addcmul(prm[_LOGO], mx, c1, value=-0.5, out=coef[:, 0]).addcmul_(my, c2, value=-0.5)
    torch.mul(a, -0.5, out=coef[:, 3])
    torch.neg(b, out=coef[:, 4])
    torch.mul(c, -0.5, out=coef[:, 5])
    # (Bool masks are slow on CPU: thresholds and float indicators instead.)
    # exp of arguments below about -87 takes a slow underflow path (10-100x): clamp first, the result is
    # skipped as < 1/255 either way
    alpha = torch.matmul(basis, coef).clamp_(min=-30.0).exp_().clamp_(max=ALPHA_MAX)  # (nt, P, Kp)
    F.threshold_(alpha, _below(ALPHA_MIN, alpha.dtype), 0.0)  # alpha < 1/255 -> skipped
    capped = None
    if bool((prm[_LOGO] >= math.log(ALPHA_MAX) - 1e-6).any()):  # only opacities >= 0.99 can be capped
        capped = alpha >= ALPHA_MAX
        capped = capped if bool(capped.any()) else None
    one_minus = torch.rsub(alpha, 1.0)
    t_after = torch.cumprod(one_minus, dim=-1)
    t_after = F.threshold_(t_after, T_MIN, 0.0)  # 0 once T after <= 1e-4: the walk has stopped
    r = alpha.div_(one_minus)
    r.mul_(torch.sign(t_after, out=one_minus))
    w = t_after.mul_(r)  # T_after alpha / (1 - alpha) = T_before alpha
    return w, r, capped


@functools.cache
def _below(x: float, dtype: torch.dtype) -> float:
    """The largest ``dtype`` value below ``x`` (so that ``threshold(t, _below(x), 0)`` keeps ``t >= x``)."""
    xt = torch.tensor(x, dtype=dtype)
    return float(torch.nextafter(xt, torch.zeros_like(xt)))


class _TileRasterize(torch.autograd.Function):
    """Composite depth-ordered screen-space Gaussians into tiles; analytic backward."""

    @staticmethod
    def forward(  # type: ignore[override]
        ctx,
        means2d: Tensor,
        conics: Tensor,
        opacities: Tensor,
        colors: Tensor,
        depths: Tensor,
        plan: _Plan,
    ) -> tuple[Tensor, Tensor, Tensor]:
        G = plan.n_gauss
        dt, dev = means2d.dtype, means2d.device
        packed = torch.empty(11, G + 1, dtype=dt, device=dev)
        packed[:, G] = 0.0
        packed[_LOGO, G] = _EMPTY_LOGO
        packed[_MX : _MY + 1, :G] = means2d.detach().T
        packed[_CA, :G] = conics[:, 0].detach()
        packed[_CB, :G] = conics[:, 1].detach()
        packed[_CC, :G] = conics[:, 2].detach()
        packed[_LOGO, :G] = torch.log(opacities.detach())
        packed[_R : _B + 1, :G] = colors.detach().T
        packed[_Z, :G] = depths.detach()
        packed[_ONE, :G] = 1.0

        P = plan.tile_w * plan.tile_h
        out = torch.zeros(plan.n_tiles, P, 5, dtype=dt, device=dev)  # r, g, b, depth, sum of weights
        saved: list[tuple[Tensor, Tensor, Tensor, Tensor | None]] = []
        for grp in plan.groups:
            nt, kp = grp.slots.shape
            prm = packed.index_select(1, grp.slots.reshape(-1)).view(11, nt, kp)
            w, r, capped = _group_forward(prm, grp, plan.basis)
            out.index_copy_(0, grp.tiles, torch.bmm(w, prm[_R:].permute(1, 2, 0)))  # (nt, P, 5)
            if plan.save:
                saved.append((prm, w, r, capped))
        t_final = torch.rsub(out[..., 4], 1.0)
        ctx.plan = plan
        ctx.saved_groups = saved
        ctx.save_for_backward(packed, opacities, t_final)
        return out[..., :3], out[..., 3], t_final

    @staticmethod
    def backward(ctx, g_rgb: Tensor, g_depth: Tensor, g_tfinal: Tensor):  # type: ignore[override]
        plan: _Plan = ctx.plan
        packed, opacities, t_final = ctx.saved_tensors
        G = plan.n_gauss
        g_cz_all = torch.cat([g_rgb, g_depth[..., None]], dim=-1)  # (n_tiles, P, 4)
        g_tt_all = g_tfinal * t_final  # (n_tiles, P)
        basis_t = plan.basis.T.contiguous()  # (6, P)
        grads = torch.zeros(10, G + 1, dtype=packed.dtype, device=packed.device)
        for k, grp in enumerate(plan.groups):
            if plan.save:
                prm, w, r, capped = ctx.saved_groups[k]
            else:
                nt, kp = grp.slots.shape
                prm = packed.index_select(1, grp.slots.reshape(-1)).view(11, nt, kp)
                w, r, capped = _group_forward(prm, grp, plan.basis)
            g_cz = g_cz_all.index_select(0, grp.tiles)  # (nt, P, 4)
            # v = w dL/dw; u = alpha dL/dalpha = v - r (sum_{j>i} v_j + gT T_final)
            v = torch.bmm(g_cz, prm[_R:_ONE].permute(1, 0, 2)).mul_(w)  # (nt, P, Kp)
            rest = v.sum(dim=-1, keepdim=True).add_(g_tt_all.index_select(0, grp.tiles)[:, :, None])
            u = torch.cumsum(v, dim=-1).neg_().add_(rest).mul_(r)
            u = torch.sub(v, u, out=u)
            if capped is not None:
                u.masked_fill_(capped, 0.0)
            nt, kp = grp.slots.shape
            slot_grads = torch.empty(10, nt, kp, dtype=u.dtype, device=u.device)
            m1, mu, mv, muu, muv, mvv = torch.matmul(basis_t, u).unbind(1)  # (nt, Kp): sums of u (1, u, ...)
            slot_grads[5] = m1  # d alpha / d o = alpha / o: divided by the opacity below
            slot_grads[6:] = torch.bmm(g_cz.transpose(1, 2), w).transpose(0, 1)  # colours, depth
            mx = prm[_MX] - grp.centre[0]
            my = prm[_MY] - grp.centre[1]
            a_, b_, c_ = prm[_CA], prm[_CB], prm[_CC]
            sx = torch.addcmul(mu, mx, m1, value=-1.0)  # sum u dx, dx = pixel - mean (tile-centred)
            sy = torch.addcmul(mv, my, m1, value=-1.0)
            # dL/dq = -u / 2 and dq/dmean = -2 Sigma^-1 d  =>  dL/dmean = Sigma^-1 sum(u d)
            torch.addcmul(a_ * sx, b_, sy, out=slot_grads[0])
            torch.addcmul(b_ * sx, c_, sy, out=slot_grads[1])
            # dL/dconic = -1/2 sum(u dx^2), -sum(u dx dy) (b enters q twice), -1/2 sum(u dy^2)
            torch.addcmul(muu, mx, mu + sx, value=-1.0, out=slot_grads[2]).mul_(-0.5)
            torch.addcmul(torch.addcmul(muv, mx, mv, value=-1.0), my, sx, value=-1.0, out=slot_grads[3]).neg_()
            torch.addcmul(mvv, my, mv + sy, value=-1.0, out=slot_grads[4]).mul_(-0.5)
            grads.index_add_(1, grp.slots.reshape(-1), slot_grads.reshape(10, -1))
        grads = grads[:, :G]
        g_means2d = grads[0:2].T
        g_conics = grads[2:5].T
        g_opac = grads[5] / opacities.detach()
        g_colors = grads[6:9].T
        g_depths = grads[9]
        return g_means2d, g_conics, g_opac, g_colors, g_depths, None


def _visible_sorted(proj: Projected, n_per_image: int) -> tuple[Tensor, Tensor]:
    """Flat indices into ``(B * C * N)`` of visible Gaussian-views, ordered by (image, depth), and their
    image ids."""
    idx = proj.visible.reshape(-1).nonzero().squeeze(1)
    depth = proj.depths.detach().reshape(-1).index_select(0, idx).double()
    img = torch.div(idx, n_per_image, rounding_mode="floor")
    key = img + depth / (1.0 + depth)  # depth >= 0.01 maps monotonically into [img, img + 1)
    order = torch.argsort(key, stable=True)
    return idx.index_select(0, order), img.index_select(0, order)


def rasterize_tiles(
    means: Tensor,
    quats: Tensor,
    scales: Tensor,
    opacities: Tensor,
    colors: Tensor,
    K: Tensor,
    T_cam_from_world: Tensor,
    width: int,
    height: int,
    background: Tensor,
) -> tuple[Tensor, Tensor, Tensor]:
    """Tile rasterizer on batched inputs (validated by :func:`gafmodel.render.rasterize`).

    Args: means ``(B, N, 3)``, quats ``(B, N, 4)`` xyzw, scales ``(B, N, 3)``, opacities ``(B, N)``,
    colors ``(B, N, 3)``, K ``(B, C, 3, 3)``, T_cam_from_world ``(B, C, 4, 4)``, background ``(B, C, 3)``.
    Returns rgb ``(B, C, H, W, 3)``, alpha ``(B, C, H, W)``, depth ``(B, C, H, W)`` (``sum_i w_i z_i``).
    """
    B, N = means.shape[:2]
    C = K.shape[1]
    I = B * C
    proj = project_gaussians(
        means, quats, scales, opacities, K, T_cam_from_world, width, height, analytic_backward=True
    )
    idx, img = _visible_sorted(proj, N)
    scene_idx = torch.div(img, C, rounding_mode="floor") * N + idx % N  # into (B * N)

    means2d = proj.means2d.reshape(-1, 2).index_select(0, idx)
    conics = proj.conics.reshape(-1, 3).index_select(0, idx)
    depths = proj.depths.reshape(-1).index_select(0, idx)
    opac = opacities.reshape(-1).index_select(0, scene_idx)
    cols = colors.reshape(-1, 3).index_select(0, scene_idx)
    with torch.no_grad():
        plan = _make_plan(
            img,
            proj.bbox.reshape(-1, 4).index_select(0, idx),
            means2d.detach(),
            proj.cov2d.detach().reshape(-1, 3).index_select(0, idx),
            opac.detach(),
            I,
            width,
            height,
        )
    rgb_t, depth_t, tfinal_t = _TileRasterize.apply(means2d, conics, opac, cols, depths, plan)

    tw, th = plan.tile_w, plan.tile_h
    ntx, nty = -(-width // tw), -(-height // th)

    def untile(x: Tensor) -> Tensor:  # (I * nty * ntx, th * tw, ...) -> (B, C, H, W, ...)
        rest = x.shape[2:]
        x = x.reshape(I, nty, ntx, th, tw, *rest).transpose(2, 3).reshape(I, nty * th, ntx * tw, *rest)
        return x[:, :height, :width].reshape(B, C, height, width, *rest)

    t_final = untile(tfinal_t)
    rgb = untile(rgb_t) + t_final[..., None] * background[:, :, None, None, :]
    return rgb, 1.0 - t_final, untile(depth_t)
