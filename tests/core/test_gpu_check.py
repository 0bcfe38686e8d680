"""The prepared GPU check runs in its CPU smoke mode (reduced sizes), so the script stays working between GPU runs."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_gpu_check_cpu_smoke_prints_the_table():
    done = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "gpu_check.py"), "--device", "cpu", "--threads", "1"],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=ROOT,
        check=False,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    table = [line for line in done.stdout.splitlines() if line.startswith("| ")]
    checks = {line.split("|")[1].strip(): line.split("|")[2].strip() for line in table[1:]}
    assert "V2G update 48x72 (from given depths, fwd + bwd)" in checks
    assert checks["device-to-host syncs per step"].startswith("sync=True: 1, sync=False: 0")
    exact, fp32 = checks["autocast bf16: loss at the rendered depth"].split(" (fp32 ")
    assert float(exact) < 1e-4 and float(exact) == pytest.approx(float(fp32.rstrip(")")), rel=1e-5)
    assert checks["renderer: CPU vs gsplat"].startswith("skipped")
    assert any(name.startswith("step ratio with V2G") for name in checks)
