"""Video sampling trajectories from the sparse input cameras (paper appendix A.3).

Three families, each a :class:`Trajectory` (K (T, 3, 3), w2c (T, 4, 4), which frames are real input views):

- :func:`ellipse_trajectory` (Mip-NeRF 360 / Tanks and Temples): a data-adaptive ellipse around the point
  nearest to all optical axes (least squares), in the plane orthogonal to the cameras' mean up direction; the
  radii come from the spread of the camera centres about that point (principal axes of their second moments,
  scaled so that cameras on a circle of radius r give radii r); a small height variation ``A_r sin(theta)``
  along the up direction whose amplitude ``height_variation * mean_radius * decay**round`` shrinks over
  restoration rounds and alternates in sign (rounds look from slightly above, then below, ...).
- :func:`pca_circle_trajectory` (CO3D / DL3DV): a circle in the dominant plane of the camera centres (PCA),
  centred at their mean, radius = median distance of the centres from it (so it stays within the observed
  coverage), looking at the optical-axes centre. When the cameras cover the full circle (largest angular gap <
  ``full_circle_gap``) it is a loop whose start angle moves by the golden angle every round; otherwise it
  sweeps the covered arc back and forth smoothly, with a phase that moves by the golden fraction every round.
  Frames never leave the covered arc.
- :func:`gsfixer_clips` (GSFixer-style): for consecutive input views (ordered by their angle on the ellipse),
  a clip that starts **exactly** at the first reference view, blends onto the ellipse arc between them, and
  ends **exactly** at the second reference view; frames 0 and T - 1 are real views.

All orientations look at the orbit centre with one consistent up vector (the mean of the input cameras' up
directions, ``-R[1]`` in OpenCV axes), except where a GSFixer clip blends from/to a real view's own rotation
(slerp).

Convention:
    - ``w2c`` (N, 4, 4) world-to-camera, OpenCV axes; ``K`` (N, 3, 3) pixels (j + 0.5 pixel centres). Input
      and output tensors are float64 on the CPU (trajectories are a few dozen poses; callers cast).
    - Clip length ``num_frames`` is 49 by default (the paper's clips); CPU runs pass fewer.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from torch import Tensor

import v2g
from v2g.errors import ConfigError, ShapeError

__all__ = [
    "Trajectory",
    "camera_up",
    "ellipse_trajectory",
    "gsfixer_clips",
    "look_at",
    "optical_axes_center",
    "orbit_frame",
    "pca_circle_trajectory",
]

_GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0  # 0.618...: phases that never repeat and spread evenly over rounds


@dataclass
class Trajectory:
    """Cameras along a sampled path.

    Attributes:
        K: (T, 3, 3) float64 intrinsics in pixels (for the input cameras' resolution).
        w2c: (T, 4, 4) float64 world-to-camera.
        references: frame index -> index of the input camera whose pose that frame equals exactly (GSFixer
            clips: {0: i, T - 1: j}); empty for the ellipse and circle.
        kind: ``"ellipse"``, ``"pca_circle"`` or ``"gsfixer"``.
        round_index: the restoration round the path was made for.
    """

    K: Tensor
    w2c: Tensor
    references: dict[int, int] = field(default_factory=dict)
    kind: str = ""
    round_index: int = 0

    def __len__(self) -> int:
        return int(self.w2c.shape[0])

    def cameras(self, height: int, width: int, dtype: torch.dtype = torch.float32) -> v2g.Cameras:
        """The trajectory as ``v2g.Cameras`` (float32 by default) for images of ``height`` x ``width``."""
        return v2g.Cameras(self.K.to(dtype), self.w2c.to(dtype), height, width)


def _inputs(K: Any, w2c: Any, fn: str) -> tuple[np.ndarray, np.ndarray]:
    K = torch.as_tensor(K).detach().cpu().double().numpy()
    w2c = torch.as_tensor(w2c).detach().cpu().double().numpy()
    if K.ndim != 3 or K.shape[1:] != (3, 3) or w2c.shape != (K.shape[0], 4, 4):
        raise ShapeError(f"{fn}: expected K (N, 3, 3) and w2c (N, 4, 4), got {K.shape} and {w2c.shape}.")
    if K.shape[0] < 2:
        raise ConfigError(f"{fn}: expected at least 2 input cameras, got {K.shape[0]}.", actual=K.shape[0])
    return K, w2c


def _check_frames(num_frames: int, fn: str) -> None:
    if num_frames < 2:
        raise ConfigError(f"{fn}: expected num_frames >= 2, got {num_frames}.", actual=num_frames)


def look_at(eye: Any, target: Any, up: Any) -> Tensor:
    """World-to-camera (OpenCV axes) of cameras at ``eye`` looking at ``target``, image up along ``up``.

    Args:
        eye: (..., 3) camera centres.
        target: (..., 3) or (3,) points to look at.
        up: (3,) world up direction (image y points along ``-up`` projected onto the image plane).

    Returns:
        (..., 4, 4) float64 world-to-camera.

    Raises:
        ConfigError: a viewing direction is zero or parallel to ``up``.
    """
    eye, target, up = (np.asarray(torch.as_tensor(x).double().cpu(), np.float64) for x in (eye, target, up))
    z = np.broadcast_to(target, eye.shape) - eye
    nz = np.linalg.norm(z, axis=-1, keepdims=True)
    x = np.cross(z, np.broadcast_to(up, z.shape))
    nx = np.linalg.norm(x, axis=-1, keepdims=True)
    if (nz < 1e-12).any() or (nx < 1e-9 * nz * np.linalg.norm(up)).any():
        raise ConfigError(
            "look_at: a camera looks along its up vector or at its own centre; pick another up/target."
        )
    z, x = z / nz, x / nx
    y = np.cross(z, x)
    R = np.stack([x, y, z], axis=-2)
    out = np.zeros(eye.shape[:-1] + (4, 4))
    out[..., :3, :3] = R
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", R, eye)
    out[..., 3, 3] = 1.0
    return torch.from_numpy(out)


def _centres_axes(w2c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    R, t = w2c[:, :3, :3], w2c[:, :3, 3]
    return -np.einsum("nji,nj->ni", R, t), R[:, 2]  # centres -R^T t, optical axes R^T e_z = third row


def optical_axes_center(w2c: Any, *, ridge: float = 1e-6) -> Tensor:
    """(3,) the point with the least summed squared distance to all optical axes (lines through the centres).

    Solves ``sum_i (I - a_i a_i^T) c = sum_i (I - a_i a_i^T) o_i`` exactly when the system is well
    conditioned; when the axes are (nearly) parallel (smallest eigenvalue below ``ridge`` x the largest) it is
    singular, and a ridge term pulling towards the mean camera centre (weight ``ridge`` x the trace) picks the
    solution nearest to it.
    """
    w2c = torch.as_tensor(w2c).double().cpu().numpy()
    o, a = _centres_axes(w2c)
    P = np.eye(3)[None] - a[:, :, None] * a[:, None, :]
    A, b = P.sum(0), np.einsum("nij,nj->i", P, o)
    ev = np.linalg.eigvalsh(A)
    lam = ridge * np.trace(A) if ev[0] < ridge * ev[-1] else 0.0
    c = np.linalg.solve(A + lam * np.eye(3), b + lam * o.mean(0))
    return torch.from_numpy(c)


def camera_up(w2c: Any) -> Tensor:
    """(3,) unit world up: the normalised mean of the cameras' up directions ``-R[1]`` (image y is down)."""
    R = torch.as_tensor(w2c).double().cpu().numpy()[:, :3, :3]
    u = -R[:, 1].mean(0)
    n = np.linalg.norm(u)
    if n < 1e-9:
        raise ConfigError(
            "camera_up: the input cameras' up directions cancel out; pass an explicit up vector."
        )
    return torch.from_numpy(u / n)


def orbit_frame(w2c: Any, up: Any = None) -> dict[str, Tensor]:
    """The ellipse's frame: centre, unit up, in-plane principal axes e1, e2 and radii (a >= b), mean height.

    Camera centres relative to the centre are split into height ``h = (o - c) . up`` and planar coordinates;
    the planar second-moment matrix ``M = mean(p p^T)`` has eigenvectors e1, e2 and eigenvalues l1 >= l2, and
    the radii are ``sqrt(2 l1)``, ``sqrt(2 l2)`` (exact for cameras spread evenly over a circle or an
    ellipse).
    """
    w2c_np = torch.as_tensor(w2c).double().cpu().numpy()
    c = optical_axes_center(w2c_np).numpy()
    u = (camera_up(w2c_np) if up is None else torch.as_tensor(up).double()).numpy()
    u = u / np.linalg.norm(u)
    o, _ = _centres_axes(w2c_np)
    rel = o - c
    h = rel @ u
    p = rel - h[:, None] * u
    M = p.T @ p / len(p)
    evals, evecs = np.linalg.eigh(M)  # ascending; the smallest belongs to u (p is orthogonal to it)
    e1, e2 = evecs[:, 2], evecs[:, 1]
    e2 = np.cross(u, e1)  # right-handed (e1, e2, u): angles increase counter-clockwise seen from above
    radii = np.sqrt(2.0 * np.maximum(evals[[2, 1]], 0.0))
    return {
        k: torch.from_numpy(np.asarray(v, np.float64))
        for k, v in {"center": c, "up": u, "e1": e1, "e2": e2, "radii": radii, "height": h.mean()}.items()
    }


def _angles(w2c: np.ndarray, fr: dict[str, Tensor]) -> np.ndarray:
    o, _ = _centres_axes(w2c)
    rel = o - fr["center"].numpy()
    return np.arctan2(rel @ fr["e2"].numpy(), rel @ fr["e1"].numpy())


def _mean_K(K: np.ndarray, T: int) -> Tensor:
    return torch.from_numpy(np.repeat(np.median(K, axis=0)[None], T, 0))


def ellipse_trajectory(
    K: Any,
    w2c: Any,
    num_frames: int = 49,
    *,
    round_index: int = 0,
    height_variation: float = 0.1,
    height_decay: float = 0.5,
    min_radius_ratio: float = 0.25,
    start_angle: float | None = None,
    arc: str = "full",
    full_circle_gap: float = math.radians(90.0),
    up: Any = None,
) -> Trajectory:
    """A closed data-adaptive ellipse through ``num_frames`` poses (see the module docstring).

    Args:
        K: (N, 3, 3) input intrinsics (the output uses their element-wise median).
        w2c: (N, 4, 4) input world-to-camera.
        num_frames: T.
        round_index: restoration round r; sets the height amplitude ``(-1)**r * height_variation * mean_radius
            * height_decay**r``.
        height_variation: amplitude of the height wave in round 0, as a fraction of the mean radius.
        height_decay: factor applied to the amplitude per round (in [0, 1]).
        min_radius_ratio: the minor radius is at least this fraction of the major one (collinear cameras).
        start_angle: angle (radians, from e1 towards e2) of frame 0 for ``arc="full"``; default: the first
            input camera's angle.
        arc: ``"full"`` (the whole ellipse: 360-degree captures) or ``"covered"`` (only the angular range the
            input cameras cover, swept back and forth with a per-round phase as in
            :func:`pca_circle_trajectory`; for front-facing or partial captures, where the far side of the
            ellipse would leave the scene).
        full_circle_gap: with ``arc="covered"``, a largest camera gap below this still gives the full loop.
        up: world up (3,), default :func:`camera_up`.

    Raises:
        ConfigError: fewer than 2 cameras or frames, or a parameter out of range.
    """
    K, w2c = _inputs(K, w2c, "ellipse_trajectory")
    _check_frames(num_frames, "ellipse_trajectory")
    if not (0.0 <= height_decay <= 1.0 and height_variation >= 0.0 and 0.0 < min_radius_ratio <= 1.0):
        raise ConfigError(
            "ellipse_trajectory: expected 0 <= height_decay <= 1, height_variation >= 0, "
            "0 < min_radius_ratio <= 1, "
            f"got {height_decay}, {height_variation}, {min_radius_ratio}."
        )
    fr = orbit_frame(w2c, up)
    a, b = fr["radii"].numpy()
    b = max(b, min_radius_ratio * a)
    if arc == "covered":
        theta = _coverage_angles(_angles(w2c, fr), num_frames, round_index, full_circle_gap)
    elif arc == "full":
        theta0 = _angles(w2c, fr)[0] if start_angle is None else start_angle
        theta = theta0 + 2 * np.pi * np.arange(num_frames) / num_frames
    else:
        raise ConfigError(f"ellipse_trajectory: expected arc 'full' or 'covered', got {arc!r}.", actual=arc)
    amp = (-1) ** round_index * height_variation * 0.5 * (a + b) * height_decay**round_index
    eye = _ellipse_points(fr, a, b, theta, amp)
    return Trajectory(
        _mean_K(K, num_frames), look_at(eye, fr["center"], fr["up"]), {}, "ellipse", round_index
    )


def _ellipse_points(fr: dict[str, Tensor], a: float, b: float, theta: np.ndarray, amp: float) -> np.ndarray:
    c, u, e1, e2 = (fr[k].numpy() for k in ("center", "up", "e1", "e2"))
    h = float(fr["height"]) + amp * np.sin(theta)
    return c + a * np.cos(theta)[:, None] * e1 + b * np.sin(theta)[:, None] * e2 + h[:, None] * u


def pca_circle_trajectory(
    K: Any,
    w2c: Any,
    num_frames: int = 49,
    *,
    round_index: int = 0,
    full_circle_gap: float = math.radians(90.0),
    up: Any = None,
) -> Trajectory:
    """A circle in the PCA plane of the camera centres, within their angular coverage (module docstring).

    Args:
        K: (N, 3, 3) input intrinsics (the output uses their element-wise median).
        w2c: (N, 4, 4) input world-to-camera.
        num_frames: T.
        round_index: restoration round r; sets the phase (golden-ratio steps).
        full_circle_gap: when the largest angular gap between neighbouring cameras is below this, the path is
            a full loop; otherwise it sweeps the covered arc.
        up: the direction the plane normal is oriented along (default :func:`camera_up`).

    Raises:
        ConfigError: fewer than 2 cameras or frames.
    """
    K, w2c = _inputs(K, w2c, "pca_circle_trajectory")
    _check_frames(num_frames, "pca_circle_trajectory")
    o, _ = _centres_axes(w2c)
    m = o.mean(0)
    _, _, Vt = np.linalg.svd(o - m)
    n = Vt[2]
    u = (camera_up(w2c) if up is None else torch.as_tensor(up).double()).numpy()
    n = n if n @ u >= 0 else -n
    if len(o) == 2 or np.linalg.svd(o - m, compute_uv=False)[1] < 1e-9:  # collinear centres: plane from up
        n = u - (u @ Vt[0]) * Vt[0]
        n /= np.linalg.norm(n)
    e1 = Vt[0] - (Vt[0] @ n) * n
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    rel = o - m
    r = float(np.median(np.linalg.norm(rel - (rel @ n)[:, None] * n, axis=1)))
    theta = _coverage_angles(np.arctan2(rel @ e2, rel @ e1), num_frames, round_index, full_circle_gap)
    eye = m + r * (np.cos(theta)[:, None] * e1 + np.sin(theta)[:, None] * e2)
    target = optical_axes_center(w2c).numpy()
    return Trajectory(_mean_K(K, num_frames), look_at(eye, target, n), {}, "pca_circle", round_index)


def _coverage_angles(
    phi: np.ndarray, num_frames: int, round_index: int, full_circle_gap: float
) -> np.ndarray:
    """Frame angles within the cameras' angular coverage (angles ``phi``), phase moved by golden steps.

    Full loop when the largest gap between neighbouring camera angles is below ``full_circle_gap``; otherwise
    a smooth back-and-forth sweep ``lo + span (1 - cos(2 pi (s + phase))) / 2`` over the covered arc.
    """
    phi = np.sort(np.mod(phi, 2 * np.pi))
    gaps = np.diff(np.concatenate([phi, phi[:1] + 2 * np.pi]))
    k = int(np.argmax(gaps))
    phase = np.mod(round_index * _GOLDEN, 1.0)
    s = np.arange(num_frames) / num_frames
    if gaps[k] < full_circle_gap:
        return phi[0] + 2 * np.pi * (s + phase)
    lo = phi[(k + 1) % len(phi)]  # the covered arc runs counter-clockwise from phi[k + 1] to phi[k]
    return lo + (2 * np.pi - gaps[k]) * (1 - np.cos(2 * np.pi * (s + phase))) / 2


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


def gsfixer_clips(
    K: Any,
    w2c: Any,
    num_frames: int = 49,
    *,
    pairs: Sequence[tuple[int, int]] | None = None,
    round_index: int = 0,
    blend: float = 0.25,
    height_variation: float = 0.1,
    height_decay: float = 0.5,
    up: Any = None,
) -> list[Trajectory]:
    """GSFixer-style clips: reference view i -> ellipse arc -> reference view j (frames 0 and T - 1 are real).

    Each clip follows the ellipse of :func:`ellipse_trajectory` from view i's angle to view j's angle (the
    shorter way round); during the first and last ``blend`` fraction of the clip the camera centre's offset
    from the ellipse and its rotation's difference from the look-at rotation fade (smoothstep; rotation by
    slerp) from the real view's and into the other real view's, so frame 0 equals view i's pose exactly and
    frame T - 1 view j's.

    Args:
        K: (N, 3, 3) input intrinsics; frame 0 uses K[i], frame T - 1 K[j], others the median.
        w2c: (N, 4, 4) input world-to-camera.
        num_frames: T per clip.
        pairs: (i, j) input-view pairs; default: consecutive views in counter-clockwise order of their angle
            on the ellipse (seen from up), starting after the largest angular gap (N - 1 clips, none across
            that gap).
        round_index: restoration round (height wave as in :func:`ellipse_trajectory`).
        blend: fraction of the clip at each end spent blending between the real view and the ellipse, in (0,
            0.5].
        height_variation: see :func:`ellipse_trajectory`.
        height_decay: see :func:`ellipse_trajectory`.
        up: world up (3,), default :func:`camera_up`.

    Raises:
        ConfigError: fewer than 2 cameras or frames, ``blend`` out of range, or a pair index out of range or i
            == j.
    """
    from scipy.spatial.transform import Rotation, Slerp

    K, w2c = _inputs(K, w2c, "gsfixer_clips")
    _check_frames(num_frames, "gsfixer_clips")
    if not 0.0 < blend <= 0.5:
        raise ConfigError(f"gsfixer_clips: expected 0 < blend <= 0.5, got {blend}.", actual=blend)
    fr = orbit_frame(w2c, up)
    a, b = fr["radii"].numpy()
    b = max(b, 0.25 * a)
    ang = _angles(w2c, fr)
    if pairs is None:  # counter-clockwise (seen from up), starting after the largest angular gap
        order = np.argsort(np.mod(ang, 2 * np.pi))
        sorted_ang = np.mod(ang, 2 * np.pi)[order]
        gaps = np.diff(np.concatenate([sorted_ang, sorted_ang[:1] + 2 * np.pi]))
        order = np.roll(order, -(int(np.argmax(gaps)) + 1))
        pairs = [(int(order[k]), int(order[k + 1])) for k in range(len(order) - 1)]
    N = len(w2c)
    amp = (-1) ** round_index * height_variation * 0.5 * (a + b) * height_decay**round_index
    s = np.linspace(0.0, 1.0, num_frames)
    w_i, w_j = 1 - _smoothstep(s / blend), _smoothstep((s - (1 - blend)) / blend)
    o, _ = _centres_axes(w2c)
    clips = []
    for i, j in pairs:
        if not (0 <= i < N and 0 <= j < N) or i == j:
            raise ConfigError(f"gsfixer_clips: pair ({i}, {j}) must name two different views in [0, {N}).")
        d = np.mod(ang[j] - ang[i] + np.pi, 2 * np.pi) - np.pi  # the shorter way round
        theta = ang[i] + d * s
        on_ellipse = _ellipse_points(fr, a, b, theta, amp)
        ends = _ellipse_points(fr, a, b, np.array([ang[i], ang[j]]), amp)
        eye = on_ellipse + w_i[:, None] * (o[i] - ends[0]) + w_j[:, None] * (o[j] - ends[1])
        R_look = look_at(eye, fr["center"], fr["up"]).numpy()[:, :3, :3]
        R = np.empty_like(R_look)
        for t in range(num_frames):
            R_t = R_look[t]
            for w, k in ((w_i[t], i), (w_j[t], j)):
                if w > 0:
                    key = Rotation.from_matrix(np.stack([R_t, w2c[k, :3, :3]]))
                    R_t = Slerp([0.0, 1.0], key)([w]).as_matrix()[0]
            R[t] = R_t
        R[0], R[-1] = w2c[i, :3, :3], w2c[j, :3, :3]
        out = np.zeros((num_frames, 4, 4))
        out[:, :3, :3] = R
        out[:, :3, 3] = -np.einsum("tij,tj->ti", R, eye)
        out[:, 3, 3] = 1.0
        out[0], out[-1] = w2c[i], w2c[j]
        Ks = _mean_K(K, num_frames)
        Ks[0], Ks[-1] = torch.from_numpy(K[i]), torch.from_numpy(K[j])
        clips.append(Trajectory(Ks, torch.from_numpy(out), {0: i, num_frames - 1: j}, "gsfixer", round_index))
    return clips
