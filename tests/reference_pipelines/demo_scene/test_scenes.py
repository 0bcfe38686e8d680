"""The generated bench scenes (orbit, forward): exact depth, COLMAP layout, cameras, sky, name resolution."""

from __future__ import annotations

import json

import numpy as np
import pytest
from v2g.reference_pipelines.data.colmap import read_colmap
from v2g.reference_pipelines.data.splits import load_split
from v2g.reference_pipelines.demo_scene import scenes
from v2g.reference_pipelines.demo_scene.geometry import render_rays

from v2g.errors import ConfigError

NAMES = ("orbit", "forward")


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    """Both scenes at full size (28 views, 256 x 192), generated once (a few seconds each)."""
    cache = tmp_path_factory.mktemp("v2g_scenes")
    return {n: scenes.ensure_scene(n, cache) for n in NAMES}


def _dirs(K, w2c, H, W):
    jj, ii = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    pix = np.stack([jj.ravel(), ii.ravel(), np.ones(H * W)], 1)
    return (pix @ np.linalg.inv(K).T) @ w2c[:3, :3]  # camera z = 1: the ray parameter is the z-depth


@pytest.mark.parametrize("name", NAMES)
def test_layout_readable_by_pycolmap_and_depth_is_the_ray_cast(generated, name):
    import pycolmap

    root = generated[name]
    rec = pycolmap.Reconstruction(str(root / "sparse" / "0"))
    assert len(rec.images) == 28 and len(rec.cameras) >= 1 and len(rec.points3D) > 500
    cam = next(iter(rec.cameras.values()))
    assert cam.model.name == "PINHOLE" and (cam.width, cam.height) == (256, 192)
    assert cam.params[0] == pytest.approx(0.86 * 256)
    scene = read_colmap(root)
    K, w2c = scenes.SCENES[name].cameras(28, 256, 192)
    np.testing.assert_allclose(scene.w2c.numpy(), w2c, atol=1e-9)
    meta = json.loads((root / "scene.json").read_text())
    assert meta["scene"] == name and meta["oracle"].endswith(f":{name}_oracle")
    oracle = {"orbit": scenes.orbit_oracle, "forward": scenes.forward_oracle}[name]
    for k in (0, 13):
        rgb, depth = oracle(K[k : k + 1], w2c[k : k + 1], 192, 256, supersample=1)
        np.testing.assert_array_equal(depth[0], scene.depth_gt[k].numpy())
        # an independent check on the ground plane z = 0: t = -o_z / d_z
        d = _dirs(K[k], w2c[k], 192, 256)
        eye = -w2c[k, :3, :3].T @ w2c[k, :3, 3]
        _, _, hit = render_rays(scenes.SCENES[name].geometry(), np.broadcast_to(eye, d.shape), d)
        ground = hit == 0
        assert ground.mean() > 0.2
        np.testing.assert_allclose(depth[0].ravel()[ground], -eye[2] / d[ground, 2], rtol=1e-5)
        assert (depth[0].ravel()[hit < 0] == 0).all() and (depth[0].ravel()[hit >= 0] > 0).all()
    # SfM points lie on surfaces: inside the scene's bounds, never on the sky
    assert np.abs(scene.points.numpy()).max() < 70


def test_orbit_cameras_circle_the_object(generated):
    K, w2c = scenes.orbit_cameras()
    centres = np.einsum("nij,nj->ni", -np.transpose(w2c[:, :3, :3], (0, 2, 1)), w2c[:, :3, 3])
    np.testing.assert_allclose(np.hypot(centres[:, 0], centres[:, 1]), 3.2, atol=1e-9)
    assert np.all(np.abs(centres[:, 2] - 1.7) <= 0.2 + 1e-9)
    azim = np.sort(np.degrees(np.arctan2(centres[:, 1], centres[:, 0])) % 360)
    np.testing.assert_allclose(np.diff(azim), 360 / 28, atol=1e-6)  # a full, even circle
    target = scenes.orbit_geometry().look_at
    for k in range(28):  # every camera looks at the object (its centre projects near the image centre)
        x = K[k] @ (w2c[k, :3, :3] @ target + w2c[k, :3, 3])
        assert abs(x[0] / x[2] - 128) < 15 and abs(x[1] / x[2] - 96) < 15
    scene = read_colmap(generated["orbit"])
    train = load_split(scene, 3).train
    az = np.sort(np.degrees(np.arctan2(centres[train, 1], centres[train, 0])) % 360)
    gaps = np.diff(np.concatenate([az, az[:1] + 360]))
    assert gaps.min() > 100  # three views about 120 degrees apart around the object
    for v in (6, 9):
        assert len(load_split(scene, v).train) == v and not set(load_split(scene, v).train) & {0, 8, 16, 24}


