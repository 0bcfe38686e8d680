"""``v2g check-host`` on the host doubles: every patch point found, a clip per mode with the host's camera to 1e-3 px,
exact uninstall, the cache size; a drifted fork fails with the install() argument to pass; the stubbing importer."""

from __future__ import annotations

import sys
import textwrap
from pathlib import Path

import pytest
import torch
from v2g.adapters import check_host as ch
from v2g.adapters.host_import import host_modules, import_host_module, is_stub

import v2g
from v2g.errors import ConfigError

from .hosts import genfusion_like as gl
from .hosts import gsfixer_like as gx
from .hosts import guidedvd_like as gv

TESTS = Path(__file__).resolve().parents[1]  # the folder the doubles import from ("adapters.hosts...")
HOSTS_DIR = Path(gl.__file__).resolve().parent
D = "adapters.hosts"
GENFUSION = {
    "train_module": f"{D}.genfusion_like",
    "trainer": f"{D}.genfusion_like:TrainManager",
    "train_method": f"{D}.genfusion_like:TrainManager.train",
    "render": f"{D}.genfusion_like:render",
    "outpaint_base": f"{D}.genfusion_like:OutpaintBase",
    "regset": f"{D}.genfusion_like:RegSet",
    "camera_info": f"{D}.other_cameras:CameraInfo",
    "host_camera": f"{D}.genfusion_like:SampleCamera",
}
GSFIXER = {
    **{k: v.replace("genfusion_like", "gsfixer_like") for k, v in GENFUSION.items()},
    "camera_info": f"{D}.other_cameras:CameraInfo",
    "train_method": f"{D}.gsfixer_like:TrainManager.train",
}
GUIDEDVD = {
    "train_module": f"{D}.guidedvd_like",
    "training": f"{D}.guidedvd_like:training",
    "render": f"{D}.guidedvd_like:render",
    "wrapper_cls": f"{D}.guidedvd_like:ViewCrafterWrapper",
    "host_camera": f"{D}.guidedvd_like:PseudoCamera",
    "camera_info": f"{D}.guidedvd_like:TrainCameraInfo",
}
TARGETS = {"genfusion": GENFUSION, "gsfixer": GSFIXER, "guidedvd": GUIDEDVD}
SCALE = 0.05  # frames of a few dozen pixels: the checks do not depend on the size


def run(kind: str, **targets: str) -> ch.Report:
    return ch.check_host(kind, TESTS, targets={**TARGETS[kind], **targets}, scale=SCALE, code_root=HOSTS_DIR)


def rows(report: ch.Report, prefix: str) -> list[ch.Row]:
    return [r for r in report.rows if r.check.startswith(prefix)]


@pytest.mark.parametrize("kind", ["genfusion", "gsfixer", "guidedvd"])
def test_doubles_pass(kind: str) -> None:
    before = {
        k: dict(vars(o))
        for k, o in [
            ("gl", gl.OutpaintBase),
            ("gr", gl.OutpaintRotation),
            ("gx", gx.OutpaintBase),
            ("gv", gv.ViewCrafterWrapper),
        ]
    }
    report = run(kind)
    assert report.ok, report.table()
    assert all(r.status == "ok" for r in rows(report, "patch point"))
    start = "start_sample_pseudo" if kind == "guidedvd" else "start_diffusion_iter"
    assert (
        rows(report, "V2G start")[0].status == "ok" and f"args.{start}" in rows(report, "V2G start")[0].detail
    )
    clips = rows(report, "mode") if kind != "guidedvd" else rows(report, "trajectory")
    clips = [r for r in clips if "clip reaches V2G" in r.check]
    expected = {"genfusion": 2, "gsfixer": 1, "guidedvd": 1}[
        kind
    ]  # genfusion: sparse + rotation (own add_trainset)
    assert len(clips) == expected and all(r.status == "ok" for r in clips)
    assert rows(report, "uninstall exact")[0].status == "ok"
    memory = rows(report, "teacher cache per clip")[0].detail
    pairs = {"genfusion": 2 * (15 + 14), "gsfixer": 2 * (48 + 47 - 2), "guidedvd": 2 * (24 + 23)}[kind]
    assert f"({pairs} directed pairs" in memory
    after = {
        k: dict(vars(o))
        for k, o in [
            ("gl", gl.OutpaintBase),
            ("gr", gl.OutpaintRotation),
            ("gx", gx.OutpaintBase),
            ("gv", gv.ViewCrafterWrapper),
        ]
    }
    assert (
        all(after[k][n] is before[k][n] for k in before for n in before[k]) and after.keys() == before.keys()
    )


