"""The co-refinement loop end to end on the tiny scene: it learns, --no-v2g differs only in the V2G term, and a
killed run resumes to exactly the same result."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pytest
import torch
from v2g.reference_pipelines.data.colmap import read_colmap
from v2g.reference_pipelines.data.scene import normalize_scene
from v2g.reference_pipelines.data.splits import load_split
from v2g.reference_pipelines.evaluate.views import evaluate_views
from v2g.reference_pipelines.gs.checkpoint import load_checkpoint, save_checkpoint
from v2g.reference_pipelines.gs.gaussians import GaussianModel, rgb_to_sh0
from v2g.reference_pipelines.gs.photometric import photometric_loss
from v2g.reference_pipelines.gs.ply import read_ply
from v2g.reference_pipelines.loop.corefine import CoRefinement
from v2g.reference_pipelines.render import make_renderer

import v2g
from v2g.errors import ConfigError

from ..helpers import assert_same_state, legacy_pseudo_layout, tiny_config, tiny_gt_gaussians


class RenderedAsRestored:
    """The ``none`` restorer: the renders as they are."""

    name = "none"

    def restore(self, clip: Any) -> torch.Tensor:
        return clip.frames


def _scene(root: Path) -> tuple[Any, list[int], list[int]]:
    scene = read_colmap(root)
    split = load_split(scene, 3)
    return normalize_scene(scene, indices=split.train), split.train, split.test


def _make(root: Path, out: Path, **loop: Any) -> CoRefinement:
    scene, train, test = _scene(root)
    return CoRefinement(
        scene,
        train,
        tiny_config(**loop),
        make_renderer("cpu"),
        RenderedAsRestored(),
        out,
        progress=False,
        eval_views=test,
        score_views=evaluate_views,
        viewer_layout=True,
    )


def _train_loss(run: CoRefinement) -> float:
    tr = run.trainer
    with torch.no_grad():
        out = tr.render(run.train_K, run.train_w2c, run.width, run.height)
    return float(photometric_loss(out.rgb, run.train_images))


def _log(out: Path) -> list[dict[str, Any]]:
    return [json.loads(ln) for ln in (out / "log.jsonl").read_text().splitlines()]


@pytest.fixture(scope="module")
def runs(tiny_scene_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    result: dict[str, Any] = {}
    for name, use_v2g in (("v2g", True), ("base", False)):
        out = tmp_path_factory.mktemp(name)
        run = _make(tiny_scene_dir, out, use_v2g=use_v2g)
        before = _train_loss(run)
        run.run()
        result[name] = {"run": run, "out": out, "before": before, "after": _train_loss(run), "log": _log(out)}
    return result


def test_training_reduces_the_loss_and_writes_the_run_folder(runs: dict[str, Any]) -> None:
    for r in runs.values():
        assert r["after"] < 0.8 * r["before"], (r["before"], r["after"])
        out = r["out"]
        assert (out / "checkpoint.pt").is_file() and (out / "point_cloud.ply").is_file()
        assert sorted(p.name for p in (out / "clips").iterdir()) == [
            "r0c0_rendered.mp4",
            "r0c0_restored.mp4",
            "r1c0_rendered.mp4",
            "r1c0_restored.mp4",
        ]
        ply = read_ply(out / "point_cloud.ply")
        assert len(ply) == len(r["run"].trainer.model)
        # graphdeco's layout beside it: the same PLY in point_cloud/iteration_N, every camera in cameras.json
        total = tiny_config().total_iterations
        assert (out / "point_cloud" / f"iteration_{total}" / "point_cloud.ply").read_bytes() == (
            out / "point_cloud.ply"
        ).read_bytes()
        cams = json.loads((out / "cameras.json").read_text())
        assert [c["img_name"] for c in cams] == [Path(n).stem for n in r["run"].scene.names]
        # the evaluation points: end of the initial phase, of round 0, and of training (round 1)
        evals = [e["step"] for e in r["log"] if e.get("event") == "eval"]
        loop = tiny_config().loop
        assert evals == [loop.iterations_initial, loop.iterations_initial + loop.iterations_per_round, total]
    # the PLY is in the dataset's own frame: mapping the trained centres back reproduces it
    run = runs["v2g"]["run"]
    expected = run.scene.normalization.points_to_dataset(run.trainer.model.means.detach().double()).float()
    torch.testing.assert_close(read_ply(runs["v2g"]["out"] / "point_cloud.ply").means.detach(), expected)


def test_no_v2g_differs_only_in_the_v2g_term(runs: dict[str, Any]) -> None:
    v, b = runs["v2g"]["log"], runs["base"]["log"]
    steps_v = [r for r in v if "event" not in r]
    steps_b = [r for r in b if "event" not in r]
    assert len(steps_v) == len(steps_b) == tiny_config().total_iterations
    assert [r["views"] for r in steps_v] == [r["views"] for r in steps_b]  # same real and pseudo draws
    first = tiny_config().loop.iterations_initial
    for rv, rb in zip(
        steps_v[:first], steps_b[:first]
    ):  # no V2G before the first round: bitwise the same run
        assert rv["loss"] == rb["loss"] and "v2g" not in rv and "v2g" not in rb
    # the first round restores the same model, so the first co-refinement step sees the same pseudo view
    assert steps_v[first]["view_losses"] == steps_b[first]["view_losses"]
    assert all("v2g" in r for r in steps_v[first:]) and not any("v2g" in r for r in steps_b)
    assert any(r["v2g"]["term"] > 0 for r in steps_v[first:])
    # the pseudo render was reused as V2G's source depth whenever the pair could start there (every frame can)
    assert all(r["v2g"]["reused_render"] for r in steps_v[first:])
    assert all(r["v2g"]["pair"][:2] == r["v2g"]["pseudo_frame"] for r in steps_v[first:])
    counts = [e for e in v if e.get("event") == "v2g_pairs"]
    assert [e["round"] for e in counts] == [0, 1] and all(e["pairs"] > 0 for e in counts)
    assert all(e["axial_pairs"] == 0 for e in counts)  # the forward-motion rule is opt-in
    assert not any(e.get("event") == "v2g_pairs" for e in b)
    assert [e for e in v if e.get("event") == "restored"] == [e for e in b if e.get("event") == "restored"]
    # before any V2G step both runs score the test views identically
    assert [e for e in v if e.get("event") == "eval"][0] == [e for e in b if e.get("event") == "eval"][0]


def test_killed_run_resumes_to_the_same_result(
    runs: dict[str, Any], tiny_scene_dir: Path, tmp_path: Path
) -> None:
    cut = (
        tiny_config().loop.iterations_initial + 2
    )  # mid round 0; the last checkpoint is right after restoring it
    _make(tiny_scene_dir, tmp_path).run(stop_at=cut)
    resumed = _make(tiny_scene_dir, tmp_path)
    resumed.resume()
    assert resumed.trainer.step == tiny_config().loop.iterations_initial and resumed.restored_round == 0
    resumed.run()
    full = runs["v2g"]["run"].trainer.model
    for k, p in resumed.trainer.model.params.items():
        assert torch.equal(p.detach(), full.params[k].detach()), k
    assert _log(tmp_path) == runs["v2g"]["log"]  # the evaluation points too: none lost, none scored twice


def test_resume_errors(runs: dict[str, Any], tiny_scene_dir: Path, tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="no checkpoint at .* drop --resume"):
        _make(tiny_scene_dir, tmp_path).resume()
    out = runs["v2g"]["out"]
    with pytest.raises(ConfigError, match="written with another configuration"):
        _make(tiny_scene_dir, out, clip_frames=6).resume()


def test_resume_reads_the_checkpoint_layout_before_the_pseudo_view_store(
    runs: dict[str, Any], tiny_scene_dir: Path, tmp_path: Path
) -> None:
    """A checkpoint with the flat pseudo-view buffer and the separate ``depth_cache`` resumes into the same store."""
    ck = load_checkpoint(runs["v2g"]["out"] / "checkpoint.pt")
    store = runs["v2g"]["run"].pseudo
    ck["pseudo"], ck["depth_cache"] = legacy_pseudo_layout(store)
    assert len(ck["depth_cache"]) == len(store) > 0
    save_checkpoint(tmp_path / "checkpoint.pt", ck)
    resumed = _make(tiny_scene_dir, tmp_path)
    resumed.resume()
    assert_same_state(resumed.pseudo.state_dict(), store.state_dict())


def test_cached_target_depth_equals_the_render_right_after_restoration(
    runs: dict[str, Any], tiny_scene_dir: Path, tmp_path: Path
) -> None:
    """The cached target depth (the default) is the clip render of the model that is still current at the first
    co-refinement step, so that step's V2G term equals the fresh-render mode's; later the two may drift apart."""
    assert tiny_config().loop.v2g_target_depth == "cached"
    run = _make(tiny_scene_dir, tmp_path, v2g_target_depth="render")
    first = tiny_config().loop.iterations_initial
    run.run(stop_at=first + 1)
    got = next(r for r in _log(tmp_path) if r.get("step") == first and "event" not in r)
    ref = next(r for r in runs["v2g"]["log"] if r.get("step") == first and "event" not in r)
    assert got["views"] == ref["views"] and got["v2g"]["pair"] == ref["v2g"]["pair"]
    assert got["v2g"]["raw_loss"] == pytest.approx(ref["v2g"]["raw_loss"], rel=1e-5)
    # "render" caches no depth; "cached" holds one per frame of the round's clips
    cached = runs["v2g"]["run"].pseudo
    assert run.pseudo.num_cached_depths == 0 and cached.num_cached_depths == len(cached)
    assert len(cached) == tiny_config().loop.clip_frames * tiny_config().loop.clips_per_round


def test_evaluate_views_known_answer(tiny_scene_dir: Path, tmp_path: Path) -> None:
    """The ground-truth Gaussians (mapped into the run's normalised frame) score as ground truth."""
    run = _make(tiny_scene_dir, tmp_path)
    norm = run.scene.normalization
    gt = tiny_gt_gaussians()
    params = {
        "means": norm.points_from_dataset(gt["means"].double()).float(),
        "scales": torch.log(gt["scales"] * norm.scale),
        "quats": gt["quats"],
        "opacities": torch.logit(gt["opacities"]),
        "sh0": rgb_to_sh0(gt["rgb"])[:, None],
        "shN": torch.zeros(len(gt["means"]), 0, 3),
    }
    run.trainer.model = GaussianModel(params, sh_degree=0)
    views = list(range(len(run.scene)))
    res = evaluate_views(run.trainer, run.scene, views)
    assert res["psnr"] > 40.0 and res["ssim"] > 0.99  # only the PNGs' 8-bit rounding differs
    assert res["depth_abs_rel"] < 1e-4  # coverage < 1: depth_gt is defined down to alpha 1e-6, we need 0.05
    assert 0.7 < res["depth_coverage"] <= 1.0
    run.trainer.model.params["means"].data += 0.05  # a shifted scene is measurably worse
    worse = evaluate_views(run.trainer, run.scene, views)
    assert worse["psnr"] < res["psnr"] - 10 and worse["depth_abs_rel"] > 100 * res["depth_abs_rel"]


class RenderedAsRestoredAt2x:
    """The renders, each pixel repeated 2 x 2: a restorer working at twice the training size."""

    name = "none-2x"

    def restore(self, clip: Any) -> torch.Tensor:
        return clip.frames.repeat_interleave(2, -2).repeat_interleave(2, -1)


def test_a_restorer_at_a_larger_size_gives_the_teacher_its_frames_and_the_pseudo_views_the_render_grid(
    tiny_scene_dir: Path, tmp_path: Path
) -> None:
    first = tiny_config().loop.iterations_initial
    plain = _make(tiny_scene_dir, tmp_path / "plain")
    plain.run(stop_at=first + 1)
    fine = _make(tiny_scene_dir, tmp_path / "fine")
    fine.restorer = RenderedAsRestoredAt2x()
    fine.run(stop_at=first + 1)
    # the area average of a 2 x 2 repetition is the frame itself: the same pseudo-views
    assert fine.pseudo.clip_ids == plain.pseudo.clip_ids
    for clip_id in fine.pseudo.clip_ids:
        assert torch.equal(fine.pseudo.frames(clip_id), plain.pseudo.frames(clip_id))
        assert fine.pseudo.frames(clip_id).shape[-2:] == (fine.height, fine.width)
    rec = next(r for r in _log(tmp_path / "fine") if r.get("step") == first and "event" not in r)
    assert rec["v2g"]["pair"] is not None and math.isfinite(rec["v2g"]["raw_loss"])


def test_v2g_at_zero_weight_is_the_run_without_it(tiny_scene_dir: Path, tmp_path: Path) -> None:
    # V2G's own renders (a pair that cannot start at the pseudo frame renders its source: the forward-motion rule
    # leaves the tiny scene's axial frames without pairs), draws and gates must leave no trace in training: with
    # lambda 0 the run is bitwise the one without V2G
    scene, train, test = _scene(tiny_scene_dir)
    finals = []
    for name, use_v2g in (("zero", True), ("off", False)):
        run = CoRefinement(
            scene,
            train,
            tiny_config(use_v2g=use_v2g),
            make_renderer("cpu"),
            RenderedAsRestored(),
            tmp_path / name,
            progress=False,
            v2g_config=v2g.V2GConfig(lambda_v2g=0.0, axial_extent=1.0, seed=tiny_config().seed)
            if use_v2g
            else None,
        )
        run.run()
        finals.append(run)
    zero, off = finals
    steps = [r["v2g"] for r in _log(tmp_path / "zero") if "v2g" in r]
    assert steps and not all(r["reused_render"] for r in steps)  # the extra renders did happen
    # ... exactly where no drawn pair ever starts at the pseudo frame (an axial frame)
    assert all(r["reused_render"] == (r["pair"][:2] == r["pseudo_frame"]) for r in steps)
    sources = {tuple(r["pair"][:2]) for r in steps}
    assert all(tuple(r["pseudo_frame"]) not in sources for r in steps if not r["reused_render"])
    for k, p in zero.trainer.model.params.items():
        assert torch.equal(p.detach(), off.trainer.model.params[k].detach()), k


def test_the_sky_starts_grey_where_the_training_views_look_and_at_the_background_elsewhere(
    tiny_scene_dir: Path, tmp_path: Path
) -> None:
    run = _make(tiny_scene_dir, tmp_path / "fresh", sky=True, sky_size=(8, 16), background=(0.1, 0.2, 0.3))
    sky = run.trainer.sky
    assert sky is not None
    seen = sky.seen_texels(run.train_K, run.train_w2c, run.width, run.height)
    assert 0 < int(seen.sum()) < seen.numel()  # the views see part of the upper hemisphere
    assert bool((sky.texture[:, seen] == 0.5).all())
    assert torch.equal(
        sky.texture[:, ~seen], torch.tensor([0.1, 0.2, 0.3])[:, None].expand(3, int((~seen).sum()))
    )


def test_a_run_with_the_sky_learns_it_checkpoints_it_and_resumes_to_the_same_result(
    tiny_scene_dir: Path, tmp_path: Path
) -> None:
    full = _make(tiny_scene_dir, tmp_path / "full", sky=True, sky_size=(4, 8))
    full.run()
    sky = full.trainer.sky
    assert sky is not None and not bool(
        (sky.texture == 0.5).all()
    )  # the map was fitted where the views see it
    assert "sky" in load_checkpoint(tmp_path / "full" / "checkpoint.pt")["trainer"]
    cut = tiny_config().loop.iterations_initial + 2
    _make(tiny_scene_dir, tmp_path / "cut", sky=True, sky_size=(4, 8)).run(stop_at=cut)
    resumed = _make(tiny_scene_dir, tmp_path / "cut", sky=True, sky_size=(4, 8))
    resumed.resume()
    resumed.run()
    assert resumed.trainer.sky is not None and torch.equal(resumed.trainer.sky.texture, sky.texture)
    for k, p in resumed.trainer.model.params.items():
        assert torch.equal(p.detach(), full.trainer.model.params[k].detach()), k
    with pytest.raises(ConfigError, match="written with another configuration"):
        _make(tiny_scene_dir, tmp_path / "full").resume()  # the same folder without the sky
