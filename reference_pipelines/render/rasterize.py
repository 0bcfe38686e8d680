"""Pure-PyTorch tile rasterizer: front-to-back alpha compositing of projected Gaussians with gsplat's rules.

The image is cut into square tiles of ``tile_size`` pixels. Every visible Gaussian is listed once per tile its
ellipse of non-negligible alpha (``alpha >= 1/255``) touches (an *entry*); entries are sorted by tile and, inside a
tile, by camera depth (ties by input order, like gsplat's stable radix sort). Tiles with lists of similar length are
then batched, their lists padded to the longest, and every entry is evaluated densely on its tile's pixels: the
exponent is one batched GEMM against the monomials of the pixel offsets, the transmittance a cumulative product of
``1 - alpha`` along each list (as gsplat's loop computes it), and the colour sum a batched GEMM of weights and
features. The backward pass is
written by hand (:class:`_Composite`) from the stored alphas and transmittances (8 bytes per evaluated pair in
float32), with the suffix sums ``sum_{j > k} w_j (g . f_j)`` as reversed cumulative sums. Chunks of at most
``chunk_elems`` evaluated pairs bound the temporaries.

Rules (gsplat ``rasterize_to_pixels``, "classic" mode):
    - pixel (i, j) is sampled at its centre (j + 0.5, i + 0.5);
    - ``sigma = 0.5 (a dx^2 + c dy^2) + b dx dy`` with the conic (a, b, c); ``alpha = min(0.999, o exp(-sigma))``;
    - a pair with ``alpha < 1/255`` is skipped (gsplat also skips ``sigma < 0``, which a positive-definite conic
      cannot give; our polynomial evaluation clamps the rounding error at 0 instead);
    - a pixel stops before the Gaussian that would bring its transmittance to ``<= 1e-4`` (exclusive);
    - gradients treat the skip and stop decisions, and the 0.999 clamp, as constants (zero gradient where clamped).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from .projection import ALPHA_THRESHOLD, MAX_ALPHA, TRANSMITTANCE_MIN

__all__ = ["TileEntries", "build_tile_entries", "composite"]

#: Chunks up to this many padded (pair, pixel) elements ignore the similar-length rule.
_SMALL_CHUNK = 1 << 16


@dataclass
class TileEntries:
    """The sorted (tile, Gaussian) list of one render.

    Attributes:
        gauss: (E,) int64 index into the visible-Gaussian arrays, sorted by tile then depth.
        tile: (E,) int64 global tile id ``cam * n_tiles + ty * n_tx + tx`` of each entry (non-decreasing).
        seg_tiles: (S,) int64 the distinct tile ids, one per segment.
        seg_starts: (S + 1,) int64 entry offsets of the segments (``seg_starts[-1] == E``).
        tile_size: tile edge in pixels.
        n_tx: tiles per image row.
        n_ty: tiles per image column.
    """

    gauss: Tensor
    tile: Tensor
    seg_tiles: Tensor
    seg_starts: Tensor
    tile_size: int
    n_tx: int
    n_ty: int

    @property
    def n_entries(self) -> int:
        """The number of (tile, Gaussian) entries E."""
        return int(self.gauss.shape[0])


def segment_ids(counts: Tensor) -> Tensor:
    """``repeat_interleave(arange(len(counts)), counts)``: the segment index of every element (counts may be 0).

    (Written with ``searchsorted`` because ``torch.repeat_interleave`` with a tensor of repeats costs a fixed ~20 ms
    per call in torch 2.13 on CPU.)
    """
    ends = torch.cumsum(counts, 0)
    total = int(ends[-1]) if ends.numel() else 0
    return torch.searchsorted(ends, torch.arange(total, device=counts.device, dtype=ends.dtype), right=True)


@torch.no_grad()
def build_tile_entries(
    means2d: Tensor,
    conics: Tensor,
    opacities: Tensor,
    cams: Tensor,
    width: int,
    height: int,
    tile_size: int = 4,
) -> TileEntries:
    """List the tiles each visible Gaussian can reach with alpha >= 1/255, sorted by tile then input order.

    Args:
        means2d: (V, 2) centres in pixels of the visible Gaussians, already sorted by (camera, depth).
        conics: (V, 3) inverse 2D covariances (a, b, c).
        opacities: (V,) opacities.
        cams: (V,) int64 camera index of each visible Gaussian.
        width: image width W.
        height: image height H.
        tile_size: tile edge in pixels.

    Returns:
        The :class:`TileEntries`.
    """
    device = means2d.device
    t = tile_size
    n_tx, n_ty = -(-width // t), -(-height // t)
    m = means2d.double()
    a, b, c = conics.double().unbind(-1)
    # Pixels with alpha >= 1/255 satisfy q = d^T conic d <= 2 ln(o * 255); their offsets lie in the box with
    # half-widths sqrt(2 ln(o * 255) * cov_xx), cov = inverse conic (cov_xx = c / det, cov_yy = a / det).
    q_max = 2.0 * torch.log((opacities.double() / ALPHA_THRESHOLD).clamp_min(1.0)) * (1.0 + 1e-6) + 1e-9
    det = (a * c - b * b).clamp_min(1e-30)
    hw_x = torch.sqrt(q_max * c / det)
    hw_y = torch.sqrt(q_max * a / det)
    # Pixel j is sampled at j + 0.5: the pixel rows the ellipse can reach.
    y0 = torch.ceil(m[:, 1] - hw_y - 0.5).clamp(0, height - 1).long()
    y1 = torch.floor(m[:, 1] + hw_y - 0.5).clamp(-1, height - 1).long()
    ty0, ty1 = y0 // t, y1 // t
    n_rows = torch.where(y1 >= y0, ty1 - ty0 + 1, torch.zeros_like(ty0))

    # One item per (Gaussian, tile row): the ellipse's x extent over the band of that row's pixel-centre rows gives
    # the exact run of tiles it touches. For fixed dy the ellipse spans dx = (-b dy +- sqrt(a q_max - det dy^2)) / a;
    # the right end is concave in dy and peaks at the ellipse's rightmost point dy = -b hw_x / c (the left end is
    # convex with its minimum at +b hw_x / c), so over a band each end is taken at the clamped extreme point.
    vr = segment_ids(n_rows)
    table = torch.stack([m[:, 0], m[:, 1], a, b, c, q_max, det, hw_x, y0.double(), y1.double(), ty0.double()])
    table = torch.cat([table, (torch.cumsum(n_rows, 0) - n_rows).double()[None]])
    mx, my, av, bv, cv, qv, dv, hxv, y0v, y1v, ty0v, rst = table.index_select(1, vr).unbind(0)
    ty = ty0v + (torch.arange(vr.shape[0], device=device, dtype=torch.float64) - rst)
    dy0 = torch.maximum(ty * t, y0v) + 0.5 - my
    dy1 = torch.minimum(ty * t + (t - 1), y1v) + 0.5 - my
    dy_r = torch.minimum(torch.maximum(-bv * hxv / cv, dy0), dy1)
    dy_l = torch.minimum(torch.maximum(bv * hxv / cv, dy0), dy1)
    x_hi = mx + (-bv * dy_r + torch.sqrt((av * qv - dv * dy_r * dy_r).clamp_min(0.0))) / av
    x_lo = mx + (-bv * dy_l - torch.sqrt((av * qv - dv * dy_l * dy_l).clamp_min(0.0))) / av
    j0 = torch.ceil(x_lo - 0.5 - 1e-7).clamp_min(0.0)
    j1 = torch.floor(x_hi - 0.5 + 1e-7).clamp_max(width - 1.0)
    tx0 = torch.div(j0, t, rounding_mode="floor")
    n_cols = torch.where(
        j1 >= j0, torch.div(j1, t, rounding_mode="floor") - tx0 + 1, torch.zeros_like(j0)
    ).long()

    er = segment_ids(n_cols)
    starts = torch.cumsum(n_cols, 0) - n_cols
    tx = tx0.long()[er] + (torch.arange(er.shape[0], device=device) - starts[er])
    vid = vr[er]
    tile = cams[vid] * (n_tx * n_ty) + ty.long()[er] * n_tx + tx
    key = tile.to(torch.int32) if tile.numel() == 0 or int(tile.max()) < 2**31 - 1 else tile
    order = torch.sort(key, stable=True).indices  # stable: keeps the (camera, depth) order inside a tile
    tile, vid = tile[order], vid[order]
    seg_tiles, seg_counts = torch.unique_consecutive(tile, return_counts=True)
    seg_starts = torch.zeros(seg_tiles.shape[0] + 1, dtype=torch.int64, device=device)
    seg_starts[1:] = torch.cumsum(seg_counts, 0)
    return TileEntries(vid, tile, seg_tiles, seg_starts, t, n_tx, n_ty)


def _plan_chunks(entries: TileEntries, chunk_elems: int) -> list[Tensor]:
    """Group the segments (tiles) into chunks of similar list length, each padded to its longest list.

    Segments are taken in order of their entry count; a chunk grows while its padded size (segments x longest list
    x tile pixels) stays within ``chunk_elems`` and its lists stay within 25 % (or 8 entries) of its shortest, which
    bounds the padding waste, except while the chunk is still small (``_SMALL_CHUNK``), where the fixed cost per
    chunk matters more than padding. A single segment larger than the budget forms its own chunk.

    Returns:
        One (S_c,) int64 tensor of segment indices per chunk.
    """
    counts = entries.seg_starts[1:] - entries.seg_starts[:-1]
    order = torch.sort(counts, stable=True).indices
    sorted_counts = counts[order].tolist()
    t2 = entries.tile_size**2
    chunks: list[Tensor] = []
    i, n = 0, len(sorted_counts)
    while i < n:
        lo = sorted_counts[i]
        j = i + 1
        while j < n:
            c = sorted_counts[j]
            padded = (j - i + 1) * c * t2
            # Similar lengths bound the padding; tiny chunks are merged anyway (per-chunk overhead beats padding).
            if padded > chunk_elems or (c > max(1.25 * lo, lo + 8) and padded > _SMALL_CHUNK):
                break
            j += 1
        chunks.append(order[i:j])
        i = j
    return chunks


def _offset_basis(t: int, dtype: torch.dtype, device: torch.device) -> Tensor:
    """(t*t, 6) monomials [1, u, v, u^2, u v, v^2] of the slot offsets (u, v) from the tile centre, slot = v*t + u."""
    off = torch.arange(t, dtype=dtype, device=device) - 0.5 * (t - 1)
    u, v = off.repeat(t), off.repeat_interleave(t)
    return torch.stack([torch.ones_like(u), u, v, u * u, u * v, v * v], dim=1)


@dataclass
class _ChunkState:
    """One chunk of S_c tiles, each with its depth-sorted list padded to L entries (tensors (S_c, t*t, L) unless
    noted). Padding entries have opacity 0, hence alpha 0, and contribute nothing in either pass."""

    tiles: Tensor  # (S_c,) global tile ids
    gauss: Tensor  # (S_c, L) visible-Gaussian index of each list entry (0 for padding)
    mask: Tensor  # (S_c, L) real entries
    a: Tensor  # alpha of composited pairs; 0 for skipped, stopped or padding ones
    T: Tensor  # transmittance in front of each pair
    bx: Tensor  # (S_c, 1, L) tile-centre x minus Gaussian centre x, px
    by: Tensor  # (S_c, 1, L)


def _forward_chunk(
    entries: TileEntries, segs: Tensor, params: Tensor, feats: Tensor, width: int, height: int, basis: Tensor
) -> tuple[Tensor, _ChunkState]:
    """Composite one chunk; returns the (S_c, D, t*t) per-tile sums of ``w f`` and the state for the backward."""
    t = entries.tile_size
    dev, dtype = params.device, params.dtype
    starts = entries.seg_starts[segs]
    counts = entries.seg_starts[segs + 1] - starts
    n_list = int(counts.max())
    lane = torch.arange(n_list, device=dev)
    mask = lane[None, :] < counts[:, None]  # (S_c, L)
    idx = torch.where(mask, starts[:, None] + lane[None, :], torch.zeros_like(mask, dtype=torch.int64))
    gauss = entries.gauss[idx]
    tiles = entries.seg_tiles[segs]
    in_cam = tiles % (entries.n_tx * entries.n_ty)
    tx, ty = in_cam % entries.n_tx, torch.div(in_cam, entries.n_tx, rounding_mode="floor")
    p = params[gauss]  # (S_c, L, 6): mx, my, a, b, c, o
    half = 0.5 * t  # tile centre: pixel centres run from tx*t + 0.5 to tx*t + t - 0.5
    bx = ((tx * t).to(dtype) + half)[:, None] - p[..., 0]  # (S_c, L)
    by = ((ty * t).to(dtype) + half)[:, None] - p[..., 1]
    ca, cb, cc = p[..., 2], p[..., 3], p[..., 4]
    op = p[..., 5] * mask
    # sigma(u, v) = 0.5 a (bx+u)^2 + b (bx+u)(by+v) + 0.5 c (by+v)^2 as a polynomial in the slot offsets: one
    # batched GEMM. The conic is positive definite for visible Gaussians, so sigma >= 0; the expansion can round an
    # exact 0 (a centre on a pixel centre) to -1e-17, which gsplat's "skip sigma < 0" rule must not drop: clamp.
    coef = torch.stack(
        [0.5 * ca * bx * bx + cb * bx * by + 0.5 * cc * by * by, ca * bx + cb * by, cb * bx + cc * by,
         0.5 * ca, cb, 0.5 * cc],
        dim=1,
    )  # (S_c, 6, L)  # fmt: skip
    sigma = torch.matmul(basis, coef).clamp_min_(0.0)  # (S_c, t*t, L)
    raw = torch.exp(sigma.neg_()).mul_(op[:, None, :])
    skip = raw < ALPHA_THRESHOLD
    if width % t or height % t:  # pixels of the padded border tiles do not exist
        col = (tx * t)[:, None] + (basis[:, 1] + 0.5 * (t - 1)).round().long()[None, :]
        row = (ty * t)[:, None] + (basis[:, 2] + 0.5 * (t - 1)).round().long()[None, :]
        skip |= ((col >= width) | (row >= height))[:, :, None]
    a = raw.clamp_max_(MAX_ALPHA).masked_fill_(skip, 0.0)
    # Transmittance after each pair: a running product of (1 - alpha) down each pixel's list, in the working dtype,
    # as gsplat's float32 loop computes it (lists are rows of one tile, so nothing leaks across tiles).
    one_minus = 1.0 - a
    t_next = torch.cumprod(one_minus, dim=-1)
    # gsplat stops a pixel before the pair that would bring T to <= 1e-4; T only falls, so this cuts a suffix.
    a.masked_fill_(t_next <= TRANSMITTANCE_MIN, 0.0)
    T = t_next.div_(one_minus)  # T in front of each pair (1 - alpha >= 0.001)
    w = a * T
    f = feats[gauss]  # (S_c, L, D)
    acc = torch.matmul(w, f)  # (S_c, t*t, D)
    state = _ChunkState(tiles, gauss, mask, a, T, bx[:, None, :], by[:, None, :])
    return acc.transpose(1, 2), state


class _Composite(torch.autograd.Function):
    """Tile compositing with a hand-written backward (see the module docstring for the rules)."""

    @staticmethod
    def forward(  # type: ignore[override]
        ctx,
        params: Tensor,
        feats: Tensor,
        entries: TileEntries,
        n_cams: int,
        width: int,
        height: int,
        chunk_elems: int,
        keep_state: bool,
    ) -> Tensor:
        t2 = entries.tile_size**2
        n_tiles = entries.n_tx * entries.n_ty
        d = feats.shape[1]
        basis = _offset_basis(entries.tile_size, params.dtype, params.device)
        buf = torch.zeros(n_cams * n_tiles, d, t2, dtype=feats.dtype, device=feats.device)
        states = []
        for segs in _plan_chunks(entries, chunk_elems):
            acc, state = _forward_chunk(entries, segs, params, feats, width, height, basis)
            buf[state.tiles] = acc
            if keep_state:  # without gradients, each chunk's alphas are dropped as soon as it is composited
                states.append(state)
        ctx.save_for_backward(params, feats, basis)
        ctx.entries, ctx.states = entries, states
        return _tiles_to_image(buf, n_cams, entries, width, height)  # (C, D, H, W)

    @staticmethod
    def backward(ctx, grad_img: Tensor):  # type: ignore[override]
        params, feats, basis = ctx.saved_tensors
        entries: TileEntries = ctx.entries
        gbuf = _image_to_tiles(grad_img.to(feats.dtype), entries)  # (C * n_tiles, D, t*t)
        # One spare row collects the (zero) gradients of padding entries, which all point at index 0 otherwise.
        grad_params = torch.zeros(
            params.shape[0] + 1, params.shape[1], dtype=params.dtype, device=params.device
        )
        grad_feats = torch.zeros(feats.shape[0] + 1, feats.shape[1], dtype=feats.dtype, device=feats.device)
        spare = params.shape[0]
        for st in ctx.states:
            g = gbuf[st.tiles].transpose(1, 2)  # (S_c, t*t, D)
            f = feats[st.gauss]  # (S_c, L, D)
            h = torch.matmul(g, f.transpose(1, 2))  # (S_c, t*t, L): dL/d(out) . f for every pair
            w = st.a * st.T
            wh = w * h
            # Suffix sums S_k = sum_{j > k} w_j h_j down each pixel's list.
            suffix = torch.cumsum(wh, dim=-1).neg_().add_(wh.sum(-1, keepdim=True))
            # d out / d a_k = T_k f_k - (sum_{j > k} w_j f_j) / (1 - a_k); a_k = 0 where skipped or stopped.
            dl_da = torch.addcdiv(st.T * h, suffix, 1.0 - st.a, value=-1.0)
            # a = o exp(-sigma): d a / d sigma = -a and d a / d o = a / o, both 0 where a is clamped at 0.999.
            ad = (st.a * dl_da).masked_fill_(st.a >= MAX_ALPHA, 0.0)
            dl_do = ad.sum(1)  # (S_c, L), still to divide by o
            mom = -torch.matmul(basis.t(), ad)  # (S_c, 6, L): sums of dL/dsigma * [1, u, v, u^2, u v, v^2]
            s0_, su, sv, suu, suv, svv = mom.unbind(1)
            bx, by = st.bx[:, 0], st.by[:, 0]
            sx, sy = bx * s0_ + su, by * s0_ + sv  # sum dL/dsigma * dx, sum dL/dsigma * dy (dx = bx + u)
            sxx = bx * bx * s0_ + 2 * bx * su + suu
            syy = by * by * s0_ + 2 * by * sv + svv
            sxy = bx * by * s0_ + bx * sv + by * su + suv
            p = params[st.gauss]
            ca, cb, cc = p[..., 2], p[..., 3], p[..., 4]
            op = torch.where(st.mask, p[..., 5], torch.ones_like(p[..., 5]))
            gp = torch.stack(
                [-(ca * sx + cb * sy), -(cb * sx + cc * sy), 0.5 * sxx, sxy, 0.5 * syy, dl_do / op], dim=-1
            )  # (S_c, L, 6); d sigma / d mx = -(a dx + b dy), d sigma / d my = -(b dx + c dy)
            target = torch.where(st.mask, st.gauss, torch.full_like(st.gauss, spare)).reshape(-1)
            grad_params.index_add_(0, target, gp.reshape(-1, 6))
            grad_feats.index_add_(0, target, torch.matmul(w.transpose(1, 2), g).reshape(-1, feats.shape[1]))
        return grad_params[:-1], grad_feats[:-1], None, None, None, None, None, None


def _tiles_to_image(buf: Tensor, n_cams: int, entries: TileEntries, width: int, height: int) -> Tensor:
    """(C * n_tiles, X, t*t) tile buffer -> (C, X, H, W) image."""
    t, n_tx, n_ty = entries.tile_size, entries.n_tx, entries.n_ty
    x = buf.shape[1]
    img = buf.reshape(n_cams, n_ty, n_tx, x, t, t).permute(0, 3, 1, 4, 2, 5)
    return img.reshape(n_cams, x, n_ty * t, n_tx * t)[:, :, :height, :width].contiguous()


def _image_to_tiles(img: Tensor, entries: TileEntries) -> Tensor:
    """(C, X, H, W) image -> (C * n_tiles, X, t*t) tile buffer (zero padding)."""
    t, n_tx, n_ty = entries.tile_size, entries.n_tx, entries.n_ty
    n_cams, x, h, w = img.shape
    pad = torch.zeros(n_cams, x, n_ty * t, n_tx * t, dtype=img.dtype, device=img.device)
    pad[:, :, :h, :w] = img
    tiles = pad.reshape(n_cams, x, n_ty, t, n_tx, t).permute(0, 2, 4, 1, 3, 5)
    return tiles.reshape(n_cams * n_ty * n_tx, x, t * t)


def composite(
    params: Tensor,
    feats: Tensor,
    entries: TileEntries,
    n_cams: int,
    width: int,
    height: int,
    chunk_elems: int = 1 << 22,
) -> Tensor:
    """Composite visible Gaussians front to back into C images.

    Args:
        params: (V, 6) per visible Gaussian: centre x, y (px), conic a, b, c, opacity.
        feats: (V, D) features to composite (e.g. RGB, camera z and a constant 1, whose sum is the alpha).
        entries: the sorted tile list from :func:`build_tile_entries`.
        n_cams: C.
        width: W.
        height: H.
        chunk_elems: how many (entry, tile pixel) elements to process at once (bounds the temporaries).

    Returns:
        (C, D, H, W) ``sum_i w_i f_i`` with ``w_i = alpha_i T_i``, differentiable in ``params`` and ``feats``.
    """
    keep = torch.is_grad_enabled() and (params.requires_grad or feats.requires_grad)
    return _Composite.apply(params, feats, entries, n_cams, width, height, chunk_elems, keep)
