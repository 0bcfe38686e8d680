"""Hostile scene folders: damaged or missing model files, odd images, bad depth_gt, bad splits, bad SfM points.

Every case must end in a clear ``V2GError`` (which the CLI prints as one line with exit status 2) or in a documented
conversion with one warning; the generated variants (truncations at every kind of offset, dtypes, shapes) stand for
the data we do not have.
"""

from __future__ import annotations

import json
import math
import re
import struct
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from v2g.reference_pipelines.data.colmap import read_colmap, write_colmap
from v2g.reference_pipelines.data.points import far_points
from v2g.reference_pipelines.data.splits import init_points_mask, load_split

from v2g.errors import ConfigError, ShapeError, V2GError

from .scenes import make_tiny_scene

MODEL = ("cameras.bin", "images.bin", "points3D.bin")


def _rel(name):
    return Path("sparse") / "0" / name


@pytest.fixture(scope="module")
def pristine(tmp_path_factory):
    """One tiny scene with depth_gt, copied (as bytes) into each test that damages it."""
    root = tmp_path_factory.mktemp("pristine") / "scene"
    make_tiny_scene(root, depth=True)
    return {p.relative_to(root): p.read_bytes() for p in root.rglob("*") if p.is_file()}


def _scene(tmp_path, files):
    root = tmp_path / "scene"
    for rel, data in files.items():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_bytes(data)
    return root


# -- model files ----------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", MODEL)
@pytest.mark.parametrize("cut", [0, 4, 8, 0.5, 0.9, -1])
def test_truncated_model_file_is_named(tmp_path, pristine, name, cut):
    data = pristine[_rel(name)]
    n = len(data) + cut if cut == -1 else (int(len(data) * cut) if isinstance(cut, float) else cut)
    root = _scene(tmp_path, {**pristine, _rel(name): data[:n]})
    with pytest.raises(ConfigError, match=rf"{name} is damaged .*model_converter") as e:
        read_colmap(root, load_images=False)
    assert "\n" not in str(e.value)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.sampled_from(MODEL), st.floats(0.0, 0.999))
def test_any_truncation_or_tail_is_refused(tmp_path_factory, pristine, name, frac):
    """Every strict prefix of a model file, and the file with bytes appended, is refused before pycolmap sees it
    (a truncated points3D.bin made pycolmap loop forever, a truncated images.bin loaded with invented values)."""
    tmp = tmp_path_factory.mktemp("t")
    data = pristine[_rel(name)]
    for bad in (data[: int(len(data) * frac)], data + b"\0\1"):
        root = _scene(tmp, {**pristine, _rel(name): bad})
        with pytest.raises(ConfigError, match=name):
            read_colmap(root, load_images=False)


@pytest.mark.parametrize("name", MODEL)
def test_missing_model_file_is_named(tmp_path, pristine, name):
    files = {k: v for k, v in pristine.items() if k != _rel(name)}
    with pytest.raises(ConfigError, match=rf"lacks {name}"):
        read_colmap(_scene(tmp_path, files), load_images=False)


def test_text_model_missing_and_damaged(tmp_path):
    root = tmp_path / "scene"
    make_tiny_scene(root, text=True)
    (root / "sparse" / "0" / "points3D.txt").unlink()
    with pytest.raises(ConfigError, match="lacks points3D.txt"):
        read_colmap(root, load_images=False)
    (root / "sparse" / "0" / "points3D.txt").write_text("1 0.5 0.5\n")  # a point line cut short
    with pytest.raises(ConfigError, match="pycolmap cannot read the model"):
        read_colmap(root, load_images=False)


def test_unknown_camera_model_id(tmp_path, pristine):
    data = bytearray(pristine[_rel("cameras.bin")])
    struct.pack_into("<i", data, 12, 999)  # the first camera's model id
    with pytest.raises(ConfigError, match="unknown model id 999"):
        read_colmap(_scene(tmp_path, {**pristine, _rel("cameras.bin"): bytes(data)}), load_images=False)


