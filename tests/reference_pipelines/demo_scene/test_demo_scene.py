"""The embedded demo scene: layout, determinism, exact depth, SfM tracks, oracle, cache location."""

from __future__ import annotations

import hashlib
import json
import math

import numpy as np
import pytest
import torch
from v2g.reference_pipelines.data.colmap import read_colmap
from v2g.reference_pipelines.data.splits import load_split
from v2g.reference_pipelines.demo_scene.generate import (
    DEMO_VERSION,
    demo_scene_dir,
    ensure_demo_scene,
    ensure_generated,
    generate_demo_scene,
)
from v2g.reference_pipelines.demo_scene.geometry import demo_geometry, render_rays
from v2g.reference_pipelines.demo_scene.oracle import demo_oracle
from v2g.reference_pipelines.loop.trajectories import look_at

from v2g.errors import ShapeError

UP = np.array([0.0, 0.0, 1.0])


def test_layout_and_split(demo_root):
    scene = read_colmap(demo_root)
    assert len(scene) == 28 and (scene.height, scene.width) == (192, 256)
    assert scene.depth_gt.shape == (28, 192, 256) and scene.points.shape[0] > 1000
    split = load_split(scene, 3)
    assert split.source == "split.json" and split.test == [0, 8, 16, 24] and len(split.train) == 3
    for v in (6, 9):
        assert len(load_split(scene, v).train) == v
    meta = json.loads((demo_root / "scene.json").read_text())
    assert meta["version"] == DEMO_VERSION and meta["oracle"].endswith(":demo_oracle")
    # Sparse views really are sparse: the three training views are far apart on the arc.
    c = scene.camera_centers()[split.train]
    ang = torch.rad2deg(torch.atan2(c[:, 1], c[:, 0] + 0.2))
    assert float(torch.diff(ang).min()) > 60


def test_generation_is_deterministic(tmp_path):
    a = generate_demo_scene(tmp_path / "a", num_views=4, width=48, height=36, point_stride=6)
    b = generate_demo_scene(tmp_path / "b", num_views=4, width=48, height=36, point_stride=6)
    files = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    assert len(files) > 10
    for f in files:
        assert (
            hashlib.sha256((a / f).read_bytes()).digest() == hashlib.sha256((b / f).read_bytes()).digest()
        ), f


def _ray_dirs(K, w2c, H, W):
    jj, ii = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    pix = np.stack([jj.ravel(), ii.ravel(), np.ones(H * W)], 1)
    return (pix @ np.linalg.inv(K).T) @ w2c[:3, :3]


def test_ground_plane_depth_is_analytic():
    H, W = 24, 32
    K = np.array([[60.0, 0, W / 2], [0, 60.0, H / 2], [0, 0, 1]])
    eye = np.array([4.5, -3.5, 2.0])
    w2c = look_at(eye[None], np.array([4.0, -3.0, 0.0]), UP).numpy()[0]
    rgb, depth = demo_oracle(K[None], w2c[None], H, W)
    d = _ray_dirs(K, w2c, H, W)
    expected = -eye[2] / d[:, 2]  # t with o_z + t d_z = 0; d has camera z = 1, so t is the z-depth
    np.testing.assert_allclose(depth[0].ravel(), expected, rtol=1e-6)
    _, _, hit = render_rays(demo_geometry(), np.broadcast_to(eye, d.shape), d)
    assert (hit == 0).all()  # primitive 0 is the ground
    assert rgb.shape == (1, H, W, 3) and rgb.dtype == np.float32 and 0 <= rgb.min() and rgb.max() <= 1


def test_sphere_depth_is_analytic():
    geo = demo_geometry()
    sphere = geo.primitives[-1]
    c = np.asarray(sphere.center)
    eye = c + np.array([3.0, 0.5, 0.4])
    D = np.linalg.norm(eye - c)
    K = np.array([[80.0, 0, 8.0], [0, 80.0, 8.0], [0, 0, 1]])
    w2c = look_at(eye[None], c, UP).numpy()
    _, depth = demo_oracle(K[None], w2c, 16, 16)
    # The ray through the image centre (between pixels 7 and 8) hits the sphere at distance D - r; the 4
    # centre
    # pixels' rays are 0.5 px off-axis: their z-depth is the near root of the ray-sphere quadratic.
    x = 0.5 / 80.0
    dirs = np.array([[sx * x, sy * x, 1.0] for sy in (-1, 1) for sx in (-1, 1)])  # camera frame
    b = -D * dirs[:, 2]
    a = (dirs**2).sum(1)
    t = (-b - np.sqrt(b * b - a * (D * D - sphere.radius**2))) / a
    np.testing.assert_allclose(depth[0, 7:9, 7:9].ravel(), t, rtol=1e-6)
    assert abs(t[0] - (D - sphere.radius)) < 1e-3


