"""Camera conversion from each host's encoding to :class:`v2g.Cameras` (and back where an adapter needs to render).

Convention (the target, as everywhere in v2g):
    - ``w2c`` (B, 4, 4) world-to-camera, OpenCV axes (x right, y down, z forward), column vectors.
    - ``K`` (B, 3, 3) in pixels for the resolution of the frames the cameras are used with; pixel index j has its
      centre at j + 0.5 (COLMAP; graphdeco, 2DGS and gsplat rasterizers all follow it).

Host encodings handled here (formulas in ``docs/adapters.md``):
    - graphdeco-style camera objects (3DGS ``Camera``/``MiniCam``, GenFusion/GSFixer ``Camera``/``SampleCamera``,
      guidedvd ``PseudoCamera``): ``world_view_transform`` is w2c transposed (row-vector layout), K is read from
      ``full_proj_transform`` (centred ``getProjectionMatrix`` and shifted ``getProjectionMatrixShift`` alike).
    - GenFusion/GSFixer ``CameraInfo``: ``K`` and ``w2c`` as they are (numpy or batched torch), ``width``/``height``.
    - PyTorch3D ``PerspectiveCameras`` (ViewCrafter): row vectors ``X_view = X_world R + T``, LUF axes,
      ``w2c[:3, :3] = diag(-1, -1, 1) R^T``, ``w2c[:3, 3] = diag(-1, -1, 1) T``; focal length and principal point in
      screen pixels (``in_ndc=False``) or NDC units.
    - nerfstudio ``Cameras``: OpenGL camera-to-world ``camera_to_worlds`` (N, 3, 4) and ``fx, fy, cx, cy``.
    - gsplat: ``viewmats`` (world-to-camera) or ``camtoworlds``, and ``Ks``: already canonical.

Every converter takes ``size=(height, width)``: the resolution of the frames the cameras will be used with (the
restored video). K is then rescaled exactly, ``K[0] *= width / W``, ``K[1] *= height / H`` (GSFixer: 480 x 720
frames with full-resolution cameras; ViewCrafter: 576 x 1024 frames with K at 288 x 512).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from v2g import Cameras
from v2g.errors import ConfigError, ShapeError

__all__ = [
    "GraphdecoView",
    "K_from_fov",
    "camera_info_kwargs",
    "cameras_from_camera_info",
    "cameras_from_graphdeco",
    "cameras_from_gsplat",
    "cameras_from_nerfstudio",
    "cameras_from_pytorch3d",
    "fov_from_K",
    "graphdeco_projection",
    "graphdeco_view",
    "pytorch3d_to_w2c",
]

# PyTorch3D view axes are (x left, y up, z forward); flipping x and y gives OpenCV's.
_LUF_TO_RDF = torch.diag(torch.tensor([-1.0, -1.0, 1.0], dtype=torch.float64))
_TOL = 1e-5


def _as_f64(fn: str, name: str, value: Any) -> torch.Tensor:
    """A float64 CPU tensor from a numpy array, a tensor (any device) or a nested list."""
    if isinstance(value, torch.Tensor):
        return value.detach().to(device="cpu", dtype=torch.float64)
    try:
        return torch.as_tensor(np.asarray(value, dtype=np.float64))
    except (TypeError, ValueError) as e:
        raise ShapeError(
            f"{fn}: expected {name} to be an array or tensor, got {type(value).__name__}.",
            expected="array or tensor",
            actual=type(value).__name__,
        ) from e


def _as_int(fn: str, name: str, value: Any) -> int:
    """An int from an int, a float, or a tensor / array with one element (0-d or batched (1,))."""
    if isinstance(value, (torch.Tensor, np.ndarray)):
        count = value.size if isinstance(value, np.ndarray) else value.numel()
        if count != 1:
            raise ShapeError(
                f"{fn}: expected {name} to hold one number, got shape {tuple(value.shape)}.",
                expected="one element",
                actual=tuple(value.shape),
            )
        value = value.item()
    try:
        return round(float(value))
    except (TypeError, ValueError) as e:
        raise ConfigError(f"{fn}: expected {name} to be a number, got {value!r}.", actual=value) from e


def _squeeze_to(fn: str, name: str, x: torch.Tensor, shape: tuple[int, ...]) -> torch.Tensor:
    """Drops leading batch axes of size 1 (DataLoader-collated fields) and checks the shape."""
    while x.ndim > len(shape) and x.shape[0] == 1:
        x = x[0]
    if tuple(x.shape) != shape:
        raise ShapeError(
            f"{fn}: expected {name} of shape {shape}, got {tuple(x.shape)}.",
            expected=shape,
            actual=tuple(x.shape),
        )
    return x


def _as_list(items: Any) -> list[Any]:
    """A sequence of records as a list; one record (a NamedTuple such as CameraInfo counts as one) as [record]."""
    if isinstance(items, (list, tuple)) and not hasattr(items, "_fields"):
        return list(items)
    return [items]


def _finish(
    fn: str, K: torch.Tensor, w2c: torch.Tensor, sizes: list[tuple[int, int]], size: tuple[int, int] | None
) -> Cameras:
    """Cameras at one resolution: each camera's K rescaled from its own size to ``size`` (or the common size)."""
    if size is None:
        if len(set(sizes)) != 1:
            raise ShapeError(
                f"{fn}: the cameras have different image sizes {sorted(set(sizes))}; pass size=(height, "
                "width) of the frames they are used with.",
                expected="one size",
                actual=sorted(set(sizes)),
            )
        size = sizes[0]
    height, width = _as_int(fn, "size[0]", size[0]), _as_int(fn, "size[1]", size[1])
    if height <= 0 or width <= 0:
        raise ConfigError(f"{fn}: expected a positive size=(height, width), got {size!r}.", actual=size)
    K = K.clone()
    for b, (h, w) in enumerate(sizes):
        K[b, 0] *= width / w
        K[b, 1] *= height / h
    return Cameras(K, w2c, height, width)


