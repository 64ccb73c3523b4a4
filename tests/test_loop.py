"""The perceptual render loop end to end: outputs, resume after SIGKILL, Ctrl-C, bad input."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from monitor.cli import main
from monitor.io import read_exr
from monitor.loop import RenderSettings, render_until_converged
from monitor.render import load_checkpoint

pytestmark = pytest.mark.usefixtures("jit_backend")
ROOT = Path(__file__).resolve().parents[1]
# Never converges (threshold far below the noise), so the run length is max_spp / pass_spp.
LONG = ["--resolution", "32", "--pass-spp", "2", "--max-spp", "24", "--threshold", "0.01", "--seed", "3"]


# A job run without job control (CI) hands its children SIGINT ignored, and Python keeps an
# ignored SIGINT ignored; the child starts as from a terminal (not preexec_fn: the test
# process has Dr.Jit's threads). faulthandler: a SIGABRT sent to a stuck child prints its stacks.
_AS_FROM_A_TERMINAL = ("import runpy, signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
                       "sys.argv[0] = 'monitor'; runpy.run_module('monitor.cli', run_name='__main__')")


def _cli(*args, **kw):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.Popen([sys.executable, "-X", "faulthandler", "-c", _AS_FROM_A_TERMINAL, *args], env=env,
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def _wait(p, timeout):
    """``p``'s exit status and stderr; the pipes are read, so a full one cannot stall the child."""
    try:
        _, err = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        p.send_signal(signal.SIGABRT)  # faulthandler prints every thread's stack
        pytest.fail(f"monitor {' '.join(p.args[4:])} did not end in {timeout} s:\n" + p.communicate()[1][-4000:])
    return p.returncode, err


def _decisions(log):
    return [(r["pass_index"], r["stop"], r["reason"], r["spp"], r["distance"], r["next_budget"]) for r in log["records"]]


#: A short render that never converges: four passes to max_spp.
SHORT = dict(resolution=32, pass_spp=4, max_spp=16, threshold=0.01, seed=1)


@pytest.fixture(scope="module")
def short_render(tmp_path_factory):
    """``(result, out_dir)`` of one :data:`SHORT` render, shared by the tests that read it."""
    out = tmp_path_factory.mktemp("short")
    return render_until_converged(out_dir=out, **SHORT), out


def test_render_writes_outputs(short_render):
    res, tmp_path = short_render
    assert res.final["stop"] and res.final["reason"] == "max_spp"
    exr = read_exr(tmp_path / "render.exr")
    assert exr.rgb.shape == (32, 32, 3)
    assert set(exr.channels) >= {"shape_id", "spp"}
    assert exr.channels["spp"].mean() == pytest.approx(16.0)
    assert exr.fov_x == pytest.approx(39.3077, rel=1e-5) and exr.white_luminance > 0
    log = json.loads((tmp_path / "log.json").read_text())
    assert len(log["records"]) == 4 and log["settings"]["seed"] == 1
    for name in ("render.png", "distance.png", "convergence.png", "spp.png", "summary.png"):
        assert (tmp_path / name).stat().st_size > 0


def test_metric_options_reach_the_monitor(short_render, tmp_path):
    mean, _ = short_render
    median = render_until_converged(out_dir=tmp_path, **SHORT, pool="median")
    assert json.loads((tmp_path / "log.json").read_text())["settings"]["pool"] == "median"
    assert [r["distance"] for r in median.records] != [r["distance"] for r in mean.records]
    with pytest.raises(ValueError, match="pool must be one of mean, median"):
        RenderSettings(pool="max")


def test_adaptive_budget_is_spent_where_distance_is_high(tmp_path):
    res = render_until_converged(out_dir=tmp_path, resolution=48, pass_spp=4, max_spp=32, threshold=0.01, seed=2)
    count = res.count.astype(float)
    assert count.mean() == pytest.approx(32.0, abs=0.5)
    assert count.min() >= 4  # the first pass is uniform; the floor keeps every pixel sampled
    m = res.distance_map
    high, low = m >= np.quantile(m, 0.75), m <= np.quantile(m, 0.25)
    assert count[high].mean() > 1.1 * count[low].mean()


def test_same_seed_same_decisions(short_render, tmp_path):
    a, _ = short_render
    b = render_until_converged(out_dir=tmp_path, **SHORT)
    assert [r["distance"] for r in a.records] == [r["distance"] for r in b.records]
    assert np.array_equal(a.image, b.image)


