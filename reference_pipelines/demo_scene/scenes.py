"""Generated bench scenes by name: the demo room, an object-centric 360-degree orbit, an open forward-facing scene.

Every scene is made by the demo scene's analytic ray caster (exact z-depth), written in the demo's layout (COLMAP
``sparse/0``, ``images/``, ``depth_gt/``, ``split.json``, ``scene.json`` naming its oracle) into
``<cache>/<name>_scene_v<version>`` (``<cache>``: ``cache_dir``, else ``$V2G_CACHE``, else ``~/.cache/v2g``)::

    from v2g.reference_pipelines.demo_scene.scenes import SCENES, ensure_scene, resolve_data
    root = ensure_scene("orbit")            # generated on first use (seconds)
    root = resolve_data("forward")          # a registered name, or an existing folder, or None = the demo

Scenes (all 28 views at 256 x 192, the demo's focal length 0.86 W, z-up world in metres):

- ``demo``: the room (:mod:`.generate`).
- ``orbit``: one object group on a 10 m textured ground square (a pedestal with a sphere, a tall pillar, two small
  boxes) seen from a full 360-degree circle (radius 3.2 m, height 1.7 +- 0.2 m) looking at its centre; nothing
  beyond the ground (empty = black, depth 0). Training views are spread evenly around the circle
  (:func:`circle_train_views`; 3 views: about 120 degrees apart); test views every 8th, as the default split.
- ``forward``: an open street-like scene looked at from one side (cameras on a 3 m lateral line, height 1.5 +-
  0.15 m, all looking down the +x axis): a ground 60 m deep, boxes, pillars and a sphere between 2.5 m and 30 m, a
  hill face at 55 m and a **sky** above it. Sky pixels are infinitely far: their colour depends on the viewing
  direction only, ``depth_gt`` is 0 there (as empty pixels, excluded from every depth metric and from the
  ground-truth flow), and no SfM point lies on the sky. The ground's texture fades to its mean colour with distance
  from the camera line (a property of the surface, so the scene stays Lambertian and static) to avoid aliasing.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from v2g.errors import ConfigError

from ..loop.trajectories import look_at
from .generate import (
    FOCAL_PER_WIDTH,
    NATIVE_WIDTH,
    cache_root,
    ensure_demo_scene,
    ensure_generated,
    write_scene,
)
from .geometry import Box, Rect, Sphere, _cached_texture, _check_cameras, _sample, render_views

__all__ = [
    "SCENES",
    "FadingRect",
    "SceneGeometry",
    "SceneSpec",
    "circle_train_views",
    "ensure_scene",
    "forward_cameras",
    "forward_geometry",
    "forward_oracle",
    "generate_scene",
    "orbit_cameras",
    "orbit_geometry",
    "orbit_oracle",
    "resolve_data",
    "scene_dir",
]

_UP = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class SceneGeometry:
    """Primitives, the point the camera path looks at, and an optional sky (colour by unit direction)."""

    primitives: tuple
    target: tuple[float, float, float]
    sky: Callable[[np.ndarray], np.ndarray] | None = None

    @property
    def look_at(self) -> np.ndarray:
        return np.asarray(self.target, np.float64)


@dataclass(frozen=True)
class FadingRect(Rect):
    """A :class:`Rect` whose texture fades to its mean colour with the distance of the surface point from
    ``fade_center`` (world xy), scale ``fade_distance`` metres: ``mean + (tex - mean) exp(-r / fade)``."""

    fade_center: tuple[float, float] = (0.0, 0.0)
    fade_distance: float = 12.0

    def albedo(self, uv: np.ndarray) -> np.ndarray:
        tex = _cached_texture(self.texture, self.tint)
        col = _sample(tex, uv[:, 0], 1 - uv[:, 1])
        p0, au, av = (np.asarray(x, np.float64) for x in (self.origin, self.axis_u, self.axis_v))
        world = p0 + (uv[:, :1] * self.period) * au + (uv[:, 1:] * self.period) * av
        r = np.hypot(world[:, 0] - self.fade_center[0], world[:, 1] - self.fade_center[1])
        keep = np.exp(-r / self.fade_distance)[:, None]
        return tex.reshape(-1, 3).mean(0) + (col - tex.reshape(-1, 3).mean(0)) * keep


def _sky(d: np.ndarray) -> np.ndarray:
    """(R, 3) unit directions -> colour: a horizon-to-zenith gradient with soft bands of cloud."""
    elev = np.clip(d[:, 2], 0.0, 1.0)
    azim = np.arctan2(d[:, 1], d[:, 0])
    horizon, zenith = np.array([0.86, 0.88, 0.9]), np.array([0.32, 0.5, 0.82])
    base = horizon + (zenith - horizon) * (elev**0.6)[:, None]
    cloud = 0.5 + 0.5 * np.sin(9.0 * azim + 3.0 * np.sin(5.0 * elev)) * np.cos(23.0 * elev + 2.0 * azim)
    amount = (0.25 * np.clip(cloud, 0.0, 1.0) ** 2 * np.exp(-4.0 * elev))[:, None]
    return base * (1 - amount) + amount


@lru_cache(maxsize=1)
def orbit_geometry() -> SceneGeometry:
    """The orbit scene's primitives (version 1; a change here must bump its version in :data:`SCENES`)."""
    return SceneGeometry(
        (
            Rect((-5.0, -5.0, 0.0), (1, 0, 0), (0, 1, 0), 10.0, 10.0, "brick", (0.7, 0.7, 0.75), 1.3),
            Box((0.0, 0.0, 0.3), (0.38, 0.38, 0.3), 0.2, "grass", (0.9, 0.95, 0.85)),
            Sphere((0.0, 0.0, 0.95), 0.35, "astronaut", (1.0, 1.0, 1.0)),
            Box((-0.75, 0.55, 0.6), (0.14, 0.14, 0.6), 0.7, "rocket", (1.0, 1.0, 1.0)),
            Box((0.7, -0.45, 0.15), (0.22, 0.15, 0.15), -0.4, "coffee", (1.0, 1.0, 1.0)),
            Box((0.45, 0.8, 0.12), (0.12, 0.12, 0.12), 0.3, "chelsea", (1.0, 1.0, 1.0)),
        ),
        (0.0, 0.0, 0.55),
    )