# ---------------------------------------------------------------------------------------------------------------
# graphdeco-style camera objects
# ---------------------------------------------------------------------------------------------------------------
def _image_size(fn: str, cam: Any) -> tuple[int, int]:
    for h_name, w_name in (("image_height", "image_width"), ("height", "width")):
        if hasattr(cam, h_name) and hasattr(cam, w_name):
            return _as_int(fn, h_name, getattr(cam, h_name)), _as_int(fn, w_name, getattr(cam, w_name))
    raise ConfigError(
        f"{fn}: the camera object {type(cam).__name__} has neither image_height/image_width nor "
        "height/width; pass an object with the graphdeco Camera fields.",
        actual=type(cam).__name__,
    )


def _graphdeco_one(fn: str, cam: Any) -> tuple[torch.Tensor, torch.Tensor, tuple[int, int]]:
    """(K (3, 3), w2c (4, 4), (H, W)) of one graphdeco-style camera."""
    for attr in ("world_view_transform", "full_proj_transform"):
        if not hasattr(cam, attr):
            raise ConfigError(
                f"{fn}: the camera object {type(cam).__name__} has no {attr}; pass a graphdeco-style "
                "camera (Camera, MiniCam, SampleCamera, PseudoCamera).",
                actual=type(cam).__name__,
            )
    wvt = _squeeze_to(
        fn, "world_view_transform", _as_f64(fn, "world_view_transform", cam.world_view_transform), (4, 4)
    )
    fpt = _squeeze_to(
        fn, "full_proj_transform", _as_f64(fn, "full_proj_transform", cam.full_proj_transform), (4, 4)
    )
    # Row-vector layout keeps the translation in the last row; a translation in the last column means the matrix is
    # already a column-vector w2c (not transposed), and reading it as graphdeco's would invert the pose.
    if wvt[:3, 3].abs().max() > _TOL:
        raise ConfigError(
            f"{fn}: world_view_transform has a non-zero last column {wvt[:3, 3].tolist()}: it is not in "
            "graphdeco's transposed (row-vector) layout. Pass w2c matrices to v2g.Cameras directly, or "
            "use world_view_transform = w2c.T."
        )
    height, width = _image_size(fn, cam)
    w2c = wvt.T.contiguous()
    proj = fpt.T @ torch.linalg.inv(w2c)  # = projection_matrix.T, the column-vector projection
    expected_zero = [proj[0, 1], proj[1, 0], proj[3, 0], proj[3, 1], proj[3, 3]]
    if abs(float(proj[3, 2]) - 1.0) > 1e-4 or max(abs(float(v)) for v in expected_zero) > 1e-4:
        raise ConfigError(
            f"{fn}: full_proj_transform is not world_view_transform @ a graphdeco projection matrix "
            f"(z-forward, y-down NDC; got projection {proj.tolist()}). Both matrices must be stored "
            "transposed, as graphdeco does (clip = [x, y, z, 1] @ full_proj_transform)."
        )
    fx, fy = float(proj[0, 0]) * width / 2.0, float(proj[1, 1]) * height / 2.0
    cx, cy = (float(proj[0, 2]) + 1.0) * width / 2.0, (float(proj[1, 2]) + 1.0) * height / 2.0
    K = torch.tensor([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], dtype=torch.float64)
    return K, w2c, (height, width)


