"""The standard 3DGS PLY: header layout, values as viewers read them, round trip."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from v2g.reference_pipelines.gs.gaussians import GaussianModel
from v2g.reference_pipelines.gs.ply import ply_property_names, read_ply, write_ply

from v2g.errors import ShapeError


def _model(sh_degree: int = 3, n: int = 7) -> GaussianModel:
    g = torch.Generator().manual_seed(0)
    k = (sh_degree + 1) ** 2
    params = {
        "means": torch.randn(n, 3, generator=g),
        "scales": torch.randn(n, 3, generator=g),
        "quats": torch.randn(n, 4, generator=g),
        "opacities": torch.randn(n, generator=g),
        "sh0": torch.randn(n, 1, 3, generator=g),
        "shN": torch.randn(n, k - 1, 3, generator=g),
    }
    return GaussianModel(params, sh_degree=sh_degree)


def _parse(path: Path) -> tuple[list[str], np.ndarray]:
    """An independent minimal reader: header lines, then float32 rows."""
    raw = path.read_bytes()
    end = raw.index(b"end_header\n") + len(b"end_header\n")
    header = raw[:end].decode("ascii").splitlines()
    n = int(header[2].split()[2])
    names = [h.split()[2] for h in header if h.startswith("property float ")]
    return header, np.frombuffer(raw[end:], dtype="<f4").reshape(n, len(names))


def test_header_and_values_in_the_3dgs_layout(tmp_path: Path) -> None:
    model = _model()
    write_ply(tmp_path / "point_cloud.ply", model)
    header, rows = _parse(tmp_path / "point_cloud.ply")
    assert header[:3] == ["ply", "format binary_little_endian 1.0", "element vertex 7"]
    names = [h.split()[2] for h in header[3:-1]]
    assert names[:9] == ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
    assert names[9:54] == [f"f_rest_{i}" for i in range(45)]
    assert names[54:] == ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]
    assert header[-1] == "end_header" and names == ply_property_names(3)
    p = {k: v.detach().numpy() for k, v in model.params.items()}
    np.testing.assert_array_equal(rows[:, :3], p["means"])
    np.testing.assert_array_equal(rows[:, 3:6], 0.0)
    np.testing.assert_array_equal(rows[:, 6:9], p["sh0"][:, 0])
    # f_rest is channel-major: the 15 coefficients of R, then G, then B
    np.testing.assert_array_equal(rows[:, 9:24], p["shN"][:, :, 0])
    np.testing.assert_array_equal(rows[:, 39:54], p["shN"][:, :, 2])
    np.testing.assert_array_equal(rows[:, 54], p["opacities"])  # logit, as viewers expect
    np.testing.assert_array_equal(rows[:, 55:58], p["scales"])  # log scale
    np.testing.assert_array_equal(rows[:, 58:62], p["quats"])


@pytest.mark.parametrize("sh_degree", [0, 1, 3])
def test_round_trip(tmp_path: Path, sh_degree: int) -> None:
    model = _model(sh_degree)
    write_ply(tmp_path / "a.ply", model)
    back = read_ply(tmp_path / "a.ply")
    assert back.sh_degree == sh_degree
    for k, v in model.params.items():
        torch.testing.assert_close(back.params[k], v.detach(), rtol=0, atol=0)
    assert not list(tmp_path.glob(".*tmp"))  # the atomic write left no temporary file


def test_bad_files(tmp_path: Path) -> None:
    (tmp_path / "x.ply").write_bytes(b"hello")
    with pytest.raises(ShapeError, match="is not a PLY file"):
        read_ply(tmp_path / "x.ply")
    (tmp_path / "y.ply").write_bytes(b"ply\nformat ascii 1.0\nelement vertex 0\nend_header\n")
    with pytest.raises(ShapeError, match="expected 'format binary_little_endian 1.0'"):
        read_ply(tmp_path / "y.ply")
    (tmp_path / "z.ply").write_bytes(
        b"ply\nformat binary_little_endian 1.0\nelement vertex 0\nproperty float x\nend_header\n"
    )
    with pytest.raises(ShapeError, match="not the 3DGS layout"):
        read_ply(tmp_path / "z.ply")
