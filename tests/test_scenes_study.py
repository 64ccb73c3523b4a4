"""The scene suite, the baselines (fixed spp, Cycles-style adaptive sampling) and the scene-suite study."""

from __future__ import annotations

import csv
import json
import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from monitor.allocation import pixel_error
from monitor.baselines import CyclesAdaptive, _dilate, cycles_min_samples
from monitor.experiments.tables import fmt
from monitor.experiments.scenes import (SCENES_DIR, SUITE, Grid, _crossing, _equal_distance, _flip_spp,
                                        _flip_target, _label,
                                        cycles_needed, scene_path, summarise)


# --------------------------------------------------------------------------- the suite


@pytest.mark.parametrize("name", SUITE + ("glass-lamp", "caustics-bright"))
def test_every_suite_scene_has_a_box_filter_a_stated_depth_and_a_readme_line(name):
    root = ET.parse(scene_path(name)).getroot()
    films = root.findall(".//film")
    assert films and all(f.find("rfilter") is not None and f.find("rfilter").get("type") == "box" for f in films)
    integrator = root.find("integrator")
    assert integrator.get("type") == "path"
    assert integrator.find("integer[@name='max_depth']") is not None
    defaults = {d.get("name"): d.get("value") for d in root.findall("default")}
    assert defaults["res"] == "128"
    assert f"`{name}`" in (SCENES_DIR / "README.md").read_text()


def test_an_unknown_scene_is_a_one_line_error_naming_the_choices(tmp_path):
    with pytest.raises(ValueError, match="choose from caustics, caustics-bright, cornell-box, dark-corners, "
                                         r"glass-lamp, glossy, indirect, sky, textures \(the suite: caustics"):
        Grid(scenes=("nope",))
    notes = tmp_path / "notes.txt"
    notes.write_text("not a scene")
    with pytest.raises(ValueError, match=rf"{notes} is not a scene file: give a Mitsuba scene ending in \.xml"):
        Grid(scenes=(str(notes),))


# --------------------------------------------------------------------------- baselines


def test_cycles_automatic_min_samples_follow_its_source():
    # integrator.cpp: "Threshold 0.1 -> 32, 0.01 -> 64, 0.001 -> 128"
    assert [cycles_min_samples(t) for t in (0.1, 0.01, 0.001)] == [32, 64, 128]


def test_cycles_error_is_the_half_buffer_difference_over_the_root_intensity():
    full = np.full((1, 1, 3), 0.25)  # intensity 0.75 < 1: normalised by its square root
    half = np.full((1, 1, 3), 0.3)
    e = pixel_error(full * 8, np.array([[8]]), half * 4, np.array([[4]]))
    assert e[0, 0] == pytest.approx(3 * 0.05 / (1e-4 + math.sqrt(0.75)))
    bright = pixel_error(np.full((1, 1, 3), 2.0) * 8, np.array([[8]]), np.full((1, 1, 3), 2.2) * 4, np.array([[4]]))
    assert bright[0, 0] == pytest.approx(3 * 0.2 / (1e-4 + 6.0))  # above 1: by the intensity itself
    assert np.isinf(pixel_error(full, np.array([[1]]), half, np.array([[0]])))[0, 0]


def test_the_unconverged_mask_is_dilated_to_a_three_by_three_box():
    m = np.zeros((5, 5), dtype=bool)
    m[2, 2] = True
    assert _dilate(m).sum() == 9 and _dilate(m)[1:4, 1:4].all()


def _half(shape, value, n, rng=None):
    s = np.full((*shape, 3), value * n, dtype=np.float64)
    c = np.full(shape, n, dtype=np.int64)
    return s, c