def test_resume_after_sigkill_reproduces_uninterrupted_run(tmp_path):
    # 32 passes: a kill after the third checkpoint lands well before the end.
    longer = [*LONG[:4], "--max-spp", "64", *LONG[6:]]
    whole = _cli("render", *longer, "--out", str(tmp_path / "whole"), "--quiet")
    rc, err = _wait(whole, 300)
    assert rc == 0, err
    killed = _cli("render", *longer, "--out", str(tmp_path / "cut"), "--quiet")
    ckpt = tmp_path / "cut" / "checkpoint.npz"
    deadline = time.time() + 240
    while time.time() < deadline:
        if ckpt.exists():
            try:
                if len(load_checkpoint(ckpt)[1]["records"]) >= 3:
                    break
            except ValueError:
                pass
        time.sleep(0.05)
    killed.send_signal(signal.SIGKILL)
    killed.wait()
    done = len(load_checkpoint(ckpt)[1]["records"])
    assert 3 <= done < 32, "the render was not cut mid-way"
    resumed = _cli("render", "--resume", str(tmp_path / "cut"), "--quiet")
    rc, err = _wait(resumed, 300)
    assert rc == 0, err
    a = json.loads((tmp_path / "whole" / "log.json").read_text())
    b = json.loads((tmp_path / "cut" / "log.json").read_text())
    assert _decisions(a) == _decisions(b)
    assert np.array_equal(read_exr(tmp_path / "whole" / "render.exr").rgb, read_exr(tmp_path / "cut" / "render.exr").rgb)


def test_ctrl_c_leaves_a_valid_checkpoint(tmp_path):
    # A render that cannot finish before the signal arrives (max-spp far away).
    endless = [*LONG[:4], "--max-spp", "100000", *LONG[6:]]
    p = _cli("render", *endless, "--out", str(tmp_path / "r"), "--quiet")
    ckpt = tmp_path / "r" / "checkpoint.npz"
    deadline = time.time() + 240
    while not ckpt.exists() and time.time() < deadline:
        time.sleep(0.05)
    p.send_signal(signal.SIGINT)
    rc, err = _wait(p, 120)
    assert rc == 130, err
    assert "monitor render --resume" in err
    state, extra = load_checkpoint(ckpt)
    assert extra["records"] and state["pass_index"] == len(extra["records"])


def test_ctrl_c_is_held_until_the_pass_is_checkpointed(tmp_path):
    after_signal = []

    def progress(record):
        if record["pass_index"] == 1:
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.05)  # an undeferred interrupt would be raised here
            after_signal.append(record["pass_index"])

    previous = signal.signal(signal.SIGINT, signal.default_int_handler)  # as Python sets it up in a terminal
    try:
        with pytest.raises(KeyboardInterrupt):
            render_until_converged(out_dir=tmp_path, resolution=16, pass_spp=2, max_spp=64, threshold=0.01, seed=1, progress=progress)
        assert after_signal == [1]
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    finally:
        signal.signal(signal.SIGINT, previous)
    state, extra = load_checkpoint(tmp_path / "checkpoint.npz")
    assert state["pass_index"] == len(extra["records"]) == 2


@pytest.mark.parametrize(
    "args,match",
    [
        (["render", "/no/such/scene.xml"], "does not exist"),
        (["render", "--resolution", "100000"], r"resolution must lie in \[8, 16384\]"),
        (["render", "--resolution", "16000", "--pass-spp", "32"], "over Mitsuba's 2\\*\\*32 wavefront limit"),
        (["render", "--policy", "reference"], "give a reference image"),
        (["render", "--policy", "reference", "--reference", "monitor/data/cornell-16spp.exr", "--resolution", "32"],
         "is 128x128 but the render is 32x32"),
        (["render", "--resume", "/no/such/dir"], "does not exist"),
    ],
)
def test_render_bad_input(args, match, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(ROOT)
    rc = main([*args, "--out", str(tmp_path / "o")] if "--resume" not in args else args)
    err = capsys.readouterr().err
    assert rc == 2
    assert len(err.strip().splitlines()) == 1
    import re

    assert re.search(match, err), err


def test_scene_without_emitter_is_refused(tmp_path, capsys):
    scene = tmp_path / "dark.xml"
    scene.write_text(
        '<scene version="3.0.0"><sensor type="perspective"><film type="hdrfilm">'
        '<integer name="width" value="16"/><integer name="height" value="16"/></film></sensor>'
        '<shape type="sphere"/></scene>'
    )
    assert main(["render", str(scene), "--out", str(tmp_path / "o")]) == 2
    assert "emitter" in capsys.readouterr().err
