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

from monitor.allocation import pass_mean
from monitor.cli import main
from monitor.io import read_exr
from monitor.loop import Interrupted, RenderSettings, ResumeRefused, render_until_converged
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
    # passes of 1, 2 and 4 spp, each at most a quarter of the spp so far (options.PASS_GROWTH), up to half
    # of it while the estimate is far above the threshold (0.01 here), ending at max_spp
    spp = [0.0] + [r["spp"] for r in log["records"]]
    assert spp[1:] == [1, 2, 3, 4, 6, 8, 12, 16]
    ratios = [None] + [None if r["distance"] is None else r["distance"] / SHORT["threshold"] for r in log["records"]]
    assert all(b - a == pass_mean(a, 4, 16, ratio=q) for a, b, q in zip(spp, spp[1:], ratios))
    assert log["settings"]["seed"] == 1
    for name in ("render.png", "distance.png", "convergence.png", "spp.png", "summary.png"):
        assert (tmp_path / name).stat().st_size > 0
    # every file the render wrote, and only those, is in its outputs (--json prints them)
    assert sorted(Path(p).name for p in res.outputs) == sorted(p.name for p in tmp_path.iterdir() if p.name != ".lock")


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


@pytest.mark.slow  # subprocess renders and signals
def test_resume_after_sigkill_reproduces_uninterrupted_run(tmp_path):
    # 32 passes: a kill after the third checkpoint lands well before the end.
    longer = [*LONG[:4], "--max-spp", "64", *LONG[6:], "--checkpoint-every", "0"]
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


@pytest.mark.slow  # subprocess renders and signals
def test_resume_from_an_older_checkpoint_renders_the_passes_since_and_ends_identical(tmp_path):
    # What a SIGKILL leaves between two checkpoints of the cadence: the folder as it was some passes ago.
    import shutil

    def keep_an_old_one(record):
        if record["pass_index"] == 2:  # before this pass's checkpoint: the one of pass 1
            shutil.copytree(tmp_path / "whole", tmp_path / "cut")

    kw = dict(SHORT, max_spp=24, pass_spp=4)
    whole = render_until_converged(out_dir=tmp_path / "whole", checkpoint_every=0, progress=keep_an_old_one, **kw)
    assert len(load_checkpoint(tmp_path / "cut" / "checkpoint.npz")[1]["records"]) == 2
    resumed = render_until_converged(out_dir=tmp_path / "cut", resume=True)
    assert _decisions(resumed.__dict__) == _decisions(whole.__dict__) and whole.records[-1]["spp"] == 24
    assert np.array_equal(resumed.image, whole.image)


@pytest.mark.slow  # subprocess renders and signals
def test_ctrl_c_leaves_a_valid_checkpoint_and_the_image_so_far(tmp_path):
    # A render that cannot finish before the signal arrives (max-spp far away).
    endless = [*LONG[:4], "--max-spp", "100000", *LONG[6:], "--checkpoint-every", "0"]
    p = _cli("render", *endless, "--out", str(tmp_path / "r"), "--quiet")
    ckpt = tmp_path / "r" / "checkpoint.npz"
    deadline = time.time() + 240
    while not ckpt.exists() and time.time() < deadline:
        time.sleep(0.05)
    p.send_signal(signal.SIGINT)
    rc, err = _wait(p, 120)
    assert rc == 130, err
    assert f"monitor render --resume {tmp_path / 'r'}" in err
    state, extra = load_checkpoint(ckpt)
    assert extra["records"] and state["pass_index"] == len(extra["records"])
    exr = read_exr(tmp_path / "r" / "render.exr")
    assert exr.channels["spp"].mean() == pytest.approx(extra["records"][-1]["spp"])
    for name in ("render.png", "summary.png", "spp.png", "log.json"):
        assert (tmp_path / "r" / name).stat().st_size > 0


def _interrupt_at_pass(index, after_signal):
    def progress(record):
        if record["pass_index"] == index:
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.05)  # an undeferred interrupt would be raised here
            after_signal.append(record["pass_index"])
    return progress


