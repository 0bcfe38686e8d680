"""Tiny random scenes and an independent, slow, dense all-pairs reference renderer for the renderer tests."""

from __future__ import annotations

import math

import torch
from torch import Tensor


def look_at_w2c(eye: Tensor, target: Tensor, up: Tensor) -> Tensor:
    """World-to-camera (4, 4), OpenCV axes (x right, y down, z forward), camera at ``eye`` looking at ``target``."""
    z = target - eye
    z = z / z.norm()
    x = torch.linalg.cross(z, up)
    x = x / x.norm()
    y = torch.linalg.cross(z, x)
    rot = torch.stack([x, y, z])  # rows: camera axes in world
    w2c = torch.eye(4, dtype=eye.dtype)
    w2c[:3, :3] = rot
    w2c[:3, 3] = -rot @ eye
    return w2c


def make_cameras(n_cams: int, width: int, height: int, dtype=torch.float64, radius: float = 4.0):
    """C cameras on a circle around the origin looking at it; focal length about the image width."""
    vms, ks = [], []
    for i in range(n_cams):
        ang = 0.6 * i
        eye = torch.tensor([radius * math.sin(ang), -0.5, -radius * math.cos(ang)], dtype=dtype)
        vms.append(look_at_w2c(eye, torch.zeros(3, dtype=dtype), torch.tensor([0.0, -1.0, 0.0], dtype=dtype)))
        f = 1.1 * width
        ks.append(
            torch.tensor([[f, 0, width / 2 + 0.3], [0, 0.9 * f, height / 2 - 0.2], [0, 0, 1]], dtype=dtype)
        )
    return torch.stack(vms), torch.stack(ks)


def make_scene(n: int, seed: int = 0, dtype=torch.float64, sh_k: int | None = None, scale: float = 0.15):
    """N random Gaussians around the origin: means, quats, scales, opacities, colours ((N, 3) or (N, sh_k, 3))."""
    g = torch.Generator().manual_seed(seed)
    means = (torch.rand(n, 3, generator=g, dtype=dtype) - 0.5) * 2.0
    quats = torch.randn(n, 4, generator=g, dtype=dtype)
    scales = scale * (0.3 + torch.rand(n, 3, generator=g, dtype=dtype))
    opac = 0.2 + 0.75 * torch.rand(n, generator=g, dtype=dtype)
    if sh_k is None:
        colors = torch.rand(n, 3, generator=g, dtype=dtype)
    else:
        colors = 0.5 * torch.randn(n, sh_k, 3, generator=g, dtype=dtype)
    return means, quats, scales, opac, colors


def _rotmat_hamilton(q: Tensor) -> Tensor:
    """Rotation matrix by rotating the basis vectors with q v q* (an independent route from the closed form)."""
    q = q / q.norm(dim=-1, keepdim=True)

    def mul(a: Tensor, b: Tensor) -> Tensor:
        aw, ax, ay, az = a.unbind(-1)
        bw, bx, by, bz = b.unbind(-1)
        return torch.stack(
            [aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
             aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw], dim=-1)  # fmt: skip

    conj = q * torch.tensor([1.0, -1.0, -1.0, -1.0], dtype=q.dtype)
    cols = []
    for k in range(3):
        e = torch.zeros(*q.shape[:-1], 4, dtype=q.dtype)
        e[..., k + 1] = 1.0
        cols.append(mul(mul(q, e), conj)[..., 1:])
    return torch.stack(cols, dim=-1)


