"""The ``monitor`` command line, end to end on small EXR pairs written here."""

import csv
import json
import re
from pathlib import Path

import numpy as np
import OpenEXR
import pytest
from PIL import Image

from monitor import cli
from monitor.cli import main
from monitor.io import read_dist, read_exr, write_exr
from monitor.viewing import Viewing

H = W = 32
FOV = 40.0
ATTRS = {"monitor.fov_x": FOV, "monitor.white_luminance": 1.0, "monitor.colour_space": "srgb-linear"}


def _pair(seed=0, noise=0.04):
    """A flat two-object scene and a noisy copy of it (dist spans the paper's thresholds)."""
    ref = np.full((H, W, 3), 0.4, np.float32)
    ref[:, W // 2 :] = (0.1, 0.6, 0.2)
    ids = np.zeros((H, W), np.uint32)
    ids[:, W // 2 :] = 1
    rng = np.random.default_rng(seed)
    test = (ref * (1 + noise * rng.standard_normal((H, W, 3)))).astype(np.float32)
    return ref, test, ids


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """The pair as two EXR files with ids and viewing attributes, written once per module."""
    tmp_path = tmp_path_factory.mktemp("pair")
    ref, test, ids = _pair()
    r = write_exr(tmp_path / "ref.exr", {"RGB": ref, "shape_id": ids}, attributes=ATTRS)
    t = write_exr(tmp_path / "test.exr", {"RGB": test, "shape_id": ids}, attributes=ATTRS)
    return str(r), str(t)


def _error(capture, argv, match):
    """Run ``argv``; it must fail with status 2 and one ``monitor: error:`` line only.

    ``capture`` is pytest's capsys or capfd (the latter also sees C-level output).
    """
    capture.readouterr()
    assert main(argv) == 2
    out, err = capture.readouterr()
    assert out == ""
    assert err.endswith("\n") and err.count("\n") == 1, err
    assert err.startswith("monitor: error: ")
    assert re.search(match, err), err
    return err


# --------------------------------------------------------------------------- success


def test_json_output_parses_and_matches_the_python_api(files, capsys):
    from monitor.distance import Comparison, distance_map, global_distance

    ref_path, test_path = files
    assert main(["compare", ref_path, test_path, "--full", "--quadtree", "--json"]) == 0
    out, err = capsys.readouterr()
    assert err == ""  # no progress bar in --json mode without --progress
    assert out.count("\n") == 1
    summary = json.loads(out)
    assert set(summary) >= {
        "mean", "stderr", "n", "seed", "full_mean", "percentiles", "adaptive_mean",
        "adaptive_leaves", "invalid", "seconds", "params",
    }
    assert set(summary["percentiles"]) == {"p50", "p90", "p95", "p99"}
    assert set(summary["seconds"]) >= {"global", "full", "adaptive", "total"}

    ref, test, ids = _pair()
    kw = dict(ids=ids, fov_x=FOV, white_luminance=1.0)
    # one default draw (stratified) in the CLI and the API
    g = global_distance(ref, test, n=2000, seed=0, **kw)
    assert g.params["sampling"] == "stratified"
    assert summary["mean"] == pytest.approx(g.mean, rel=1e-12)
    assert summary["stderr"] == pytest.approx(g.stderr, rel=1e-12)
    assert (summary["n"], summary["seed"], summary["invalid"]) == (g.n, 0, 0)  # stratified: one per pixel at most
    full = distance_map(ref, test, **kw)
    assert summary["full_mean"] == pytest.approx(float(np.nanmean(full.map)), rel=1e-6)
    assert summary["percentiles"]["p90"] == pytest.approx(np.percentile(full.map, 90), rel=1e-6)
    # The CLI's steps on one pair: the Table I table its global distance makes serves the
    # adaptive map too (a fresh pair's table path and LLAB path agree to float32 rounding only).
    cmp = Comparison(ref, test, **kw)
    cmp.global_distance(n=2000, seed=0)
    cmp.full_map()
    a = cmp.adaptive_map(seed=0)
    assert summary["adaptive_leaves"] == len(a.leaves)
    assert summary["adaptive_mean"] == pytest.approx(a.mean, rel=1e-12)
    p = summary["params"]
    assert (p["fov_x"], p["white_luminance"], p["colour_space"]) == (FOV, 1.0, "srgb-linear")
    assert (p["pool"], p["surround"], p["chroma"], p["luminance"]) == ("mean", "smooth", "luo1996", 6.83e5)
    assert p["ids"] == f"{ref_path}:shape_id" and p["samples"] == 2000 and p["sampling"] == "stratified"


def test_out_writes_every_file_consistently(files, tmp_path, capsys):
    out_dir = tmp_path / "result"
    argv = ["compare", *files, "--quadtree", "--out", str(out_dir), "--json"]
    assert main(argv) == 0
    summary = json.loads(capsys.readouterr().out)
    names = {"distance.exr", "distance.png", "distance-colour.png", "distance.dist",
             "adaptive.exr", "adaptive.png", "adaptive-leaves.json", "summary.png"}
    assert {p.name for p in out_dir.iterdir()} == names
    assert sorted(summary["outputs"]) == sorted(str(out_dir / n) for n in names)
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []  # staging removed

    dmap = read_dist(out_dir / "distance.dist", (H, W))
    with OpenEXR.File(str(out_dir / "distance.exr"), separate_channels=True) as f:
        np.testing.assert_array_equal(f.channels()["distance"].pixels, dmap)
        assert json.loads(f.header()["monitor.params"])["fov_x"] == FOV
    assert summary["full_mean"] == pytest.approx(float(np.nanmean(dmap)), rel=1e-6)
    with Image.open(out_dir / "distance.png") as im:
        grey = np.asarray(im)
    assert grey.shape == (H, W)
    # the paper's rule, checked on the written map: black below 2.5, white above 6
    assert ((dmap < 2.5).any() and (dmap > 6).any())
    np.testing.assert_array_equal(grey[dmap < 2.5], 0)
    np.testing.assert_array_equal(grey[dmap > 6.0], 255)
    with Image.open(out_dir / "distance-colour.png") as im:
        assert im.size == (W, H) and im.mode == "RGB"
    with Image.open(out_dir / "adaptive.png") as im:
        assert im.size == (W, H) and im.mode == "RGB"
    with Image.open(out_dir / "summary.png") as im:  # reference, test, full and adaptive maps side by side
        assert im.format == "PNG" and im.size[0] > 3 * im.size[1]
    leaves = json.loads((out_dir / "adaptive-leaves.json").read_text())["leaves"]
    assert len(leaves) == summary["adaptive_leaves"]
    assert sum(h * w for _, _, h, w, _ in leaves) == H * W
    # a second comparison into the folder, without --quadtree: the first one's quadtree files stay, named
    assert main(["compare", *files, "--out", str(out_dir)]) == 0
    assert capsys.readouterr().err.strip() == (f"monitor: note: {out_dir} still holds adaptive-leaves.json, "
                                               "adaptive.exr, adaptive.png of an earlier comparison, which this "
                                               "one does not replace")
    assert {p.name for p in out_dir.iterdir()} == names


def test_layer_picks_the_colour_of_multilayer_exrs(files, tmp_path, capsys):
    """Blender-style files: RGB only as NAME.R, NAME.G, NAME.B, with other RGB layers beside it."""
    ref, test, ids = _pair()
    paths = []
    for name, rgb in (("r.exr", ref), ("t.exr", test)):
        layers = {"ViewLayer.Combined": rgb, "ViewLayer.DiffCol": np.ones_like(rgb)}
        channels = {f"{layer}.{c}": v[..., i] for layer, v in layers.items() for i, c in enumerate("RGB")}
        paths.append(str(write_exr(tmp_path / name, {**channels, "shape_id": ids}, attributes=ATTRS)))
    _error(capsys, ["compare", *paths], r"several RGB layers \(ViewLayer.Combined, ViewLayer.DiffCol\).*--layer NAME")
    assert main(["compare", *paths, "--layer", "ViewLayer.Combined", "--json"]) == 0
    layered = json.loads(capsys.readouterr().out)["mean"]
    assert main(["compare", *files, "--json"]) == 0
    assert layered == json.loads(capsys.readouterr().out)["mean"]


def test_xyz_exrs_as_a_mitsuba_xyz_film_writes_them_give_the_rgb_pair_s_distance(tmp_path, capsys):
    import colour

    ref, test, ids = _pair()
    to_xyz = colour.RGB_COLOURSPACES["sRGB"].matrix_RGB_to_XYZ
    paths = {}
    for kind in ("rgb", "xyz"):
        for name, rgb in (("r", ref), ("t", test)):
            c = {"RGB": rgb} if kind == "rgb" else dict(zip("XYZ", np.moveaxis((rgb @ to_xyz.T).astype(np.float32), -1, 0)))
            paths.setdefault(kind, []).append(str(write_exr(tmp_path / f"{name}-{kind}.exr", {**c, "shape_id": ids})))
    xyz = read_exr(paths["xyz"][0])
    assert xyz.colour_space == "srgb-linear" and read_exr(paths["rgb"][0]).colour_space is None
    np.testing.assert_allclose(xyz.rgb, ref, atol=1e-6)  # read back as the linear sRGB it was made from
    means = []
    for kind in ("rgb", "xyz"):
        assert main(["compare", *paths[kind], "--ppd", "20", "--json"]) == 0
        means.append(json.loads(capsys.readouterr().out)["mean"])
    assert means[1] == pytest.approx(means[0], rel=1e-5)
    # an RGB reference without a header against an XYZ test (a Mitsuba XYZ film)
    assert main(["compare", paths["rgb"][0], paths["xyz"][1], "--ppd", "20", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["mean"] == pytest.approx(means[0], rel=1e-5)


def test_luminance_exrs_as_a_mitsuba_luminance_film_writes_them_are_judged_as_their_grey(tmp_path, capsys):
    ref, test, ids = _pair()
    means = []
    for kind in ("grey", "y"):
        paths = []
        for name, rgb in (("r", ref), ("t", test)):
            y = rgb @ np.array([0.2126, 0.7152, 0.0722], np.float32)
            c = {"RGB": np.repeat(y[..., None], 3, axis=-1)} if kind == "grey" else {"Y": y}
            paths.append(str(write_exr(tmp_path / f"{name}-{kind}.exr", {**c, "shape_id": ids})))
        assert main(["compare", *paths, "--ppd", "20", "--json"]) == 0
        means.append(json.loads(capsys.readouterr().out)["mean"])
    assert means[1] == pytest.approx(means[0], rel=1e-6) and means[0] > 0


def test_several_tests_give_one_result_each_as_alone(files, tmp_path, capsys):
    ref_path, test_path = files
    _, other, ids = _pair(seed=1, noise=0.02)
    other_path = str(write_exr(tmp_path / "other.exr", {"RGB": other, "shape_id": ids}, attributes=ATTRS))
    alone = []
    for t in (test_path, other_path):
        assert main(["compare", ref_path, t, "--json"]) == 0
        alone.append(json.loads(capsys.readouterr().out))
    table = tmp_path / "rows.csv"
    assert main(["compare", ref_path, test_path, other_path, "--json", "--csv", str(table)]) == 0
    lines = capsys.readouterr().out.splitlines()
    together = [json.loads(line) for line in lines]
    assert [(r["test"], r["mean"], r["stderr"]) for r in together] == [(r["test"], r["mean"], r["stderr"]) for r in alone]
    with open(table, newline="") as f:
        assert [row["test"] for row in csv.DictReader(f)] == [test_path, other_path]
    assert main(["compare", ref_path, test_path, other_path]) == 0  # a table: a row per test
    header, *rows = capsys.readouterr().out.splitlines()
    assert header.split() == ["test", "distance", "stderr", "p95", "invalid"]
    assert [(r.split()[0], float(r.split()[1])) for r in rows] == [
        (t["test"], pytest.approx(t["mean"], rel=1e-3)) for t in alone]
    # one comparison's maps to a folder; a test of another size fails before any result
    _error(capsys, ["compare", ref_path, test_path, other_path, "--out", str(tmp_path / "o")],
           r"--out holds the maps of one comparison, and 2 tests were given; give one TEST with --out")
    small = write_exr(tmp_path / "small.exr", {"RGB": np.ones((16, 16, 3), np.float32)}, attributes=ATTRS)
    _error(capsys, ["compare", ref_path, test_path, str(small)], r"small\.exr must have the same shape")
    assert not (tmp_path / "o").exists()


def test_csv_appends_rows_with_one_header(files, tmp_path, capsys):
    table = tmp_path / "runs.csv"
    for seed in (0, 1):
        assert main(["compare", *files, "--csv", str(table), "--seed", str(seed), "--json"]) == 0
    means = [json.loads(line)["mean"] for line in capsys.readouterr().out.splitlines()]
    with open(table, newline="") as f:
        rows = list(csv.reader(f))
    assert rows[0] == list(cli.CSV_COLUMNS) and len(rows) == 3
    col = rows[0].index("mean")
    assert [float(r[col]) for r in rows[1:]] == pytest.approx(means, rel=1e-12)
    assert [r[rows[0].index("seed")] for r in rows[1:]] == ["0", "1"]
    assert json.loads(rows[2][rows[0].index("params")])["seed"] == 1


def test_human_summary_and_progress_bar(files, capsys):
    assert main(["compare", *files, "--full", "--progress"]) == 0
    out, err = capsys.readouterr()
    assert out.startswith("global distance ") and "full-map mean" in out
    assert err.endswith(f"100% ({H * W}/{H * W})\n")
    assert main(["compare", *files, "--json"]) == 0
    viewing = json.loads(capsys.readouterr().out)["params"]
    assert main(["compare", *files]) == 0
    assert f"viewing         {Viewing.from_params(viewing)}\n" in capsys.readouterr().out  # the one it judged with


def test_compare_says_when_the_reference_is_shown_too_dark(capsys):
    bundled = [str(Path(cli.__file__).parent / "data" / f"cornell-{n}spp.exr") for n in (1024, 16)]
    assert main(["compare", *bundled, "--exposure", "-6"]) == 0
    note = capsys.readouterr().out.splitlines()[-1]
    assert re.fullmatch(r"note: at -6 EV the reference is mostly dark, which hides its noise, so the distance "
                        r"reads small; judge it as you will view it, e\.g\. --exposure (\S+)", note)
    assert float(note.split()[-1]) > -6
    assert main(["compare", *bundled]) == 0
    assert "note:" not in capsys.readouterr().out


def test_flags_override_the_file_attributes(files, tmp_path, capsys):
    ids = np.zeros((H, W), np.int64)
    np.save(tmp_path / "ids.npy", ids)
    argv = ["compare", *files, "--fov-x", "30", "--white-luminance", "2", "--pool", "median",
            "--ids", str(tmp_path / "ids.npy"), "--samples", "100", "--json"]
    assert main(argv) == 0
    s = json.loads(capsys.readouterr().out)
    assert (s["params"]["fov_x"], s["params"]["white_luminance"], s["params"]["pool"]) == (30.0, 2.0, "median")
    assert s["params"]["ids"] == str(tmp_path / "ids.npy") and s["n"] == 100
    assert main(["compare", *files, "--ppd", "10", "--json"]) == 0
    p = json.loads(capsys.readouterr().out)["params"]
    assert p["ppd"] == 10.0 and "fov_x" not in p


def test_files_without_ids_compare_whole_focus(tmp_path, capsys):
    ref, test, _ = _pair()
    r = write_exr(tmp_path / "r.exr", {"RGB": ref}, attributes=ATTRS)
    t = write_exr(tmp_path / "t.exr", {"RGB": test}, attributes=ATTRS)
    assert main(["compare", str(r), str(t), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["params"]["ids"] is None


def test_help_and_version(capsys):
    assert main(["--help"]) == 0
    assert "compare" in capsys.readouterr().out
    assert main(["--version"]) == 0
    import monitor

    assert capsys.readouterr().out.strip() == f"monitor {monitor.__version__}"
    assert main([]) == 2


# --------------------------------------------------------------------------- errors


def test_missing_truncated_and_non_exr_files(files, tmp_path, capfd):
    ref_path, test_path = files
    _error(capfd, ["compare", str(tmp_path / "gone.exr"), test_path], r"gone\.exr: no such image file")
    data = open(test_path, "rb").read()
    (tmp_path / "cut.exr").write_bytes(data[: len(data) // 2])
    capfd.readouterr()
    assert main(["compare", ref_path, str(tmp_path / "cut.exr")]) == 2
    out, err = capfd.readouterr()  # fd level: OpenEXR's own messages must not leak
    assert out == "" and err.count("\n") == 1 and "cut.exr is truncated or corrupt" in err
    (tmp_path / "text.exr").write_text("not an image")
    _error(capfd, ["compare", ref_path, str(tmp_path / "text.exr")],
           r"text\.exr is neither an OpenEXR file nor a picture Pillow reads; give an \.exr, \.png or \.jpg image")


def test_pictures_are_compared_as_a_screen_shows_them(files, tmp_path, capsys):
    from monitor.display import tonemap

    ref_path, test_path = files
    ref, test = read_exr(ref_path), read_exr(test_path)
    for name, image in (("ref.png", ref), ("test.png", test)):
        Image.fromarray(tonemap(image.rgb)).save(tmp_path / name)
    assert main(["compare", ref_path, test_path, "--json"]) == 0
    exr = json.loads(capsys.readouterr().out)
    assert main(["compare", str(tmp_path / "ref.png"), str(tmp_path / "test.png"), "--fov-x", str(FOV),
                 "--ids", ref_path, "--json"]) == 0
    png = json.loads(capsys.readouterr().out)
    assert png["params"]["viewing"] == "display" and png["params"]["exposure"] == 0
    assert png["mean"] == pytest.approx(exr["mean"], abs=0.3)  # the same pictures, in 8-bit steps
    # an EXR against its own picture: 8-bit steps (the EXR records the emitter viewing: ask for the display's)
    _error(capsys, ["compare", test_path, str(tmp_path / "test.png")],
           r"test\.png is a display picture \(sRGB code values\), judged only as a screen shows it; use "
           r"--viewing display at 0 EV, not emitter white 1")
    assert main(["compare", test_path, str(tmp_path / "test.png"), "--viewing", "display", "--json"]) == 0
    assert 0 < json.loads(capsys.readouterr().out)["mean"] < 0.5
    _error(capsys, ["compare", str(tmp_path / "ref.png"), str(tmp_path / "test.png")],
           r"no field of view: .*ref\.png has no monitor\.fov_x attribute; pass --fov-x DEG or --ppd N")
    _error(capsys, ["compare", ref_path, str(tmp_path / "test.png"), "--exposure", "1"],
           r"test\.png is a display picture \(sRGB code values\), judged only as a screen shows it; use "
           r"--viewing display at 0 EV, not display at 1 EV")
    _error(capsys, ["compare", str(tmp_path / "ref.png"), str(tmp_path / "test.png"), "--layer", "Combined"],
           r"ref\.png is a picture, not an EXR: it has no layer 'Combined'; drop --layer")


def test_missing_viewing_and_white(tmp_path, capsys):
    ref, test, _ = _pair()
    bare_r = write_exr(tmp_path / "r.exr", {"RGB": ref})
    bare_t = write_exr(tmp_path / "t.exr", {"RGB": test})
    args = ["compare", str(bare_r), str(bare_t)]
    _error(capsys, args, r"no field of view: .*r\.exr has no monitor\.fov_x attribute; pass --fov-x DEG or --ppd N")
    # No viewing recorded: the display's (white 1, clipped at 1), said in the result.
    assert main(args + ["--fov-x", "40", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["params"]["viewing"] == "display" and out["params"]["white_luminance"] == 1.0
    _error(capsys, args + ["--fov-x", "40", "--viewing", "emitter"],
           r"--viewing emitter needs the scene's emitter white, which .*r\.exr does not record; give that white "
           r"instead of --viewing emitter: --white-luminance Y")
    assert main(args + ["--fov-x", "40", "--white-luminance", "2", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["params"]["viewing"] == "white" and out["params"]["white_luminance"] == 2.0
    assert main(args + ["--fov-x", "40", "--white-luminance", str(ref.max() / 100)]) == 0  # a white far too low
    note = capsys.readouterr().out.splitlines()[-1]
    assert note.startswith("note: the reference's brightest 1 % of pixels are ") and \
        "times the explicit white" in note and "give a white of at least --white-luminance " in note


def test_compare_reads_the_viewing_back(tmp_path, capsys):
    ref, test, ids = _pair()
    seen = {**ATTRS, "monitor.viewing": "display", "monitor.exposure": 1.0, "monitor.white_luminance": 0.5}
    r = write_exr(tmp_path / "r.exr", {"RGB": ref, "shape_id": ids}, attributes=seen)
    t = write_exr(tmp_path / "t.exr", {"RGB": test}, attributes=seen)
    assert main(["compare", str(r), str(t), "--json"]) == 0
    p = json.loads(capsys.readouterr().out)["params"]
    assert (p["viewing"], p["exposure"], p["white_luminance"]) == ("display", 1.0, 0.5)
    assert main(["compare", str(r), str(t), "--json", "--exposure", "0"]) == 0
    p = json.loads(capsys.readouterr().out)["params"]
    assert (p["viewing"], p["exposure"], p["white_luminance"]) == ("display", 0.0, 1.0)
    # a test judged under another viewing: the reference's is used, and said so
    e = write_exr(tmp_path / "e.exr", {"RGB": test}, attributes={**seen, "monitor.viewing": "emitter",
                                                                  "monitor.exposure": 0.0})
    assert main(["compare", str(r), str(e), "--json"]) == 0
    out, err = capsys.readouterr()
    assert json.loads(out)["params"]["viewing"] == "display"
    assert err == (f"monitor: note: {r} records the viewing 'display at 1 EV' and {e} 'emitter white 0.5'; "
                   "both are judged with the reference's (--viewing chooses another)\n")


def test_disagreeing_attributes(tmp_path, capsys):
    ref, test, _ = _pair()
    r = write_exr(tmp_path / "r.exr", {"RGB": ref}, attributes=ATTRS)
    t = write_exr(tmp_path / "t.exr", {"RGB": test}, attributes={**ATTRS, "monitor.fov_x": 45.0})
    _error(capsys, ["compare", str(r), str(t)], r"disagree on monitor\.fov_x \(40\.0 vs 45\.0\); pass --fov-x")
    assert main(["compare", str(r), str(t), "--fov-x", "40", "--json"]) == 0
    capsys.readouterr()


def test_core_errors_leave_existing_outputs_alone(files, tmp_path, capsys):
    ref_path, _ = files
    small = write_exr(tmp_path / "small.exr", {"RGB": np.ones((16, 16, 3), np.float32)}, attributes=ATTRS)
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    (out_dir / "distance.png").write_bytes(b"old")
    _error(capsys, ["compare", ref_path, str(small), "--out", str(out_dir)],
           r"same shape, got \(32, 32, 3\) and \(16, 16, 3\)")
    assert [p.name for p in out_dir.iterdir()] == ["distance.png"]
    assert (out_dir / "distance.png").read_bytes() == b"old"

    bad_space = write_exr(tmp_path / "xyz.exr", {"RGB": np.ones((H, W, 3), np.float32)},
                          attributes={**ATTRS, "monitor.colour_space": "adobe"})
    _error(capsys, ["compare", str(bad_space), str(bad_space)], r"colour_space must be one of")


def test_bad_ids_file(files, tmp_path, capsys):
    np.save(tmp_path / "ids.npy", np.zeros((8, 8), np.int32))
    _error(capsys, ["compare", *files, "--ids", str(tmp_path / "ids.npy")],
           r"ids must have the image's shape \(32, 32\), got \(8, 8\)")


def test_usage_errors_are_one_line(files, tmp_path, capsys):
    _error(capsys, ["compare", *files, "--samples", "0"], r"argument --samples: must be positive, got 0")
    _error(capsys, ["compare", *files, "--luminance", "inf"], r"argument --luminance: must be a finite number, got inf")
    _error(capsys, ["compare", *files, "--fov-x", "40", "--ppd", "10"], r"not allowed with argument")
    _error(capsys, ["compare", *files, "--alpha", "80"], r"--alpha: only used with --quadtree; add it or drop them \(see 'monitor compare --help'\)")
    _error(capsys, ["compare", *files, "--pool", "max"], r"invalid choice: 'max'")
    table = tmp_path / "other.csv"
    table.write_text("a,b\n1,2\n")
    _error(capsys, ["compare", *files, "--csv", str(table), "--out", str(tmp_path / "o")],
           r"other\.csv has columns a,b, not monitor's")
    assert table.read_text() == "a,b\n1,2\n" and not (tmp_path / "o").exists()
    # the OS's refusals as a user reads them: the path given and why, no errno
    _error(capsys, ["compare", *files, "--csv", str(table / "rows.csv")],
           rf"{table}: a file stands where a folder is needed; choose another path$")


def test_compare_dispersion_writes_maps(tmp_path):
    from pathlib import Path

    from PIL import Image

    from monitor.cli import main

    data = Path(__file__).resolve().parents[1] / "monitor" / "data"
    out = tmp_path / "out"
    rc = main(["compare", str(data / "cornell-1024spp.exr"), str(data / "cornell-16spp.exr"),
               "--dispersion", "--out", str(out)])
    assert rc == 0
    pngs = sorted(p.name for p in out.glob("dispersion*.png"))
    assert len(pngs) >= 4
    for name in pngs:
        assert Image.open(out / name).size == (128, 128)
    assert list(out.glob("dispersion*.exr"))


def test_compare_dispersion_needs_out(capsys):
    from monitor.cli import main

    assert main(["compare", "a.exr", "b.exr", "--dispersion"]) == 2
    assert "--dispersion writes pictures" in capsys.readouterr().err


# --------------------------------------------------------------------------- render, demo: scenes

SCENE = """<scene version="3.0.0">
  <integrator type="path"><integer name="max_depth" value="3"/></integrator>
  <sensor type="{sensor}">
    {fov}
    <transform name="to_world"><lookat origin="0, 0, 4" target="0, 0, 0" up="0, 1, 0"/></transform>
    <film type="hdrfilm"><integer name="width" value="40"/><integer name="height" value="24"/>{rfilter}</film>
  </sensor>
  <shape type="rectangle"><bsdf type="diffuse"/></shape>
  <shape type="sphere"><point name="center" value="0.5, 0, 0.5"/><float name="radius" value="0.3"/></shape>
  <shape type="rectangle">
    <transform name="to_world"><translate value="0, 0, 3"/></transform>
    <emitter type="area"><rgb name="radiance" value="4"/></emitter>
  </shape>
</scene>
"""

# the small scenes show no noise: a patience longer than any of their renders ends each at max_spp
FAST = ["--pass-spp", "4", "--max-spp", "8", "--patience", "99", "--samples", "64", "--quiet", "--json"]


def _scene(folder, *, sensor="perspective", rfilter=""):
    """A 40x24 film (not square) that ``render`` must keep, lit by an area light."""
    fov = '<float name="fov" value="40"/>' if sensor == "perspective" else ""
    path = folder / f"{sensor}{'-filtered' if rfilter else ''}.xml"
    path.write_text(SCENE.format(sensor=sensor, fov=fov, rfilter=rfilter))
    return str(path)


def _render(capsys, argv):
    capsys.readouterr()
    assert main(argv) == 0, capsys.readouterr().err
    return json.loads(capsys.readouterr().out)


def test_scene_parameters_fill_the_files_names_as_mitsuba_d_does(tmp_path, capsys):
    pytest.importorskip("mitsuba")
    path = tmp_path / "lit.xml"
    path.write_text(Path(_scene(tmp_path)).read_text().replace('"4"/></emitter>', '"$light"/></emitter>'))
    _error(capsys, ["render", str(path), "--out", str(tmp_path / "none"), *FAST],
           r"undefined parameter: \$light; give it a value with -D light=VALUE$")
    assert not (tmp_path / "none").exists()  # a scene that does not load leaves no folder behind
    _error(capsys, ["render", str(path), "-D", "light=1", "-D", "lihgt=2", "--out", str(tmp_path / "y"), *FAST],
           r"the scene uses no \$lihgt: drop -D lihgt, or check the spelling$")
    _error(capsys, ["render", str(path), "-D", "light", "--out", str(tmp_path / "x")],
           r"a scene parameter is NAME=VALUE \(e.g. spp=64\), got 'light' \(see 'monitor render --help'\)")
    dim = _render(capsys, ["render", str(path), "-D", "light=1", "--out", str(tmp_path / "dim"), *FAST])
    bright = _render(capsys, ["render", str(path), "--define", "light=4", "--out", str(tmp_path / "bright"), *FAST])
    assert dim["settings"]["parameters"] == [["light", "1"]]
    ratio = read_exr(tmp_path / "bright" / "render.exr").rgb.mean() / read_exr(tmp_path / "dim" / "render.exr").rgb.mean()
    assert ratio == pytest.approx(4, rel=1e-4)  # the same samples, four times the light
    # a resume keeps the render's values and refuses others
    _error(capsys, ["render", "--resume", str(tmp_path / "dim"), "-D", "light=2"],
           r"--define cannot change mid-render")
    resumed = _render(capsys, ["render", "--resume", str(tmp_path / "dim"), "--max-spp", "12", "--quiet", "--json"])
    assert resumed["settings"]["parameters"] == [["light", "1"]] and resumed["final"]["spp"] == 12


def test_render_keeps_the_films_size_or_takes_w_x_h(tmp_path, capsys):
    pytest.importorskip("mitsuba")
    scene = _scene(tmp_path)
    kept = _render(capsys, ["render", scene, "--out", str(tmp_path / "kept"), *FAST])
    assert kept["settings"]["resolution"] is None
    assert read_exr(tmp_path / "kept" / "render.exr").shape == (24, 40)
    wide = _render(capsys, ["render", scene, "--resolution", "32x16", "--allocation", "uniform",
                            "--out", str(tmp_path / "wide"), *FAST])
    assert wide["settings"]["resolution"] == [32, 16] and wide["settings"]["allocation"] == "uniform"
    exr = read_exr(tmp_path / "wide" / "render.exr")
    assert exr.shape == (16, 32) and exr.fov_x == pytest.approx(40.0) and exr.ppd is None
    np.testing.assert_array_equal(exr.channels["spp"], 8)  # uniform allocation: the same spp everywhere


def test_render_says_when_its_picture_is_shown_too_dark_to_judge(tmp_path, capsys):
    pytest.importorskip("mitsuba")
    fast = [a for a in FAST if a != "--json"]
    assert main(["render", _scene(tmp_path), "--exposure", "-9", "--out", str(tmp_path / "dark"), *fast]) == 0
    note = capsys.readouterr().out.splitlines()[1]
    hint = float(re.search(r"e\.g\. --exposure (\S+)$", note).group(1))
    assert note.startswith("note: at -9 EV the picture is mostly dark, which hides its noise") and hint > -9
    assert main(["render", _scene(tmp_path), "--exposure", str(hint), "--out", str(tmp_path / "lit"), *fast]) == 0
    assert len(capsys.readouterr().out.splitlines()) == 1  # at the hint's exposure: no note


def test_render_says_when_the_distance_falls_slower_than_noise(tmp_path, capsys):
    """scenes/caustics.xml: the rate calibration raises the estimate, and the last line says so and what settles it."""
    from monitor.experiments.scenes import scene_path

    argv = ["render", str(scene_path("caustics")), "--resolution", "32", "--max-spp", "64", "--out", str(tmp_path)]
    assert main([*argv, "--quiet"]) == 0
    note = capsys.readouterr().out.splitlines()[1]
    assert re.fullmatch(r"note: the distance fell like spp\^-0\.\d\d, slower than noise's spp\^-0\.5 .* raised "
                        r"\d\.\d\dx to match, .* \(--policy reference --reference FILE; .*docs/stopping\.md\)", note)


def test_render_says_when_the_distance_grew_with_spp(tmp_path, capsys):
    """scenes/glass-lamp.xml: no stop while the samples still find the light, and the last line says why."""
    from monitor.experiments.scenes import scene_path

    argv = ["render", str(scene_path("glass-lamp")), "--resolution", "64", "--max-spp", "24", "--out", str(tmp_path)]
    assert main([*argv, "--quiet"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("stopped: max_spp at 24.0 spp")
    assert out[1].startswith("note: the distance grew with spp") and "--policy reference" in out[1]


def test_render_flag_errors_name_the_fix(tmp_path, capsys):
    pytest.importorskip("mitsuba")
    filtered = _scene(tmp_path, rfilter='<rfilter type="gaussian"/>')
    _error(capsys, ["render", filtered, "--out", str(tmp_path / "f"), *FAST],
           r"'gaussian' reconstruction filter.*--box-filter")
    _error(capsys, ["render", "--resolution", "4x4000", "--out", str(tmp_path / "r"), *FAST],
           r"resolution must lie in \[8, 16384\] pixels a side, got 4x4000")
    tiny = tmp_path / "tiny.xml"  # a film too small for a 2-degree focus (a radiancemeter's is 1x1)
    tiny.write_text(Path(_scene(tmp_path)).read_text().replace('"width" value="40"', '"width" value="4"')
                    .replace('"height" value="24"', '"height" value="2"'))
    _error(capsys, ["render", str(tiny), "--out", str(tmp_path / "t"), *FAST],
           r"the scene's film is 4x2 pixels, and the metric needs 8 to 16384 a side .*give --resolution WxH")
    _error(capsys, ["render", "--resolution", "16384x16384", "--pass-spp", "64", "--out", str(tmp_path / "w")],
           r"16384x16384 pixels at 64 spp .* over Mitsuba's 2\*\*32 wavefront limit")
    _error(capsys, ["render", "--resolution", "32by32"], r"resolution must be W or WxH.*'32by32'.*monitor render --help")
    _error(capsys, ["render", "--min-spp", "32", "--max-spp", "16", "--out", str(tmp_path / "mm")],
           r"--max-spp 16 is below --min-spp 32; raise --max-spp or lower --min-spp \(see 'monitor render --help'\)$")
    # the old names of renamed flags say the new ones, on the subcommand's help
    _error(capsys, ["render", "--adaptive"],
           r"unrecognized arguments: --adaptive \(--adaptive is now --allocation adaptive\) \(see 'monitor render --help'\)")
    _error(capsys, ["demo", "--uniform"], r"--uniform is now --allocation uniform\) \(see 'monitor demo --help'\)")
    _error(capsys, ["compare", "a.exr", "b.exr", "--adaptive"],
           r"--adaptive is now --quadtree\) \(see 'monitor compare --help'\)")
    _error(capsys, ["compare", "a.exr", "b.exr", "--bogus"], r"unrecognized arguments: --bogus \(see 'monitor compare --help'\)$")
    _error(capsys, ["render", _scene(tmp_path), "--sensor", "3", "--out", str(tmp_path / "s"), *FAST],
           r"sensor must be the index of one of the scene's 1 sensors \(0 to 0\), got 3$")
    ortho = _scene(tmp_path, sensor="orthographic")
    _error(capsys, ["render", ortho, "--out", str(tmp_path / "o"), *FAST],
           r"sensor \(OrthographicCamera\) has no field of view; .*--ppd N")
    meter = tmp_path / "meter.xml"  # a sensor that measures no picture, on a shape (Mitsuba's own would trace)
    meter.write_text(Path(_scene(tmp_path)).read_text().replace(
        "</scene>", '<shape type="rectangle"><sensor type="irradiancemeter"><film type="hdrfilm">'
        '<integer name="width" value="1"/><integer name="height" value="1"/></film></sensor></shape></scene>'))
    _error(capsys, ["render", str(meter), "--sensor", "1", "--out", str(tmp_path / "m"), *FAST],
           r"the scene's sensor 1 \(IrradianceMeter\) measures the irradiance arriving at a shape, not a picture "
           r"to judge; .*\(--sensor N picks another of its sensors\)$")
    spectral = tmp_path / "spectral.xml"
    spectral.write_text(Path(_scene(tmp_path)).read_text().replace('<film type="hdrfilm">', '<film type="specfilm">'))
    _error(capsys, ["render", str(spectral), "--out", str(tmp_path / "sp"), *FAST],
           r"spectral simulation.*; monitor renders in RGB: use an hdrfilm and RGB values$")
    boxed = _render(capsys, ["render", filtered, "--box-filter", "--out", str(tmp_path / "b"), *FAST])
    assert boxed["settings"]["box_filter"] is True


def test_orthographic_render_with_ppd_records_it_and_compare_reads_it(tmp_path, capsys):
    pytest.importorskip("mitsuba")
    _error(capsys, ["render", _scene(tmp_path), "--sensor", "3", "--out", str(tmp_path / "s"), *FAST],
           r"sensor must be the index of one of the scene's 1 sensors \(0 to 0\), got 3$")
    ortho = _scene(tmp_path, sensor="orthographic")
    out = tmp_path / "o"
    record = _render(capsys, ["render", ortho, "--ppd", "30", "--out", str(out), *FAST])
    assert record["settings"]["ppd"] == 30.0 and record["final"]["distance"] is not None
    exr = read_exr(out / "render.exr")
    assert exr.ppd == 30.0 and exr.fov_x is None
    summary = _render(capsys, ["compare", str(out / "render.exr"), str(out / "render.exr"), "--json"])
    assert summary["params"]["ppd"] == 30.0 and summary["mean"] == 0.0
    assert summary["params"]["ids"] == f"{out / 'render.exr'}:shape_id"


def test_a_used_out_folder_names_the_subcommands_own_fix(tmp_path, capsys):
    from monitor.loop import CHECKPOINT

    (tmp_path / CHECKPOINT).write_bytes(b"")  # refused before anything is read or rendered
    _error(capsys, ["demo", "--out", str(tmp_path)],
           rf"{tmp_path} already holds a demo render; pass --force to replace it, or choose another --out "
           r"\(see 'monitor demo --help'\)")
    err = _error(capsys, ["render", "--out", str(tmp_path)],
                 rf"already holds a render; pass --resume {tmp_path} to continue it, --force to replace it")
    assert "--resume" not in _error(capsys, ["demo", "--out", str(tmp_path)], "demo render")
    assert err


def test_an_output_folder_must_be_named_and_writable_before_any_work(capsys):
    import os
    import shutil
    import subprocess
    import sys
    import tempfile

    _error(capsys, ["experiment", "stopping", "--out", ""], r"argument --out: give a folder for the outputs \(an "
           r"empty path is the working folder: write '\.' for it\)")
    if os.geteuid() == 0 and shutil.which("setpriv") is None:
        pytest.skip("running as root (who may write anywhere) without setpriv to ask as another user")
    base = Path(tempfile.mkdtemp(dir="/tmp"))  # not pytest's: another user may enter it
    try:
        base.chmod(0o755)
        locked = base / "locked"
        locked.mkdir(mode=0o555)
        check = [sys.executable, "-c", f"from monitor.argtypes import folder; folder({str(locked / 'out')!r})"]
        as_other = ["setpriv", "--reuid=65534", "--regid=65534", "--clear-groups", "--"] if os.geteuid() == 0 else []
        done = subprocess.run([*as_other, *check], capture_output=True, text=True, cwd="/",
                              env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])})
    finally:
        shutil.rmtree(base)
    assert done.returncode == 1 and done.stderr.strip().endswith(
        f"{locked / 'out'} lies in {locked}, which is not writable; give a folder you may write in")


def test_one_default_draw_and_distinct_names_everywhere():
    parser = cli.build_parser()
    for argv in (["compare", "a.exr", "b.exr"], ["render"], ["demo"]):
        assert parser.parse_args(argv).sampling == "stratified"
    assert parser.parse_args(["compare", "a.exr", "b.exr"]).quadtree is False
    assert parser.parse_args(["render"]).allocation == "adaptive"
    assert parser.parse_args(["render"]).resolution is None  # the film's own size
    assert parser.parse_args(["demo"]).resolution == (128, 128)  # the bundled box, as before
    assert parser.parse_args(["demo", "--resolution", "64x32"]).resolution == (64, 32)
    assert not hasattr(cli.options, "COMPARE_SAMPLING")


def test_a_closed_stdout_ends_quietly(files, tmp_path):
    """``monitor compare ... --json | head -c 10``: no traceback, no [Errno 32]."""
    import os
    import subprocess
    import sys

    read, write = os.pipe()
    os.close(read)  # the reader is gone before the first byte
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    proc = subprocess.run([sys.executable, "-m", "monitor.cli", "compare", *files, "--json"],
                          stdout=write, stderr=subprocess.PIPE, env=env, timeout=300)
    os.close(write)
    assert proc.stderr.decode() == "" and proc.returncode == 141


def test_the_summary_maps_the_image_as_it_stopped(tmp_path, capsys, monkeypatch):
    """The allocation's map is made anew only every few passes: the summary and distance.png show a map of the
    stopped image itself, as an update of it would make one."""
    from monitor import display

    pytest.importorskip("mitsuba")
    panels = {}
    real = display.plot_summary
    monkeypatch.setattr(display, "plot_summary", lambda path, p, **kw: panels.setdefault("p", p) and real(path, p, **kw))
    record = _render(capsys, ["demo", "--resolution", "32", "--pass-spp", "4", "--max-spp", "16", "--threshold",
                              "0.01", "--quiet", "--json", "--out", str(tmp_path)])
    log = json.loads((tmp_path / "log.json").read_text())["records"]
    made = [r["map_spp"] for r in log if r["map_spp"] is not None]
    assert made and made[-1] < record["final"]["spp"] == 16  # the allocation's last map is older than the image
    label, shown = next((label, m) for label, m, kind in panels["p"] if kind == "distance")
    assert label == "distance map, 16 spp" and shown.shape == (32, 32)
    # the image's own map reads about what the last update estimated for the whole image
    assert np.nanmean(shown) == pytest.approx(record["final"]["distance"], rel=0.35)


def test_compare_says_which_channel_its_ids_came_from(tmp_path, capsys):
    """Mitsuba's shape_index AOV named shape_id (channel shape_id.I) is used; under another name it is noted."""
    ref, test, ids = _pair()
    aov = ids.astype(np.float32) - 1  # -1 for the left object: a label like any other
    r = write_exr(tmp_path / "r.exr", {"RGB": ref, "shape_id.I": aov}, attributes=ATTRS)
    t = write_exr(tmp_path / "t.exr", {"RGB": test}, attributes=ATTRS)
    assert main(["compare", str(r), str(t), "--json"]) == 0
    out, err = capsys.readouterr()
    assert err == "" and json.loads(out)["params"]["ids"] == f"{r}:shape_id.I"

    other = write_exr(tmp_path / "o.exr", {"RGB": ref, "si.I": aov}, attributes=ATTRS)
    assert main(["compare", str(other), str(t), "--json"]) == 0
    out, err = capsys.readouterr()
    assert json.loads(out)["params"]["ids"] is None
    assert err.count("\n") == 1 and re.match(
        rf"monitor: note: {re.escape(str(other))} has si\.I .* no shape ids are used; .*shape_id:shape_index.*--ids", err)

    # no ids anywhere: the whole focus is the target, and the distance is not the split one's
    plain = write_exr(tmp_path / "p.exr", {"RGB": ref}, attributes=ATTRS)
    assert main(["compare", str(plain), str(t), "--json"]) == 0
    out, err = capsys.readouterr()
    assert json.loads(out)["params"]["ids"] is None
    assert err.count("\n") == 1 and re.match(
        r"monitor: note: neither image has a shape_id channel, so each pixel's whole focus is its target .*--ids FILE", err)
    assert main(["compare", str(r), str(t), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["mean"] != json.loads(out)["mean"]


def test_pass_lines_say_where_and_in_about_how_long_it_stops():
    import io

    from monitor.progress import pass_line

    out = io.StringIO()
    report = pass_line(2.5, out, max_spp=1024)
    base = {"stderr": 0.5, "reason": "continue"}
    report({**base, "pass_index": 0, "spp": 1.0, "distance": None, "eta_spp": None, "elapsed": 0.5, "reason": "warmup"})
    report({**base, "pass_index": 1, "spp": 2.0, "distance": 10.0, "eta_spp": 32.0, "elapsed": 9.5})  # compiling
    report({**base, "pass_index": 2, "spp": 4.0, "distance": 9.5, "eta_spp": 34.0, "elapsed": 11.5})
    report({**base, "pass_index": 3, "spp": 12.0, "distance": 9.0, "eta_spp": 5000.0, "elapsed": 19.5})
    report({**base, "pass_index": 4, "spp": 40.0, "distance": 2.4, "eta_spp": 38.0, "elapsed": 47.5})
    report({**base, "pass_index": 5, "spp": 44.0, "distance": 2.3, "eta_spp": 38.0, "elapsed": 51.5,
            "reason": "patience"})
    lines = out.getvalue().splitlines()
    assert "stop near" not in lines[0] and lines[0].endswith("warmup")
    assert lines[1].endswith("stop near 32 spp  continue")  # no pace yet
    assert "stop near 34 spp (in ~30 s)" in lines[2]  # one second per spp since the second pass
    assert "stop near 1024 spp (in ~17 min)" in lines[3]  # no later than max_spp
    # its stop near 38 spp lies behind it, but 2.4 is not under 2.5 by the margin of its standard errors
    assert lines[4].endswith("under the threshold, within its error  continue")
    assert lines[5].endswith("under the threshold  patience")  # below: a stop waits on its patience


def test_an_out_that_is_a_file_is_refused_naming_it(files, tmp_path, capsys):
    ref_path, test_path = files
    taken = tmp_path / "notes.txt"
    taken.write_text("mine")
    _error(capsys, ["compare", ref_path, test_path, "--out", str(taken)],
           rf"argument --out: {taken} is a file, not a folder; give a folder for the outputs \(see 'monitor compare")
    _error(capsys, ["render", "--out", str(taken / "r")],
           rf"argument --out: {taken / 'r'} lies in {taken}, which is a file, not a folder")
    _error(capsys, ["experiment", "scenes", "--out", str(taken)], rf"{taken} is a file, not a folder")
    assert taken.read_text() == "mine"


def test_compare_builds_only_its_own_parser(tmp_path):
    """The render's loop and the studies' grids give other subcommands their defaults; compare needs neither."""
    import subprocess
    import sys

    bundled = [str(Path(cli.__file__).parent / "data" / f"cornell-{n}spp.exr") for n in (1024, 16)]
    code = ("import sys; from monitor.cli import main; status = main(['compare', *sys.argv[1:], '--json']); "
            "sys.exit(status or 3 * any(m in sys.modules for m in ('monitor.loop', 'monitor.experiments.scenes')))")
    assert subprocess.run([sys.executable, "-c", code, *bundled], capture_output=True).returncode == 0
    assert main(["experiment", "stopping", "--help"]) == 0 and main(["--help"]) == 0


def test_the_command_exits_with_mains_status(tmp_path):
    """``monitor`` is :func:`monitor.cli.console`: main's status, and every output whole after its frozen exit."""
    import subprocess
    import sys

    bundled = [str(Path(cli.__file__).parent / "data" / f"cornell-{n}spp.exr") for n in (1024, 16)]
    run = [sys.executable, "-c", "import sys; sys.argv[0] = 'monitor'; from monitor.cli import console; console()"]
    assert subprocess.run([*run, "compare", str(tmp_path / "none.exr"), bundled[1]], capture_output=True).returncode == 2
    done = subprocess.run([*run, "compare", *bundled, "--csv", str(tmp_path / "d.csv"), "--out", str(tmp_path / "o")],
                          capture_output=True)
    assert done.returncode == 0 and len((tmp_path / "d.csv").read_text().splitlines()) == 2
    assert np.isfinite(read_dist(tmp_path / "o" / "distance.dist", (128, 128))).all()
