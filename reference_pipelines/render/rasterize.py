"""Pure-PyTorch tile rasterizer: front-to-back alpha compositing of projected Gaussians with gsplat's rules.

The image is cut into square tiles of ``tile_size`` pixels. Every visible Gaussian is listed once per tile its
ellipse of non-negligible alpha touches (an *entry*); entries are sorted by tile and, inside a tile, by camera depth
(ties by input order, like gsplat's stable radix sort). Each entry is then evaluated densely on the tile's pixels,
which turns the compositing into dense (entries, tile pixels) tensor operations: transmittance is a segmented
cumulative sum of ``log(1 - alpha)`` down the entry axis (float64, so the global sum does not swamp one tile's
terms), and the backward pass is written by hand (:class:`_Composite`), recomputing the per-pixel quantities chunk by
chunk instead of storing them, so memory stays bounded by ``chunk_elems``.

Rules (gsplat ``rasterize_to_pixels``, "classic" mode):
    - pixel (i, j) is sampled at its centre (j + 0.5, i + 0.5);
    - ``sigma = 0.5 (a dx^2 + c dy^2) + b dx dy`` with the conic (a, b, c); ``alpha = min(0.999, o exp(-sigma))``;
    - a pair with ``sigma < 0`` or ``alpha < 1/255`` is skipped;
    - a pixel stops before the Gaussian that would bring its transmittance to ``<= 1e-4`` (exclusive);
    - gradients treat the skip and stop decisions, and the 0.999 clamp, as constants (zero gradient where clamped).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import torch
from torch import Tensor

from .projection import ALPHA_THRESHOLD, MAX_ALPHA, TRANSMITTANCE_MIN

__all__ = ["TileEntries", "build_tile_entries", "composite"]

_LOG_T_MIN = math.log(TRANSMITTANCE_MIN)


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
        n_box_pairs: (pixel, Gaussian) pairs inside the Gaussians' screen boxes (gsplat radii), for statistics.
    """

    gauss: Tensor
    tile: Tensor
    seg_tiles: Tensor
    seg_starts: Tensor
    tile_size: int
    n_tx: int
    n_ty: int
    n_box_pairs: int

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
    radii: Tensor,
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
        radii: (V, 2) per-axis screen radii (> 0), px (only counted for ``n_box_pairs``).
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
    # Pixel j is sampled at j + 0.5.
    x0 = torch.ceil(m[:, 0] - hw_x - 0.5).clamp(0, width - 1).long()
    x1 = torch.floor(m[:, 0] + hw_x - 0.5).clamp(-1, width - 1).long()
    y0 = torch.ceil(m[:, 1] - hw_y - 0.5).clamp(0, height - 1).long()
    y1 = torch.floor(m[:, 1] + hw_y - 0.5).clamp(-1, height - 1).long()
    ok = (x1 >= x0) & (y1 >= y0)
    tx0, tx1 = x0 // t, x1 // t
    ty0, ty1 = y0 // t, y1 // t
    nx = torch.where(ok, tx1 - tx0 + 1, torch.zeros_like(tx0))
    ny = torch.where(ok, ty1 - ty0 + 1, torch.zeros_like(ty0))
    counts = nx * ny
    n_box_pairs = int(((2 * radii[:, 0].long() + 1).clamp_max(width) * (2 * radii[:, 1].long() + 1).clamp_max(height)).sum())

    vid = segment_ids(counts)
    starts = torch.cumsum(counts, 0) - counts
    k = torch.arange(vid.shape[0], device=device) - starts[vid]
    nxv = nx[vid]
    tx = tx0[vid] + k % nxv
    ty = ty0[vid] + torch.div(k, nxv, rounding_mode="floor")

    # Drop entries whose tile (its rectangle of pixel centres) misses the ellipse q <= q_max: the minimum of the
    # convex quadratic over the rectangle is 0 inside it, otherwise on one of its four edges.
    av, bv, cv, qv = a[vid], b[vid], c[vid], q_max[vid]
    dx0 = tx * t + 0.5 - m[vid, 0]
    dy0 = ty * t + 0.5 - m[vid, 1]
    dx1, dy1 = dx0 + (t - 1), dy0 + (t - 1)

    def quad(dx: Tensor, dy: Tensor) -> Tensor:
        return av * dx * dx + 2.0 * bv * dx * dy + cv * dy * dy

    q_min = torch.minimum(
        torch.minimum(
            quad(dx0, torch.clamp(-bv * dx0 / cv, dy0, dy1)), quad(dx1, torch.clamp(-bv * dx1 / cv, dy0, dy1))
        ),
        torch.minimum(
            quad(torch.clamp(-bv * dy0 / av, dx0, dx1), dy0), quad(torch.clamp(-bv * dy1 / av, dx0, dx1), dy1)
        ),
    )
    inside = (dx0 <= 0) & (dx1 >= 0) & (dy0 <= 0) & (dy1 >= 0)
    keep = inside | (q_min <= qv)
    vid, tx, ty = vid[keep], tx[keep], ty[keep]

    tile = cams[vid] * (n_tx * n_ty) + ty * n_tx + tx
    key = tile.to(torch.int32) if tile.numel() == 0 or int(tile.max()) < 2**31 - 1 else tile
    order = torch.sort(key, stable=True).indices  # stable: keeps the (camera, depth) order inside a tile
    tile, vid = tile[order], vid[order]
    seg_tiles, seg_counts = torch.unique_consecutive(tile, return_counts=True)
    seg_starts = torch.zeros(seg_tiles.shape[0] + 1, dtype=torch.int64, device=device)
    seg_starts[1:] = torch.cumsum(seg_counts, 0)
    return TileEntries(vid, tile, seg_tiles, seg_starts, t, n_tx, n_ty, n_box_pairs)


