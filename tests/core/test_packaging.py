from __future__ import annotations

import os
import shutil
import subprocess
import sys
import venv
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
HEAVY = ("diffusers", "transformers", "gsplat", "cv2", "kornia", "skimage", "pycolmap", "accelerate",
         "v2g.adapters", "v2g.reference_pipelines", "torchvision")


def test_import_v2g_is_light():
    code = ("import sys, v2g; heavy = [m for m in %r if m in sys.modules]; print(','.join(heavy))" % (HEAVY,))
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
def test_non_editable_install_into_a_fresh_venv(tmp_path):
    environ = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH",)}
    # build a wheel from the source tree (offline, with this interpreter's setuptools), then install it alone into a
    # fresh venv that sees torch and the other requirements through the system site
    # (from a copy, so the build leaves no egg-info or build/ folder in the working tree)
    source = tmp_path / "src"
    shutil.copytree(ROOT, source, ignore=shutil.ignore_patterns(".git", ".venv", "build", "*.egg-info", "__pycache__",
                                                                 ".hypothesis", ".pytest_cache", "runs"))
    wheels = tmp_path / "wheels"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--no-index", "-q",
                    "-w", str(wheels), str(source)], check=True, env=environ, cwd=tmp_path, capture_output=True)
    wheel = next(wheels.glob("v2g-*.whl"))
    env_dir = tmp_path / "venv"
    venv.create(env_dir, system_site_packages=True, with_pip=True)
    python = env_dir / "bin" / "python"
    subprocess.run([str(python), "-m", "pip", "install", "--no-deps", "--no-index", "-q", str(wheel)], check=True,
                   env=environ, cwd=tmp_path, capture_output=True)
    code = ("import v2g, v2g.adapters, v2g.reference_pipelines, pathlib; "
            "print(pathlib.Path(v2g.__file__).parent)")
    out = subprocess.run([str(python), "-I", "-c", code], check=True, capture_output=True, text=True,
                         cwd=tmp_path, env=environ)
    location = Path(out.stdout.strip())
    assert location.is_relative_to(env_dir), location  # the installed copy, not the source tree
    assert (location / "adapters" / "__init__.py").exists()
    assert (location / "reference_pipelines" / "__init__.py").exists()
    assert (location / "py.typed").exists()
    assert not (location.parent / "adapters").exists()  # no top-level `adapters` package


def test_ci_runs_the_readme_test_command():
    readme = (ROOT / "README.md").read_text()
    commands = [line for line in readme.splitlines() if line.startswith("python -m venv") and "pytest" in line]
    assert len(commands) == 1
    assert commands[0] in (ROOT / ".ci" / "run").read_text()
