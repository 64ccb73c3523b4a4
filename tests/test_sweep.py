"""Sweeps: one row per run, appended atomically, resumed after SIGKILL; Ray gives the local rows."""

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from monitor.experiments.sweep import ROWS, SweepError, append_row, read_arrays, read_rows, run_id, sweep

pytestmark = pytest.mark.slow  # whole renders and process pools

ROOT = Path(__file__).resolve().parents[1]
SMALL = ["--resolution", "32", "--max-spp", "32", "--pass-spp", "4", "--reference-spp", "256", "--thresholds", "4"]


def square(spec, shared):
    """A sweep task: picklable by reference (spawned workers import this module)."""
    return {"x": spec["x"], "value": spec["x"] ** 2 + shared, "pid": os.getpid()}


def with_image(spec, shared):
    """A sweep task returning arrays beside its row."""
    import numpy as np

    return {"x": spec["x"], "arrays": {"image": np.full((2, 3), spec["x"], dtype=np.float32)}}


def refuse(spec, shared):
    raise AssertionError(f"run {spec} was done again")


def fail_on_two(spec, shared):
    if spec["x"] == 2:
        raise ValueError("run 2 failed")
    return square(spec, shared)


def _lines(path):
    return Path(path).read_bytes().splitlines()


def test_run_id_is_a_hash_of_the_canonical_settings():
    spec = {"policy": "split", "seed": 3, "threshold": 2.5}
    want = hashlib.sha256(b'{"policy":"split","seed":3,"threshold":2.5}').hexdigest()[:16]
    assert run_id(spec) == run_id(dict(reversed(list(spec.items())))) == want
    assert run_id({**spec, "seed": 4}) != want
    with pytest.raises(SweepError, match="JSON-able dict of finite values"):
        run_id({"x": float("nan")})


def test_local_processes_write_each_run_once_and_a_rerun_skips_them(tmp_path):
    specs = [{"x": x} for x in range(6)]
    rows = sweep(square, specs + specs[:2], tmp_path, shared=10, workers=2)
    assert [r["value"] for r in rows] == [x * x + 10 for x in range(6)] + [10, 11]
    assert os.getpid() not in {r["pid"] for r in rows}
    lines = _lines(tmp_path / ROWS)
    assert len(lines) == 6
    assert sorted(json.loads(line)["run_id"] for line in lines) == sorted(run_id(s) for s in specs)
    seen = []
    again = sweep(refuse, specs, tmp_path, workers=2, progress=lambda d, t, r: seen.append((d, t, r)))
    assert again == rows[:6] and seen == [(6, 6, {})]
    assert _lines(tmp_path / ROWS) == lines


def test_arrays_a_run_returns_are_kept_beside_its_row_not_in_it(tmp_path):
    specs = [{"x": x} for x in range(3)]
    rows = sweep(with_image, specs, tmp_path, workers=1)
    assert all("arrays" not in r for r in rows) and all("arrays" not in json.loads(line) for line in _lines(tmp_path / ROWS))
    for spec, r in zip(specs, rows):
        kept = read_arrays(tmp_path, r["run_id"])
        assert kept["image"].shape == (2, 3) and (kept["image"] == spec["x"]).all()
    assert read_arrays(tmp_path, "0" * 16) is None
    cut = tmp_path / "arrays" / f"{rows[0]['run_id']}.npz"
    cut.write_bytes(cut.read_bytes()[:100])
    with pytest.raises(ValueError, match=rf"{cut} is truncated or corrupt \(.*\); delete it \(the report then goes "
                                         r"without that run's stopped image\)"):
        read_arrays(tmp_path, rows[0]["run_id"])
    with pytest.raises(SweepError, match="under 'arrays', not a dict of arrays"):
        sweep(bad_arrays, [{"x": 9}], tmp_path, workers=1)


def bad_arrays(spec, shared):
    return {"x": spec["x"], "arrays": [1, 2]}


def test_a_truncated_last_line_is_ignored_and_redone(tmp_path):
    specs = [{"x": x} for x in range(3)]
    sweep(square, specs, tmp_path, shared=0, workers=1)
    path = tmp_path / ROWS
    data = path.read_bytes()
    path.write_bytes(data[:-7])  # killed in the middle of the last write
    assert set(read_rows(path)) == {run_id(s) for s in specs[:2]}
    rows = sweep(square, specs, tmp_path, shared=0, workers=1)
    assert [r["value"] for r in rows] == [0, 1, 4]
    lines = _lines(path)
    assert len(lines) == 3 and [json.loads(line)["x"] for line in lines] == [0, 1, 2]


@pytest.mark.parametrize("workers", [1, 2])
def test_a_failing_run_stops_the_sweep_and_keeps_the_finished_ones(tmp_path, workers):
    specs = [{"x": x} for x in range(4)]
    with pytest.raises(ValueError, match="run 2 failed"):
        sweep(fail_on_two, specs, tmp_path, shared=0, workers=workers)
    kept = read_rows(tmp_path / ROWS)
    assert run_id(specs[2]) not in kept
    if workers == 1:  # in order: the runs before the failure are on disk
        assert set(kept) == {run_id(specs[0]), run_id(specs[1])}
    rows = sweep(square, specs, tmp_path, shared=0, workers=workers)
    assert [r["value"] for r in rows] == [0, 1, 4, 9] and len(_lines(tmp_path / ROWS)) == 4