def cameras_from_graphdeco(cameras: Any, *, size: tuple[int, int] | None = None) -> Cameras:
    """Cameras from graphdeco-style camera objects.

    Reads ``world_view_transform`` (w2c transposed), ``full_proj_transform`` (``world_view_transform @
    projection_matrix``, both transposed) and ``image_height``/``image_width`` (or ``height``/``width``); never
    rebuilds the pose from ``R``, ``T`` because ``trans``/``scale`` may differ. With the column-vector projection
    ``P = full_proj_transform.T @ inv(w2c)``: ``fx = P[0,0] W / 2``, ``fy = P[1,1] H / 2``,
    ``cx = (P[0,2] + 1) W / 2``, ``cy = (P[1,2] + 1) H / 2`` (the rasterizers' ``ndc2Pix`` puts pixel j's centre at
    j + 0.5), which holds for the centred and the shifted (GenFusion/GSFixer) projection.

    Args:
        cameras: one camera object or a sequence of them (fields may be CUDA tensors).
        size: (height, width) of the frames the cameras are used with; default the cameras' own (common) size.

    Returns:
        Cameras in float64 on the CPU.

    Raises:
        ConfigError: missing fields, an untransposed ``world_view_transform``, or a ``full_proj_transform`` that is
            not a graphdeco projection.
        ShapeError: wrongly shaped matrices, or different image sizes without ``size``.
    """
    fn = "cameras_from_graphdeco"
    parts = [_graphdeco_one(fn, cam) for cam in _as_list(cameras)]
    if not parts:
        raise ConfigError(f"{fn}: expected at least one camera, got none.")
    K = torch.stack([p[0] for p in parts])
    w2c = torch.stack([p[1] for p in parts])
    return _finish(fn, K, w2c, [p[2] for p in parts], size)


def fov_from_K(K: torch.Tensor, height: int, width: int) -> tuple[float, float]:
    """(FoVx, FoVy) in radians of one (3, 3) K at ``height`` x ``width`` (graphdeco ``focal2fov``)."""
    return 2.0 * math.atan(width / (2.0 * float(K[0, 0]))), 2.0 * math.atan(height / (2.0 * float(K[1, 1])))


def K_from_fov(fov_x: float, fov_y: float, height: int, width: int) -> torch.Tensor:
    """(3, 3) float64 K of a graphdeco camera with a centred principal point (``getProjectionMatrix``, guidedvd).

    ``fx = W / (2 tan(FoVx / 2))``, ``fy = H / (2 tan(FoVy / 2))``, ``cx = W / 2``, ``cy = H / 2``.
    """
    fx = width / (2.0 * math.tan(float(fov_x) / 2.0))
    fy = height / (2.0 * math.tan(float(fov_y) / 2.0))
    return torch.tensor(
        [[fx, 0.0, width / 2.0], [0.0, fy, height / 2.0], [0.0, 0.0, 1.0]], dtype=torch.float64
    )