@pytest.mark.slow  # subprocess renders and signals
def test_ctrl_c_is_held_until_the_pass_is_checkpointed(tmp_path):
    after_signal = []
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)  # as Python sets it up in a terminal
    try:
        # the cadence would write no checkpoint for a long while: the Ctrl-C writes one
        with pytest.raises(Interrupted) as caught:
            render_until_converged(out_dir=tmp_path, resolution=16, pass_spp=2, max_spp=64, threshold=0.01, seed=1,
                                   checkpoint_every=1000, progress=_interrupt_at_pass(1, after_signal))
        assert after_signal == [1] and caught.value.checkpoint == tmp_path / "checkpoint.npz"
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    finally:
        signal.signal(signal.SIGINT, previous)
    state, extra = load_checkpoint(tmp_path / "checkpoint.npz")
    assert state["pass_index"] == len(extra["records"]) == 2
    assert read_exr(tmp_path / "render.exr").channels["spp"].mean() == pytest.approx(2.0)  # passes of 1 spp
    assert (tmp_path / "render.png").exists() and (tmp_path / "summary.png").exists()


def test_ctrl_c_before_the_first_pass_gives_no_resume_hint(tmp_path, capsys, monkeypatch):
    import monitor.loop

    def interrupted(settings):
        raise KeyboardInterrupt

    monkeypatch.setattr(monitor.loop, "build", interrupted)
    assert main(["render", "--resolution", "16", "--out", str(tmp_path / "o")]) == 130
    err = capsys.readouterr().err
    assert "interrupted" in err and "--resume" not in err
    assert not (tmp_path / "o" / "checkpoint.npz").exists()


def test_checkpoints_follow_the_cadence(tmp_path, monkeypatch):
    import monitor.render

    writes = []
    real = monitor.render.save_checkpoint
    monkeypatch.setattr(monitor.render, "save_checkpoint", lambda *a, **kw: writes.append(1) or real(*a, **kw))
    res = render_until_converged(out_dir=tmp_path, **SHORT, checkpoint_every=1000)
    assert len(writes) == 1  # at the stop only
    state, extra = load_checkpoint(tmp_path / "checkpoint.npz")
    assert state["pass_index"] == len(res.records) and extra["records"][-1]["stop"]


def test_each_checkpoint_writes_the_pictures_of_the_image_so_far(tmp_path, monkeypatch):
    from PIL import Image

    import monitor.loop
    from monitor.display import tonemap

    monkeypatch.setattr(monitor.loop, "PICTURE_SPACING", 0.0)  # with every checkpoint, however cheap the pass
    shown, maps = [], []

    def progress(record):  # by now the pass before has written its checkpoint and its pictures
        if record["pass_index"] > 0:
            shown.append(np.asarray(Image.open(tmp_path / "render.png")))
            maps.append((tmp_path / "distance.png").exists())

    res = render_until_converged(out_dir=tmp_path, **SHORT, checkpoint_every=0, progress=progress)
    assert len(shown) == len(res.records) - 1
    assert not np.array_equal(shown[0], shown[-1])  # the render as it goes
    assert maps[-1] and not maps[0]  # the distance map once the monitor has made one
    assert np.array_equal(np.asarray(Image.open(tmp_path / "render.png")), tonemap(res.image))


def test_the_pictures_wait_until_the_render_has_run_fifty_times_their_cost(tmp_path, monkeypatch):
    from PIL import Image

    import monitor.loop

    monkeypatch.setattr(monitor.loop, "PICTURE_SPACING", 1e9)  # so: the first checkpoint's pictures only
    shown = []
    render_until_converged(out_dir=tmp_path, **SHORT, checkpoint_every=0,
                           progress=lambda record: record["pass_index"] and shown.append(
                               np.asarray(Image.open(tmp_path / "render.png"))))
    assert all(np.array_equal(picture, shown[0]) for picture in shown)
    assert not np.array_equal(np.asarray(Image.open(tmp_path / "render.png")), shown[0])  # the stop's own


def test_without_a_checkpoint_due_no_picture_is_written_before_the_stop(tmp_path):
    seen = []
    render_until_converged(out_dir=tmp_path, **SHORT, checkpoint_every=1000,
                           progress=lambda record: seen.append((tmp_path / "render.png").exists()))
    assert not any(seen) and (tmp_path / "render.png").exists()


