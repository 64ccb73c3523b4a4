"""The perceptual-stopping study at 32 px: its rows, and a summary consistent with them.

One small study (all policies, both allocations, 2 seeds, 32 spp at most, a 256-spp
reference, threshold 6 (display viewing) and the calibration fixed at 0.8, without the rate, so that
both good and false stops occur) is run once; the tests recompute from its rows (and from Mitsuba and the
metric directly) what the study reports.
"""

import csv
import dataclasses
import json
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from monitor.allocation import pass_mean
from monitor.distance import Comparison
from monitor.experiments import stopping
from monitor.experiments.stopping import Grid, replay_stop
from monitor.experiments.sweep import ROWS
from monitor.io import read_exr
from monitor.stopping.rate import follows_rate

pytestmark = [pytest.mark.slow, pytest.mark.usefixtures("jit_backend")]  # renders a whole study
ROOT = Path(__file__).resolve().parents[1]
RES, THRESHOLD, PASS, MAX = 32, 6.0, 4, 32
GRID = dict(resolution=RES, seeds=(0, 1), max_spp=MAX, pass_spp=(PASS,), reference_spp=256,
            thresholds=(THRESHOLD,), scale=0.85, rate=False, tail=1.25)
SPEC_FIELDS = {"policy", "allocation", "threshold", "pass_spp", "lag", "seed", "resolution", "max_spp",
               "patience", "scale", "n", "reference_spp", "reference_sha256"}
RESULT_FIELDS = {"run_id", "stop_spp", "stop_reason", "stop_true", "stop_p95", "stop_full_mean", "oracle_spp",
                 "false_stop", "converged", "stop_over_oracle", "total_samples", "final_spp", "trace"}
TRACE_FIELDS = {"pass_index", "spp", "raw_distance", "distance", "stderr", "true_distance", "lag1_raw"}


@pytest.fixture(scope="module")
def study(tmp_path_factory, jit_backend):
    out = tmp_path_factory.mktemp("study")
    return stopping.run(out, Grid(**GRID), workers=1)


def _by(rows, policy, allocation):
    return [r for r in rows if r["policy"] == policy and r["allocation"] == allocation]


def test_rows_have_the_settings_results_and_trace(study):
    assert len(study.rows) == 3 * 2 * 2
    lines = [json.loads(line) for line in (study.out_dir / ROWS).read_text().splitlines()]
    assert sorted(r["run_id"] for r in lines) == sorted(r["run_id"] for r in study.rows)
    for r in study.rows:
        assert SPEC_FIELDS | RESULT_FIELDS <= set(r)
        trace = r["trace"]
        assert all(TRACE_FIELDS <= set(t) for t in trace)
        # every pass adds the loop's mean budget, adaptive or not, sized by the update before it (its estimate)
        spp = [0.0] + [t["spp"] for t in trace]
        ratios = [None] + [None if t["distance"] is None else t["distance"] / THRESHOLD for t in trace]
        assert all(b - a == pass_mean(a, PASS, MAX, ratio=q) for a, b, q in zip(spp, spp[1:], ratios))
        assert r["total_samples"] == sum(t["samples"] for t in trace) == r["final_spp"] * RES * RES
        stops = [t for t in trace if t["stop"]]
        assert stops and stops[0]["spp"] == r["stop_spp"] and stops[0]["reason"] == r["stop_reason"]
        below = [t["spp"] for t in trace if t["true_distance"] < THRESHOLD]
        assert r["oracle_spp"] == (below[0] if below else None)
        # the run ends at the first pass at or past tail x the later of stop and oracle, or at max_spp
        end = min(MAX, r["tail"] * max(r["stop_spp"], r["oracle_spp"])) if below else MAX
        assert r["final_spp"] == spp[-1] >= end > spp[-2]
        assert r["false_stop"] == (r["stop_reason"] == "converged" and not r["stop_true"] < THRESHOLD)
    assert any(r["false_stop"] for r in study.rows) and any(not r["false_stop"] for r in study.rows)


def test_true_distance_matches_an_independent_render_and_metric(study):
    """A uniform run re-rendered pass by pass with Mitsuba: the study's map at the stop is that image's."""
    from monitor.render import ProgressiveRenderer

    r = _by(study.rows, "split", "uniform")[1]
    ref = read_exr(study.out_dir / "reference.exr").rgb
    renderer = ProgressiveRenderer(None, seed=r["seed"], resolution=RES)
    for t in r["trace"][: r["stop_pass"] + 1]:  # the run's passes: uniform, of the sizes its updates planned
        renderer.render_pass(int(t["spp"] - renderer.count.mean()))
    full = Comparison(ref, renderer.image(), ids=renderer.ids, fov_x=renderer.fov_x, fov_y=renderer.fov_y,
                      ).full_map()  # the study judges as a display shows it, as Comparison does by default
    finite = full.map[np.isfinite(full.map)]
    noise = r["reference_noise"]  # the reference's own, from its halves, taken out in quadrature
    assert noise > 0
    assert r["stop_full_mean"] == pytest.approx(math.sqrt(float(finite.mean()) ** 2 - noise**2), rel=1e-6)
    assert r["stop_p95"] == pytest.approx(float(np.percentile(finite, 95)), rel=1e-6)
    t = r["trace"][r["stop_pass"]]
    assert abs(t["true_distance"] - r["stop_full_mean"]) < 4 * t["true_stderr"]