@lru_cache(maxsize=1)
def forward_geometry() -> SceneGeometry:
    """The forward-facing scene's primitives (version 1; a change must bump its version in :data:`SCENES`)."""
    return SceneGeometry(
        (
            FadingRect(
                (-3.0, -30.0, 0.0),
                (1, 0, 0),
                (0, 1, 0),
                63.0,
                60.0,
                "gravel",
                (0.75, 0.7, 0.6),
                2.5,
                (0.0, 0.0),
                14.0,
            ),
            Rect((55.0, -40.0, 7.0), (0, 1, 0), (0, 0, -1), 80.0, 7.0, "grass", (0.5, 0.65, 0.45), 14.0),
            Box((3.2, -0.9, 0.35), (0.35, 0.35, 0.35), 0.5, "coffee", (1.0, 1.0, 1.0)),
            Sphere((5.5, 1.3, 0.6), 0.6, "chelsea", (1.0, 1.0, 1.0)),
            Box((9.0, -2.6, 1.5), (0.3, 0.3, 1.5), 0.2, "rocket", (1.0, 1.0, 1.0)),
            Box((13.0, 2.8, 1.2), (1.4, 0.8, 1.2), -0.3, "brick", (0.85, 0.6, 0.5)),
            Box((21.0, -4.5, 2.5), (2.0, 1.5, 2.5), 0.15, "immunohistochemistry", (1.0, 1.0, 1.0)),
            Box((30.0, 5.0, 3.0), (2.5, 2.5, 3.0), 0.4, "astronaut", (1.0, 1.0, 1.0)),
        ),
        (20.0, 0.0, 1.6),
        _sky,
    )


def _intrinsics(num_views: int, width: int, height: int) -> np.ndarray:
    f = FOCAL_PER_WIDTH * width
    K = np.array([[f, 0.0, width / 2], [0.0, f, height / 2], [0.0, 0.0, 1.0]])
    return np.repeat(K[None], num_views, 0)


def orbit_cameras(num_views: int = 28, width: int = 256, height: int = 192) -> tuple[np.ndarray, np.ndarray]:
    """K (N, 3, 3) and w2c (N, 4, 4): a full circle (radius 3.2 m, height 1.7 +- 0.2 m) around the object."""
    phi = 2 * np.pi * np.arange(num_views) / num_views
    eye = np.stack([3.2 * np.cos(phi), 3.2 * np.sin(phi), 1.7 + 0.2 * np.sin(2 * phi)], 1)
    jitter = np.random.default_rng(4321).uniform(-0.08, 0.08, (num_views, 3))
    w2c = look_at(eye, orbit_geometry().look_at + jitter, _UP).numpy()
    return _intrinsics(num_views, width, height), w2c


def forward_cameras(
    num_views: int = 28, width: int = 256, height: int = 192
) -> tuple[np.ndarray, np.ndarray]:
    """K (N, 3, 3) and w2c (N, 4, 4): a 3 m lateral line (y in [-1.5, 1.5], height 1.5 +- 0.15 m), all looking
    down +x at points 20 m ahead (jittered by up to 1.2 m sideways)."""
    s = np.linspace(-1.0, 1.0, num_views)
    eye = np.stack([0.2 * np.cos(np.pi * s), 1.5 * s, 1.5 + 0.15 * np.sin(3 * np.pi * s)], 1)
    jitter = np.random.default_rng(987).uniform(-1.2, 1.2, (num_views, 3)) * [0.0, 1.0, 0.4]
    w2c = look_at(eye, forward_geometry().look_at + jitter, _UP).numpy()
    return _intrinsics(num_views, width, height), w2c