@pytest.mark.parametrize(
    ("what", "value"), [("t", math.nan), ("t", math.inf), ("focal", math.nan), ("focal", -30.0)]
)
def test_non_finite_pose_or_focal_is_refused(tmp_path, what, value):
    truth = make_tiny_scene(tmp_path / "s", n=4)
    K, w2c = truth["K"].copy(), truth["w2c"].copy()
    if what == "t":
        w2c[1, 0, 3] = value
    else:
        K[1, 0, 0] = value
    write_colmap(tmp_path / "s", truth["names"], K, w2c, 30, 40, truth["X"], truth["colors"], truth["tracks"])
    with pytest.raises(
        ConfigError, match="image 'img_001.png' has a non-finite pose or a non-finite / non-positive"
    ):
        read_colmap(tmp_path / "s", load_images=False)


# -- downscale ------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("factor", [1000.0, math.inf, math.nan, 0.0, -2.0, 0.5])
def test_downscale_out_of_range(tmp_path, pristine, factor):
    with pytest.raises(ConfigError, match="downscale"):
        read_colmap(_scene(tmp_path, pristine), downscale=factor, load_images=False)


# -- SfM points -----------------------------------------------------------------------------------------------------
def _scene_with_points(root, extra, seed=0):
    """The tiny scene plus ``extra`` (E, 3) points, each observed in images 0 and 1 at arbitrary keypoints."""
    truth = make_tiny_scene(root, seed=seed)
    X = np.concatenate([truth["X"], extra])
    tracks = truth["tracks"] + [[(0, np.array([5.0, 5.0])), (1, np.array([6.0, 6.0]))] for _ in extra]
    colors = np.concatenate([truth["colors"], np.full((len(extra), 3), 0.5)])
    write_colmap(root, truth["names"], truth["K"], truth["w2c"], 30, 40, X, colors, tracks)
    return truth


def test_non_finite_points_removed_with_one_warning(tmp_path):
    bad = np.array([[np.nan, 0, 0], [0, np.inf, 0], [-np.inf, 1, 1]])
    truth = _scene_with_points(tmp_path / "s", bad)
    with pytest.warns(UserWarning, match="removed 3 of 28 SfM points with non-finite") as rec:
        scene = read_colmap(tmp_path / "s", load_images=False)
    assert len([w for w in rec if "non-finite" in str(w.message)]) == 1
    np.testing.assert_allclose(scene.points.numpy(), truth["X"], atol=1e-5)  # the good ones, in order
    assert bool(torch.isfinite(scene.points).all()) and int(scene.track_point.max()) < len(scene.points)
    for p, tr in enumerate(truth["tracks"]):  # tracks still point at the right points
        assert [i for i, _ in scene.tracks(p)] == [i for i, _ in tr]


def test_non_finite_keypoints_drop_only_their_observations(tmp_path):
    truth = make_tiny_scene(tmp_path / "s", seed=0)
    tracks = [list(tr) for tr in truth["tracks"]]
    bad = {(0, 0): [np.nan, 3.0], (2, 1): [4.0, np.inf]}  # (point, observation): keypoint
    for (p, k), xy in bad.items():
        tracks[p][k] = (tracks[p][k][0], np.array(xy))
    write_colmap(
        tmp_path / "s", truth["names"], truth["K"], truth["w2c"], 30, 40, truth["X"], truth["colors"], tracks
    )
    scene = read_colmap(tmp_path / "s", load_images=False)
    assert bool(torch.isfinite(scene.track_xy).all()) and len(scene.points) == len(truth["X"])
    for p, tr in enumerate(truth["tracks"]):
        want = [(i, xy) for k, (i, xy) in enumerate(tr) if (p, k) not in bad]
        got = scene.tracks(p)
        assert [i for i, _ in got] == sorted(i for i, _ in want)  # per point, by image
        for (_, xy), (_, w) in zip(got, sorted(want, key=lambda e: e[0]), strict=True):
            np.testing.assert_allclose(np.asarray(xy, np.float64), w, atol=1e-4)


def test_far_outliers_left_out_of_the_initial_points_with_counts(tmp_path):
    rng = np.random.default_rng(1)
    far = rng.normal(size=(20, 3))
    far = 1e3 * far / np.linalg.norm(far, axis=1, keepdims=True)
    _scene_with_points(tmp_path / "s", far)
    scene = read_colmap(tmp_path / "s", load_images=False)
    with pytest.warns(
        UserWarning, match=r"20 of 45 SfM points lie farther than 25 x .*20 of them would seed"
    ):
        mask = init_points_mask(scene, [0, 1, 2], min_views=1)
    assert not bool(mask[25:].any()) and bool(mask[:25].any())
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        kept = init_points_mask(scene, [0, 1, 2], min_views=1, far_factor=None)
    assert bool(kept[25:].all())
    with pytest.raises(ConfigError, match="factor > 1"):
        init_points_mask(scene, [0, 1], far_factor=0.5)