def test_uniform_runs_render_the_same_images_under_every_policy_while_their_passes_agree(study):
    """Same seed, same pass sizes, same images: the policies differ only in when they stop and, through
    their estimates, in how large they make the first passes."""
    for seed in (0, 1):
        traces = [r["trace"] for r in study.rows if r["allocation"] == "uniform" and r["seed"] == seed]
        for t in traces[1:]:
            same = next((k for k, (a, b) in enumerate(zip(t, traces[0])) if a["spp"] != b["spp"]),
                        min(len(t), len(traces[0])))
            assert same >= 3  # 1, 2, 3 spp: nothing foreseen yet
            assert [x["true_distance"] for x in t[:same]] == [x["true_distance"] for x in traces[0][:same]]


def test_summary_matches_the_rows(study):
    table = {(s["policy"], s["allocation"]): s for s in study.summary["stops"]}
    assert set(table) == {(p, a) for p in ("previous", "split", "reference") for a in ("adaptive", "uniform")}
    with open(study.out_dir / "report.csv", newline="") as f:
        csv_rows = {(c["policy"], c["allocation"]): c for c in csv.DictReader(f)}
    for (policy, allocation), s in table.items():
        rows = _by(study.rows, policy, allocation)
        converged = [r for r in rows if r["stop_reason"] == "converged"]
        false = [r for r in converged if r["stop_true"] >= THRESHOLD]
        rate = len(false) / len(converged)
        assert s["runs"] == len(rows) and s["false_stops"] == len(false)
        assert s["false_stop_rate"] == pytest.approx(rate)
        assert float(csv_rows[(policy, allocation)]["false_stop_rate"]) == pytest.approx(rate)
        ratios = [r["stop_spp"] / r["oracle_spp"] for r in rows if r["oracle_spp"] is not None]
        assert s["stop_over_oracle_median"] == pytest.approx(float(np.median(ratios)))
        assert s["stop_over_oracle_q25"] == pytest.approx(float(np.percentile(ratios, 25)))
        assert s["true_at_stop_mean"] == pytest.approx(sum(r["stop_true"] for r in rows) / len(rows))
        assert s["meets_target"] is False  # 2 seeds are never enough
    for a in study.summary["allocation"]:
        oracle = {al: [r["oracle_spp"] for r in _by(study.rows, a["policy"], al)] for al in ("adaptive", "uniform")}
        assert a["ratio_of_medians"] == pytest.approx(np.median(oracle["adaptive"]) / np.median(oracle["uniform"]))
        paired = [x / y for x, y in zip(oracle["adaptive"], oracle["uniform"])]
        assert a["paired_ratio_median"] == pytest.approx(float(np.median(paired)))
        smooth = {al: [_crossing(r) for r in _by(study.rows, a["policy"], al)] for al in ("adaptive", "uniform")}
        assert a["interpolated_ratio_of_medians"] == pytest.approx(
            np.median(smooth["adaptive"]) / np.median(smooth["uniform"]))


def _crossing(row):
    """spp where the true distance crosses the threshold, by log-log interpolation with numpy."""
    t = row["trace"]
    k = next(i for i, x in enumerate(t) if x["true_distance"] < THRESHOLD)
    assert k > 0
    d = np.log([t[k]["true_distance"], t[k - 1]["true_distance"]])
    return float(np.exp(np.interp(np.log(THRESHOLD), d, np.log([t[k]["spp"], t[k - 1]["spp"]]))))


def test_calibration_table_is_the_mean_over_seeds(study):
    cal = {(c["policy"], c["allocation"], c["pass_index"]): c for c in study.summary["calibration"]}
    for key in (("previous", "uniform", 2), ("previous", "adaptive", 3), ("split", "uniform", 1)):
        traces = [r["trace"][key[2]] for r in _by(study.rows, *key[:2])]
        c = cal[key]
        assert c["seeds"] == len(traces)
        assert c["true"] == pytest.approx(np.mean([t["true_distance"] for t in traces]))
        assert c["true_over_raw"] == pytest.approx(np.mean([t["true_distance"] / t["raw_distance"] for t in traces]))
        assert c["true_over_estimate"] == pytest.approx(np.mean([t["true_distance"] / t["distance"] for t in traces]))
        lag1 = [t["lag1_raw"] * math.sqrt(t["spp_before"] / (t["spp"] - t["spp_before"])) for t in traces]
        assert c["lag1_calibrated"] == pytest.approx(np.mean(lag1))
    with open(study.out_dir / "calibration.csv", newline="") as f:
        assert len(list(csv.DictReader(f))) == len(study.summary["calibration"])