def test_a_folder_holding_a_render_is_refused_naming_resume_and_force(short_render):
    from monitor.loop import RenderExists

    out = short_render[1]
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    with pytest.raises(RenderExists, match=rf"{out} already holds a render; pass --resume {out} to continue it, "
                                           "--force to replace it"):
        render_until_converged(out_dir=out, **SHORT)
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()} == before


def test_a_replaced_render_loses_its_checkpoint_at_the_first_pass(short_render, tmp_path):
    import shutil

    out = tmp_path / "r"
    shutil.copytree(short_render[1], out)
    seen = []

    def progress(record):
        if record["pass_index"] == 1:  # the first pass's checkpoint is written before the second pass
            seen.append(load_checkpoint(out / "checkpoint.npz")[1]["settings"]["seed"])

    render_until_converged(out_dir=out, overwrite=True, checkpoint_every=1000, progress=progress,
                           **{**SHORT, "seed": 5})
    assert seen == [5]


def test_checkpoint_holds_arrays_as_members(short_render):
    _, out = short_render
    with np.load(out / "checkpoint.npz") as data:
        assert all(data[name].dtype.kind != "U" or data[name].size * 4 < 200 for name in data.files)
        assert any(name.startswith("extra.") for name in data.files)
    _, extra = load_checkpoint(out / "checkpoint.npz")
    assert isinstance(extra["monitor"]["history"][0]["sum"], np.ndarray)