def reference_render(means, quats, scales, opac, rgb, viewmats, Ks, width, height, near=0.01, bg=None):
    """Dense all-pairs renderer: every pixel against every Gaussian, composited by a Python loop over depth order.

    ``rgb`` is (C, N, 3) already evaluated per camera. Returns rgb (C,3,H,W), depth ED (C,1,H,W), alpha (C,1,H,W),
    means2d (C,N,2). Differentiable by autograd.
    """
    outs = []
    cams_xyz = [means @ viewmats[ci, :3, :3].T + viewmats[ci, :3, 3] for ci in range(viewmats.shape[0])]
    means2d = torch.stack(
        [torch.stack([Ks[ci, 0, 0] * p[:, 0] / p[:, 2] + Ks[ci, 0, 2], Ks[ci, 1, 1] * p[:, 1] / p[:, 2] + Ks[ci, 1, 2]], -1)
         for ci, p in enumerate(cams_xyz)]
    )  # fmt: skip
    for ci in range(viewmats.shape[0]):
        R, t, K = viewmats[ci, :3, :3], viewmats[ci, :3, 3], Ks[ci]
        pc = means @ R.T + t
        x, y, z = pc[:, 0], pc[:, 1], pc[:, 2]
        fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
        # Jacobian of (fx x/z + cx, fy y/z + cy) at the centre clamped to 1.3x the half field of view.
        limx_p = (width - cx) / fx + 0.15 * width / fx
        limx_n = cx / fx + 0.15 * width / fx
        limy_p = (height - cy) / fy + 0.15 * height / fy
        limy_n = cy / fy + 0.15 * height / fy
        xc = z * torch.clamp(x / z, -limx_n, limx_p)
        yc = z * torch.clamp(y / z, -limy_n, limy_p)
        J = torch.zeros(means.shape[0], 2, 3, dtype=means.dtype)
        J[:, 0, 0] = fx / z
        J[:, 0, 2] = -fx * xc / z**2
        J[:, 1, 1] = fy / z
        J[:, 1, 2] = -fy * yc / z**2
        M = _rotmat_hamilton(quats) @ torch.diag_embed(scales)
        cov_w = M @ M.transpose(1, 2)
        cov2 = J @ R @ cov_w @ R.T @ J.transpose(1, 2) + 0.3 * torch.eye(2, dtype=means.dtype)
        prec = torch.linalg.inv(cov2)
        mu = means2d[ci]
        jj, ii = torch.meshgrid(
            torch.arange(width, dtype=means.dtype), torch.arange(height, dtype=means.dtype), indexing="xy"
        )
        pix = torch.stack([jj + 0.5, ii + 0.5], dim=-1)  # (H, W, 2)
        d = pix[:, :, None, :] - mu[None, None]  # (H, W, N, 2)
        sig = 0.5 * torch.einsum("hwni,nij,hwnj->hwn", d, prec, d)
        raw = opac[None, None] * torch.exp(-sig)
        alpha = torch.clamp(raw, max=0.999)
        ok = (z > near)[None, None] & (raw >= 1.0 / 255.0) & (sig >= 0)
        order = torch.argsort(z.detach(), stable=True)
        T = torch.ones(height, width, dtype=means.dtype)
        done = torch.zeros(height, width, dtype=torch.bool)
        col = torch.zeros(height, width, 3, dtype=means.dtype)
        dep = torch.zeros(height, width, dtype=means.dtype)
        for g in order.tolist():
            a = torch.where(ok[:, :, g], alpha[:, :, g], torch.zeros_like(alpha[:, :, g]))
            nt = T * (1 - a)
            stop = (nt <= 1e-4) & (a > 0)
            done = done | stop
            use = (~done) & (a > 0)
            w = torch.where(use, a * T, torch.zeros_like(a))
            col = col + w[..., None] * rgb[ci, g]
            dep = dep + w * z[g]
            T = torch.where(use, nt, T)
        acc_a = 1 - T
        if bg is not None:
            col = col + T[..., None] * bg[ci]
        ed = torch.where(acc_a >= 1e-6, dep / acc_a.clamp_min(1e-6), torch.zeros_like(dep))
        outs.append((col.permute(2, 0, 1), ed[None], acc_a[None]))
    rgb_o, dep_o, a_o = (torch.stack(v) for v in zip(*outs))
    return rgb_o, dep_o, a_o, means2d