def test_replay_at_factor_one_reproduces_the_monitor(study):
    for r in study.rows:
        i, reason = replay_stop(r["trace"], threshold=THRESHOLD, patience=r["patience"],
                                confidence=r["confidence"], max_spp=MAX,
                                rate_follows=follows_rate(r["rate"], r["policy"], r["lag"]))
        assert (i, reason) == (r["stop_pass"], r["stop_reason"])
    # a factor large enough never converges inside these short traces
    big = [replay_stop(r["trace"], threshold=THRESHOLD, patience=2, confidence=0.95, max_spp=MAX, factor=50.0)
           for r in study.rows]
    assert all(reason in (None, "max_spp") for _, reason in big)
    for row in study.summary["replay"]:
        assert row["false_stop_rate"] is None or row["false_stop_rate"] <= 1 - stopping.TARGET


def test_report_and_figures_are_written(study):
    report = json.loads((study.out_dir / "report.json").read_text())
    assert report["runs"] == 12 and report["grid"]["resolution"] == RES
    text = (study.out_dir / "report.md").read_text()
    assert "false-stop rate" in text and "## Calibration" in text
    for name in ("traces.png", "stop_vs_oracle.png", "adaptive_vs_uniform.png", "calibration.png"):
        assert (study.out_dir / name).stat().st_size > 1000
    # the report names the figures drawn, and only those
    named = re.findall(r"\((\w+)\*\.png\)", text.split("## Figures")[1])
    assert named == ["traces", "stop_vs_oracle", "adaptive_vs_uniform", "calibration"]
    from monitor.experiments.stopping.report import markdown

    uniform = [r for r in study.rows if r["allocation"] == "uniform"]
    drawn = [f for f in study.files if "adaptive_vs_uniform" not in f]
    alone = markdown(dataclasses.replace(study, rows=uniform, files=drawn), None)
    assert "adaptive_vs_uniform" not in alone.split("## Figures")[1]
    ref = read_exr(study.out_dir / "reference.exr")
    assert ref.spp == 256 and ref.attributes["monitor.reference_seed"] == str(stopping.REFERENCE_SEED)


def test_a_cached_reference_of_other_settings_is_refused(study):
    with pytest.raises(ValueError, match=r"reference.exr is 32x32 at 256 spp .* choose another --out"):
        stopping.reference_image(study.out_dir, Grid(**{**GRID, "reference_spp": 512}))
    with pytest.raises(ValueError, match=r"is 32x32 but the study renders 48x48; give --resolution 32"):
        stopping.reference_image(study.out_dir, Grid(**{**GRID, "resolution": 48}),
                                 given=study.out_dir / "reference.exr")


def test_a_given_reference_is_taken_at_its_own_spp_and_finished_runs_are_reused(study, tmp_path):
    import shutil

    out = tmp_path / "again"
    shutil.copytree(study.out_dir, out)
    lines = (out / "runs.jsonl").read_text()
    grid = Grid(**{k: v for k, v in GRID.items() if k != "reference_spp"})  # the default 4096 would be wrong
    again = stopping.run(out, grid, reference=out / "reference.exr", workers=1)
    assert (out / "runs.jsonl").read_text() == lines  # nothing rendered anew
    assert {r["reference_spp"] for r in again.rows} == {256} and "(256 spp" in again.markdown


@pytest.mark.parametrize("change, message", [
    ({"policies": ("previous", "oracle")}, "policies must be one or more of previous, split, reference"),
    ({"reference_spp": 32}, r"reference_spp \(32\) must exceed max_spp \(32\)"),
    ({"seeds": (0, stopping.REFERENCE_SEED)}, "is the reference's; choose other seeds"),
    ({"lags": (0,)}, "lags must be 'half' or positive numbers of passes"),
    ({"thresholds": ()}, "thresholds must be one or more positive numbers"),
    ({"pass_spp": (64,)}, "pass_spp 64 exceeds max_spp 32"),
    ({"tail": 0.5}, "tail must be a factor of at least 1 on the spp, got 0.5"),
])
def test_bad_grids_are_one_line_errors(change, message):
    with pytest.raises(ValueError, match=message):
        Grid(**{**GRID, **change})


def test_the_reported_command_runs_the_same_grid(tmp_path):
    import shlex

    from monitor.cli import build_parser
    from monitor.experiments.cli import stopping_grid

    grid = Grid(**{**GRID, "lags": ("half", 2), "policies": ("split", "previous"), "seeds": (3, 4, 5), "tail": 1.5})
    words = shlex.split(grid.command(tmp_path / "a b", reference="ref.exr"))
    args = build_parser().parse_args(words[1:])
    assert stopping_grid(args) == grid and args.out == str(tmp_path / "a b") and args.reference == "ref.exr"
    assert Grid(**{**GRID, "seeds": (0, 2)}).command(tmp_path) is None


def test_cli_rejects_a_bad_lag(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "monitor.cli", "experiment", "stopping", "--out", str(tmp_path),
                           "--lags", "0"], cwd=ROOT, capture_output=True, text=True)
    assert proc.returncode == 2 and "expected 'half' or a positive number of passes" in proc.stderr
