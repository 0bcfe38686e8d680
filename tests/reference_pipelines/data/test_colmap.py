"""COLMAP reading: pycolmap round trips, pinhole-only, exact K under downscaling, depth_gt, errors."""

from __future__ import annotations

import shutil

import cv2
import numpy as np
import pytest
import torch
from v2g.reference_pipelines.data.colmap import read_colmap
from v2g.reference_pipelines.data.scene import resize_depth

from v2g.errors import ConfigError, ShapeError

from .scenes import make_tiny_scene, project


@pytest.mark.parametrize("text", [False, True])
@pytest.mark.parametrize("model", ["PINHOLE", "SIMPLE_PINHOLE"])
def test_round_trip(tmp_path, text, model):
    truth = make_tiny_scene(tmp_path / "s", text=text, model=model)
    if model == "SIMPLE_PINHOLE":
        truth["K"][:, 1, 1] = truth["K"][:, 0, 0]
    scene = read_colmap(tmp_path / "s")
    assert scene.names == truth["names"] and (scene.height, scene.width) == (30, 40)
    np.testing.assert_allclose(scene.K.numpy(), truth["K"], atol=1e-5)
    np.testing.assert_allclose(scene.w2c.numpy(), truth["w2c"], atol=1e-5)
    np.testing.assert_allclose(scene.points.numpy(), truth["X"], atol=1e-5)
    np.testing.assert_allclose(scene.point_colors.numpy(), np.round(truth["colors"] * 255) / 255, atol=1e-6)
    assert (
        scene.images.shape == (10, 3, 30, 40)
        and 0 <= float(scene.images.min())
        and float(scene.images.max()) <= 1
    )
    img0 = cv2.imread(str(tmp_path / "s" / "images" / truth["names"][0]))[..., ::-1] / 255.0
    np.testing.assert_allclose(scene.images[0].numpy().transpose(1, 2, 0), img0, atol=1e-6)
    for p, tr in enumerate(truth["tracks"]):
        got = scene.tracks(p)
        assert [i for i, _ in got] == [i for i, _ in tr]
        for (_, xy), (_, xy_true) in zip(got, tr):
            np.testing.assert_allclose(xy.numpy(), xy_true, atol=1e-4)
    assert scene.depth_gt is None


def test_rejects_non_pinhole(tmp_path):
    make_tiny_scene(tmp_path / "s", model="OPENCV")
    with pytest.raises(ConfigError, match="OPENCV.*image_undistorter"):
        read_colmap(tmp_path / "s")


@pytest.mark.parametrize("factor", [2.0, 3.0, 1.7])
def test_downscale_keeps_projection(tmp_path, factor):
    truth = make_tiny_scene(tmp_path / "s", width=48, height=36)
    full, small = read_colmap(tmp_path / "s"), read_colmap(tmp_path / "s", downscale=factor)
    w, h = round(48 / factor), round(36 / factor)
    assert (small.width, small.height) == (w, h) and small.images.shape[-2:] == (h, w)
    X = truth["X"]
    for i in range(len(full)):
        uv_full, _ = project(full.K[i].double().numpy(), truth["w2c"][i], X)
        uv_small, _ = project(small.K[i].double().numpy(), truth["w2c"][i], X)
        np.testing.assert_allclose(uv_small, uv_full * [w / 48, h / 36], atol=1e-4)
    # Keypoints scale with the image: they still reproject from their point with the downscaled K.
    m = small.track_point
    for k in range(0, len(m), 7):
        i, p = int(small.track_image[k]), int(m[k])
        uv, _ = project(small.K[i].double().numpy(), truth["w2c"][i], X[p : p + 1])
        np.testing.assert_allclose(small.track_xy[k].numpy(), uv[0], atol=1e-3)


def test_depth_gt_loading_and_downscale(tiny_scene):
    root, _truth = tiny_scene
    scene = read_colmap(root)
    assert scene.depth_gt.shape == (10, 30, 40) and scene.depth_gt.dtype == torch.float32
    d0 = np.load(root / "depth_gt" / "img_000.npy")
    np.testing.assert_array_equal(scene.depth_gt[0].numpy(), d0)
    assert float(scene.depth_gt[-1].abs().max()) == 0.0  # missing map -> 0 = none
    small = read_colmap(root, downscale=2)
    np.testing.assert_array_equal(small.depth_gt[0].numpy(), d0.reshape(15, 2, 20, 2).min(axis=(1, 3)))


