"""``python -m v2g.adapters.launch``: the host's own ``__main__`` block runs in the host's folder, with the host's
arguments, while the adapter is installed; uninstalled afterwards."""

from __future__ import annotations

import sys
import textwrap
from pathlib import Path

import pytest
from v2g.adapters import launch

from v2g.errors import ConfigError

from .hosts import genfusion_like as gl

D = "adapters.hosts.genfusion_like"
TARGETS = {"outpaint_base": f"{D}:OutpaintBase", "regset": f"{D}:RegSet"}

TRAIN = textwrap.dedent("""
    import os
    import sys

    from adapters.hosts import genfusion_like as _gl

    TrainManager = _gl.TrainManager
    render = _gl.render
    SEEN = {}


    def config_args():
        return sys.argv[1:]


    if __name__ == "__main__":
        args = config_args()
        SEEN.update(args=args, cwd=os.getcwd(),
                    train=getattr(vars(TrainManager)["train"], "__v2g_adapter_patch__", False),
                    add_trainset=getattr(vars(_gl.OutpaintBase)["add_trainset"], "__v2g_adapter_patch__", False),
                    render=getattr(render, "__v2g_adapter_patch__", False))
        if "--fail" in args:
            raise RuntimeError("host failed")
""")


@pytest.fixture
def host(tmp_path: Path) -> Path:
    folder = tmp_path / "GenFusion" / "Reconstruction"
    folder.mkdir(parents=True)
    (folder / "train.py").write_text(TRAIN)
    yield tmp_path / "GenFusion"
    sys.modules.pop("train", None)


def test_runs_the_hosts_main_block_with_the_adapter_installed(host: Path) -> None:
    before = dict(vars(gl.TrainManager)), dict(vars(gl.OutpaintBase))
    cwd, argv = Path.cwd(), list(sys.argv)
    adapter = launch.launch(
        "genfusion", ["-s", "scene", "--repair"], host_dir=host, targets=TARGETS, start_iteration=7
    )
    seen = sys.modules["train"].SEEN
    assert seen["args"] == ["-s", "scene", "--repair"] and Path(seen["cwd"]) == host / "Reconstruction"
    assert seen["train"] and seen["add_trainset"] and seen["render"]
    assert not adapter.installed and adapter.active_start == 7
    assert (dict(vars(gl.TrainManager)), dict(vars(gl.OutpaintBase))) == before
    assert Path.cwd() == cwd and sys.argv == argv


def test_uninstalls_when_the_host_raises(host: Path) -> None:
    before = dict(vars(gl.TrainManager))
    with pytest.raises(RuntimeError, match="host failed"):
        launch.launch("genfusion", ["--fail"], host_dir=host, targets=TARGETS)
    assert dict(vars(gl.TrainManager)) == before


def test_errors(tmp_path: Path, host: Path) -> None:
    with pytest.raises(ConfigError, match="no train.py in"):
        launch.launch("genfusion", [], host_dir=tmp_path / "nothing")
    with pytest.raises(ConfigError, match="unknown kind"):
        launch.launch("difix", [], host_dir=host)
    (tmp_path / "lib").mkdir()
    (tmp_path / "lib" / "train.py").write_text("x = 1\n")
    with pytest.raises(ConfigError, match="expected one `if __name__"):
        launch.run_main_block(
            type("M", (), {"__file__": str(tmp_path / "lib" / "train.py"), "__name__": "t"})
        )
    assert launch.main(["genfusion", "--host-dir", str(tmp_path / "nothing"), "--", "-s", "x"]) == 2
