"""Run a grid of independent runs, locally in processes or on Ray, resumably.

:func:`sweep` calls ``task(spec, shared)`` once per run spec (a JSON-able dict)
and appends each result, as one JSON line keyed by :func:`run_id` (a hash of the
spec), to ``runs.jsonl``. Only the calling process writes that file, one
complete line per ``os.write`` on a file opened ``O_APPEND``, as results
arrive; so a sweep killed at any point leaves every finished run on disk and at
most a truncated last line, which :func:`read_rows` drops (and :func:`sweep`
cuts off, atomically) so that its run is done again. A task may also return
arrays (images) under the row's key ``"arrays"``: they are written to
``arrays/<run id>.npz`` (:func:`read_arrays`) before the row, so a row on disk
always has its arrays. An advisory lock
(``runs.jsonl.lock``, released by the kernel when a sweep dies) keeps a second
sweep from writing the same file at the same time. Started again on the same
file, :func:`sweep` skips the runs already there: an interrupted sweep resumes
without redoing finished runs, and ends with every run exactly once.

Executors
---------
- ``workers=1``: in this process, one run after another.
- ``workers=k`` (default: ``os.cpu_count()``): a ``ProcessPoolExecutor`` of
  ``k`` spawned processes (fork is unsafe once Dr.Jit has started threads).
  ``shared`` goes to each worker once, and each worker's Dr.Jit gets
  ``cpu_count // k`` threads, so the CPUs are not oversubscribed.
- ``ray=ADDRESS``: one Ray task per run (``ray.remote``), ``shared`` put in the
  object store once. ``"local"`` starts a local Ray instance, ``"auto"`` joins
  the running cluster, anything else is a cluster address; when Ray is already
  initialised in this process that instance is used as it is. The monitor
  package is shipped to the workers (``runtime_env`` ``py_modules``) when this
  module starts Ray itself. Each task asks for one CPU, and one GPU when the
  Mitsuba variant is a CUDA one (:func:`monitor.backend.backend`). Ray is an
  optional extra: ``pip install 'monitor[ray]'``.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import zipfile
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from pathlib import Path
from typing import Callable

from monitor.jsonsafe import jsonable

__all__ = ["ARRAYS", "ROWS", "SweepError", "append_row", "read_arrays", "read_rows", "import_ray", "run_id",
           "sweep"]

#: The results file in the sweep's folder.
ROWS = "runs.jsonl"
#: The folder, beside it, of the arrays runs return (one ``<run id>.npz`` each).
ARRAYS = "arrays"
#: Hex digits of a run id (64 bits: no collision in any grid a person runs).
ID_DIGITS = 16

Progress = Callable[[int, int, dict], None]


class SweepError(ValueError):
    """A sweep that cannot run as asked (Ray missing, a bad results file, bad options)."""


def _canonical(spec: dict) -> str:
    try:
        return json.dumps(spec, sort_keys=True, separators=(",", ":"), allow_nan=False)
    except (TypeError, ValueError) as e:
        raise SweepError(f"a run spec must be a JSON-able dict of finite values: {e}") from None


def run_id(spec: dict) -> str:
    """The run's key: the first 16 hex digits of the SHA-256 of its canonical JSON."""
    return hashlib.sha256(_canonical(spec).encode()).hexdigest()[:ID_DIGITS]


# --------------------------------------------------------------------------- the rows file


def _complete_prefix(data: bytes) -> bytes:
    """``data`` up to and including its last newline (a killed write leaves a partial line)."""
    end = data.rfind(b"\n")
    return data[: end + 1] if end >= 0 else b""


