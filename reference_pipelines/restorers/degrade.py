"""Simulated restoration artefacts (``--degrade LEVEL``), modelled on what video diffusion does to renders.

A clean oracle is a perfect restorer; real restored videos are not. Their errors come in families that matter
differently to V2G, whose teacher is the optical flow between restored frames. ``degrade`` adds them to any
restorer's output; each family is usable alone, ``level`` 0 = none .. 1 = strong, and everything is
deterministic per ``(seed, clip_id)``.

Motion stays true (the flow between degraded frames is the flow between clean frames, so V2G's teacher is
right):

- ``texture``: **surface-attached texture and colour changes.** A smooth 3D colour field (gain up to +-35 %,
  offset up to +-0.12 at level 1, two octaves of value noise with cells of ``feature_size`` world units) is
  evaluated at each pixel's **world point** (back-projected with ``depths`` and ``cameras``) and applied to
  its colour. The change sticks to surfaces, so it moves exactly with them. Seeded by ``seed`` only: identical
  in every clip (a model that consistently repaints a surface). Pixels without depth are unchanged.
- ``hallucination``: **hallucinated detail that differs from clip to clip** (clips are restored independently)
  but is consistent inside a clip: blotches of foreign colour from a finer 3D field (cells ``feature_size /
  3``) seeded by ``(seed, clip_id)``, blended in with weight up to 0.6, again attached to world points.
- ``flicker``: per-frame global gain (+-12 %) and per-channel offset (+-0.03), independent per frame.
- ``blur``: Gaussian blur, sigma = 1.2 px x (W / 256) at level 1, the same for the whole clip.

Motion is **not** true (V2G's teacher is then wrong; the bench reports these separately):

- ``swim``: slow local warps: a smooth image-space displacement (amplitude 2 % of the image's larger side at
  level 1, spatial period about a third of the image) that drifts slowly over the clip, so textures swim.
- ``pose_drift``: the restored frames are seen from slightly rotated cameras (ViewCrafter users report this):
  a rotation growing linearly from 0 at frame 0 to 1 degree at the last frame (level 1) about a random axis,
  applied exactly as the homography ``K R K^-1``.

Which depth makes "motion stays true" true: the surface-attached families follow the depth they are given. The
``oracle`` restorer passes the scene's true depth; other restorers pass the rendered depth, so the change then
sticks to the **current** geometry (whose errors it inherits).
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Sequence
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor

import v2g
from v2g.errors import ConfigError, ShapeError

from ..data.cameras import as_cameras
from .warp import backproject, sample

__all__ = ["FAMILIES", "MOTION_PRESERVING", "degrade", "parse_families"]

FAMILIES = ("texture", "hallucination", "swim", "pose_drift", "flicker", "blur")
MOTION_PRESERVING = ("texture", "hallucination", "flicker", "blur")
_GEOMETRIC = ("texture", "hallucination")
_TABLE = 4096


def parse_families(families: str | Sequence[str]) -> tuple[str, ...]:
    """Normalise ``families``: a sequence of names, a comma-separated string, ``"all"`` or ``"motion"``
    (the motion-preserving set).

    Raises:
        ConfigError: an unknown family name.
    """
    if isinstance(families, str):
        if families == "all":
            return FAMILIES
        if families == "motion":
            return MOTION_PRESERVING
        families = [f.strip() for f in families.split(",") if f.strip()]
    unknown = [f for f in families if f not in FAMILIES]
    if unknown:
        raise ConfigError(
            f"degrade: unknown artefact families {unknown}; choose from {FAMILIES}, 'all' or 'motion'.",
            expected=FAMILIES,
            actual=unknown,
        )
    return tuple(dict.fromkeys(families))


def _generator(*key: Any) -> torch.Generator:
    digest = hashlib.sha256(":".join(str(k) for k in key).encode()).digest()
    return torch.Generator().manual_seed(int.from_bytes(digest[:8], "little") & ((1 << 63) - 1))


def _table(gen: torch.Generator, channels: int) -> Tensor:
    return torch.rand(_TABLE, channels, generator=gen, dtype=torch.float64) * 2 - 1


_PRIMES = (73856093, 19349663, 83492791, 2654435761)


def value_noise(x: Tensor, table: Tensor) -> Tensor:
    """Smooth lattice value noise: ``x`` (N, D <= 4) in cell units -> (N, C) in [-1, 1], C = table columns.

    Values at integer lattice points come from hashing the point into ``table``; in between they are
    interpolated with a smoothstep per axis, so the field is continuous with continuous first derivatives.
    """
    x = x.double()
    N, D = x.shape
    i0 = torch.floor(x)
    f = x - i0
    s = f * f * (3 - 2 * f)
    i0 = i0.long()
    out = torch.zeros(N, table.shape[1], dtype=torch.float64, device=x.device)
    table = table.to(x.device)
    for corner in range(1 << D):
        bits = [(corner >> k) & 1 for k in range(D)]
        h = torch.zeros(N, dtype=torch.long, device=x.device)
        w = torch.ones(N, dtype=torch.float64, device=x.device)
        for k, b in enumerate(bits):
            h = h ^ ((i0[:, k] + b) * _PRIMES[k])
            w = w * (s[:, k] if b else 1 - s[:, k])
        out += w[:, None] * table[torch.remainder(h, _TABLE)]
    return out


def _fbm(x: Tensor, tables: Sequence[Tensor]) -> Tensor:
    """Octaves of :func:`value_noise` (frequencies 1, 2, .., amplitudes 1, 1/2, ..), scaled to [-1, 1]."""
    total = sum(0.5**k for k in range(len(tables)))
    return sum(0.5**k * value_noise(x * 2**k, t) for k, t in enumerate(tables)) / total


def _feature_size(depths: Tensor, feature_size: float | None) -> float:
    if feature_size is not None:
        if not feature_size > 0:
            raise ConfigError(f"degrade: expected feature_size > 0, got {feature_size}.")
        return float(feature_size)
    valid = depths[depths > 0]
    med = float(valid.median()) if valid.numel() else 1.0
    return 2.0 ** round(math.log2(0.25 * med))  # power of two: clips of similar depth share one field


def _world_field(
    frames: Tensor, depths: Tensor, cams: v2g.Cameras, cell: float, tables: Sequence[Tensor]
) -> tuple[Tensor, Tensor]:
    T, _, H, W = frames.shape
    Xw = backproject(depths.double(), cams).reshape(-1, 3)
    n = _fbm(Xw / cell, tables).reshape(T, H, W, -1).permute(0, 3, 1, 2)
    return n.to(frames.dtype), (depths > 0).to(frames.dtype)


def _texture(frames, depths, cams, level, seed, cell):
    tables = [_table(_generator(seed, "texture", k), 6) for k in range(2)]
    n, m = _world_field(frames, depths, cams, cell, tables)
    changed = frames * (1 + 0.35 * level * n[:, :3]) + 0.12 * level * n[:, 3:]
    return torch.where(m > 0, changed, frames)


def _hallucination(frames, depths, cams, level, seed, clip_id, cell):
    tables = [_table(_generator(seed, "hallucination", clip_id, k), 4) for k in range(2)]
    n, m = _world_field(frames, depths, cams, cell / 3, tables)
    blotch = ((n[:, 3:] - 0.15) / 0.2).clamp(0, 1)  # sparse blobs where the 4th channel is high
    colour = 0.5 + 0.5 * n[:, :3] * 1.6
    w = 0.6 * level * blotch * m
    return (1 - w) * frames + w * colour.clamp(0, 1)


def _swim(frames, level, seed, clip_id):
    T, _, H, W = frames.shape
    tables = [_table(_generator(seed, "swim", clip_id, k), 2) for k in range(2)]
    pix = v2g.pixel_grid(H, W, dtype=torch.float64)[0].permute(1, 2, 0)  # (H, W, 2)
    out = []
    for t in range(T):
        q = torch.cat(
            [pix[..., 0:1] / W * 3, pix[..., 1:2] / H * 3, torch.full_like(pix[..., :1], 1.5 * t / T)], -1
        )
        disp = _fbm(q.reshape(-1, 3), tables).reshape(H, W, 2) * (0.02 * level * max(H, W))
        uv = (pix + disp).permute(2, 0, 1)[None]
        vals, _ = sample(frames[t : t + 1], uv.to(frames.dtype))
        out.append(vals)
    return torch.cat(out)


def _rotation(axis: Tensor, angle: float) -> Tensor:
    a = axis / axis.norm()
    Kx = torch.tensor([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]], dtype=torch.float64)
    return torch.eye(3, dtype=torch.float64) + math.sin(angle) * Kx + (1 - math.cos(angle)) * Kx @ Kx


def _pose_drift(frames, K, level, seed, clip_id):
    T, _, H, W = frames.shape
    axis = torch.randn(3, generator=_generator(seed, "pose_drift", clip_id), dtype=torch.float64)
    pix = v2g.pixel_grid(H, W, dtype=torch.float64)[0].flatten(1).T  # (HW, 2)
    pix_h = torch.cat([pix, torch.ones_like(pix[:, :1])], 1)
    out = []
    for t in range(T):
        angle = math.radians(1.0 * level * t / max(T - 1, 1))
        Kt = K[t].double()
        # The drifted camera has rotation R_d w.r.t. the true one: its pixel x shows the ray R_d^T K^-1 x.
        Hm = Kt @ _rotation(axis, angle).T @ torch.linalg.inv(Kt)
        q = pix_h @ Hm.T
        uv = (q[:, :2] / q[:, 2:]).T.reshape(1, 2, H, W)
        vals, _ = sample(frames[t : t + 1], uv.to(frames.dtype))
        out.append(vals)
    return torch.cat(out)


def _flicker(frames, level, seed, clip_id):
    T = frames.shape[0]
    gen = _generator(seed, "flicker", clip_id)
    gain = 1 + 0.12 * level * (torch.rand(T, 1, 1, 1, generator=gen, dtype=torch.float64) * 2 - 1)
    offset = 0.03 * level * (torch.rand(T, 3, 1, 1, generator=gen, dtype=torch.float64) * 2 - 1)
    return frames * gain.to(frames) + offset.to(frames)


def _blur(frames, level):
    W = frames.shape[-1]
    sigma = 1.2 * level * W / 256
    if sigma < 1e-3:
        return frames
    r = max(1, math.ceil(3 * sigma))
    x = torch.arange(-r, r + 1, dtype=frames.dtype, device=frames.device)
    k = torch.exp(-0.5 * (x / sigma) ** 2)
    k = k / k.sum()
    C = frames.shape[1]
    y = F.conv2d(
        F.pad(frames, (r, r, 0, 0), mode="replicate"), k.view(1, 1, 1, -1).repeat(C, 1, 1, 1), groups=C
    )
    return F.conv2d(
        F.pad(y, (0, 0, r, r), mode="replicate"), k.view(1, 1, -1, 1).repeat(C, 1, 1, 1), groups=C
    )


def degrade(
    frames: Tensor,
    level: float,
    families: str | Sequence[str] = MOTION_PRESERVING,
    *,
    seed: int = 0,
    clip_id: str = "",
    depths: Tensor | None = None,
    cameras: Any = None,
    feature_size: float | None = None,
) -> Tensor:
    """Add simulated restoration artefacts to a clip (see the module docstring for the families).

    Args:
        frames: (T, 3, H, W) restored RGB in [0, 1].
        level: strength, 0 = none (the input is returned unchanged) .. 1 = strong (values above 1 are
            allowed).
        families: names from :data:`FAMILIES`, a comma-separated string, ``"all"`` or ``"motion"`` (default:
            the motion-preserving ``texture, hallucination, flicker, blur``).
        seed: the experiment's seed.
        clip_id: the clip's id; per-clip families (hallucination, swim, pose_drift, flicker) draw from
            ``(seed, clip_id)``.
        depths: (T, 1, H, W) z-depth the surface-attached families stick to (needed by texture,
            hallucination).
        cameras: the clip's cameras (``v2g.Cameras`` or ``(K, w2c)``; needed by texture, hallucination,
            pose_drift).
        feature_size: world-space cell size of the surface fields; default ``0.25 x`` the median valid depth
            of the clip rounded to a power of two (pass the scene's own scale for fields that agree across
            clips).

    Returns:
        (T, 3, H, W) degraded frames clamped to [0, 1], same dtype and device.

    Raises:
        ConfigError: ``level < 0``, an unknown family, or a family that needs ``depths``/``cameras`` without
            them.
        ShapeError: ``frames``, ``depths`` or the cameras have the wrong shape.
    """
    fams = parse_families(families)
    if not level >= 0:
        raise ConfigError(f"degrade: expected level >= 0, got {level}.", actual=level)
    if frames.ndim != 4 or frames.shape[1] != 3:
        raise ShapeError(f"degrade: expected frames of shape (T, 3, H, W), got {tuple(frames.shape)}.")
    if level == 0 or not fams:
        return frames.clone()
    T, _, H, W = frames.shape
    cams = None
    if any(f in fams for f in (*_GEOMETRIC, "pose_drift")):
        if cameras is None:
            raise ConfigError(
                f"degrade: families {[f for f in fams if f in (*_GEOMETRIC, 'pose_drift')]} need the "
                "clip's cameras; pass cameras=."
            )
        cams = as_cameras(cameras, H, W).to(device=frames.device)
        if len(cams) != T:
            raise ShapeError(f"degrade: expected {T} cameras to match frames, got {len(cams)}.")
    if any(f in fams for f in _GEOMETRIC):
        if depths is None:
            raise ConfigError(
                f"degrade: families {[f for f in fams if f in _GEOMETRIC]} attach to surfaces and need "
                "depths= (the oracle's true depth or the rendered depth)."
            )
        if tuple(depths.shape) != (T, 1, H, W):
            raise ShapeError(f"degrade: expected depths of shape {(T, 1, H, W)}, got {tuple(depths.shape)}.")
    out = frames
    if "texture" in fams:
        out = _texture(out, depths, cams, level, seed, _feature_size(depths, feature_size))
    if "hallucination" in fams:
        out = _hallucination(out, depths, cams, level, seed, clip_id, _feature_size(depths, feature_size))
    if "swim" in fams:
        out = _swim(out, level, seed, clip_id)
    if "pose_drift" in fams:
        out = _pose_drift(out, cams.K, level, seed, clip_id)
    if "flicker" in fams:
        out = _flicker(out, level, seed, clip_id)
    if "blur" in fams:
        out = _blur(out, level)
    return out.clamp(0.0, 1.0)