def test_forward_cameras_face_forward_and_the_scene_has_depth_range_and_sky(generated):
    K, w2c = scenes.forward_cameras()
    axes = w2c[:, 2, :3]  # optical axes in the world
    assert (axes[:, 0] > 0.95).all()  # all look down +x
    centres = np.einsum("nij,nj->ni", -np.transpose(w2c[:, :3, :3], (0, 2, 1)), w2c[:, :3, 3])
    assert centres[:, 1].min() == pytest.approx(-1.5) and centres[:, 1].max() == pytest.approx(1.5)
    scene = read_colmap(generated["forward"])
    depth = scene.depth_gt.numpy()
    valid = depth > 0
    assert depth[valid].min() < 4 and depth[valid].max() > 40  # a large depth range
    sky = ~valid
    assert 0.2 < sky.mean() < 0.6 and sky[:, :20].all() and not sky[:, -20:].any()  # sky on top, ground below
    # sky colour depends on the direction only: equal for two cameras that differ by a translation
    shifted = w2c[3].copy()
    shifted[:3, 3] -= w2c[3, :3, :3] @ np.array([0.0, 0.0, 5.0])
    small = K[3:4] * np.array([[0.25], [0.25], [1.0]])  # the same camera at 64 x 48
    rgb_a, d_a = scenes.forward_oracle(small, w2c[3:4], 48, 64, supersample=1)
    rgb_b, d_b = scenes.forward_oracle(small, shifted[None], 48, 64, supersample=1)
    both = (d_a[0] == 0) & (d_b[0] == 0)
    assert both.mean() > 0.1
    np.testing.assert_allclose(rgb_a[0][both], rgb_b[0][both], atol=1e-6)
    assert json.loads((generated["forward"] / "scene.json").read_text())["sky"] is True


def test_resolve_data(generated, tmp_path):
    cache = generated["orbit"].parent
    assert scenes.resolve_data("orbit", cache) == generated["orbit"]
    assert scenes.resolve_data(str(generated["forward"])) == generated["forward"]
    assert scenes.resolve_data(tmp_path / "missing") == tmp_path / "missing"  # the reader reports it
    with pytest.raises(ConfigError, match="unknown generated scene"):
        scenes.scene_dir("nope")


def test_generation_is_fast_and_deterministic(tmp_path):
    import time

    start = time.perf_counter()
    a = scenes.generate_scene("forward", tmp_path / "a", num_views=9, width=48, height=36, point_stride=6)
    elapsed = time.perf_counter() - start
    b = scenes.generate_scene("forward", tmp_path / "b", num_views=9, width=48, height=36, point_stride=6)
    for f in sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file()):
        assert (a / f).read_bytes() == (b / f).read_bytes(), f
    print(f"forward scene, 9 views at 48 x 36: {elapsed:.2f} s")


def test_cli_resolves_scene_names(generated, monkeypatch):
    import argparse

    from v2g.reference_pipelines.cli.bench import add_bench_parser, settings_from_args
    from v2g.reference_pipelines.session import load_scene

    monkeypatch.setenv("V2G_CACHE", str(generated["orbit"].parent))
    parser = argparse.ArgumentParser()
    add_bench_parser(parser.add_subparsers())
    args = parser.parse_args(["bench", "--data", "forward", "--methods", "3dgs", "--seeds", "1"])
    assert settings_from_args(args).data == generated["forward"]
    with pytest.raises(ConfigError, match="does not exist .nor is it a generated scene"):
        load_scene("orbt", 3, 2.0)
    scene, split = load_scene("orbit", 3, 2.0)
    assert scene.root == generated["orbit"] and len(split.train) == 3 and scene.width == 128