def read_rows(path) -> dict[str, dict]:
    """The rows of a results file by run id, first occurrence kept; ``{}`` if it is missing.

    A last line without its newline (a write killed half-way) is ignored; any
    other line that is not a JSON object with a ``run_id`` is an error.
    """
    path = Path(path)
    if not path.exists():
        return {}
    rows: dict[str, dict] = {}
    for number, line in enumerate(_complete_prefix(path.read_bytes()).splitlines(), 1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            row = None
        if not isinstance(row, dict) or not isinstance(row.get("run_id"), str):
            raise SweepError(f"{path} line {number} is not a run row; move the file away or choose another --out")
        rows.setdefault(row["run_id"], row)
    return rows


def _repair(path: Path) -> None:
    """Cut a truncated last line off ``path``, atomically, so that appends start on a new line."""
    from monitor.io import atomic_path

    data = path.read_bytes() if path.exists() else b""
    good = _complete_prefix(data)
    if good != data:
        with atomic_path(path) as tmp:
            tmp.write_bytes(good)


def append_row(path, row: dict) -> None:
    """Append ``row`` as one JSON line with a single ``os.write`` to ``path`` opened ``O_APPEND``."""
    line = (json.dumps(jsonable(row), separators=(",", ":"), allow_nan=False) + "\n").encode()
    fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    try:
        written = os.write(fd, line)
        while written < len(line):  # a short write (disk full, signal) finishes or raises
            written += os.write(fd, line[written:])
        os.fsync(fd)
    finally:
        os.close(fd)


def _write_arrays(folder: Path, key: str, arrays) -> None:
    """``arrays`` (name: array) as ``folder/<key>.npz``, atomically."""
    from monitor.io import write_npz

    if not isinstance(arrays, dict):
        raise SweepError(f"run {key} returned {type(arrays).__name__} under 'arrays', not a dict of arrays")
    write_npz(folder / f"{key}.npz", arrays)


def read_arrays(out_dir, key: str) -> dict | None:
    """The arrays run ``key`` returned (``{name: array}``), or None when it returned none."""
    import numpy as np

    path = Path(out_dir) / ARRAYS / f"{key}.npz"
    if not path.exists():
        return None
    try:
        with np.load(path) as f:
            return {name: f[name] for name in f.files}
    except (ValueError, OSError, EOFError, zipfile.BadZipFile) as e:
        raise ValueError(f"{path} is truncated or corrupt ({' '.join(str(e).split())}); delete it (the report then "
                         "goes without that run's stopped image) or run the study into a new --out") from None


# --------------------------------------------------------------------------- executors


def _set_threads(threads: int | None) -> None:
    """Give this process's Dr.Jit (LLVM) ``threads`` worker threads."""
    if threads:
        import drjit as dr

        dr.set_thread_count(int(threads))


_WORKER: dict = {}


def _init_worker(shared, threads) -> None:
    _set_threads(threads)
    _WORKER["shared"] = shared


def _in_worker(task, spec):
    return task(spec, _WORKER["shared"])


def _ray_task(task, spec, shared):
    _set_threads(1)
    return task(spec, shared)


def import_ray():
    """The ``ray`` module, or a :class:`SweepError` naming the optional extra."""
    try:
        import ray
    except ImportError:
        raise SweepError("--ray needs Ray, an optional extra: pip install 'monitor[ray]'") from None
    return ray


def _ray_start(ray, address: str) -> None:
    if ray.is_initialized():
        return
    import monitor

    env = {"py_modules": [str(Path(monitor.__file__).parent)]}
    if address == "local":
        ray.init(include_dashboard=False, runtime_env=env)
    else:
        ray.init(address=address, runtime_env=env)


def _gpus_per_run() -> int:
    from monitor.backend import backend

    return 1 if backend() == "cuda" else 0


def _local(task, todo, shared, workers):
    """Yield ``(spec, result)`` as runs finish."""
    if workers == 1:
        for spec in todo:
            yield spec, task(spec, shared)
        return
    import multiprocessing

    threads = max(1, (os.cpu_count() or 1) // workers)
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"),
                               initializer=_init_worker, initargs=(shared, threads))
    try:
        pending = {pool.submit(_in_worker, task, spec): spec for spec in todo}
        while pending:
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for future in done:
                yield pending.pop(future), future.result()
    finally:
        pool.shutdown(wait=False, cancel_futures=True)


def _on_ray(task, todo, shared, address, gpus):
    """Yield ``(spec, result)`` as Ray tasks finish."""
    ray = import_ray()
    _ray_start(ray, address)
    remote = ray.remote(num_cpus=1, num_gpus=gpus)(_ray_task)
    shared_ref = ray.put(shared)
    pending = {remote.remote(task, spec, shared_ref): spec for spec in todo}
    try:
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                yield pending.pop(ref), ray.get(ref)
    finally:
        for ref in pending:
            ray.cancel(ref)


# --------------------------------------------------------------------------- the sweep


def sweep(
    task: Callable[[dict, object], dict], specs, out_dir, *, shared=None, workers: int | None = None,
    ray: str | None = None, gpus: int | None = None, progress: Progress | None = None,
) -> list[dict]:
    """Run ``task(spec, shared)`` for every spec not yet in ``out_dir/runs.jsonl``; see the module docstring.

    Parameters
    ----------
    task
        A module-level function (it is pickled by reference) returning a
        JSON-able dict, and optionally arrays under its key ``"arrays"``
        (:func:`read_arrays`); the sweep adds ``run_id`` to it.
    specs
        Run specs, JSON-able dicts; duplicates run once.
    out_dir
        Folder of ``runs.jsonl`` (created).
    shared
        One picklable object every run needs (an image), sent to each worker once.
    workers
        Local processes (default ``os.cpu_count()``); 1 runs in this process.
    ray
        Ray address (``"local"``, ``"auto"`` or a cluster's); None runs locally.
    gpus
        GPUs per Ray task (default: 1 when the Mitsuba variant is a CUDA one, else 0).
    progress
        ``progress(done, total, row)`` after every finished run (and once at the
        start with ``row = {}`` when runs were already done).

    Returns
    -------
    list of dict
        The row of every spec, in the order of ``specs``.
    """
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise SweepError(f"workers must be a positive number of processes, got {workers!r}")
    if ray is not None and (not isinstance(ray, str) or not ray):
        raise SweepError(f"ray must be an address, 'auto' or 'local', got {ray!r}")
    unique = {}
    for spec in specs:
        unique.setdefault(run_id(spec), spec)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = out / ROWS
    with _exclusive(path):
        return _sweep(task, specs, unique, path, shared, workers, ray, gpus, progress)


@contextlib.contextmanager
def _exclusive(path: Path):
    """Hold an advisory lock beside ``path``: one sweep writes a results file at a time.

    The kernel drops the lock when the process dies, so a killed sweep never
    blocks the one that resumes it.
    """
    try:
        import fcntl
    except ImportError:  # not POSIX: no lock
        yield
        return
    fd = os.open(path.with_name(path.name + ".lock"), os.O_WRONLY | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise SweepError(f"another sweep is writing {path}; wait for it to end or choose another --out") from None
        yield
    finally:
        os.close(fd)


def _sweep(task, specs, unique, path, shared, workers, ray, gpus, progress):
    _repair(path)
    rows = read_rows(path)
    todo = [spec for key, spec in unique.items() if key not in rows]
    total, done = len(unique), len(unique) - len(todo)
    if progress is not None and done:
        progress(done, total, {})
    if todo:
        if ray is not None:
            results = _on_ray(task, todo, shared, ray, _gpus_per_run() if gpus is None else int(gpus))
        else:
            results = _local(task, todo, shared, workers or os.cpu_count() or 1)
        with contextlib.closing(results):  # an error here stops the workers at once
            for spec, result in results:
                key = run_id(spec)
                if not isinstance(result, dict):
                    raise SweepError(f"the task returned {type(result).__name__} for run {key}, not a dict")
                row = {"run_id": key, **result}
                if "arrays" in row:
                    _write_arrays(path.parent / ARRAYS, key, row.pop("arrays"))
                append_row(path, row)
                rows[key] = _as_read(row)
                done += 1
                if progress is not None:
                    progress(done, total, rows[key])
    return [rows[run_id(spec)] for spec in specs]


def _as_read(row: dict) -> dict:
    """``row`` as it reads back from the file (JSON round trip: tuples as lists, NaN as None)."""
    return json.loads(json.dumps(jsonable(row), allow_nan=False))