def _chunks(entries: TileEntries, chunk_elems: int) -> list[tuple[int, int]]:
    """Segment ranges [s0, s1) whose entries times tile pixels stay near ``chunk_elems`` (whole segments)."""
    per = max(1, chunk_elems // (entries.tile_size**2))
    starts = entries.seg_starts
    n_seg = starts.shape[0] - 1
    out: list[tuple[int, int]] = []
    s0 = 0
    while s0 < n_seg:
        target = torch.tensor([int(starts[s0]) + per], dtype=starts.dtype, device=starts.device)
        s1 = int(torch.searchsorted(starts, target, right=True)[0]) - 1
        s1 = min(max(s1, s0 + 1), n_seg)
        out.append((s0, s1))
        s0 = s1
    return out


def _offset_basis(t: int, dtype: torch.dtype, device: torch.device) -> Tensor:
    """(t*t, 6) monomials [1, u, v, u^2, u v, v^2] of the slot offsets (u, v) from the tile centre, slot = v*t + u."""
    off = torch.arange(t, dtype=dtype, device=device) - 0.5 * (t - 1)
    u, v = off.repeat(t), off.repeat_interleave(t)
    return torch.stack([torch.ones_like(u), u, v, u * u, u * v, v * v], dim=1)


@dataclass
class _ChunkState:
    """What the backward pass needs from one chunk of segments (tensors are (t*t, E) slot-major unless noted)."""

    s0: int
    s1: int
    e0: int
    e1: int
    a: Tensor  # alpha of included pairs, 0 for skipped or stopped ones
    T: Tensor  # transmittance in front of each pair
    bx: Tensor  # (E,) tile-centre x minus Gaussian centre x, px
    by: Tensor  # (E,)
    seg_local: Tensor  # (E,) segment of each entry, 0..S-1
    seg_last: Tensor  # (S,) local index of each segment's last entry
    counts: Tensor  # (S,) entries per segment
    feat_t: Tensor  # (E, S*D) sparse CSR: row e holds feats[e] at columns seg(e)*D + d


def _csr(crow: Tensor, cols: Tensor, vals: Tensor, shape: tuple[int, int]) -> Tensor:
    """A CSR tensor, without torch's one-time "beta state" warning (the products used here are stable)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        return torch.sparse_csr_tensor(crow, cols, vals, shape)


def _seg_feature_matrices(seg_local: Tensor, starts: Tensor, counts: Tensor, f: Tensor) -> tuple[Tensor, Tensor]:
    """Sparse (S*D, E) matrix ``M[s*D + d, e] = f[e, d]`` for entries e of segment s, and its transpose, both CSR."""
    n_e, d = f.shape
    n_s = counts.shape[0]
    dev = f.device
    e_idx = torch.arange(n_e, device=dev)
    d_idx = torch.arange(d, device=dev)
    # Row (s, d) of M holds the entries of segment s in order: position start_s * D + d * n_s + (e - start_s).
    st = starts[seg_local]
    pos = (st * d)[:, None] + d_idx[None, :] * counts[seg_local][:, None] + (e_idx - st)[:, None]
    pos = pos.reshape(-1)
    cols = torch.empty(n_e * d, dtype=torch.int64, device=dev)
    vals = torch.empty(n_e * d, dtype=f.dtype, device=dev)
    cols[pos] = e_idx.repeat_interleave(d)
    vals[pos] = f.reshape(-1)
    crow = torch.zeros(n_s * d + 1, dtype=torch.int64, device=dev)
    crow[1:] = torch.cumsum(counts[:, None].expand(n_s, d).reshape(-1), 0)
    m = _csr(crow, cols, vals, (n_s * d, n_e))
    crow_t = torch.arange(0, n_e * d + 1, d, device=dev)
    cols_t = (seg_local[:, None] * d + d_idx[None, :]).reshape(-1)
    m_t = _csr(crow_t, cols_t, f.reshape(-1), (n_e, n_s * d))
    return m, m_t


def _forward_chunk(
    entries: TileEntries, s0: int, s1: int, params: Tensor, feats: Tensor, width: int, height: int, basis: Tensor
) -> tuple[Tensor, _ChunkState]:
    """Composite one chunk; returns (S, D, t*t) per-tile sums of ``w f`` and the state for the backward pass."""
    t = entries.tile_size
    dev, dtype = params.device, params.dtype
    e0, e1 = int(entries.seg_starts[s0]), int(entries.seg_starts[s1])
    starts = entries.seg_starts[s0 : s1 + 1] - e0
    counts = starts[1:] - starts[:-1]
    seg_local = segment_ids(counts)
    gauss = entries.gauss[e0:e1]
    tile = entries.tile[e0:e1]
    in_cam = tile % (entries.n_tx * entries.n_ty)
    tx, ty = in_cam % entries.n_tx, torch.div(in_cam, entries.n_tx, rounding_mode="floor")
    p = params[gauss]  # (E, 6): mx, my, a, b, c, o
    half = 0.5 * t  # tile centre offset: pixel centres at tx*t + 0.5 .. tx*t + t - 0.5
    bx = (tx * t).to(dtype) + half - p[:, 0]
    by = (ty * t).to(dtype) + half - p[:, 1]
    ca, cb, cc, op = p[:, 2], p[:, 3], p[:, 4], p[:, 5]
    # sigma(u, v) = 0.5 a (bx+u)^2 + b (bx+u)(by+v) + 0.5 c (by+v)^2 as a polynomial in the slot offsets: one GEMM.
    coef = torch.stack(
        [
            0.5 * ca * bx * bx + cb * bx * by + 0.5 * cc * by * by,
            ca * bx + cb * by,
            cb * bx + cc * by,
            0.5 * ca,
            cb,
            0.5 * cc,
        ],
        dim=0,
    )  # (6, E)
    # The conic is positive definite for visible Gaussians, so sigma >= 0; the expansion can round an exact 0 (a
    # centre on a pixel centre) to -1e-17, which gsplat's "skip sigma < 0" rule must not drop: clamp instead.
    sigma = (basis @ coef).clamp_min(0.0)  # (t*t, E)
    raw = op[None, :] * torch.exp(-sigma)
    valid = raw >= ALPHA_THRESHOLD
    if width % t or height % t:  # pixels of the padded border tiles do not exist
        col = (tx * t)[None, :] + (basis[:, 1] + 0.5 * (t - 1)).round().long()[:, None]
        row = (ty * t)[None, :] + (basis[:, 2] + 0.5 * (t - 1)).round().long()[:, None]
        valid &= (col < width) & (row < height)
    a = torch.where(valid, raw.clamp_max(MAX_ALPHA), torch.zeros_like(raw))
    log1m = torch.log1p(-a).double()
    cs = torch.cumsum(log1m, dim=1)
    excl = cs - log1m
    base = excl[:, starts[:-1]]  # (t*t, S) log transmittance accumulated before each segment
    log_t = excl - base.index_select(1, seg_local)
    included = valid & (log_t + log1m > _LOG_T_MIN)
    a = torch.where(included, a, torch.zeros_like(a))
    T = torch.exp(log_t).to(dtype)
    w = a * T
    f = feats[gauss]
    m, m_t = _seg_feature_matrices(seg_local, starts[:-1], counts, f)
    acc = (m @ w.t().contiguous()).reshape(s1 - s0, f.shape[1], t * t)  # (S, D, t*t)
    state = _ChunkState(s0, s1, e0, e1, a, T, bx, by, seg_local, starts[1:] - 1, counts, m_t)
    return acc, state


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
    ) -> Tensor:
        t2 = entries.tile_size**2
        n_tiles = entries.n_tx * entries.n_ty
        d = feats.shape[1]
        basis = _offset_basis(entries.tile_size, params.dtype, params.device)
        buf = torch.zeros(n_cams * n_tiles, d, t2, dtype=feats.dtype, device=feats.device)
        states = []
        for s0, s1 in _chunks(entries, chunk_elems):
            acc, state = _forward_chunk(entries, s0, s1, params, feats, width, height, basis)
            buf[entries.seg_tiles[s0:s1]] = acc
            states.append(state)
        ctx.save_for_backward(params, feats, basis)
        ctx.entries, ctx.states, ctx.n_cams = entries, states, n_cams
        return _tiles_to_image(buf, n_cams, entries, width, height)  # (C, D, H, W)

    @staticmethod
    def backward(ctx, grad_img: Tensor):  # type: ignore[override]
        params, feats, basis = ctx.saved_tensors
        entries: TileEntries = ctx.entries
        d = feats.shape[1]
        t2 = entries.tile_size**2
        gbuf = _image_to_tiles(grad_img.to(feats.dtype), entries)  # (C * n_tiles, D, t*t)
        grad_params = torch.zeros_like(params)
        grad_feats = torch.zeros_like(feats)
        for st in ctx.states:
            g = gbuf[entries.seg_tiles[st.s0 : st.s1]].reshape(-1, t2)  # (S*D, t*t)
            h = (st.feat_t @ g).t()  # (t*t, E): dL/d(out) . f for every pair
            w = st.a * st.T
            # Suffix sums S_k = sum_{j > k} w_j h_j down each pixel's list (float64 for the global cumsum).
            cs = torch.cumsum((w * h).double(), dim=1)
            suffix = (cs[:, st.seg_last].index_select(1, st.seg_local) - cs).to(h.dtype)
            # d out / d a_k = T_k f_k - (sum_{j > k} w_j f_j) / (1 - a_k); zero where skipped, stopped or clamped.
            dl_da = st.T * h - suffix / (1.0 - st.a)
            live = (st.a > 0) & (st.a < MAX_ALPHA)
            dl_dsig = torch.where(live, -st.a * dl_da, torch.zeros_like(dl_da))
            dl_do = torch.where(live, st.a * dl_da, torch.zeros_like(dl_da)).sum(0)
            mom = basis.t() @ dl_dsig  # (6, E): sums of dl_dsig * [1, u, v, u^2, u v, v^2]
            s0_, su, sv, suu, suv, svv = mom.unbind(0)
            bx, by = st.bx, st.by
            sx, sy = bx * s0_ + su, by * s0_ + sv  # sum dl_dsig * dx, sum dl_dsig * dy (dx = bx + u)
            sxx = bx * bx * s0_ + 2 * bx * su + suu
            syy = by * by * s0_ + 2 * by * sv + svv
            sxy = bx * by * s0_ + bx * sv + by * su + suv
            p = params[entries.gauss[st.e0 : st.e1]]
            ca, cb, cc, op = p[:, 2], p[:, 3], p[:, 4], p[:, 5]
            gp = torch.stack(
                [
                    -(ca * sx + cb * sy),  # d sigma / d mx = -(a dx + b dy)
                    -(cb * sx + cc * sy),
                    0.5 * sxx,
                    sxy,
                    0.5 * syy,
                    dl_do / op,  # d a / d o = a / o where unclamped
                ],
                dim=1,
            )
            grad_params.index_add_(0, entries.gauss[st.e0 : st.e1], gp)
            # dL/df[e, d] = sum over the tile's pixels of w * g[seg(e), d]: a sampled dense-dense product.
            pattern = st.feat_t
            zeros = torch.zeros_like(pattern.values())
            gf = torch.sparse.sampled_addmm(
                _csr(pattern.crow_indices(), pattern.col_indices(), zeros, pattern.shape),
                w.t().contiguous(),
                g.t().contiguous(),
                beta=0.0,
            )
            grad_feats.index_add_(0, entries.gauss[st.e0 : st.e1], gf.values().reshape(-1, d))
        return grad_params, grad_feats, None, None, None, None, None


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
    return _Composite.apply(params, feats, entries, n_cams, width, height, chunk_elems)
