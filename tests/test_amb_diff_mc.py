"""The paper's test-set integrators and the amb/diff/MC reproduction, at reduced size.

The integrators are checked against Mitsuba's own ``path`` (direct light: max_depth 2)
and against the scene file's numbers; the experiment is run once at 48 px with low spp
and its report checked against distances recomputed here from the EXR files it wrote.
"""

import csv
import json
import os

import numpy as np
import OpenEXR
import pytest
from PIL import Image

pytest.importorskip("flip_evaluator")
stats = pytest.importorskip("scipy.stats")

from monitor import cli  # noqa: E402
from monitor.colour import luminance  # noqa: E402
from monitor.experiments.amb_diff_mc import PAIRS, POOLS, run  # noqa: E402

pytestmark = pytest.mark.slow  # whole renders and process pools

# The bundled scene's numbers (scenes/cornell-box.xml), for independent checks.
WHITE = np.array([0.885809, 0.698859, 0.666422])
GREEN = np.array([0.105421, 0.37798, 0.076425])
RED = np.array([0.570068, 0.0430135, 0.0443706])
LIGHT_RADIANCE = np.array([18.387, 13.9873, 6.75357])

RES = 48


# --------------------------------------------------------------------------- integrators


def _renderer(integrator, seed, res=32):
    from monitor.render import ProgressiveRenderer

    return ProgressiveRenderer(None, seed=seed, resolution=res, integrator=integrator)


def _pass_images(integrator, seed, passes=16, spp=8, res=32):
    """(passes, H, W, 3): the image of every pass on its own (independent estimates)."""
    r = _renderer(integrator, seed, res)
    images, before = [], r.sum.copy()
    for _ in range(passes):
        r.render_pass(spp)
        images.append((r.sum - before) / spp)
        before = r.sum.copy()
    return np.array(images), r