def test_cycles_checks_from_min_samples_every_step_and_stops_when_all_converged():
    shape = (6, 6)
    c = CyclesAdaptive(shape, threshold=0.01, pass_spp=4, max_spp=4096)
    stops = []
    for k in range(20):
        n = 4 * (k + 1)
        s, cnt = _half(shape, 0.5, n)
        so, co = _half(shape, 0.5, n // 2)  # a noiseless image: every check converges every pixel
        d = c.update(s, cnt, half=(s - so, cnt - co, so, co))
        stops.append(d.stop)
        if d.stop:
            break
    assert stops.index(True) == 64 // 4 - 1  # the first check is at the automatic minimum, 64 samples
    assert d.reason == "converged" and d.next_budget is None


def test_cycles_samples_only_unconverged_pixels_and_their_neighbours():
    shape = (7, 7)
    c = CyclesAdaptive(shape, threshold=0.01, pass_spp=4, max_spp=4096, min_samples=4)
    s, cnt = _half(shape, 0.5, 4)
    so, co = _half(shape, 0.5, 2)
    so[3, 3] = 0.9 * 2  # one noisy pixel
    d = c.update(s, cnt, half=(s - so, cnt - co, so, co))
    assert not d.stop and d.next_budget.dtype == np.int32
    assert d.next_budget.sum() == 9 * 4 and (d.next_budget[2:5, 2:5] == 4).all()


def test_cycles_needed_interpolates_between_thresholds():
    points = [(0.02, 2.0), (0.04, 5.0), (0.08, None)]
    t = cycles_needed(points, 2.5)
    assert 0.02 < t < 0.04
    assert cycles_needed(points[:1], 2.5) == 0.02  # already below at the largest: at least that
    assert cycles_needed(points[1:], 2.5) is None


def _power_trace(c, alpha, spp, key="flip"):
    """A trace whose ``key`` falls exactly like c * spp^-alpha (log-log interpolation is then exact)."""
    return [{"spp": n, key: c * n ** -alpha, "true_distance": 10 * c * n ** -alpha} for n in spp]


def test_equal_flip_spp_is_where_the_flip_trace_crosses_the_uniform_runs_flip_at_their_oracle():
    spp = [8, 16, 32, 64, 128]
    # The uniform run's true distance 10 n^-0.5 crosses 2.5 at n = 16, where its FLIP n^-0.5 is 0.25.
    fixed = {"trace": _power_trace(1.0, 0.5, spp), "final_spp": 128, "oracle_interpolated": 16.0}
    assert _crossing(fixed["trace"], 2.5) == pytest.approx(16.0)
    target = _flip_target([fixed], 2.5)
    assert target == pytest.approx(0.25)
    # A run twice as efficient (its FLIP at n is the uniform one's at 2n) needs half the spp.
    faster = {"trace": _power_trace(2 ** -0.5, 0.5, spp), "final_spp": 128}
    assert _crossing(faster["trace"], target, key="flip") == pytest.approx(8.0)
    assert _flip_spp([faster], target) == (pytest.approx(8.0), 0)
    # A trace ending above the target counts at its end, and is said to.
    short = {"trace": _power_trace(1.0, 0.5, [8, 12]), "final_spp": 12}
    assert _flip_spp([short, fixed], target) == (pytest.approx(14.0), 1)
    assert _flip_spp([fixed], None) == (None, 0)


def test_where_uniform_never_reaches_the_threshold_the_methods_are_compared_where_it_is_at_half_its_spp():
    spp = [8, 16, 32, 64, 128]
    fixed = {"trace": _power_trace(1.0, 0.5, spp, key="x"), "final_spp": 128}  # true 10 n^-0.5: 0.88 at 128
    faster = {"trace": _power_trace(2 ** -0.5, 0.5, spp, key="x"), "final_spp": 128}
    cell = {"fixed": {0: fixed}, "monitor-adaptive": {0: faster}, "monitor-uniform": {}, "cycles": {}}
    level, at = _equal_distance(cell, 2.5)  # reached: the threshold itself
    assert level == 2.5 and at["fixed"] == pytest.approx(16.0) and at["monitor-adaptive"] == pytest.approx(8.0)
    level, at = _equal_distance(cell, 0.5)  # not reached in 128 spp: where uniform is at 64
    assert level == pytest.approx(10 / 8) and at["fixed"] == pytest.approx(64.0)
    assert at["monitor-adaptive"] == pytest.approx(32.0) and at["cycles"] is None


# --------------------------------------------------------------------------- the study


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    pytest.importorskip("mitsuba")
    from monitor.experiments.scenes import run

    out = tmp_path_factory.mktemp("scenes-study")
    grid = Grid(scenes=("sky", "textures"), seeds=(0,), resolution=24, max_spp=48, reference_spp=96,
                fixed_spp=16)
    return run(out, grid, workers=1, references=out / "references")


def test_the_reference_cache_is_the_users_and_honours_xdg_cache_home(monkeypatch, tmp_path):
    from monitor.experiments.scenes import reference_cache

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert reference_cache() == tmp_path / "monitor" / "references"
    monkeypatch.delenv("XDG_CACHE_HOME")
    assert reference_cache() == Path.home() / ".cache" / "monitor" / "references"


def test_the_reduced_study_reports_its_rows(study):
    rows, s = study.rows, study.summary
    assert len(rows) == 2 * (4 + 4) and study.seconds < 60  # four methods and the Cycles sweep's four thresholds
    assert summarise(rows, study.grid.threshold) == json.loads(json.dumps(s))
    for r in rows:
        assert r["passes"] == len(r["trace"]) and r["final_spp"] <= study.grid.max_spp
        if r["stop_spp"] is not None and r["oracle_spp"] is not None:
            assert r["stop_over_oracle"] == pytest.approx(r["stop_spp"] / r["oracle_spp"])
        assert r["false_stop"] == (r["converged"] and not r["stop_true"] < study.grid.threshold)
        assert r["stop_flip"] is None or 0 <= r["stop_flip"] <= 1
        measured = r["trace"] if r["method"] != "cycles-sweep" else r["trace"][-1:]  # the sweep: at its end
        assert all(0 <= t["flip"] <= 1 and t["true_distance"] >= 0 for t in measured)  # the judge after every pass
        assert all(t["flip"] is None and t["true_distance"] is None for t in r["trace"] if t not in measured)
        if r["stop_pass"] is not None:
            assert r["trace"][r["stop_pass"]]["flip"] == pytest.approx(r["stop_flip"])
        if r["method"] == "fixed":  # read off the uniform run: its pass at 16 spp, its render seconds
            assert r["stop_spp"] == 16 and not r["converged"] and r["stop_reason"] == "max_spp"
            source = next(u for u in rows if u["run_id"] == r["derived_from"])
            assert (source["method"], source["scene"], source["seed"]) == ("monitor-uniform", r["scene"], r["seed"])
            assert [t["true_distance"] for t in r["trace"]] == [t["true_distance"] for t in source["trace"]]
            assert [t["wall"] for t in r["trace"]] == [t["render_wall"] for t in source["trace"]]
            assert r["stop_wall"] == r["trace"][r["stop_pass"]]["wall"] < source["trace"][r["stop_pass"]]["wall"]
            assert "policy" not in r and "fixed" not in r
        if r["method"] == "cycles-sweep":
            assert r["passes"] == r["stop_pass"] + 1  # its render ends at its stop
            assert r["oracle_spp"] is None and r["oracle_interpolated"] is None  # the truth at its end only
    for sc in s["scenes"]:
        points = [(r["cycles_threshold"], r["stop_true"]) for r in rows
                  if r["scene"] == sc["scene"] and r["method"].startswith("cycles")]
        assert sc["cycles_needed_threshold"] == cycles_needed(points, study.grid.threshold)
        fixed = [r for r in rows if r["scene"] == sc["scene"] and r["method"] == "fixed"]
        assert sc["flip_target"] == _flip_target(fixed, sc["equal_distance"])
        assert sc["uniform_flip_spp"] == _flip_spp(fixed, sc["flip_target"])[0]
    out = study.out_dir
    with open(out / "report.csv") as f:
        table = list(csv.DictReader(f))
    assert [(t["scene"], t["method"]) for t in table] == [(m["scene"], m["method"]) for m in s["methods"]]
    assert {m["method"] for m in s["methods"]} >= {"cycles 0.16", "cycles 0.02", "fixed"}
    for t, m in zip(table, s["methods"]):
        group = [r for r in rows if (r["scene"], _label(r)) == (m["scene"], m["method"])]
        assert int(t["false_stops"]) == sum(r["false_stop"] for r in group)
        assert float(t["stop_spp_median"]) == pytest.approx(np.median([r["stop_spp"] for r in group]))
    text = (out / "report.md").read_text()
    assert "monitor experiment scenes" in text and "## At equal FLIP" in text
    for sc in s["scenes"]:
        assert (f"| {sc['scene']} | {fmt(sc['reference_noise'])} | {sc['monitor_false_stops']} "
                f"({sc['monitor_runs']}) |") in text
        assert sc["reference_noise"] == rows[[r["scene"] for r in rows].index(sc["scene"])]["reference_noise"] > 0
    assert {f"{k}-{n}.png" for k in ("distance", "stops") for n in ("sky", "textures")} <= {p.name for p in out.iterdir()}
    assert len(list((out / "references").glob("*.exr"))) == 2


def test_the_first_seeds_pictured_runs_keep_their_stopped_images(study):
    from monitor.experiments.scenes import PICTURED, kept_picture
    from monitor.experiments.stopping.runs import judged

    n = study.grid.resolution
    for r in study.rows:
        kept = kept_picture(study.out_dir, r)
        assert (kept is not None) == (r["method"] in PICTURED and r["seed"] == study.grid.seeds[0])
        if kept is None:
            continue
        assert kept["image"].shape == (n, n, 3) and kept["count"].shape == kept["distance"].shape == (n, n)
        at = r["trace"][r["stop_pass"] if r["stop_pass"] is not None else -1]
        assert float(kept["count"].mean()) == pytest.approx(at["spp"])
        if r["stop_pass"] is not None:
            assert judged(float(np.nanmean(kept["distance"])), r["reference_noise"]) == pytest.approx(r["stop_true"],
                                                                                                    rel=1e-5)


def test_a_render_stopped_by_hand_makes_the_fixed_rows_image(study):
    """The premise of fixed_rows: uniform passes of one seed are the uniform monitor run's, image for image."""
    from monitor.experiments.scenes import kept_picture, scene_path
    from monitor.render import ProgressiveRenderer

    g = study.grid
    row = next(r for r in study.rows if r["method"] == "fixed" and r["seed"] == g.seeds[0])
    r = ProgressiveRenderer(str(scene_path(row["scene"])), seed=row["seed"], resolution=g.resolution)
    for t in row["trace"]:  # uniform passes of the sizes the run's updates planned, up to fixed_spp
        if float(np.mean(r.count)) >= g.fixed_spp:
            break
        r.render_pass(int(t["spp"] - float(np.mean(r.count))))
    np.testing.assert_array_equal(r.image(), kept_picture(study.out_dir, row)["image"])


def test_the_fixed_method_needs_the_uniform_runs_it_is_read_off():
    with pytest.raises(ValueError, match="read off the monitor-uniform runs.*add monitor-uniform to --methods"):
        Grid(methods=("monitor-adaptive", "fixed"))
    with pytest.raises(ValueError, match=r"fixed_spp \(1024\) must lie in \(0, max_spp = 512\]"):
        Grid(fixed_spp=1024)


def test_a_value_given_twice_is_one_run():
    g = Grid(scenes=("sky", "sky"), methods=("monitor-uniform", "monitor-uniform"), seeds=(0, 0, 1))
    assert (g.scenes, g.methods, g.seeds) == (("sky",), ("monitor-uniform",), (0, 1))  # seeds counted once each


def test_the_study_resumes_without_rendering_again(study):
    from monitor.experiments.scenes import run

    again = run(study.out_dir, study.grid, workers=1, references=study.out_dir / "references")
    assert [r["run_id"] for r in again.rows] == [r["run_id"] for r in study.rows]
    assert again.seconds < study.seconds


def test_a_tail_traces_the_runs_past_their_stop_and_oracle(tmp_path):
    pytest.importorskip("mitsuba")
    from monitor.experiments.scenes import run

    with pytest.raises(ValueError, match="tail must be a factor of at least 1 on the spp, got 0.5"):
        Grid(tail=0.5)
    grid = Grid(scenes=("sky",), methods=("monitor-adaptive",), seeds=(0,), resolution=24, max_spp=48,
                reference_spp=96, tail=2.0)
    assert "--tail 2" in grid.command(tmp_path)
    (r,) = run(tmp_path, grid, workers=1, references=tmp_path / "references").rows
    assert r["tail"] == 2.0 and r["stop_spp"] is not None and r["oracle_spp"] is not None
    end = min(grid.max_spp, 2.0 * max(r["stop_spp"], r["oracle_spp"]))
    assert r["final_spp"] >= end > r["trace"][-2]["spp"]  # the first pass at or past it ends the run


def test_the_cli_registers_the_study():
    from monitor.cli import build_parser

    args = build_parser().parse_args(["experiment", "scenes", "--out", "x", "--scenes", "sky", "--seeds", "3"])
    from monitor.experiments.scenes_cli import scenes_grid

    assert scenes_grid(args).scenes == ("sky",) and scenes_grid(args).seeds == (3,) and scenes_grid(args).tail == 1.0
    args = build_parser().parse_args(["experiment", "scenes", "--out", "x", "--tail", "1.5"])
    assert scenes_grid(args).tail == 1.5


# --------------------------------------------------------------------------- the reference's own noise


def test_judged_takes_the_reference_noise_out_in_quadrature():
    from monitor.experiments.stopping.runs import judged

    assert judged(5.0, 3.0) == pytest.approx(4.0)
    assert judged(2.0, 3.0) == 0.0  # a distance below the reference's own noise: nothing left to see
    assert judged(None, 3.0) is None and judged(2.5, 0.0) == 2.5 and judged(2.5, None) == 2.5  # None: not known


def test_a_references_noise_is_its_distance_to_an_independent_render_of_as_many_samples(tmp_path):
    """Two renders of N spp differ by sqrt(2) times each one's error: the halves must say the same."""
    from monitor.distance import Comparison
    from monitor.experiments.scenes import reference_images
    from monitor.experiments.stopping.runs import reference_noise
    from monitor.io import read_exr
    from monitor.loop import RenderSettings
    from monitor.render import ProgressiveRenderer

    grid = Grid(scenes=("textures",), resolution=32, max_spp=16, fixed_spp=8, reference_spp=64)
    (ref, path), = reference_images(tmp_path, grid).values()
    assert ref.attributes["monitor.even_spp"] == ref.attributes["monitor.odd_spp"] == 32
    even, odd = (read_exr(path, layer=h).rgb for h in ("even", "odd"))
    np.testing.assert_allclose((even + odd) / 2, ref.rgb, rtol=1e-5, atol=1e-7)
    noise = reference_noise(ref, RenderSettings(scene=str(scene_path("textures")), resolution=32))
    other = ProgressiveRenderer(str(scene_path("textures")), seed=5, resolution=32)
    other.render_spp(64)
    apart = Comparison(ref.rgb, other.image(), ids=other.ids, fov_x=other.fov_x, fov_y=other.fov_y).full_map().mean
    assert noise == pytest.approx(apart / math.sqrt(2), rel=0.1)


def test_a_cached_reference_without_its_halves_is_rendered_again(tmp_path):
    from monitor.experiments.scenes import reference_images
    from monitor.io import read_exr, write_exr

    grid = Grid(scenes=("textures",), resolution=16, max_spp=8, fixed_spp=8, reference_spp=16)
    (ref, path), = reference_images(tmp_path, grid).values()
    write_exr(path, {"RGB": ref.rgb})  # as references were cached before they kept their halves
    (again, _), = reference_images(tmp_path, grid).values()
    assert "monitor.odd_spp" in again.attributes and "even.R" in read_exr(path).channels
    np.testing.assert_array_equal(again.rgb, ref.rgb)  # the same seed, the same image
    path.write_bytes(path.read_bytes()[:200])  # a cache file cut short is rendered again too
    (cut, _), = reference_images(tmp_path, grid).values()
    np.testing.assert_array_equal(cut.rgb, ref.rgb)


def test_render_spp_can_cap_its_passes():
    from monitor.render import ProgressiveRenderer

    r = ProgressiveRenderer(None, seed=0, resolution=8)
    r.render_spp(6, pass_spp=3)
    assert (r.count_even == 3).all() and (r.count_odd == 3).all()


def test_a_reference_without_halves_has_no_known_noise(tmp_path):
    from monitor.experiments.stopping.runs import reference_noise
    from monitor.io import read_exr, write_exr
    from monitor.loop import RenderSettings

    path = write_exr(tmp_path / "given.exr", {"RGB": np.full((8, 8, 3), 0.5, np.float32)})
    assert reference_noise(read_exr(path), RenderSettings(resolution=8)) is None


def test_the_closing_lines_name_an_earlier_runs_pictures_left_in_the_folder(tmp_path):
    from monitor.experiments.tables import written

    for name in ("distance-sky.png", "stops-sky.png", "distance-glossy.png"):
        (tmp_path / name).write_bytes(b"")
    assert written([tmp_path / "distance-sky.png", tmp_path / "stops-sky.png"], tmp_path) == [
        f"wrote 2 files into {tmp_path} (see report.md)",
        f"note: {tmp_path} also holds distance-glossy.png, from an earlier run that this report does not describe"]
    assert written([tmp_path / n for n in ("distance-sky.png", "stops-sky.png", "distance-glossy.png")],
                   tmp_path) == [f"wrote 3 files into {tmp_path} (see report.md)"]