@settings(max_examples=40, deadline=None)
@given(
    st.integers(0, 2**31 - 1),
    st.sampled_from(["uniform", "normal", "shell", "background"]),
    st.floats(1e-3, 1e3),
    st.integers(1, 30),
)
def test_far_points_rule(seed, shape, scale, n_out):
    """Inlier clouds of several shapes (a background shell up to 8x the typical distance included) flag nothing;
    points 1000x farther are all flagged, whatever the cloud's scale and position (the rule is scale-free)."""
    g = torch.Generator().manual_seed(seed)
    n = 300
    if shape == "uniform":
        x = torch.rand(n, 3, generator=g, dtype=torch.float64) * 2 - 1
    elif shape == "normal":
        x = torch.randn(n, 3, generator=g, dtype=torch.float64).clamp(-4, 4)
    else:
        d = torch.nn.functional.normalize(torch.randn(n, 3, generator=g, dtype=torch.float64), dim=1)
        r = (
            torch.ones(n, 1, dtype=torch.float64)
            if shape == "shell"
            else 1 + 7 * torch.rand(n, 1, generator=g)
        )
        x = d * r
    shift = torch.randn(3, generator=g, dtype=torch.float64) * 10
    assert far_points(x * scale + shift).count == 0
    out = torch.nn.functional.normalize(torch.randn(n_out, 3, generator=g, dtype=torch.float64), dim=1) * 1e3
    res = far_points(torch.cat([x, out]) * scale + shift)
    assert res.mask[n:].all() and not res.mask[:n].any()


# -- images ---------------------------------------------------------------------------------------------------------
def _rewrite_images(root, make):
    for i, p in enumerate(sorted((root / "images").iterdir())):
        img = make(i)
        if img is not None:
            cv2.imwrite(str(p), img)


@pytest.mark.parametrize(
    ("kind", "make", "match"),
    [
        ("gray", lambda rng: rng.integers(0, 256, (30, 40), dtype=np.uint8), "grayscale repeated"),
        ("rgba", lambda rng: rng.integers(0, 256, (30, 40, 4), dtype=np.uint8), "alpha channel dropped"),
        ("16-bit", lambda rng: rng.integers(0, 65536, (30, 40, 3), dtype=np.uint16), "16-bit scaled"),
        ("gray16", lambda rng: rng.integers(0, 65536, (30, 40), dtype=np.uint16), "grayscale.*16-bit"),
    ],
)
@pytest.mark.parametrize("lazy", [False, True])
def test_converted_images_warn_once(tmp_path, kind, make, match, lazy):
    root = tmp_path / "s"
    make_tiny_scene(root)
    rng = np.random.default_rng(0)
    written = {}

    def every_other(i):
        if i % 2:
            return None
        written[i] = make(rng)
        return written[i]

    _rewrite_images(root, every_other)
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        scene = read_colmap(root, load_images=not lazy)
        imgs = [scene.image(i) for i in range(len(scene))]
    msgs = [str(w.message) for w in rec if "converted images" in str(w.message)]
    assert len(msgs) == 1 and re.search(match, msgs[0]), msgs  # one warning, lazy or not, whatever the kinds
    if not lazy:
        assert "of 10 read: 5 " in msgs[0]
    for i, src in written.items():
        scale = 65535.0 if src.dtype == np.uint16 else 255.0
        rgb = src[..., :3][..., ::-1] if src.ndim == 3 else np.repeat(src[..., None], 3, axis=2)
        np.testing.assert_allclose(imgs[i].permute(1, 2, 0).numpy(), rgb / scale, atol=1e-6)