def _oracle(
    geometry: SceneGeometry, K: np.ndarray, w2c: np.ndarray, height: int, width: int, supersample: int | None
) -> tuple[np.ndarray, np.ndarray]:
    K, w2c = _check_cameras(K, w2c)
    if supersample is None:  # the native pixel density, as the demo oracle
        fx = float(np.median(K[:, 0, 0]))
        supersample = int(np.clip(round(FOCAL_PER_WIDTH * NATIVE_WIDTH / fx), 1, 4)) if fx > 0 else 1
    return render_views(K, w2c, int(height), int(width), supersample=supersample, geometry=geometry)


def orbit_oracle(
    K: np.ndarray, w2c: np.ndarray, height: int, width: int, *, supersample: int | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Ground-truth RGB (T, H, W, 3) and z-depth (T, H, W; 0 = empty) of the orbit scene (as ``demo_oracle``)."""
    return _oracle(orbit_geometry(), K, w2c, height, width, supersample)


def forward_oracle(
    K: np.ndarray, w2c: np.ndarray, height: int, width: int, *, supersample: int | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Ground-truth RGB and z-depth of the forward scene (as ``demo_oracle``; depth 0 = sky, infinitely far)."""
    return _oracle(forward_geometry(), K, w2c, height, width, supersample)


def circle_train_views(num_views: int, views: int, test: list[int]) -> list[int]:
    """Training views of a closed circle: the views nearest to ``views`` evenly spaced angles (offset by half a
    step), skipping test views. The default split spaces them along the index range, which on a closed circle puts
    the first and last next to each other."""
    free = [i for i in range(num_views) if i not in test]
    out: list[int] = []
    for k in range(views):
        want = (k + 0.5) * num_views / views
        best = min(
            (i for i in free if i not in out),
            key=lambda i: (min(abs(i - want), num_views - abs(i - want)), i),
        )
        out.append(best)
    return sorted(out)


@dataclass(frozen=True)
class SceneSpec:
    """A generated scene: version (bump on any change), geometry, camera path and oracle ``MODULE:CALLABLE``."""

    version: int
    geometry: Callable[[], SceneGeometry]
    cameras: Callable[..., tuple[np.ndarray, np.ndarray]]
    oracle: str
    description: str
    train_views: Callable[[int, int, list[int]], list[int]] | None = None


_HERE = "v2g.reference_pipelines.demo_scene.scenes"
SCENES: dict[str, SceneSpec | None] = {
    "demo": None,  # the demo room: generate.ensure_demo_scene
    "orbit": SceneSpec(
        1,
        orbit_geometry,
        orbit_cameras,
        f"{_HERE}:orbit_oracle",
        "object-centric 360-degree orbit around an object group on a ground square",
        circle_train_views,
    ),
    "forward": SceneSpec(
        1,
        forward_geometry,
        forward_cameras,
        f"{_HERE}:forward_oracle",
        "open forward-facing scene, 2.5-55 m depth range, sky (depth 0 = infinitely far)",
    ),
}
"""Scene names ``--data`` accepts besides a folder."""


def _spec(name: str) -> SceneSpec:
    spec = SCENES.get(name)
    if spec is None:
        raise ConfigError(f"scenes: unknown generated scene {name!r}; known: {sorted(SCENES)}.", actual=name)
    return spec


def scene_dir(name: str, cache_dir: str | os.PathLike | None = None) -> Path:
    """The folder of a generated scene ``<cache>/<name>_scene_v<version>``."""
    return cache_root(cache_dir) / f"{name}_scene_v{_spec(name).version}"


def generate_scene(
    name: str,
    out_dir: str | os.PathLike,
    *,
    num_views: int = 28,
    width: int = 256,
    height: int = 192,
    point_stride: int = 12,
) -> Path:
    """Write scene ``name`` into ``out_dir`` (the demo's layout; see the module docstring)."""
    spec = _spec(name)
    K, w2c = spec.cameras(num_views, width, height)
    geo = spec.geometry()
    rgb, depth = render_views(K, w2c, height, width, supersample=1, geometry=geo)
    extra = {"scene": name, "description": spec.description, "sky": geo.sky is not None}
    return write_scene(
        Path(out_dir),
        K,
        w2c,
        rgb,
        depth,
        version=spec.version,
        oracle=spec.oracle,
        point_stride=point_stride,
        extra=extra,
        train_views=spec.train_views,
    )


def ensure_scene(name: str, cache_dir: str | os.PathLike | None = None, *, force: bool = False) -> Path:
    """The folder of scene ``name``, generated first when missing, incomplete or ``force`` (atomically)."""
    if name == "demo":
        return ensure_demo_scene(cache_dir, force=force)
    return ensure_generated(
        scene_dir(name, cache_dir), _spec(name).version, lambda tmp: generate_scene(name, tmp), force=force
    )


def resolve_data(data: str | os.PathLike | None, cache_dir: str | os.PathLike | None = None) -> Path:
    """``--data``: None -> the demo scene; an existing folder -> itself; a name of :data:`SCENES` -> that scene
    (generated on first use); anything else -> ``Path(data)`` unchanged (the scene reader reports a missing folder).
    """
    if data is None:
        return ensure_demo_scene(cache_dir)
    path = Path(data)
    if not path.is_dir() and str(data) in SCENES:
        return ensure_scene(str(data), cache_dir)
    return path