def graphdeco_projection(
    K: torch.Tensor, height: int, width: int, znear: float = 0.01, zfar: float = 100.0
) -> torch.Tensor:
    """(4, 4) column-vector graphdeco projection (z forward, y-down NDC, depth to [0, 1]) for any principal point.

    ``P[0,0] = 2 fx / W``, ``P[1,1] = 2 fy / H``, ``P[0,2] = 2 cx / W - 1``, ``P[1,2] = 2 cy / H - 1``,
    ``P[2,2] = f / (f - n)``, ``P[2,3] = -f n / (f - n)``, ``P[3,2] = 1``: equal to ``getProjectionMatrix`` for a
    centred K and to the shifted variant otherwise. Store its transpose as ``projection_matrix``.
    """
    K = K.to(torch.float64)
    P = torch.zeros(4, 4, dtype=torch.float64, device=K.device)
    P[0, 0] = 2.0 * K[0, 0] / width
    P[1, 1] = 2.0 * K[1, 1] / height
    P[0, 2] = 2.0 * K[0, 2] / width - 1.0
    P[1, 2] = 2.0 * K[1, 2] / height - 1.0
    P[2, 2] = zfar / (zfar - znear)
    P[2, 3] = -(zfar * znear) / (zfar - znear)
    P[3, 2] = 1.0
    return P


@dataclass
class GraphdecoView:
    """The fields a graphdeco-family ``render()`` reads from a camera (a ``MiniCam`` with any principal point).

    Attributes:
        image_width, image_height: pixels.
        FoVx, FoVy: radians.
        znear, zfar: clip planes (graphdeco: 0.01, 100).
        world_view_transform: (4, 4) w2c transposed.
        projection_matrix: (4, 4) projection transposed (shifted when the principal point is off-centre).
        full_proj_transform: (4, 4) ``world_view_transform @ projection_matrix``.
        camera_center: (3,) camera centre in world coordinates.
    """

    image_width: int
    image_height: int
    FoVx: float
    FoVy: float
    znear: float
    zfar: float
    world_view_transform: torch.Tensor
    projection_matrix: torch.Tensor
    full_proj_transform: torch.Tensor
    camera_center: torch.Tensor


def graphdeco_view(
    cameras: Cameras,
    index: int = 0,
    *,
    znear: float = 0.01,
    zfar: float = 100.0,
    dtype: torch.dtype = torch.float32,
) -> GraphdecoView:
    """A graphdeco-style camera for ``cameras[index]``, on the cameras' device (inverse of cameras_from_graphdeco)."""
    if not isinstance(cameras, Cameras):
        raise ConfigError(f"graphdeco_view: expected v2g.Cameras, got {type(cameras).__name__}.")
    K = cameras.K[index].to(torch.float64)
    w2c = cameras.w2c[index].to(torch.float64)
    height, width = cameras.height, cameras.width
    wvt = w2c.T.contiguous()
    proj_t = graphdeco_projection(K, height, width, znear, zfar).T.contiguous()
    full = wvt @ proj_t
    fov_x, fov_y = fov_from_K(K, height, width)
    return GraphdecoView(
        width,
        height,
        fov_x,
        fov_y,
        znear,
        zfar,
        wvt.to(dtype),
        proj_t.to(dtype),
        full.to(dtype),
        torch.linalg.inv(wvt)[3, :3].to(dtype),
    )