def test_float_images(tmp_path):
    root = tmp_path / "s"
    make_tiny_scene(root, n=3)
    rng = np.random.default_rng(0)
    names = sorted(p.name for p in (root / "images").iterdir())
    for n in names:
        (root / "images" / n).unlink()
        cv2.imwrite(
            str(root / "images" / n.replace(".png", ".tiff")), rng.random((30, 40, 3), dtype=np.float32)
        )
    _rename_model_images(root, ".tiff")
    with pytest.warns(UserWarning, match="32-bit float kept"):
        read_colmap(root)
    cv2.imwrite(
        str(root / "images" / names[1].replace(".png", ".tiff")), np.full((30, 40, 3), 3.0, np.float32)
    )
    with pytest.raises(ConfigError, match=r"float image with values outside \[0, 1\]"):
        read_colmap(root)


def _rename_model_images(root, ext):
    import pycolmap

    rec = pycolmap.Reconstruction(str(root / "sparse" / "0"))
    for im in rec.images.values():
        im.name = im.name.replace(".png", ext)
    rec.write(str(root / "sparse" / "0"))


# -- depth_gt -------------------------------------------------------------------------------------------------------
def _depth_scene(tmp_path, maps):
    """The tiny scene whose depth_gt/ holds exactly ``maps`` (file name -> array or bytes)."""
    root = tmp_path / "s"
    make_tiny_scene(root, n=4)
    (root / "depth_gt").mkdir()
    for name, m in maps.items():
        path = root / "depth_gt" / name
        if isinstance(m, bytes):
            path.write_bytes(m)
        else:
            np.save(path, m)
    return root


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16, np.int16, np.int32, np.int64, np.uint32])
def test_integer_depth_needs_a_scale(tmp_path, dtype):
    mm = np.random.default_rng(0).integers(1, 120, (30, 40)).astype(dtype)
    mm[0, 0] = 0
    root = _depth_scene(tmp_path, {"img_001.npy": mm})
    with pytest.raises(ConfigError, match=r"integer depth .*--depth-scale S") as e:
        read_colmap(root, load_images=False)
    assert "img_001.npy" in str(e.value)
    scene = read_colmap(root, load_images=False, depth_scale=0.001)
    np.testing.assert_allclose(scene.depth_gt[1].numpy(), mm.astype(np.float64) * 0.001, rtol=1e-6)
    assert float(scene.depth_gt[1, 0, 0]) == 0.0 and float(scene.depth_gt[0].abs().max()) == 0.0


def test_depth_scale_applies_to_float_maps(tmp_path):
    d = np.random.default_rng(0).uniform(1, 5, (30, 40)).astype(np.float32)
    root = _depth_scene(tmp_path, {"img_000.npy": d})
    np.testing.assert_allclose(
        read_colmap(root, load_images=False, depth_scale=2.5).depth_gt[0].numpy(), d * 2.5, rtol=1e-6
    )


@pytest.mark.parametrize("scale", [0, -1, math.nan, math.inf, "abc"])
def test_bad_depth_scale(tmp_path, scale):
    root = _depth_scene(tmp_path, {"img_000.npy": np.ones((30, 40), np.float32)})
    with pytest.raises(ConfigError, match="--depth-scale: expected a finite number > 0"):
        read_colmap(root, load_images=False, depth_scale=scale)


@pytest.mark.parametrize(
    "bad",
    [
        np.full((30, 40), np.nan, np.float32),
        np.zeros((30, 40), np.float32),
        -np.ones((30, 40)),
        np.full((30, 40), np.inf, np.float16),
    ],
    ids=["nan", "zero", "negative", "inf16"],
)
def test_all_invalid_depth_map_is_an_error(tmp_path, bad):
    root = _depth_scene(tmp_path, {"img_000.npy": np.ones((30, 40), np.float32), "img_002.npy": bad})
    with pytest.raises(ConfigError, match=r"img_002.npy has no valid depth"):
        read_colmap(root, load_images=False)


def test_partly_invalid_depth_becomes_zero(tmp_path):
    d = np.ones((30, 40), np.float32)
    d[0, :5] = [np.nan, np.inf, -np.inf, -2.0, 0.0]
    scene = read_colmap(_depth_scene(tmp_path, {"img_000.npy": d}), load_images=False)
    assert scene.depth_gt[0, 0, :5].tolist() == [0.0] * 5 and float(scene.depth_gt[0, 1:].min()) == 1.0


