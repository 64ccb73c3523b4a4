"""An unusable LLVM gets a clear error before the first kernel (which would abort the process)."""

import glob
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
OLD_LLVM = sorted(glob.glob("/usr/lib/*/libLLVM-1[56].so*") + glob.glob("/usr/lib/llvm-1[56]/lib/libLLVM*.so*"))


@pytest.mark.slow  # subprocesses with another libLLVM
@pytest.mark.skipif(not OLD_LLVM, reason="no libLLVM 15 or 16 on this machine to load instead")
@pytest.mark.parametrize("command", [
    ["compare", "monitor/data/cornell-1024spp.exr", "monitor/data/cornell-16spp.exr"],
    ["render", "--resolution", "16", "--out", "{tmp}"],
])
def test_old_llvm_is_refused_with_one_line(command, tmp_path):
    env = {**os.environ, "PYTHONPATH": str(ROOT), "DRJIT_LIBLLVM_PATH": OLD_LLVM[0], "MONITOR_BACKEND": "llvm"}
    args = [a.format(tmp=tmp_path / "out") for a in command]
    p = subprocess.run([sys.executable, "-m", "monitor.cli", *args], cwd=ROOT, env=env,
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1
    assert "cannot compile its kernels (needs >= 17)" in lines[0] and "libllvm19" in lines[0]
    assert not (tmp_path / "out" / "checkpoint.npz").exists()


def test_llvm_error_names_the_version_and_the_fix(monkeypatch):
    import drjit as dr

    from monitor import backend

    monkeypatch.setattr(dr.detail, "llvm_version", lambda: (16, 0, 6))
    msg = backend.llvm_error()
    assert msg.startswith("Dr.Jit loaded libLLVM 16.0.6, which cannot compile its kernels")
    monkeypatch.setattr(dr.detail, "llvm_version", lambda: (0, 0, 0))
    assert "found no libLLVM" in backend.llvm_error()
