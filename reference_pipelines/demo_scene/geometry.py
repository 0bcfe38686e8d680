"""The demo scene's geometry, textures and analytic ray caster (numpy, float64).

The scene is a small room in a z-up world frame (metres): a textured ground rectangle ``z = 0``, a back wall
``x = -2.5`` and two side walls ``y = +-4.5`` (2.5 m high), and four objects near the origin: two boxes
rotated about z, a sphere, and a small box. Every surface carries one of scikit-image's bundled photographs
(tiled on the ground and walls, stretched over each box face and the sphere), shaded with a fixed directional
light (Lambertian, so the colour of a surface point does not depend on the viewer: a static scene that
multi-view geometry can explain).

Rays are intersected analytically with every primitive, so the returned z-depth is exact up to float64
rounding; empty pixels (rays that hit nothing) get colour 0 (the renderer's default black background) and
depth 0.

Convention:
    - ``K`` (T, 3, 3) pixels, pixel centres at j + 0.5; ``w2c`` (T, 4, 4) world-to-camera OpenCV axes.
    - Outputs: ``rgb`` (T, H, W, 3) float32 in [0, 1], ``depth`` (T, H, W) float32 camera z, 0 = empty.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from v2g.errors import ShapeError

__all__ = [
    "LIGHT_DIR",
    "Box",
    "DemoGeometry",
    "Rect",
    "Sphere",
    "demo_geometry",
    "render_rays",
    "render_views",
]

LIGHT_DIR = np.array([0.45, 0.3, 0.84]) / np.linalg.norm([0.45, 0.3, 0.84])
_EPS = 1e-9


TEXTURE_SIZE = 128


def _texture(name: str, tint: tuple[float, float, float] = (1.0, 1.0, 1.0)) -> np.ndarray:
    """A scikit-image photograph, area-downscaled to at most TEXTURE_SIZE px (a crude mip level: at the demo's
    distances one texel covers about one pixel, so single-ray casting does not alias), tinted, in [0, 1]."""
    import cv2
    import skimage.data

    img = np.asarray(getattr(skimage.data, name)(), dtype=np.float32) / 255.0
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    img = img[..., :3]
    f = TEXTURE_SIZE / max(img.shape[:2])
    if f < 1:
        size = (max(1, round(img.shape[1] * f)), max(1, round(img.shape[0] * f)))
        img = cv2.resize(img, size, interpolation=cv2.INTER_AREA)
    return np.clip(img.astype(np.float64) * np.asarray(tint), 0.0, 1.0)


def _sample(tex: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Bilinear lookup with wrap-around; u to the right, v downwards in the image, both in texture periods."""
    Ht, Wt = tex.shape[:2]
    x = np.mod(u, 1.0) * Wt - 0.5
    y = np.mod(v, 1.0) * Ht - 0.5
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    x0, y0 = x0.astype(np.int64) % Wt, y0.astype(np.int64) % Ht
    x1, y1 = (x0 + 1) % Wt, (y0 + 1) % Ht
    top = tex[y0, x0] * (1 - fx) + tex[y0, x1] * fx
    bot = tex[y1, x0] * (1 - fx) + tex[y1, x1] * fx
    return top * (1 - fy) + bot * fy