def test_resize_depth_rules():
    d = np.array([[1.0, 0.0, 5.0, 6.0], [2.0, 3.0, 0.0, 0.0]], np.float32)
    np.testing.assert_array_equal(resize_depth(d, (1, 2)), [[1.0, 5.0]])  # min over valid values
    np.testing.assert_array_equal(resize_depth(np.zeros((2, 2), np.float32), (1, 1)), [[0.0]])
    # non-integer factor: nearest sample at the output pixel centre, (j + 0.5) * 4 / 3 -> columns 0, 2, 3
    np.testing.assert_array_equal(resize_depth(d, (2, 3)), [[1.0, 5.0, 6.0], [2.0, 0.0, 0.0]])
    np.testing.assert_array_equal(resize_depth(np.array([[np.inf, -1.0]]), (1, 2)), [[0.0, 0.0]])


def test_lazy_images_and_cameras(tiny_scene):
    root, truth = tiny_scene
    lazy = read_colmap(root, load_images=False, downscale=2)
    eager = read_colmap(root, downscale=2)
    assert lazy.images is None
    torch.testing.assert_close(lazy.image(3), eager.images[3])
    cams = eager.cameras([0, 2])
    assert len(cams) == 2 and torch.equal(cams.K, eager.K[[0, 2]])
    np.testing.assert_allclose(
        eager.camera_centers().numpy(), np.linalg.inv(truth["w2c"])[:, :3, 3], atol=1e-5
    )
    assert eager.index("img_002.png") == 2
    with pytest.raises(ConfigError, match="'nope.png' is not an image"):
        eager.index("nope.png")


def test_read_errors(tmp_path):
    with pytest.raises(ConfigError, match="scene folder .* does not exist"):
        read_colmap(tmp_path / "missing")
    root = tmp_path / "s"
    make_tiny_scene(root, depth=True)
    with pytest.raises(ConfigError, match="image folder .*images_2 does not exist"):
        read_colmap(root, images_dir="images_2")
    with pytest.raises(ConfigError, match="downscale >= 1"):
        read_colmap(root, downscale=0.5)
    np.save(root / "depth_gt" / "img_001.npy", np.ones((5, 5), np.float32))
    with pytest.raises(ShapeError, match=r"img_001.npy has shape \(5, 5\)"):
        read_colmap(root)
    shutil.rmtree(root / "depth_gt")
    (root / "images" / "img_004.png").unlink()
    with pytest.raises(ConfigError, match="missing under"):
        read_colmap(root)
    cv2.imwrite(str(root / "images" / "img_004.png"), np.zeros((30, 40, 3), np.uint8))
    for f in (root / "images").iterdir():
        cv2.imwrite(str(f), np.zeros((30, 30, 3), np.uint8))
    with pytest.raises(ShapeError, match="not a uniform resize"):
        read_colmap(root)
    for f in (root / "images").iterdir():
        cv2.imwrite(str(f), np.zeros((30, 40, 3), np.uint8))
    cv2.imwrite(str(root / "images" / "img_003.png"), np.zeros((15, 20, 3), np.uint8))
    with pytest.raises(ShapeError, match="img_003.png is 20x15, but the scene's images are 40x30"):
        read_colmap(root)
    (root / "images" / "img_004.png").write_bytes(b"not an image")
    with pytest.raises(ConfigError, match="cannot read"):
        read_colmap(root, load_images=False).image(4)
    shutil.rmtree(root / "sparse")
    with pytest.raises(ConfigError, match="no COLMAP model"):
        read_colmap(root)


def test_mixed_sizes_and_empty(tmp_path):
    import pycolmap

    root = tmp_path / "s"
    make_tiny_scene(root, n=3)
    rec = pycolmap.Reconstruction(str(root / "sparse" / "0"))
    rec.cameras[2].width = 80
    rec.write(str(root / "sparse" / "0"))
    with pytest.raises(ShapeError, match="different image sizes"):
        read_colmap(root)
    empty = tmp_path / "e"
    (empty / "images").mkdir(parents=True)
    (empty / "sparse" / "0").mkdir(parents=True)
    pycolmap.Reconstruction().write(str(empty / "sparse" / "0"))
    with pytest.raises(ConfigError, match="has no images"):
        read_colmap(empty)
