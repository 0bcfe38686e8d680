"""Builders of the data tests: tiny pycolmap-written scenes with known geometry, and hostile variants of them."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from v2g.reference_pipelines.data.colmap import write_colmap


def look_at_w2c(eye: np.ndarray, target: np.ndarray, up=(0.0, -1.0, 0.0)) -> np.ndarray:
    """A world-to-camera (OpenCV axes) at ``eye`` looking at ``target``, image y along -``up``."""
    z = target - eye
    z = z / np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, float))
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    w2c = np.eye(4)
    w2c[:3, :3], w2c[:3, 3] = R, -R @ eye
    return w2c


def project(K: np.ndarray, w2c: np.ndarray, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Project (P, 3) world points: pixel coordinates (P, 2) (j + 0.5 convention) and z (P,)."""
    Xc = X @ w2c[:3, :3].T + w2c[:3, 3]
    uv = Xc @ K.T
    return uv[:, :2] / uv[:, 2:], Xc[:, 2]


def make_tiny_scene(
    root: Path,
    n: int = 10,
    width: int = 40,
    height: int = 30,
    *,
    text: bool = False,
    model: str = "PINHOLE",
    depth: bool = False,
    seed: int = 0,
) -> dict:
    rng = np.random.default_rng(seed)
    root.mkdir(parents=True, exist_ok=True)
    (root / "images").mkdir(exist_ok=True)
    names = [f"img_{i:03d}.png" for i in range(n)]
    K = np.array([[30.0, 0, width / 2], [0, 31.0, height / 2], [0, 0, 1]])
    Ks = np.repeat(K[None], n, 0)
    angles = np.linspace(0, np.pi / 2, n)
    w2c = np.stack(
        [look_at_w2c(np.array([4 * np.sin(a), -0.5, -4 * np.cos(a)]), np.zeros(3)) for a in angles]
    )
    X = rng.uniform(-1, 1, (25, 3))
    tracks = []
    for p in range(len(X)):
        tr = []
        for i in range(n):
            uv, z = project(Ks[i], w2c[i], X[p : p + 1])
            if z[0] > 0 and 0 <= uv[0, 0] < width and 0 <= uv[0, 1] < height and (p + i) % 3 != 0:
                tr.append((i, uv[0]))
        tracks.append(tr)
    colors = rng.uniform(0, 1, (len(X), 3))
    write_colmap(root, names, Ks, w2c, height, width, X, colors, tracks, text=text, model=model)
    for i, name in enumerate(names):
        img = (rng.uniform(0, 255, (height, width, 3))).astype(np.uint8)
        cv2.imwrite(str(root / "images" / name), img)
    if depth:
        (root / "depth_gt").mkdir(exist_ok=True)
        for i, name in enumerate(names[:-1]):  # the last image has no depth map: zeros expected
            np.save(
                root / "depth_gt" / f"{Path(name).stem}.npy",
                rng.uniform(1, 5, (height, width)).astype(np.float32),
            )
    return {"names": names, "K": Ks, "w2c": w2c, "X": X, "tracks": tracks, "colors": colors}