@dataclass(frozen=True)
class Rect:
    """A rectangle ``origin + a * axis_u + b * axis_v``, 0 <= a <= size_u, 0 <= b <= size_v (two-sided).

    The texture repeats every ``period`` metres along both axes.
    """

    origin: tuple[float, float, float]
    axis_u: tuple[float, float, float]
    axis_v: tuple[float, float, float]
    size_u: float
    size_v: float
    texture: str
    tint: tuple[float, float, float]
    period: float

    def intersect(self, o: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        p0, au, av = (np.asarray(x, np.float64) for x in (self.origin, self.axis_u, self.axis_v))
        n = np.cross(au, av)
        denom = d @ n
        rel = o - p0
        with np.errstate(divide="ignore", invalid="ignore"):
            t = -(rel @ n) / denom
        # In-plane coordinates of o + t d without forming the (R, 3) hit points.
        a, b = rel @ au + t * (d @ au), rel @ av + t * (d @ av)
        hit = (
            (np.abs(denom) > _EPS)
            & (t > _EPS)
            & (a >= 0)
            & (a <= self.size_u)
            & (b >= 0)
            & (b <= self.size_v)
        )
        normal = np.where((denom < 0)[:, None], n, -n)  # faces the ray
        return np.where(hit, t, np.inf), normal, np.stack([a / self.period, b / self.period], 1)


@dataclass(frozen=True)
class Box:
    """A box with centre, half sizes, and a rotation ``yaw`` (radians) about the world z axis.

    Each face shows the whole texture once.
    """

    center: tuple[float, float, float]
    half: tuple[float, float, float]
    yaw: float
    texture: str
    tint: tuple[float, float, float]

    def bound(self) -> tuple[np.ndarray, float]:
        """A bounding sphere (centre, radius)."""
        return np.asarray(self.center, np.float64), float(np.linalg.norm(self.half))

    def _rot(self) -> np.ndarray:
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])  # local -> world

    def intersect(self, o: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        R, h = self._rot(), np.asarray(self.half)
        ol, dl = (o - np.asarray(self.center)) @ R, d @ R  # world -> local (R^T x, row vectors)
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (-h - ol) / dl, (h - ol) / dl
        tmin, tmax = np.fmin(t1, t2), np.fmax(t1, t2)
        tmin = np.where(np.isnan(tmin), -np.inf, tmin)
        tmax = np.where(np.isnan(tmax), np.inf, tmax)
        tn, tf = tmin.max(1), tmax.min(1)
        hit = (tn <= tf) & (tn > _EPS)
        axis = tmin.argmax(1)
        rows = np.arange(len(o))
        nl = np.zeros_like(ol)
        nl[rows, axis] = -np.sign(dl[rows, axis])
        pl = ol + np.where(hit, tn, 0.0)[:, None] * dl
        # Face coordinates: the two other local axes, mapped to [0, 1] over the face.
        ia, ib = (axis + 1) % 3, (axis + 2) % 3
        ua = (pl[rows, ia] / h[ia] + 1) / 2
        ub = (pl[rows, ib] / h[ib] + 1) / 2
        ub = np.where(ib == 2, 1 - ub, ub)  # image "down" = world down on vertical faces
        return np.where(hit, tn, np.inf), nl @ R.T, np.stack([ua, ub], 1)


@dataclass(frozen=True)
class Sphere:
    """A sphere; the texture is wrapped once in longitude and latitude."""

    center: tuple[float, float, float]
    radius: float
    texture: str
    tint: tuple[float, float, float]

    def bound(self) -> tuple[np.ndarray, float]:
        """A bounding sphere (centre, radius)."""
        return np.asarray(self.center, np.float64), float(self.radius)

    def intersect(self, o: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        oc = o - np.asarray(self.center)
        a = np.einsum("ij,ij->i", d, d)
        b = np.einsum("ij,ij->i", oc, d)
        c = np.einsum("ij,ij->i", oc, oc) - self.radius**2
        disc = b * b - a * c
        sq = np.sqrt(np.maximum(disc, 0.0))
        t0, t1 = (-b - sq) / a, (-b + sq) / a
        t = np.where(t0 > _EPS, t0, t1)
        hit = (disc >= 0) & (t > _EPS)
        p = oc + np.where(hit, t, 0.0)[:, None] * d
        n = p / self.radius
        u = np.arctan2(n[:, 1], n[:, 0]) / (2 * np.pi) + 0.5
        v = np.arccos(np.clip(-n[:, 2], -1.0, 1.0)) / np.pi
        return np.where(hit, t, np.inf), n, np.stack([u, 1 - v], 1)


@dataclass(frozen=True)
class DemoGeometry:
    """The primitives of the demo scene (see the module docstring)."""

    primitives: tuple[Rect | Box | Sphere, ...]

    @property
    def look_at(self) -> np.ndarray:
        """(3,) the point the demo camera path looks at."""
        return np.array([-0.2, 0.0, 0.45])


@lru_cache(maxsize=1)
def demo_geometry() -> DemoGeometry:
    """The demo scene's primitives (version 1; a change here must bump the cache version in ``generate``)."""
    return DemoGeometry(
        (
            Rect((-2.5, -4.5, 0.0), (1, 0, 0), (0, 1, 0), 8.0, 9.0, "gravel", (0.85, 0.72, 0.55), 1.6),
            Rect((-2.5, 4.5, 2.5), (0, -1, 0), (0, 0, -1), 9.0, 2.5, "brick", (0.85, 0.55, 0.45), 1.8),
            Rect((5.5, -4.5, 2.5), (-1, 0, 0), (0, 0, -1), 8.0, 2.5, "grass", (0.45, 0.7, 0.4), 2.0),
            Rect(
                (-2.5, 4.5, 2.5),
                (1, 0, 0),
                (0, 0, -1),
                8.0,
                2.5,
                "immunohistochemistry",
                (1.0, 1.0, 1.0),
                2.5,
            ),
            Box((0.35, -0.55, 0.45), (0.45, 0.45, 0.45), 0.35, "coffee", (1.0, 1.0, 1.0)),
            Box((-1.25, -1.35, 0.7), (0.25, 0.25, 0.7), -0.26, "rocket", (1.0, 1.0, 1.0)),
            Box((0.95, 0.95, 0.2), (0.2, 0.2, 0.2), 0.8, "astronaut", (1.0, 1.0, 1.0)),
            Sphere((-0.55, 0.75, 0.5), 0.5, "chelsea", (1.0, 1.0, 1.0)),
        )
    )


@lru_cache(maxsize=16)
def _cached_texture(name: str, tint: tuple[float, float, float]) -> np.ndarray:
    return _texture(name, tint)


def _hits_sphere(o: np.ndarray, d: np.ndarray, c: np.ndarray, r: float) -> np.ndarray:
    """(R,) bool: the ray's line passes within ``r`` (plus a margin) of ``c``, not behind the origin."""
    oc = c - o
    dd = np.einsum("ij,ij->i", d, d)
    proj = np.einsum("ij,ij->i", oc, d)
    dist2 = np.einsum("ij,ij->i", oc, oc) - proj * proj / dd
    return (dist2 <= (r * 1.001 + 1e-9) ** 2) & (proj > -r * np.sqrt(dd))


def render_rays(
    geometry: DemoGeometry, o: np.ndarray, d: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cast rays ``o + t d`` (R, 3 each); return ``t`` (R,) (inf = miss), colour (R, 3), hit index (R,).

    A miss is black, or ``geometry.sky(unit directions)`` when the geometry has a ``sky`` (a scene with sky: its
    colour depends on the direction only, as for a surface at infinity). A primitive with an ``albedo(uv)`` method
    uses it instead of its texture lookup.

    When ``d`` is the camera-frame ray ``K^-1 [u, v, 1]`` rotated to the world, ``t`` is the camera z-depth.
    """
    best_t = np.full(len(o), np.inf)
    best_i = np.full(len(o), -1, np.int64)
    results = []
    for i, prim in enumerate(geometry.primitives):
        if hasattr(
            prim, "bound"
        ):  # only rays that pass the bounding sphere (about 5x faster for small objects)
            sel = _hits_sphere(o, d, *prim.bound())
            t = np.full(len(o), np.inf)
            n, uv = np.zeros((len(o), 3)), np.zeros((len(o), 2))
            if sel.any():
                t[sel], n[sel], uv[sel] = prim.intersect(o[sel], d[sel])
        else:
            t, n, uv = prim.intersect(o, d)
        closer = t < best_t
        best_t = np.where(closer, t, best_t)
        best_i = np.where(closer, i, best_i)
        results.append((n, uv))
    rgb = np.zeros((len(o), 3))
    for i, prim in enumerate(geometry.primitives):
        sel = best_i == i
        if not sel.any():
            continue
        n, uv = results[i]
        custom = getattr(prim, "albedo", None)  # a primitive may define its own (view-independent) albedo
        if callable(custom):
            albedo = custom(uv[sel])
        else:
            albedo = _sample(_cached_texture(prim.texture, prim.tint), uv[sel, 0], 1 - uv[sel, 1])
        shade = 0.45 + 0.55 * np.clip(n[sel] @ LIGHT_DIR, 0.0, None)
        rgb[sel] = albedo * shade[:, None]
    sky = getattr(
        geometry, "sky", None
    )  # colour of rays that hit nothing, by direction only (infinitely far)
    if callable(sky):
        miss = best_i < 0
        if miss.any():
            rgb[miss] = sky(d[miss] / np.linalg.norm(d[miss], axis=1, keepdims=True))
    return best_t, np.clip(rgb, 0.0, 1.0), best_i


def _check_cameras(K: np.ndarray, w2c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    K, w2c = np.asarray(K, np.float64), np.asarray(w2c, np.float64)
    if K.ndim != 3 or K.shape[1:] != (3, 3) or w2c.shape != (K.shape[0], 4, 4):
        raise ShapeError(
            f"render_views: expected K (T, 3, 3) and w2c (T, 4, 4), got {K.shape} and {w2c.shape}.",
            actual=(K.shape, w2c.shape),
        )
    return K, w2c


def render_views(
    K: np.ndarray,
    w2c: np.ndarray,
    height: int,
    width: int,
    *,
    supersample: int = 1,
    geometry: DemoGeometry | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Ray-cast the demo scene at T cameras.

    Args:
        K: (T, 3, 3) intrinsics in pixels (pixel centres at j + 0.5).
        w2c: (T, 4, 4) world-to-camera, OpenCV axes, in the demo scene's world frame.
        height: image height H in pixels.
        width: image width W in pixels.
        supersample: colour is the mean of ``supersample**2`` rays on a regular sub-pixel grid
            (anti-aliasing); depth always comes from the single ray through the pixel centre, so it is exact
            there.
        geometry: the scene (default: :func:`demo_geometry`).

    Returns:
        ``rgb`` (T, H, W, 3) float32 in [0, 1] and ``depth`` (T, H, W) float32 camera z-depth (0 where empty).

    Raises:
        ShapeError: K or w2c has the wrong shape.
    """
    K, w2c = _check_cameras(K, w2c)
    geo = geometry or demo_geometry()
    T = K.shape[0]
    rgb = np.zeros((T, height, width, 3), np.float32)
    depth = np.zeros((T, height, width), np.float32)
    jj, ii = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    s = max(1, int(supersample))
    offsets = [(0.5, 0.5)] + [((a + 0.5) / s, (b + 0.5) / s) for b in range(s) for a in range(s)] * (s > 1)
    for k in range(T):
        R, t = w2c[k, :3, :3], w2c[k, :3, 3]
        centre = -R.T @ t
        Kinv = np.linalg.inv(K[k])
        acc = np.zeros((height * width, 3))
        for n, (ox, oy) in enumerate(offsets):
            pix = np.stack([jj.ravel() + ox, ii.ravel() + oy, np.ones(height * width)], 1)
            d = (pix @ Kinv.T) @ R  # camera ray with z = 1, rotated to the world (R^T x as row vectors)
            o = np.broadcast_to(centre, d.shape)
            tt, col, _ = render_rays(geo, o, d)
            if n == 0:
                depth[k] = np.where(np.isfinite(tt), tt, 0.0).reshape(height, width)
                if s == 1:
                    acc = col
            else:
                acc += col / (s * s)
        rgb[k] = acc.reshape(height, width, 3)
    return rgb, depth