def test_depth_gt_and_images_match_the_oracle(demo_root):
    scene = read_colmap(demo_root)
    K, w2c = scene.K[[3, 17]].double().numpy(), scene.w2c[[3, 17]].double().numpy()
    rgb, depth = demo_oracle(K, w2c, scene.height, scene.width)
    np.testing.assert_allclose(depth, scene.depth_gt[[3, 17]].numpy(), rtol=1e-5)
    np.testing.assert_allclose(
        rgb.transpose(0, 3, 1, 2), scene.images[[3, 17]].numpy(), atol=0.5 / 255 + 1e-4
    )
    assert (depth > 0).mean() > 0.95  # the room fills almost every view


def test_sfm_tracks_reproject_and_are_visible(demo_root):
    scene = read_colmap(demo_root)
    counts = torch.bincount(scene.track_point, minlength=scene.points.shape[0])
    assert int(counts.min()) >= 2
    K, w2c = scene.K.double(), scene.w2c.double()
    X = scene.points.double()[scene.track_point]
    R, t = w2c[scene.track_image, :3, :3], w2c[scene.track_image, :3, 3]
    Xc = (R @ X[..., None])[..., 0] + t
    uv = (K[scene.track_image] @ Xc[..., None])[..., 0]
    uv = uv[:, :2] / uv[:, 2:]
    err = (uv - scene.track_xy.double()).norm(dim=1)
    assert float(err.max()) < 2e-3  # float32 storage of points and keypoints
    # Each observation is visible: the point's depth equals the exact depth map at its keypoint.
    iu = scene.track_xy[:, 0].long().clamp(0, scene.width - 1)
    iv = scene.track_xy[:, 1].long().clamp(0, scene.height - 1)
    d = scene.depth_gt[scene.track_image, iv, iu].double()
    assert float(((d - Xc[:, 2]).abs() / Xc[:, 2]).max()) <= 5e-3 + 1e-6


def test_cache_location(monkeypatch, tmp_path):
    monkeypatch.setenv("V2G_CACHE", str(tmp_path / "env"))
    assert demo_scene_dir() == tmp_path / "env" / f"demo_scene_v{DEMO_VERSION}"
    assert demo_scene_dir(tmp_path / "arg") == tmp_path / "arg" / f"demo_scene_v{DEMO_VERSION}"
    monkeypatch.delenv("V2G_CACHE")
    assert str(demo_scene_dir()).endswith(f".cache/v2g/demo_scene_v{DEMO_VERSION}")


def test_ensure_reuses_cache(demo_root):
    marker = demo_root / "scene.json"
    before = marker.stat().st_mtime_ns
    assert ensure_demo_scene(demo_root.parent) == demo_root
    assert marker.stat().st_mtime_ns == before


def _fake_scene(folder, version, tag):
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "tag").write_text(tag)
    (folder / "scene.json").write_text(json.dumps({"version": version}))


def test_ensure_keeps_the_copy_another_process_finished_meanwhile(tmp_path):
    target = tmp_path / "s_v2"

    def generate_while_another_process_wins(tmp):
        _fake_scene(target, 2, "winner")  # the other process renames its copy into place first
        _fake_scene(tmp, 2, "late")

    assert ensure_generated(target, 2, generate_while_another_process_wins) == target
    assert (target / "tag").read_text() == "winner"  # not removed under the winner's readers
    assert [p.name for p in tmp_path.iterdir()] == ["s_v2"]  # the late copy is dropped
    # a stale version is replaced, and force regenerates whatever is there
    _fake_scene(target, 1, "old")
    ensure_generated(target, 2, lambda tmp: _fake_scene(tmp, 2, "new"))
    assert (target / "tag").read_text() == "new"
    ensure_generated(target, 2, lambda tmp: _fake_scene(tmp, 2, "forced"), force=True)
    assert (target / "tag").read_text() == "forced" and len(list(tmp_path.iterdir())) == 1


def test_oracle_shape_errors():
    with pytest.raises(ShapeError, match=r"expected K \(T, 3, 3\) and w2c \(T, 4, 4\)"):
        demo_oracle(np.eye(3), np.eye(4)[None], 4, 4)
    assert math.isfinite(float(demo_geometry().look_at.sum()))


def test_oracle_at_half_resolution_matches_area_downscaled_images(demo_root):
    small = read_colmap(demo_root, downscale=2)
    K, w2c = small.K[[5]].double().numpy(), small.w2c[[5]].double().numpy()
    rgb, depth = demo_oracle(K, w2c, small.height, small.width)
    np.testing.assert_allclose(rgb[0].transpose(2, 0, 1), small.images[5].numpy(), atol=0.5 / 255 + 1e-4)
    # depth from the pixel-centre ray; the min-pooled depth_gt agrees wherever a 2x2 block lies on one surface
    agree = np.isclose(depth[0], small.depth_gt[5].numpy(), rtol=0.05)
    assert agree.mean() > 0.9