# ---------------------------------------------------------------------------------------------------------------
# GenFusion / GSFixer CameraInfo
# ---------------------------------------------------------------------------------------------------------------
def cameras_from_camera_info(infos: Any, *, size: tuple[int, int] | None = None) -> Cameras:
    """Cameras from GenFusion/GSFixer ``CameraInfo`` records (fields ``K``, ``w2c``, ``width``, ``height``).

    ``K`` (3, 3) and ``w2c`` (4, 4) are taken as they are: numpy float64 for pseudo-views, DataLoader-collated
    ``[1, ...]`` torch tensors for train items; ``width``/``height`` may be ints or 0-d / (1,) tensors.

    Args:
        infos: one record or a sequence of records.
        size: (height, width) of the frames (GSFixer's 480 x 720 restored frames with full-resolution K).

    Raises:
        ConfigError: a record lacks one of the fields.
        ShapeError: wrongly shaped K / w2c, or different sizes without ``size``.
    """
    fn = "cameras_from_camera_info"
    Ks, w2cs, sizes = [], [], []
    for info in _as_list(infos):
        for attr in ("K", "w2c", "width", "height"):
            if not hasattr(info, attr):
                raise ConfigError(
                    f"{fn}: the record {type(info).__name__} has no field {attr!r}; expected a "
                    "CameraInfo(uid, colmapid, K, w2c, image_name, image_path, width, height)."
                )
        Ks.append(_squeeze_to(fn, "K", _as_f64(fn, "K", info.K), (3, 3)))
        w2cs.append(_squeeze_to(fn, "w2c", _as_f64(fn, "w2c", info.w2c), (4, 4)))
        sizes.append((_as_int(fn, "height", info.height), _as_int(fn, "width", info.width)))
    if not Ks:
        raise ConfigError(f"{fn}: expected at least one CameraInfo, got none.")
    return _finish(fn, torch.stack(Ks), torch.stack(w2cs), sizes, size)


def camera_info_kwargs(cameras: Cameras, index: int = 0) -> dict[str, Any]:
    """``K``, ``w2c`` (float64 numpy), ``width``, ``height`` of ``cameras[index]`` for building a host CameraInfo.

    Example: ``CameraInfo(uid=0, colmapid=0, image_name="", image_path="", **camera_info_kwargs(cams, 3))``.
    """
    return {
        "K": cameras.K[index].detach().to("cpu", torch.float64).numpy(),
        "w2c": cameras.w2c[index].detach().to("cpu", torch.float64).numpy(),
        "width": cameras.width,
        "height": cameras.height,
    }


# ---------------------------------------------------------------------------------------------------------------
# PyTorch3D PerspectiveCameras (ViewCrafter)
# ---------------------------------------------------------------------------------------------------------------
def pytorch3d_to_w2c(R: torch.Tensor, T: torch.Tensor) -> torch.Tensor:
    """(B, 4, 4) OpenCV w2c from PyTorch3D ``R`` (B, 3, 3) and ``T`` (B, 3) (row vectors, LUF view axes).

    ``X_view = X_world @ R + T`` means the column-vector rotation is ``R^T``; flipping x and y gives OpenCV:
    ``w2c[:3, :3] = diag(-1, -1, 1) R^T``, ``w2c[:3, 3] = diag(-1, -1, 1) T``.
    """
    fn = "pytorch3d_to_w2c"
    R = _as_f64(fn, "R", R)
    T = _as_f64(fn, "T", T)
    if R.ndim == 2:
        R = R.unsqueeze(0)
    if T.ndim == 1:
        T = T.unsqueeze(0)
    if R.ndim != 3 or R.shape[-2:] != (3, 3) or T.shape != (R.shape[0], 3):
        raise ShapeError(
            f"{fn}: expected R (B, 3, 3) and T (B, 3), got {tuple(R.shape)} and {tuple(T.shape)}.",
            expected="(B, 3, 3), (B, 3)",
            actual=(tuple(R.shape), tuple(T.shape)),
        )
    w2c = torch.zeros(R.shape[0], 4, 4, dtype=torch.float64)
    w2c[:, :3, :3] = _LUF_TO_RDF @ R.transpose(1, 2)
    w2c[:, :3, 3] = T @ _LUF_TO_RDF.T
    w2c[:, 3, 3] = 1.0
    return w2c