def _block_means(images, k=2):
    """Means over a k x k grid of blocks and over the image: (passes, k*k + 1, 3)."""
    n, h, w, _ = images.shape
    blocks = images.reshape(n, k, h // k, k, w // k, 3).mean(axis=(2, 4)).reshape(n, k * k, 3)
    return np.concatenate([blocks, images.mean(axis=(1, 2))[:, None]], axis=1)


def test_amb_with_zero_ambient_is_direct_light(jit_backend):
    from monitor.experiments.integrators import integrator_dict

    amb, _ = _pass_images(integrator_dict("amb", ambient=0.0), seed=11)
    direct, _ = _pass_images({"type": "path", "max_depth": 2}, seed=12)  # Mitsuba: 2 = direct only
    a, d = _block_means(amb), _block_means(direct)
    se = np.sqrt(a.var(axis=0, ddof=1) / len(a) + d.var(axis=0, ddof=1) / len(d))
    z = (a.mean(axis=0) - d.mean(axis=0)) / se
    assert np.all(np.abs(z) < 5), z
    assert np.all(a.mean(axis=0) > 0)


def test_diff_lies_between_direct_and_full_path_tracing(jit_backend):
    from monitor.experiments.integrators import integrator_dict

    means = {}
    for name, spec in (("direct", {"type": "path", "max_depth": 2}), ("diff", integrator_dict("diff")),
                       ("mc", integrator_dict("mc"))):
        images, _ = _pass_images(spec, seed=len(means) + 20, passes=8, spp=16)
        y = luminance(images.astype(np.float64)).mean(axis=(1, 2))  # per-pass image mean
        means[name] = (y.mean(), y.std(ddof=1) / np.sqrt(len(y)))
    (d, sd), (f, sf), (m, sm) = means["direct"], means["diff"], means["mc"]
    assert d + 5 * np.hypot(sd, sf) < f < m - 5 * np.hypot(sf, sm)


def test_ambient_adds_ambient_times_albedo(jit_backend):
    from monitor.experiments.integrators import integrator_dict

    ambient = np.array([0.2, 0.1, 0.05])
    with_ambient, r = _pass_images(integrator_dict("amb", ambient=ambient), seed=5, passes=1, spp=4)
    without, _ = _pass_images(integrator_dict("amb", ambient=0.0), seed=5, passes=1, spp=4)
    # interior pixels of the back wall: every sample of the pixel lands on the white wall
    back = r.ids == r.shape_names.index("back")
    inner = back.copy()
    for dy, dx in ((-1, 0), (1, 0), (0, -1), (0, 1)):
        inner &= np.roll(back, (dy, dx), axis=(0, 1))
    assert inner.sum() > 20
    diff = (with_ambient - without)[0][inner]
    np.testing.assert_allclose(diff, np.broadcast_to(ambient * WHITE, diff.shape), rtol=1e-5, atol=1e-7)


def test_radiosity_ambient_by_hand(jit_backend):
    from monitor.render import load_scene
    from monitor.experiments.integrators import radiosity_ambient

    # areas from the scene file: light 0.46 x 0.38, five 2 x 2 walls, the two boxes
    light = 0.46 * 0.38
    small_box = 6 * 0.6**2
    large_box = 2 * 0.6**2 + 4 * 0.6 * 1.22
    total = light + 5 * 4 + small_box + large_box
    rho = (WHITE * (light + 3 * 4 + small_box + large_box) + GREEN * 4 + RED * 4) / total
    expected = rho / (1 - rho) * LIGHT_RADIANCE * light / total
    np.testing.assert_allclose(radiosity_ambient(load_scene(None, resolution=16)), expected, rtol=1e-5)


def test_indirect_ambient_is_below_the_closed_room_estimate(jit_backend):
    from monitor.render import load_scene
    from monitor.experiments.integrators import indirect_ambient, radiosity_ambient

    scene = load_scene(None, resolution=16)
    fit = indirect_ambient(scene, samples=1 << 14, seed=3)
    np.testing.assert_array_equal(fit, indirect_ambient(scene, samples=1 << 14, seed=3))
    # light escapes through the box's open front, which the closed-room formula ignores
    assert np.all(fit > 0) and np.all(fit < radiosity_ambient(scene))
    with pytest.raises(ValueError, match="samples must be a positive"):
        indirect_ambient(scene, samples=0)


def test_integrator_dicts():
    from monitor.experiments.integrators import integrator_dict

    assert integrator_dict("diff") == {"type": "path", "max_depth": 3}
    assert integrator_dict("mc") == {"type": "path", "max_depth": 8}
    with pytest.raises(ValueError, match="one of amb, diff, mc, got 'ao'"):
        integrator_dict("ao")
    with pytest.raises(ValueError, match="max_depth must be -1"):
        integrator_dict("mc", max_depth=0)


def test_amb_needs_a_valid_ambient(jit_backend):
    from monitor.experiments.integrators import integrator_dict

    with pytest.raises(ValueError, match="amb needs the scene"):
        integrator_dict("amb")
    with pytest.raises(ValueError, match="ambient must be a non-negative float or RGB triple"):
        integrator_dict("amb", ambient=[0.1, -0.2, 0.3])
    with pytest.raises(ValueError, match="needs an 'ambient' radiance"):
        _renderer({"type": "amb"}, seed=0, res=8)


# --------------------------------------------------------------------------- the experiment


@pytest.fixture(scope="module")
def report(tmp_path_factory, jit_backend):
    out = tmp_path_factory.mktemp("amb-diff-mc")
    stages = set()
    rep = run(out, resolution=RES, spp_mc=16, spp_reference=128, spp_other=128, seed=0, n_seeds=3,
              progress=lambda stage, done, total: stages.add((stage, done == total)))
    return rep, stages


def _read(report, name):
    from monitor.io import read_exr

    return read_exr(report.out_dir / name)


def _comparison(report, ref_name, test_name, pool):
    from monitor.distance import Comparison

    ref, test = _read(report, f"cornell_{ref_name}.exr"), _read(report, f"cornell_{test_name}.exr")
    return Comparison(ref.rgb, test.rgb, ids=ref.shape_ids, fov_x=ref.fov_x,
                      white_luminance=ref.white_luminance, pool=pool)


@pytest.mark.parametrize("pool", POOLS)
def test_amb_is_farther_from_mc_than_diff(report, pool):
    rep, _ = report
    full = {t: _comparison(rep, "mc", t, pool).full_map().mean for t in ("amb", "diff")}
    assert full["amb"] > full["diff"]
    assert rep.row("amb", "mc", pool)["full_mean"] == pytest.approx(full["amb"], rel=1e-6)
    assert rep.row("diff", "mc", pool)["full_mean"] == pytest.approx(full["diff"], rel=1e-6)
    assert rep.ordering[pool]["holds"]


def test_monte_carlo_error_at_2000_is_reported(report):
    rep, _ = report
    row = rep.row("diff", "mc", "mean")
    c = _comparison(rep, "mc", "diff", "mean")
    full = c.full_map().mean
    runs = [c.global_distance(n=2000, seed=s, sampling="uniform") for s in range(3)]
    rel = (runs[0].mean - full) / full
    assert row["mc2000"] == pytest.approx(runs[0].mean, rel=1e-6)
    assert row["rel_err_2000"] == pytest.approx(rel, rel=1e-5)
    assert abs(runs[0].mean - full) < 5 * runs[0].stderr
    assert row["mean_abs_rel_err_2000"] == pytest.approx(
        np.mean([abs(g.mean - full) / full for g in runs]), rel=1e-5)
    assert f"{rel:+.2%}" in rep.markdown
    with open(rep.out_dir / "report.csv", newline="") as f:
        csv_rows = list(csv.DictReader(f))
    hit = [r for r in csv_rows if (r["quantity"], r["test"], r["reference"], r["pool"])
           == ("rel_err_2000", "diff", "mc", "mean")]
    assert len(hit) == 1 and float(hit[0]["ours"]) == pytest.approx(rel, rel=1e-5)


def test_report_sets_the_paper_beside_ours(report):
    rep, _ = report
    text = (rep.out_dir / "report.md").read_text()
    assert text == rep.markdown
    for needle in ("3.37", "3.40", "35 min", "16 s", "8 min", "200 MHz R10K", f"{os.cpu_count()} logical CPUs"):
        assert needle in text
    with open(rep.out_dir / "report.csv", newline="") as f:
        paper = {(r["quantity"], r["pool"]): r["paper"] for r in csv.DictReader(f)
                 if (r["test"], r["reference"]) == ("diff", "mc")}
    for pool in POOLS:
        assert float(paper[("full_mean", pool)]) == 3.37
        assert float(paper[("mc2000", pool)]) == 3.40
        assert float(paper[("seconds_full", pool)]) == 35 * 60
    data = json.loads((rep.out_dir / "report.json").read_text())
    assert len(data["rows"]) == len(PAIRS) * len(POOLS)
    assert data["params"]["resolution"] == RES


def test_figures_and_maps(report):
    rep, stages = report
    for f in rep.files:
        assert os.path.isfile(f), f
    for name in ("fig7_amb", "fig7_diff", "fig7_mc", "fig8_amb_mc", "fig8_diff_mc", "fig11_amb_mc",
                 "fig11_diff_mc", "reference", "amb_fit"):
        with Image.open(rep.out_dir / f"{name}.png") as im:
            assert im.format == "PNG" and im.size == (RES, RES), name
    for name in ("judge_ldr", "judge_hdr", "convergence"):
        with Image.open(rep.out_dir / f"{name}.png") as im:
            assert im.format == "PNG" and min(im.size) > 100
    with OpenEXR.File(str(rep.out_dir / "maps" / "diff_mc_median.exr")) as f:
        channels = f.channels()
        assert set(channels) == {"distance", "adaptive"}
        dist = channels["distance"].pixels.copy()
    np.testing.assert_allclose(np.nanmean(dist), rep.row("diff", "mc", "median")["full_mean"], rtol=1e-5)
    mc = _read(rep, "cornell_mc.exr")
    assert mc.spp == 16 and mc.rgb.shape == (RES, RES, 3) and mc.shape_names[0] == "light"
    assert {"reference", "mc", "amb", "diff", "amb-fit", "judge"} <= {s for s, _ in stages}
    assert all(any(s == stage and done for s, done in stages) for stage, _ in stages)


def test_judge_in_the_report(report):
    rep, _ = report
    j = rep.judge
    labels = [p.label for p in j.pairs]
    assert labels == ["1 spp", "2 spp", "4 spp", "8 spp", "mc, 16 spp", "amb", "diff"]
    for mode in ("LDR", "HDR"):
        rho = stats.spearmanr([p.llab for p in j.pairs], [p.flip[mode] for p in j.pairs]).statistic
        assert j.spearman[mode] == pytest.approx(rho, abs=1e-12)
        assert j.disagreement(mode) in rep.markdown
    # the 16 spp pair is the mc/reference pair of the main table
    assert j.pairs[4].llab == pytest.approx(rep.row("mc", "reference", "mean")["mc2000"], rel=1e-6)


@pytest.mark.parametrize("kwargs, match", [
    (dict(resolution=4), "resolution must be an int of at least 8, got 4"),
    (dict(resolution=16.0), "resolution must be an int of at least 8, got 16.0"),
    (dict(spp_mc=64, spp_reference=64), "spp_reference must exceed spp_mc .* got spp_reference=64 <= spp_mc=64"),
    (dict(spp_mc=0), "spp_mc must be an int of at least 1, got 0"),
    (dict(spp_other=0), "spp_other must be an int of at least 1"),
    (dict(seed=-1), "seed must be an int of at least 0"),
    (dict(ambient=[0.1, 0.2]), r"ambient must be a non-negative float or RGB triple, got \[0.1, 0.2\]"),
    (dict(ambient="bright"), "ambient must be a non-negative float or RGB triple, got 'bright'"),
    (dict(scene="no/such/scene.xml"), "does not exist"),
])
def test_bad_input_fails_before_any_work(tmp_path, kwargs, match):
    out = tmp_path / "never"
    with pytest.raises(ValueError, match=match):
        run(out, **{"resolution": 16, "spp_mc": 4, "spp_reference": 8, **kwargs})
    assert not out.exists()


# --------------------------------------------------------------------------- command line


def test_cli_bad_input_is_one_line(tmp_path, capsys):
    argv = ["experiment", "amb-diff-mc", "--out", str(tmp_path / "o"), "--spp-mc", "64", "--spp-reference", "32"]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("monitor: error: spp_reference must exceed spp_mc")
    assert cli.main(["experiment", "amb-diff-mc", "--out", str(tmp_path), "--resolution", "0"]) == 2
    assert "must be positive" in capsys.readouterr().err
    assert cli.main(["experiment"]) == 2
    assert "amb-diff-mc" in capsys.readouterr().err


def test_cli_runs_the_experiment(tmp_path, capsys, jit_backend):
    base = ["experiment", "amb-diff-mc", "--resolution", "16", "--spp-mc", "2", "--spp-reference", "8",
            "--spp-other", "8", "--n-seeds", "1"]
    assert cli.main([*base, "--out", str(tmp_path / "a")]) == 0
    out = capsys.readouterr().out
    assert "| d(diff, mc), full map (all pixels) | 3.37 |" in out and "Spearman LLAB vs LDR-FLIP" in out
    assert cli.main([*base, "--out", str(tmp_path / "b"), "--json", "--no-judge", "--ambient", "0.05"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["judge"] is None and data["params"]["ambient"] == [0.05, 0.05, 0.05]
    assert (tmp_path / "b" / "report.md").is_file()