def test_append_row_writes_one_whole_line(tmp_path):
    path = tmp_path / "rows.jsonl"
    append_row(path, {"run_id": "a", "v": float("inf"), "t": (1, 2)})
    append_row(path, {"run_id": "b"})
    assert path.read_text() == '{"run_id":"a","v":null,"t":[1,2]}\n{"run_id":"b"}\n'


def test_a_corrupt_line_is_an_error(tmp_path):
    (tmp_path / ROWS).write_text('{"run_id": "a"}\nnot json\n{"run_id": "b"}\n')
    with pytest.raises(SweepError, match=r"runs.jsonl line 2 is not a run row; move the file away"):
        sweep(square, [{"x": 1}], tmp_path)


def test_a_second_sweep_on_the_same_folder_is_refused(tmp_path):
    import fcntl

    sweep(square, [{"x": 1}], tmp_path, shared=0, workers=1)
    with open(tmp_path / (ROWS + ".lock"), "w") as held:  # as a running sweep holds it
        fcntl.flock(held, fcntl.LOCK_EX)
        with pytest.raises(SweepError, match="another sweep is writing .*runs.jsonl; wait for it to end"):
            sweep(square, [{"x": 2}], tmp_path, shared=0, workers=1)
    assert [r["value"] for r in sweep(square, [{"x": 2}], tmp_path, shared=0, workers=1)] == [4]


@pytest.mark.parametrize("kwargs, message", [
    ({"workers": 0}, "workers must be a positive number of processes, got 0"),
    ({"ray": ""}, "ray must be an address, 'auto' or 'local'"),
])
def test_bad_options_are_one_line_errors(tmp_path, kwargs, message):
    with pytest.raises(SweepError, match=message):
        sweep(square, [{"x": 1}], tmp_path, **kwargs)


def test_ray_missing_names_the_extra(tmp_path):
    code = ("import sys; sys.modules['ray'] = None; from monitor.cli import main; "
            f"sys.exit(main(['experiment', 'stopping', '--out', {str(tmp_path)!r}, '--ray', 'auto']))")
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        "monitor: error: --ray needs Ray, an optional extra: pip install 'monitor[ray]'"]
    assert not (tmp_path / "reference.exr").exists()


@pytest.mark.slow
@pytest.mark.usefixtures("jit_backend")
def test_an_interrupted_study_resumes_with_every_run_exactly_once(tmp_path):
    args = [sys.executable, "-m", "monitor.cli", "experiment", "stopping", "--out", str(tmp_path), *SMALL,
            "--policies", "previous", "split", "--allocations", "uniform", "--seeds", "4", "--workers", "2"]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    path = tmp_path / ROWS
    proc = subprocess.Popen(args, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    try:
        deadline = time.monotonic() + 240
        while not (path.exists() and path.read_bytes().count(b"\n") >= 1):
            assert proc.poll() is None, "the sweep ended before it could be interrupted"
            assert time.monotonic() < deadline, "no run finished in time"
            time.sleep(0.02)
        os.killpg(proc.pid, signal.SIGKILL)  # the CLI and its worker processes
    finally:
        proc.wait()
    before = [line for line in path.read_bytes().split(b"\n")[:-1]]
    assert 1 <= len(before) < 8

    done = subprocess.run(args, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    lines = _lines(path)
    rows = [json.loads(line) for line in lines]
    assert len(rows) == 8 and len({r["run_id"] for r in rows}) == 8
    assert {(r["policy"], r["seed"]) for r in rows} == {(p, s) for p in ("previous", "split") for s in range(4)}
    assert lines[: len(before)] == before  # finished runs were kept, not redone
    progress = [line for line in done.stderr.splitlines() if line.startswith("[")]
    assert progress[0] == f"[{len(before)}/8] already in runs.jsonl"
    assert len(progress) == 1 + 8 - len(before)


@pytest.mark.slow
@pytest.mark.usefixtures("jit_backend")
def test_ray_gives_the_rows_of_the_local_processes(tmp_path):
    ray = pytest.importorskip("ray", reason="Ray is an optional extra: pip install 'monitor[ray]'")
    from monitor.experiments import stopping

    grid = stopping.Grid(resolution=32, seeds=(1,), max_spp=32, pass_spp=(4,), reference_spp=256,
                         thresholds=(4.0,), policies=("previous",))
    local = stopping.run(tmp_path / "local", grid, workers=2)
    ray.init(num_cpus=2, include_dashboard=False, runtime_env={"env_vars": {"PYTHONPATH": str(ROOT)}})
    try:
        on_ray = stopping.run(tmp_path / "ray", grid, ray="auto", reference=tmp_path / "local" / "reference.exr")
    finally:
        ray.shutdown()
    assert len(local.rows) == len(on_ray.rows) == 2

    def results(rows):
        return [{k: v for k, v in r.items() if k != "seconds"} for r in rows]

    assert results(on_ray.rows) == results(local.rows)
    assert on_ray.summary["stops"] == local.summary["stops"]