def test_genfusion_rotation_is_a_mode_with_its_own_capture() -> None:
    report = run("genfusion")
    capture = rows(report, "capture points")[0].detail
    assert "OutpaintBase.add_trainset" in capture and "OutpaintRotation.add_trainset" in capture
    assert "OutpaintRotation" in " ".join(r.check for r in report.rows if r.status == "ok")


def test_cache_size_matches_its_formula() -> None:
    """2 bytes x 2 (fp16 flow) + 1 byte (confidence code) per pixel and directed pair, plus the clip's frames as uint8
    when the trust gate (arbitration) keeps them."""
    report = run("gsfixer")
    h, w = ch._scaled(ch.HOSTS["gsfixer"].frame_size, SCALE)
    frames = 49 * 3 * h * w if v2g.V2GConfig().arbitration_margin is not None else 0
    expected = (2 * (48 + 47 - 2) * h * w * 5 + frames) / 1e6
    assert f"{expected:.1f} MB CPU (186 directed pairs" in rows(report, "teacher cache per clip")[0].detail


def test_drifted_fork_fails_and_names_the_install_argument(capsys: pytest.CaptureFixture[str]) -> None:
    # a fork that renamed its store class, and whose training method no longer calls .backward() itself
    code = ch.main(
        [
            "check-host",
            "genfusion",
            str(TESTS),
            "--scale",
            str(SCALE),
            *[
                f"--target={k}={v}"
                for k, v in {**GENFUSION, "regset": f"{D}.genfusion_like:PseudoViewStore"}.items()
            ],
        ]
    )
    out = capsys.readouterr().out
    assert code == 1
    assert (
        "| patch point regset | FAIL |" in out
        and "pass to install() (or to the check): regset=<the class with clear()>" in out
    )
    report = run("genfusion", train_method=f"{D}.genfusion_like:TrainManager.run_with_repair")
    loss = rows(report, "loss hook")[0]
    assert loss.status == "FAIL" and "0x" in loss.detail and "manual patch" in loss.hint


def test_bad_arguments() -> None:
    with pytest.raises(ConfigError, match="unknown kind 'nerfstudio'"):
        ch.check_host("nerfstudio", TESTS)
    with pytest.raises(ConfigError, match="is not a folder"):
        ch.check_host("genfusion", TESTS / "missing")
    with pytest.raises(ConfigError, match="scale"):
        ch.check_host("genfusion", TESTS, scale=0)
    assert ch.main(["check-host", "genfusion", str(TESTS / "missing")]) == 2


def test_arity_bug_of_a_mode_is_a_note() -> None:
    class Base:
        def add_trainset(self, novel_views, repaired_rgb):  # GSFixer's base: two arguments
            pass

    class Crop(Base):
        def run(self, i):
            self.add_trainset([], None, None, 0)  # GenFusion's call: four

    bugs = ch._arity_bugs(Crop, "run")
    assert len(bugs) == 1 and "calls add_trainset with 4 arguments" in bugs[0]


def test_host_import_stubs_missing_modules_only_in_host_code(tmp_path: Path) -> None:
    (tmp_path / "pkg").mkdir()
    (tmp_path / "pkg" / "__init__.py").write_text("")
    (tmp_path / "pkg" / "train.py").write_text(
        textwrap.dedent("""
        import torch
        import not_installed_ext_xyz
        from not_installed_lib_xyz.sub import Thing
        from compiled_ext_xyz import Rasterizer

        class Model(Thing):
            pass

        @not_installed_ext_xyz.decorate
        def f():
            return 1

        def render():
            return Rasterizer()(1, 2)
    """)
    )
    before = set(sys.modules)
    with host_modules(tmp_path, stub=("compiled_ext_xyz",)) as state:
        train = import_host_module(state, "pkg.train")
        assert is_stub(train.not_installed_ext_xyz) and issubclass(train.Model, train.Thing)
        assert is_stub(train.render()) and list(train.render()) == []
        assert {"not_installed_ext_xyz", "not_installed_lib_xyz", "compiled_ext_xyz"} <= {
            s.split(".")[0] for s in state.stubbed
        }
        with pytest.raises(ModuleNotFoundError):  # an import made outside the host's code is left alone
            exec(compile("import not_installed_elsewhere_xyz", "/elsewhere/lib.py", "exec"), {})  # noqa: S102
    assert "pkg.train" not in sys.modules and not any(m.startswith("not_installed") for m in sys.modules)
    assert set(sys.modules) - before <= {
        m for m in sys.modules if not m.startswith(("pkg", "not_", "compiled"))
    }
    assert torch.Tensor.cuda is vars(torch._C.TensorBase)["cuda"] or "cuda" not in vars(torch.Tensor)
