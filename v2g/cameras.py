"""Batched pinhole cameras in v2g's one convention.

Convention:
    - ``K`` (B, 3, 3): intrinsics in pixels for an image of ``height`` x ``width``; COLMAP pixel convention, the centre
      of pixel index j lies at continuous coordinate j + 0.5.
    - ``w2c`` (B, 4, 4): world-to-camera, OpenCV axes (x right, y down, z forward), column vectors:
      ``X_cam = R X_world + t`` (= gsplat ``viewmats`` = COLMAP ``cam_from_world``).
    - A point is in front of a camera when its camera z exceeds :data:`MIN_DEPTH`; :func:`perspective_divide` is
      the one place v2g divides by depth (:meth:`Cameras.project`, :meth:`Cameras.pair_projection` users, the flow,
      :mod:`v2g.eval`).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from v2g._checks import check_tensor
from v2g.errors import ConfigError, ShapeError

__all__ = ["MIN_DEPTH", "Cameras", "backproject_points", "perspective_divide", "project_points"]

Index = int | slice | Sequence[int] | torch.Tensor

#: Camera z-depth at or below which a point is not in front of the camera: the one rule of projection, the
#: geometry-induced flow, the restorers' warps and the metrics (in the cameras' world units).
MIN_DEPTH = 1e-6

# OpenGL / Blender / nerfstudio camera axes are (x right, y up, z backward); flipping y and z gives OpenCV's.
_GL_TO_CV = torch.diag(torch.tensor([1.0, -1.0, -1.0, 1.0], dtype=torch.float64))


def _rigidity_error(w2c: torch.Tensor) -> str | None:
    """Returns a description of the first way ``w2c`` (B, 4, 4) fails to be a rigid transform, or None."""
    tol = 1e-3 if w2c.dtype in (torch.float16, torch.bfloat16) else 1e-4
    m = w2c.detach().to(torch.float64)
    bottom = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=torch.float64, device=m.device)
    if not torch.isfinite(m).all():
        return "it contains NaN or inf"
    if (m[:, 3] - bottom).abs().max() > tol:
        return f"its last row is {m[:, 3].tolist()[0]}, not [0, 0, 0, 1]"
    rot = m[:, :3, :3]
    eye = torch.eye(3, dtype=torch.float64, device=m.device)
    ortho = (rot @ rot.transpose(1, 2) - eye).abs().amax(dim=(1, 2))
    if ortho.max() > tol * 10:
        return (
            f"its rotation block is not orthonormal (max |R R^T - I| = {ortho.max().item():.3g}); a scaled or "
            "projection matrix is not a pose"
        )
    det = torch.linalg.det(rot)
    if (det < 0).any():
        return "its rotation has determinant -1 (a reflection): an axis flip is missing on the pose"
    return None


class Cameras:
    """A batch of B pinhole cameras sharing one image size.

    Args:
        K: (B, 3, 3) or (3, 3) intrinsics in pixels for an image of ``height`` x ``width`` (pixel centres at j + 0.5).
        w2c: (B, 4, 4) or (4, 4) world-to-camera rigid transforms in OpenCV axes.
        height: image height in pixels.
        width: image width in pixels.

    Raises:
        ShapeError: wrongly shaped or non-float matrices, or a batch mismatch.
        ConfigError: non-positive image size or focal length, or a ``w2c`` that is not rigid.

    Example:
        >>> import torch, v2g
        >>> K = torch.tensor([[100.0, 0, 32], [0, 100.0, 24], [0, 0, 1]])
        >>> cams = v2g.Cameras(K, torch.eye(4), height=48, width=64)
        >>> cams.resize(96, 128).K[0, 0, 0].item()
        200.0
    """

    def __init__(self, K: torch.Tensor, w2c: torch.Tensor, height: int, width: int) -> None:
        K = check_tensor("Cameras", "K", K)
        w2c = check_tensor("Cameras", "w2c", w2c)
        if K.ndim == 2:
            K = K.unsqueeze(0)
        if w2c.ndim == 2:
            w2c = w2c.unsqueeze(0)
        if K.ndim != 3 or K.shape[-2:] != (3, 3):
            raise ShapeError(
                f"Cameras: expected K of shape (B, 3, 3), got {tuple(K.shape)}.",
                expected="(B, 3, 3)",
                actual=tuple(K.shape),
            )
        if w2c.ndim != 3 or w2c.shape[-2:] != (4, 4):
            hint = " A 3x4 [R|t] needs the row [0, 0, 0, 1] appended." if w2c.shape[-2:] == (3, 4) else ""
            raise ShapeError(
                f"Cameras: expected w2c of shape (B, 4, 4), got {tuple(w2c.shape)}.{hint}",
                expected="(B, 4, 4)",
                actual=tuple(w2c.shape),
            )
        if K.shape[0] != w2c.shape[0]:
            raise ShapeError(
                f"Cameras: K has batch {K.shape[0]} but w2c has batch {w2c.shape[0]}.",
                expected=K.shape[0],
                actual=w2c.shape[0],
            )
        if not (K.is_floating_point() and w2c.is_floating_point()):
            raise ShapeError(
                f"Cameras: expected floating K and w2c, got {K.dtype} and {w2c.dtype}.",
                expected="floating",
                actual=(str(K.dtype), str(w2c.dtype)),
            )
        if K.device != w2c.device:
            raise ShapeError(
                f"Cameras: K is on {K.device} but w2c on {w2c.device}.", expected=K.device, actual=w2c.device
            )
        height, width = int(height), int(width)
        if height <= 0 or width <= 0:
            raise ConfigError(
                f"Cameras: expected a positive image size, got height={height}, width={width}.",
                expected="> 0",
                actual=(height, width),
            )
        if K.shape[0] > 0:
            if not torch.isfinite(K).all() or (K[:, 0, 0] <= 0).any() or (K[:, 1, 1] <= 0).any():
                raise ConfigError(
                    "Cameras: expected finite K with positive focal lengths fx = K[0,0], fy = K[1,1]; "
                    f"got fx={K[:, 0, 0].tolist()}, fy={K[:, 1, 1].tolist()}."
                )
            problem = _rigidity_error(w2c)
            if problem is not None:
                raise ConfigError(
                    f"Cameras: w2c is not a rigid world-to-camera transform: {problem}. Poses must be "
                    "4x4 [R t; 0 1] with R a rotation; OpenGL-axis poses go through "
                    "Cameras.from_opengl_c2w."
                )
        self.K = K
        self.w2c = w2c
        self.height = height
        self.width = width

    # -- constructors -------------------------------------------------------------------------------------------
    @classmethod
    def from_c2w(cls, K: torch.Tensor, c2w: torch.Tensor, height: int, width: int) -> Cameras:
        """Builds cameras from camera-to-world poses (B, 4, 4) in OpenCV axes."""
        c2w = check_tensor("Cameras.from_c2w", "c2w", c2w)
        if c2w.ndim == 2:
            c2w = c2w.unsqueeze(0)
        if c2w.ndim != 3 or c2w.shape[-2:] != (4, 4):
            raise ShapeError(
                f"Cameras.from_c2w: expected c2w of shape (B, 4, 4), got {tuple(c2w.shape)}.",
                expected="(B, 4, 4)",
                actual=tuple(c2w.shape),
            )
        problem = _rigidity_error(c2w) if c2w.is_floating_point() and c2w.shape[0] else None
        if problem is not None:
            raise ConfigError(f"Cameras.from_c2w: c2w is not a rigid transform: {problem}.")
        return cls(K, _rigid_inverse(c2w), height, width)

    @classmethod
    def from_opengl_c2w(cls, K: torch.Tensor, c2w_gl: torch.Tensor, height: int, width: int) -> Cameras:
        """Builds cameras from camera-to-world poses in OpenGL axes (x right, y up, z backward; nerfstudio, Blender)."""
        c2w_gl = check_tensor("Cameras.from_opengl_c2w", "c2w_gl", c2w_gl)
        flip = _GL_TO_CV.to(device=c2w_gl.device, dtype=c2w_gl.dtype)
        return cls.from_c2w(K, c2w_gl @ flip, height, width)

    @staticmethod
    def cat(cameras: Sequence[Cameras]) -> Cameras:
        """Concatenates camera batches of one image size along the batch axis."""
        if not cameras:
            raise ConfigError("Cameras.cat: expected at least one Cameras object, got none.")
        sizes = {(c.height, c.width) for c in cameras}
        if len(sizes) != 1:
            raise ShapeError(
                f"Cameras.cat: all cameras must share one image size, got {sorted(sizes)}; resize first.",
                expected="one size",
                actual=sorted(sizes),
            )
        first = cameras[0]
        return Cameras(
            torch.cat([c.K for c in cameras]), torch.cat([c.w2c for c in cameras]), first.height, first.width
        )

    # -- views ----------------------------------------------------------------------------------------------------
    def __len__(self) -> int:
        return int(self.K.shape[0])

    def __getitem__(self, index: Index) -> Cameras:
        """Selects cameras; an integer index keeps the batch axis (returns a batch of one)."""
        if isinstance(index, int):
            n = len(self)
            if not -n <= index < n:
                raise IndexError(f"Cameras: index {index} out of range for {n} cameras.")
            index = slice(index, index + 1 if index != -1 else None)
        elif isinstance(index, Sequence):
            index = torch.as_tensor(list(index), dtype=torch.long, device=self.K.device)
        new = object.__new__(Cameras)
        new.K, new.w2c, new.height, new.width = self.K[index], self.w2c[index], self.height, self.width
        return new

    def __repr__(self) -> str:
        return (
            f"Cameras(n={len(self)}, height={self.height}, width={self.width}, dtype={self.K.dtype}, "
            f"device={self.K.device})"
        )

    @property
    def device(self) -> torch.device:
        return self.K.device

    @property
    def dtype(self) -> torch.dtype:
        return self.K.dtype

    @property
    def c2w(self) -> torch.Tensor:
        """(B, 4, 4) camera-to-world poses in OpenCV axes."""
        return _rigid_inverse(self.w2c)

    @property
    def centers(self) -> torch.Tensor:
        """(B, 3) camera centres in world coordinates."""
        return self.c2w[:, :3, 3]

    def to(self, device: torch.device | str | None = None, dtype: torch.dtype | None = None) -> Cameras:
        """Moves / casts K and w2c; returns a new object."""
        new = object.__new__(Cameras)
        new.K = self.K.to(device=device, dtype=dtype)
        new.w2c = self.w2c.to(device=device, dtype=dtype)
        new.height, new.width = self.height, self.width
        return new

    # -- image-space edits ------------------------------------------------------------------------------------------
    def resize(self, height: int, width: int) -> Cameras:
        """Cameras for the same views at another resolution: ``K[0] *= width / W``, ``K[1] *= height / H`` exactly.

        With pixel centres at j + 0.5, this maps the image rectangle [0, W] x [0, H] onto [0, width] x [0, height].
        """
        if int(height) <= 0 or int(width) <= 0:
            raise ConfigError(
                f"Cameras.resize: expected a positive size, got height={height}, width={width}."
            )
        scale = torch.tensor(
            [width / self.width, height / self.height, 1.0], dtype=self.K.dtype, device=self.K.device
        )
        return Cameras(self.K * scale.view(1, 3, 1), self.w2c, int(height), int(width))

    def crop(self, x0: int, y0: int, height: int, width: int) -> Cameras:
        """Cameras for the crop of ``height`` x ``width`` pixels whose top-left pixel is (x0, y0): ``cx -= x0``, ``cy -= y0``."""
        if not (0 <= x0 and 0 <= y0 and x0 + width <= self.width and y0 + height <= self.height):
            raise ConfigError(
                f"Cameras.crop: crop x0={x0}, y0={y0}, {height}x{width} leaves the {self.height}x"
                f"{self.width} image."
            )
        K = self.K.clone()
        K[:, 0, 2] -= x0
        K[:, 1, 2] -= y0
        return Cameras(K, self.w2c, int(height), int(width))

    # -- projection ------------------------------------------------------------------------------------------------
    def project(
        self, points_world: torch.Tensor, *, min_depth: float = MIN_DEPTH
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Projects world points into every camera (:func:`project_points` with these cameras).

        Args:
            points_world: (B, N, 3) or (N, 3) world points (shared by all cameras when unbatched).
            min_depth: see :data:`MIN_DEPTH`.

        Returns:
            uv: (B, N, 2) continuous pixel coordinates (pixel j's centre at j + 0.5); finite but meaningless where
                ``z <= min_depth`` (not in front of the camera).
            z: (B, N) camera z-depth.
        """
        uv, z = project_points(points_world, self.K, self.w2c, min_depth=min_depth)
        return uv, z

    def unproject(self, uv: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
        """Back-projects pixels with camera z-depth to world points (:func:`backproject_points`).

        Args:
            uv: (B, N, 2) continuous pixel coordinates.
            depth: (B, N) camera z-depth.

        Returns:
            (B, N, 3) world points.
        """
        return backproject_points(uv, depth, self.K, self.w2c)

    def pair_projection(self, dst: Cameras) -> tuple[torch.Tensor, torch.Tensor]:
        """The map of source pixels with depth into ``dst``: ``M = K_dst R K_src^-1`` (B, 3, 3) and ``b = K_dst t``
        (B, 3) for the relative pose ``[R | t] = T_dst T_src^-1``.

        A pixel ``p`` of these cameras with z-depth ``d`` lands at the homogeneous point ``d M [p, 1] + b`` of ``dst``
        (divide with :func:`perspective_divide`): :meth:`unproject` then ``dst.project``, folded into one matrix.
        """
        rel = dst.w2c @ self.c2w
        rot, trans = rel[:, :3, :3], rel[:, :3, 3]
        m = dst.K @ rot @ torch.linalg.inv(self.K)
        b = (dst.K @ trans.unsqueeze(-1)).squeeze(-1)
        return m, b


def perspective_divide(
    p: torch.Tensor, *, dim: int = -1, min_depth: float = MIN_DEPTH
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Divides homogeneous image points ``(u z, v z, z)`` by their depth, the one z ≈ 0 rule of v2g.

    Args:
        p: homogeneous image points with the three coordinates along ``dim``.
        dim: the coordinate axis.
        min_depth: a point is in front of the camera when ``z > min_depth`` (:data:`MIN_DEPTH`).

    Returns:
        ``(uv, z, in_front)`` with size 2, 1 and 1 along ``dim``: pixel coordinates, z and the bool mask. Where a
        point is not in front, ``uv`` is its first two coordinates divided by 1 (finite for finite ``p``, gradients
        stay finite) and meaningless: mask it with ``in_front``.

    Example:
        >>> uv, z, ok = perspective_divide(torch.tensor([[4.0, 6.0, 2.0], [1.0, 1.0, 0.0]]))
        >>> uv.tolist(), ok[:, 0].tolist()
        ([[2.0, 3.0], [1.0, 1.0]], [True, False])
    """
    z = p.narrow(dim, 2, 1)
    in_front = z > min_depth
    uv = p.narrow(dim, 0, 2) / torch.where(in_front, z, torch.ones_like(z))
    return uv, z, in_front


def project_points(
    points: torch.Tensor, K: torch.Tensor, w2c: torch.Tensor, *, min_depth: float = MIN_DEPTH
) -> tuple[torch.Tensor, torch.Tensor]:
    """Projects world points into B pinhole cameras (no argument checks: :class:`Cameras` and
    :func:`v2g.eval.project_points` check theirs).

    Args:
        points: (N, 3) world points shared by all cameras, or (B, N, 3).
        K: (B, 3, 3) intrinsics in pixels; w2c: (B, 4, 4) world-to-camera, OpenCV axes. Cast to ``points``' dtype.
        min_depth: see :func:`perspective_divide`.

    Returns:
        ``uv`` (B, N, 2) continuous pixel coordinates (meaningless where ``z <= min_depth``) and ``z`` (B, N).
    """
    pts = points if points.ndim == 3 else points.unsqueeze(0).expand(K.shape[0], -1, -1)
    rot, t, Kd = w2c[:, :3, :3].to(pts.dtype), w2c[:, :3, 3].to(pts.dtype), K.to(pts.dtype)
    cam = pts @ rot.transpose(1, 2) + t[:, None, :]
    uv, z, _ = perspective_divide(cam @ Kd.transpose(1, 2), min_depth=min_depth)
    return uv, z[..., 0]


def backproject_points(
    uv: torch.Tensor, depth: torch.Tensor, K: torch.Tensor, w2c: torch.Tensor
) -> torch.Tensor:
    """Lifts pixels with camera z-depth (not ray length) to world points; the inverse of :func:`project_points`
    where ``depth > MIN_DEPTH``.

    Args:
        uv: (B, N, 2) continuous pixel coordinates (pixel centres at j + 0.5).
        depth: (B, N) camera z-depth.
        K: (B, 3, 3) intrinsics in pixels; w2c: (B, 4, 4) world-to-camera, OpenCV axes.

    Returns:
        (B, N, 3) world points, in the promoted dtype of ``uv`` and ``depth``.
    """
    dt = torch.promote_types(uv.dtype, depth.dtype)
    uv, depth, Kd, T = uv.to(dt), depth.to(dt), K.to(dt), w2c.to(dt)
    rays = torch.linalg.solve(Kd[:, None], torch.cat([uv, torch.ones_like(uv[..., :1])], dim=-1)[..., None])[
        ..., 0
    ]
    cam = rays * depth[..., None]  # z-normalised rays times z
    return (cam - T[:, None, :3, 3]) @ T[:, :3, :3]  # R^T (X_cam - t), row-vector form


def _rigid_inverse(m: torch.Tensor) -> torch.Tensor:
    """Inverse of rigid (B, 4, 4) transforms via the transpose of the rotation."""
    rot_t = m[:, :3, :3].transpose(1, 2)
    out = torch.zeros_like(m)
    out[:, :3, :3] = rot_t
    out[:, :3, 3] = -(rot_t @ m[:, :3, 3:4]).squeeze(-1)
    out[:, 3, 3] = 1.0
    return out