def _per_camera_pair(fn: str, name: str, x: torch.Tensor, count: int) -> torch.Tensor:
    """(B, 2) from (B, 2), (B, 1), (B,), (2,) or a scalar."""
    if x.ndim == 0:
        x = x.reshape(1, 1)
    if x.ndim == 1:
        x = x.unsqueeze(0) if x.shape[0] == 2 and count != 2 else x.unsqueeze(1)
    if x.shape[-1] == 1:
        x = x.expand(x.shape[0], 2)
    if x.shape[0] == 1 and count > 1:
        x = x.expand(count, 2)
    if tuple(x.shape) != (count, 2):
        raise ShapeError(
            f"{fn}: expected {name} of shape ({count}, 2) or ({count}, 1), got {tuple(x.shape)}.",
            expected=(count, 2),
            actual=tuple(x.shape),
        )
    return x


def cameras_from_pytorch3d(
    cameras: Any, *, size: tuple[int, int] | None = None, image_size: tuple[int, int] | None = None
) -> Cameras:
    """Cameras from a PyTorch3D ``PerspectiveCameras`` (ViewCrafter's, at DUSt3R resolution).

    Reads ``R`` (B, 3, 3), ``T`` (B, 3), ``focal_length`` (B, 2) or (B, 1), ``principal_point`` (B, 2),
    ``image_size`` ((B, 2) as (H, W)) and ``in_ndc()``. Screen cameras (``in_ndc=False``, ViewCrafter) give K directly;
    for NDC cameras ``s = min(H, W) / 2``, ``f_px = f_ndc s`` and ``c_px = (W/2, H/2) - p_ndc s``. Per-frame focal
    lengths and principal points (ViewCrafter's interpolated ones) are kept per camera.

    Args:
        cameras: the PyTorch3D cameras (or any object with those fields).
        size: (height, width) of the frames; ViewCrafter's 576 x 1024 videos with cameras at 288 x 512 need it.
        image_size: (height, width) the cameras are defined at, when the object carries no ``image_size``.

    Raises:
        ConfigError: no image size known, or missing fields.
        ShapeError: wrongly shaped fields.
    """
    fn = "cameras_from_pytorch3d"
    for attr in ("R", "T", "focal_length", "principal_point"):
        if not hasattr(cameras, attr):
            raise ConfigError(
                f"{fn}: the cameras object {type(cameras).__name__} has no {attr}; pass a PyTorch3D "
                "PerspectiveCameras."
            )
    w2c = pytorch3d_to_w2c(cameras.R, cameras.T)
    count = w2c.shape[0]
    focal = _per_camera_pair(fn, "focal_length", _as_f64(fn, "focal_length", cameras.focal_length), count)
    pp = _per_camera_pair(
        fn, "principal_point", _as_f64(fn, "principal_point", cameras.principal_point), count
    )
    if image_size is None:
        stored = getattr(cameras, "image_size", None)
        if stored is None:
            raise ConfigError(
                f"{fn}: the cameras carry no image_size; pass image_size=(height, width) they are defined at."
            )
        hw = _as_f64(fn, "image_size", stored).reshape(-1, 2)
        if not torch.all(hw == hw[0]):
            raise ShapeError(
                f"{fn}: the cameras have different image sizes {hw.tolist()}; convert them separately."
            )
        image_size = (int(hw[0, 0]), int(hw[0, 1]))
    height, width = int(image_size[0]), int(image_size[1])
    in_ndc = getattr(cameras, "in_ndc", False)
    in_ndc = bool(in_ndc() if callable(in_ndc) else in_ndc)
    if in_ndc:
        s = min(height, width) / 2.0
        focal = focal * s
        pp = torch.tensor([width / 2.0, height / 2.0], dtype=torch.float64) - pp * s
    K = torch.zeros(count, 3, 3, dtype=torch.float64)
    K[:, 0, 0], K[:, 1, 1] = focal[:, 0], focal[:, 1]
    K[:, 0, 2], K[:, 1, 2] = pp[:, 0], pp[:, 1]
    K[:, 2, 2] = 1.0
    return _finish(fn, K, w2c, [(height, width)] * count, size)