def test_an_old_checkpoint_is_refused_naming_the_way_out(tmp_path, capsys):
    np.savez(tmp_path / "checkpoint.npz", format=np.array("monitor.render.checkpoint/1"), extra=np.array("{}"))
    assert main(["render", "--resume", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "another version of monitor" in err and "render again" in err


def test_resume_takes_the_renders_own_values_again(tmp_path, capsys, monkeypatch):
    """The command that made a render, run again with --resume, continues it: repeated values are no change."""
    monkeypatch.chdir(tmp_path)
    Path("box.xml").write_text((ROOT / "monitor" / "data" / "cornell-box.xml").read_text())
    flags = ["--resolution", "32", "--pass-spp", "4", "--threshold", "0.01", "--seed", "1", "--quiet"]
    assert main(["render", "box.xml", "--out", "r", "--max-spp", "8", *flags]) == 0
    assert main(["render", "box.xml", "--resume", "r", "--max-spp", "12", "--policy", "previous", *flags]) == 0
    assert json.loads(Path("r/log.json").read_text())["records"][-1]["spp"] == pytest.approx(12.0)
    capsys.readouterr()
    assert main(["render", "other.xml", "--resume", "r", "--resolution", "32x32", "--seed", "2"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.endswith("SCENE, --seed cannot change mid-render (only --max-spp, --threshold, --time-budget, "
                        "--checkpoint-every can; the render's own values may be repeated)")
    assert main(["render", "--resume", "r", "--out", "s"]) == 2
    assert capsys.readouterr().err.strip().endswith("in its own folder: --out cannot be given with it")
    with pytest.raises(ResumeRefused, match=r"the render in r keeps its settings: seed cannot change") as e:
        render_until_converged(out_dir="r", resume=True, seed=2, resolution=32)
    assert e.value.names == ["seed"]
    with pytest.raises(ValueError, match="give the ones to change .* as keyword arguments, not settings"):
        render_until_converged(RenderSettings(), out_dir="r", resume=True)


def test_resume_applies_where_to_stop_and_refuses_the_rest(tmp_path, capsys):
    out = tmp_path / "r"
    render_until_converged(out_dir=out, **SHORT)
    before = (out / "checkpoint.npz").read_bytes()
    assert main(["render", "--resume", str(out), "--seed", "4", "--pool", "median", "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--pool, --seed cannot change mid-render" in err  # in the order of --help
    assert (out / "checkpoint.npz").read_bytes() == before
    # The finished render goes on to the new cap: the passes after 16 spp are added.
    assert main(["render", "--resume", str(out), "--max-spp", "24", "--quiet"]) == 0
    err = capsys.readouterr().err
    assert "resuming" in err and "--max-spp 24" in err
    log = json.loads((out / "log.json").read_text())
    assert log["settings"]["max_spp"] == 24 and log["records"][-1]["spp"] == pytest.approx(24.0)
    assert [r["spp"] for r in log["records"]][-3:] == [16, 20, 24] and log["records"][-1]["reason"] == "max_spp"


def test_resume_from_another_folder_and_of_an_edited_scene(tmp_path, monkeypatch):
    scene = tmp_path / "box.xml"
    scene.write_text((ROOT / "monitor" / "data" / "cornell-box.xml").read_text())
    monkeypatch.chdir(tmp_path)
    render_until_converged(out_dir="r", scene="box.xml", **{**SHORT, "max_spp": 8})
    assert json.loads(Path("r/log.json").read_text())["settings"]["scene"] == str(scene)
    monkeypatch.chdir(ROOT)
    res = render_until_converged(out_dir=tmp_path / "r", resume=True, max_spp=12)
    assert res.final["spp"] == pytest.approx(12.0)
    scene.write_text(scene.read_text() + "<!-- edited -->\n")
    with pytest.raises(ValueError, match=f"the scene {scene} changed since the render in"):
        render_until_converged(out_dir=tmp_path / "r", resume=True)


@pytest.mark.slow  # subprocess renders and signals
def test_a_second_render_into_a_busy_folder_fails_at_once(short_render, tmp_path, capsys):
    import fcntl
    import shutil

    out = tmp_path / "busy"
    shutil.copytree(short_render[1], out)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    with open(out / ".lock", "a") as held:  # as the first render holds it
        fcntl.flock(held, fcntl.LOCK_EX)
        t0 = time.monotonic()
        for args in (["render", "--out", str(out), "--force", "--resolution", "16"], ["render", "--resume", str(out)]):
            assert main(args) == 2
            err = capsys.readouterr().err.strip()
            assert len(err.splitlines()) == 1 and f"another render is writing into {out}" in err
        assert time.monotonic() - t0 < 60  # refused, not waited for
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


@pytest.mark.parametrize("attribute,value,match", [
    ("monitor.shape_names", '["light", "floor", "teapot", "background"]',
     r"its shapes are not the scene's \(only in the reference: teapot; only in the scene: ceiling, back"),
    ("monitor.fov_x", 55.0, "its field of view is 55 degrees but the camera's is 39.31"),
    ("monitor.white_luminance", 3.0, "its emitter white is 3 but the scene's is 14.4"),
])
def test_a_reference_of_another_scene_is_refused(tmp_path, attribute, value, match):
    from monitor.io import write_exr

    ref = read_exr(ROOT / "monitor" / "data" / "cornell-16spp.exr")
    path = write_exr(tmp_path / "other.exr", {"RGB": ref.rgb}, attributes={**ref.attributes, attribute: value})
    with pytest.raises(ValueError, match=f"reference {path} is not of this render: {match}"):
        render_until_converged(out_dir=tmp_path / "o", resolution=128, policy="reference", reference=str(path))
    assert not (tmp_path / "o" / "checkpoint.npz").exists()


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


def test_a_lamp_seen_only_through_glass_is_not_called_converged_on_its_black_first_passes(tmp_path):
    """scenes/glass-lamp.xml: the first passes are black but for a few fireflies, nearly alike, and
    the estimate rises as the samples find the light; a stop needs it seen falling."""
    from monitor.experiments.scenes import scene_path

    res = render_until_converged(scene=str(scene_path("glass-lamp")), out_dir=tmp_path, resolution=64,
                                 max_spp=24, seed=0, checkpoint_every=0)
    records = res.records
    assert res.final["reason"] == "max_spp"
    early = [r for r in records if r["distance"] is not None and r["spp"] <= 4]
    assert early and all(r["distance"] < 2.5 for r in early[1:])  # under the threshold, as two black images are
    assert {r["reason"] for r in early[1:]} == {"unsettled"}
    assert max(r["distance"] for r in records[-4:]) > 2.5 * min(r["distance"] for r in early)