@pytest.mark.parametrize(
    ("maps", "error", "match"),
    [
        ({"img_000.png": b"\x89PNG\r\n\x1a\n"}, ConfigError, r"depth_gt/img_000.png is not a .npy file"),
        ({"img_000.exr": b"v/1\x01"}, ConfigError, r"img_000.exr is not a .npy file.*numpy.save"),
        ({"img_000.npy": b"garbage bytes"}, ConfigError, "not a readable NumPy .npy"),
        ({"img_000.npy": b"\x93NUMPY\x01\x00"}, ConfigError, "not a readable NumPy .npy"),
        ({"img_000.npy": np.array([None, 1.0], dtype=object)}, ConfigError, "not a readable NumPy .npy"),
        ({"img_000.npy": np.ones((30, 40), bool)}, ConfigError, "dtype bool"),
        ({"img_000.npy": np.ones((30, 40), np.complex64)}, ConfigError, "dtype complex64"),
        ({"img_000.npy": np.ones((30, 40, 1), np.float32)}, ShapeError, r"shape \(30, 40, 1\)"),
        ({"img_000.npy": np.ones((40, 30), np.float32)}, ShapeError, r"shape \(40, 30\)"),
        ({"notes.txt": b"x"}, ConfigError, "holds no depth map for any of the 4 images"),
        ({}, ConfigError, "holds no depth map"),
    ],
    ids=[
        "png",
        "exr",
        "garbage",
        "cut-header",
        "pickled",
        "bool",
        "complex",
        "hw1",
        "transposed",
        "no-map",
        "empty",
    ],
)
def test_unusable_depth_gt(tmp_path, maps, error, match):
    with pytest.raises(error, match=match) as e:
        read_colmap(_depth_scene(tmp_path, maps), load_images=False)
    assert "\n" not in str(e.value) and isinstance(e.value, V2GError)


def test_npz_named_npy(tmp_path):
    root = _depth_scene(tmp_path, {})
    with open(root / "depth_gt" / "img_000.npy", "wb") as f:
        np.savez(f, depth=np.ones((30, 40), np.float32))
    with pytest.raises(ConfigError, match=r"img_000.npy (is an .npz archive|is not a readable)"):
        read_colmap(root, load_images=False)


# -- splits ---------------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def split_scene(tmp_path_factory):
    root = tmp_path_factory.mktemp("split") / "s"
    make_tiny_scene(root)
    return read_colmap(root, load_images=False)


def _split(scene, spec, views=3):
    (scene.root / "split.json").write_text(json.dumps(spec))
    try:
        return load_split(scene, views)
    finally:
        (scene.root / "split.json").unlink()


@pytest.mark.parametrize(
    ("spec", "match"),
    [
        (
            {"train_3": ["img_001.png", "img_001.png", "img_005.png"], "test": ["img_000.png"]},
            r"'train_3' lists \['img_001.png'\] more than once",
        ),
        (
            {
                "train_3": ["img_001.png", "img_005.png", "img_007.png"],
                "test": ["img_000.png", "img_000.png"],
            },
            r"'test' lists \['img_000.png'\] more than once",
        ),
        ({"train_3": ["img_001.png", "img_005.png"], "test": ["img_000.png"]}, "lists 2 images, expected 3"),
        (
            {
                "train_3": ["img_001.png", "img_002.png", "img_005.png", "img_006.png"],
                "test": ["img_000.png"],
            },
            "lists 4 images, expected 3",
        ),
        (["img_001.png"], "must hold a JSON object"),
        ({"train_3": "img_001.png", "test": ["img_000.png"]}, "must be a non-empty list"),
        ({"train_3": [1, 2, 3], "test": ["img_000.png"]}, "not in the scene"),
    ],
)
def test_bad_split_files(split_scene, spec, match):
    with pytest.raises(ConfigError, match=match):
        _split(split_scene, spec)


@settings(max_examples=30, deadline=None)
@given(st.lists(st.integers(1, 9), min_size=3, max_size=8))
def test_split_lists_are_taken_exactly_or_refused(split_scene, picks):
    """Any list of training names: accepted only with 3 distinct names (then exactly those), otherwise refused."""
    names = [split_scene.names[i] for i in picks]
    spec = {"train_3": names, "test": ["img_000.png"]}
    if len(set(names)) == len(names) == 3:
        assert _split(split_scene, spec).train == sorted(picks)
    else:
        with pytest.raises(ConfigError, match="more than once|expected 3"):
            _split(split_scene, spec)