# ---------------------------------------------------------------------------------------------------------------
# nerfstudio and gsplat
# ---------------------------------------------------------------------------------------------------------------
def cameras_from_nerfstudio(cameras: Any, *, size: tuple[int, int] | None = None) -> Cameras:
    """Cameras from nerfstudio ``Cameras``: OpenGL ``camera_to_worlds`` (N, 3, 4), ``fx, fy, cx, cy``, size.

    ``c2w_cv = c2w_gl @ diag(1, -1, -1, 1)``; nerfstudio's pixel rays go through j + 0.5, the same convention.

    Raises:
        ConfigError: missing fields.
        ShapeError: wrongly shaped fields, or different sizes without ``size``.
    """
    fn = "cameras_from_nerfstudio"
    for attr in ("camera_to_worlds", "fx", "fy", "cx", "cy", "width", "height"):
        if not hasattr(cameras, attr):
            raise ConfigError(
                f"{fn}: the cameras object {type(cameras).__name__} has no {attr}; pass nerfstudio Cameras."
            )
    c2w = _as_f64(fn, "camera_to_worlds", cameras.camera_to_worlds)
    if c2w.ndim == 2:
        c2w = c2w.unsqueeze(0)
    if c2w.ndim != 3 or c2w.shape[-2:] not in ((3, 4), (4, 4)):
        raise ShapeError(
            f"{fn}: expected camera_to_worlds of shape (N, 3, 4), got {tuple(c2w.shape)}.",
            expected="(N, 3, 4)",
            actual=tuple(c2w.shape),
        )
    count = c2w.shape[0]
    if c2w.shape[-2] == 3:
        bottom = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=torch.float64).expand(count, 1, 4)
        c2w = torch.cat([c2w, bottom], dim=1)
    fields = {}
    for attr in ("fx", "fy", "cx", "cy", "width", "height"):
        v = _as_f64(fn, attr, getattr(cameras, attr)).reshape(-1)
        fields[attr] = v.expand(count) if v.numel() == 1 else v
        if fields[attr].numel() != count:
            raise ShapeError(
                f"{fn}: expected {attr} with {count} values, got {v.numel()}.",
                expected=count,
                actual=v.numel(),
            )
    K = torch.zeros(count, 3, 3, dtype=torch.float64)
    K[:, 0, 0], K[:, 1, 1] = fields["fx"], fields["fy"]
    K[:, 0, 2], K[:, 1, 2] = fields["cx"], fields["cy"]
    K[:, 2, 2] = 1.0
    sizes = [(int(h), int(w)) for h, w in zip(fields["height"].tolist(), fields["width"].tolist())]
    flip = torch.diag(torch.tensor([1.0, -1.0, -1.0, 1.0], dtype=torch.float64))
    cams = Cameras.from_c2w(K, c2w @ flip, *sizes[0])
    return _finish(fn, cams.K, cams.w2c, sizes, size)


def cameras_from_gsplat(
    Ks: Any,
    width: int,
    height: int,
    *,
    viewmats: Any = None,
    camtoworlds: Any = None,
    size: tuple[int, int] | None = None,
) -> Cameras:
    """Cameras from gsplat's ``Ks`` (C, 3, 3) and ``viewmats`` (world-to-camera) or ``camtoworlds`` (C, 4, 4).

    Raises:
        ConfigError: neither or both of ``viewmats`` and ``camtoworlds`` given.
    """
    fn = "cameras_from_gsplat"
    if (viewmats is None) == (camtoworlds is None):
        raise ConfigError(f"{fn}: pass exactly one of viewmats (world-to-camera) and camtoworlds.")
    K = _as_f64(fn, "Ks", Ks)
    K = K.unsqueeze(0) if K.ndim == 2 else K
    if viewmats is not None:
        w2c = _as_f64(fn, "viewmats", viewmats)
        w2c = w2c.unsqueeze(0) if w2c.ndim == 2 else w2c
    else:
        c2w = _as_f64(fn, "camtoworlds", camtoworlds)
        w2c = Cameras.from_c2w(K, c2w, int(height), int(width)).w2c
    return _finish(fn, K, w2c, [(int(height), int(width))] * K.shape[0], size)
