"""The notebooks in notebooks/ run top to bottom, at reduced size, with their figures inline.

Each notebook reads its sizes from ``MONITOR_NB_*`` environment variables (full-size
defaults) and ends with a cell of assertions on its results; here each is executed with
nbclient in a fresh ``python3`` kernel of this interpreter, with small sizes set in the
environment the kernel inherits, and must finish without an error, show its figures
(``image/png`` outputs), write its files into the temporary folder it ran in, and reach
its final "all checks passed".
"""

import json
import os
import sys
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient
from PIL import Image

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = ROOT / "notebooks"

#: Per notebook: the reduced sizes, the fewest inline figures, and files it must write.
CASES = {
    "amb_diff_mc.ipynb": {
        "env": {"MONITOR_NB_RESOLUTION": "32", "MONITOR_NB_SPP_MC": "8", "MONITOR_NB_SPP_REFERENCE": "64",
                "MONITOR_NB_SPP_OTHER": "64", "MONITOR_NB_SEEDS": "2"},
        "figures": 5,
        "files": ["amb_diff_mc/fig7_mc.png", "amb_diff_mc/fig8_diff_mc.png", "amb_diff_mc/fig11_amb_mc.png",
                  "amb_diff_mc/report.md"],
        "sized": "amb_diff_mc/fig8_amb_mc.png",
    },
    "library_hook.ipynb": {
        "env": {"MONITOR_NB_RESOLUTION": "32", "MONITOR_NB_SPP_REFERENCE": "512"},
        "figures": 5,
        "files": ["library_hook/noise_convergence.png", "library_hook/mitsuba_convergence.png"],
        "sized": None,
    },
    "scene_suite.ipynb": {
        "env": {"MONITOR_NB_RESOLUTION": "24", "MONITOR_NB_SEEDS": "1", "MONITOR_NB_SCENES": "sky,textures",
                "MONITOR_NB_MAX_SPP": "48", "MONITOR_NB_SPP_REFERENCE": "96", "MONITOR_NB_FIXED_SPP": "16",
                "MONITOR_NB_WORKERS": "1"},
        "figures": 3,
        "files": ["scene_suite/report.md", "scene_suite/distance-sky.png", "scene_suite/stops-textures.png",
                  "scene_suite/runs.jsonl", "cache/monitor/references"],
        "sized": None,
    },
    "stopping_study.ipynb": {
        "env": {"MONITOR_NB_RESOLUTION": "32", "MONITOR_NB_SEEDS": "2", "MONITOR_NB_MAX_SPP": "256",
                "MONITOR_NB_SPP_REFERENCE": "512", "MONITOR_NB_WORKERS": "1"},
        "figures": 5,
        "files": ["stopping_study/traces.png", "stopping_study/stop_vs_oracle.png", "stopping_study/runs.jsonl",
                  "stopping_study/report.md"],
        "sized": None,
    },
}


def _kernelspec(folder: Path) -> Path:
    """A ``python3`` kernelspec running this interpreter, found before any other on JUPYTER_PATH."""
    spec = folder / "kernels" / "python3"
    spec.mkdir(parents=True)
    (spec / "kernel.json").write_text(json.dumps({
        "argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
        "display_name": "Python 3 (monitor tests)", "language": "python",
    }))
    return folder


def _outputs(nb, kind):
    return [o for c in nb.cells if c.cell_type == "code" for o in c.outputs if o.output_type == kind]


def test_every_notebook_is_executed_here():
    assert sorted(p.name for p in NOTEBOOKS.glob("*.ipynb")) == sorted(CASES)


@pytest.mark.parametrize("name", sorted(CASES))
def test_committed_notebook_is_clean(name):
    """Outputs cleared; it says what it shows first; its sizes come from the environment."""
    nb = nbformat.read(NOTEBOOKS / name, as_version=4)
    nbformat.validate(nb)
    assert nb.cells[0].cell_type == "markdown" and nb.cells[0].source.startswith("# ")
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert all(not c.outputs and c.execution_count is None for c in code), f"clear the outputs of {name}"
    for variable in CASES[name]["env"]:
        assert f'os.environ.get("{variable}"' in code[0].source, (name, variable)
    assert "assert" in code[-1].source


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(CASES))
def test_notebook_runs(name, tmp_path, monkeypatch):
    case = CASES[name]
    for variable, value in case["env"].items():
        monkeypatch.setenv(variable, value)
    monkeypatch.setenv("MONITOR_NB_OUT", str(tmp_path))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))  # the scene suite's reference cache
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])]))
    monkeypatch.setenv("JUPYTER_PATH", str(_kernelspec(tmp_path / "jupyter")))
    nb = nbformat.read(NOTEBOOKS / name, as_version=4)
    NotebookClient(nb, timeout=600, startup_timeout=120, kernel_name="python3",
                   resources={"metadata": {"path": str(tmp_path)}}).execute()

    assert not _outputs(nb, "error")
    figures = [o for kind in ("display_data", "execute_result") for o in _outputs(nb, kind)
               if "image/png" in o.get("data", {})]
    assert len(figures) >= case["figures"], f"{name} showed {len(figures)} figures"
    last = [o.text for o in nb.cells[-1].outputs if o.output_type == "stream"]
    assert any("all checks passed" in t for t in last), last
    for f in case["files"]:
        assert (tmp_path / f).stat().st_size > 0, f
    if case["sized"]:  # the kernel saw the reduced size
        assert Image.open(tmp_path / case["sized"]).size == (32, 32)
