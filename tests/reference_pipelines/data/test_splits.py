"""Sparse-view splits, honest initialisation points, scene normalisation."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from v2g.reference_pipelines.data.colmap import read_colmap
from v2g.reference_pipelines.data.scene import SceneNormalization, normalize_scene
from v2g.reference_pipelines.data.splits import default_split, init_points_mask, load_split

from v2g.errors import ConfigError


def test_default_split_known_answer():
    s = default_split(25, 3)
    assert s.test == [0, 8, 16, 24] and s.source == "default"
    rest = [i for i in range(25) if i % 8]
    assert s.train == [rest[0], rest[10], rest[20]] == [1, 12, 23]
    assert not set(s.train) & set(s.test)
    assert default_split(25, 9).train == sorted(
        {rest[k] for k in np.round(np.linspace(0, 20, 9)).astype(int)}
    )


def test_default_split_errors():
    with pytest.raises(ConfigError, match="views >= 1"):
        default_split(10, 0)
    with pytest.raises(ConfigError, match="only 8 of 10 images"):
        default_split(10, 9)


def test_split_file(tiny_scene):
    root, _truth = tiny_scene
    scene = read_colmap(root, load_images=False)
    assert load_split(scene, 3).source == "default"
    (root / "split.json").write_text(
        json.dumps(
            {"train_3": ["img_005.png", "img_001.png", "img_009.png"], "test": ["img_000.png", "img_004.png"]}
        )
    )
    s = load_split(scene, 3)
    assert (s.train, s.test, s.source) == ([1, 5, 9], [0, 4], "split.json")


@pytest.mark.parametrize(
    ("spec", "match"),
    [
        ({"train_3": ["img_001.png"]}, r"has no \['test'\] list"),
        (
            {"train_3": ["img_001.png", "x.png"], "test": ["img_000.png"]},
            r"images that are not in the scene: \['x.png'\]",
        ),
        ({"train_3": [], "test": ["img_000.png"]}, "must be a non-empty list"),
        ({"train_3": ["img_001.png"], "test": ["img_001.png"]}, "both in 'train_3' and 'test'"),
    ],
)
def test_split_file_errors(tiny_scene, spec, match):
    root, _ = tiny_scene
    scene = read_colmap(root, load_images=False)
    (root / "split.json").write_text(json.dumps(spec))
    with pytest.raises(ConfigError, match=match):
        load_split(scene, 3)


def test_split_file_bad_json(tiny_scene):
    root, _ = tiny_scene
    (root / "split.json").write_text("{nope")
    with pytest.raises(ConfigError, match="not valid JSON"):
        load_split(read_colmap(root, load_images=False), 3)


def test_init_points_mask_counts_distinct_training_views(tiny_scene):
    root, truth = tiny_scene
    scene = read_colmap(root, load_images=False)
    train = [1, 4]  # the tiny scene drops observation (p, i) when (p + i) % 3 == 0: both views drop a third
    mask = init_points_mask(scene, train)
    expected = [len({i for i, _ in tr} & set(train)) >= 2 for tr in truth["tracks"]]
    assert mask.tolist() == expected and 0 < sum(expected) < len(expected)
    assert init_points_mask(scene, train, min_views=1).sum() >= mask.sum()
    with pytest.raises(ConfigError, match="min_views >= 1"):
        init_points_mask(scene, train, min_views=0)


def test_normalization_round_trip(tiny_scene):
    root, _truth = tiny_scene
    scene = read_colmap(root, load_images=False)
    norm = normalize_scene(scene, radius=2.0, indices=[0, 3, 9])
    rec = norm.normalization
    centres = norm.camera_centers()[[0, 3, 9]].double()
    assert torch.allclose(centres.mean(0), torch.zeros(3, dtype=torch.float64), atol=1e-5)
    assert abs(float(centres.norm(dim=1).max()) - 2.0) < 1e-5
    torch.testing.assert_close(rec.w2c_to_dataset(norm.w2c.double()).float(), scene.w2c, atol=1e-5, rtol=0)
    torch.testing.assert_close(
        rec.points_to_dataset(norm.points.double()).float(), scene.points, atol=1e-5, rtol=0
    )
    # Depths scale by `scale`: z of a point in camera 0, in both frames.
    z_n = (norm.w2c[0, :3, :3] @ norm.points[0] + norm.w2c[0, :3, 3])[2]
    z_d = (scene.w2c[0, :3, :3] @ scene.points[0] + scene.w2c[0, :3, 3])[2]
    assert abs(float(rec.depth_to_dataset(z_n)) - float(z_d)) < 1e-5
    assert abs(float(norm.depth_gt[0, 3, 4] / scene.depth_gt[0, 3, 4]) - rec.scale) < 1e-5
    twice = normalize_scene(norm, radius=1.0)
    torch.testing.assert_close(
        twice.normalization.w2c_to_dataset(twice.w2c.double()).float(), scene.w2c, atol=1e-5, rtol=0
    )
    assert SceneNormalization.from_state_dict(rec.state_dict()) == rec
    with pytest.raises(ConfigError, match="radius > 0"):
        normalize_scene(scene, radius=0)
