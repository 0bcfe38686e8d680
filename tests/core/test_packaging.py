from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
HEAVY = (
    "diffusers",
    "transformers",
    "gsplat",
    "cv2",
    "kornia",
    "skimage",
    "pycolmap",
    "accelerate",
    "v2g.adapters",
    "v2g.reference_pipelines",
    "torchvision",
)


def test_import_v2g_is_light():
    code = f"import sys, v2g; heavy = [m for m in {HEAVY!r} if m in sys.modules]; print(','.join(heavy))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd="/")
    assert out.stdout.strip() == ""


def test_version_has_one_source():
    import v2g
    from v2g._version import __version__

    assert v2g.__version__ == __version__
    assert f"## [{__version__}]" in (ROOT / "CHANGELOG.md").read_text()
    assert (ROOT / "v2g" / "py.typed").exists()


def test_public_names_exist():
    import v2g

    assert v2g.__all__ == sorted(v2g.__all__)
    missing = [n for n in v2g.__all__ if not hasattr(v2g, n)]
    assert missing == []


@pytest.mark.slow
def test_non_editable_install_into_a_fresh_target(tmp_path):
    """A built wheel installs the three folders into the ``v2g`` namespace and nothing at top level.

    The wheel goes into a target folder of its own; the test's own interpreter then imports it from there, with its
    dependencies (torch, ...) from this environment. No environment is borrowed from the machine's base Python, which on
    a fresh machine has none of them.
    """
    environ = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH",)}
    # from a copy, so the build leaves no egg-info or build/ folder in the working tree
    source = tmp_path / "src"
    shutil.copytree(
        ROOT,
        source,
        ignore=shutil.ignore_patterns(
            ".git", ".venv", "build", "*.egg-info", "__pycache__", ".hypothesis", ".pytest_cache", "runs"
        ),
    )
    wheels = tmp_path / "wheels"
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "--no-index",
            "-q",
            "-w",
            str(wheels),
            str(source),
        ],
        check=True,
        env=environ,
        cwd=tmp_path,
        capture_output=True,
    )
    wheel = next(wheels.glob("v2g-*.whl"))
    target = tmp_path / "site"
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "install",
            "--no-deps",
            "--no-index",
            "-q",
            "--target",
            str(target),
            str(wheel),
        ],
        check=True,
        env=environ,
        cwd=tmp_path,
        capture_output=True,
    )
    # the target first on sys.path: it shadows the editable install of the source tree
    code = (
        f"import sys; sys.path.insert(0, {str(target)!r}); "
        "import v2g, v2g.adapters, v2g.reference_pipelines, v2g.reference_pipelines.cli, pathlib; "
        "print(pathlib.Path(v2g.__file__).parent); print(pathlib.Path(v2g.adapters.__file__).parent)"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], check=True, capture_output=True, text=True, cwd=tmp_path, env=environ
    )
    location, adapters = (Path(line) for line in out.stdout.split())
    assert location == target / "v2g", location  # the installed copy, not the source tree
    assert adapters == target / "v2g" / "adapters", adapters
    assert (location / "reference_pipelines" / "__init__.py").exists()
    assert (location / "reference_pipelines" / "g2v" / "configs" / "deepspeed_zero2.json").exists()
    assert (location / "py.typed").exists()
    assert not (target / "adapters").exists()  # no top-level `adapters` package
    assert not (target / "reference_pipelines").exists()


def test_child_processes_ignore_a_v2g_folder_in_the_working_directory(tmp_path):
    """A folder named ``v2g`` in the working directory (a run folder, say) must not shadow the installed package."""
    from v2g.reference_pipelines.cli import child_command

    (tmp_path / "v2g").mkdir()
    out = subprocess.run(
        [*child_command(), "train", "--help"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        check=False,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    assert "--data" in out.stdout


def test_ci_runs_the_readme_test_command():
    readme = (ROOT / "README.md").read_text()
    commands = [
        line for line in readme.splitlines() if line.startswith("python -m venv") and "pytest" in line
    ]
    assert len(commands) == 1
    assert commands[0] in (ROOT / ".ci" / "run").read_text()
