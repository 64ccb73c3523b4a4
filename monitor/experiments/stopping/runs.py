"""The stopping study's runs: the reference image, and one run of the grid.

A run renders with :func:`monitor.loop.passes`, the loop ``monitor render``
uses, and after every pass also measures the *true* distance: the global
distance (centres drawn with a seed fixed per pass index, the same for every
run) of the current image to the reference, the reference's own noise taken out
(:func:`judged`). It goes on past the monitor's
first stop, until the true distance is below the threshold (the *oracle* spp),
and then on to ``tail`` times the later of the two, or to ``max_spp``.
"""

from __future__ import annotations

import math
import tempfile
import time
from pathlib import Path
from typing import Callable

import numpy as np

from monitor.jsonsafe import number

from .grid import REFERENCE_SEED, Grid

__all__ = ["comparison_view", "describe", "digest", "judged", "reference_image", "reference_noise",
           "render_reference", "run_one", "true_seed"]

#: Tag of the per-pass seeds of the true distance's centres.
_TRUE_TAG = 0x74727565

Progress = Callable[[int, int, dict], None]


def digest(rgb: np.ndarray) -> str:
    """SHA-256 of an image's shape and float32 pixels: the reference's part of every run's spec."""
    import hashlib

    a = np.ascontiguousarray(rgb, dtype=np.float32)
    return hashlib.sha256(str(a.shape).encode() + a.tobytes()).hexdigest()


def reference_image(out_dir, grid: Grid, *, given=None, progress: Progress | None = None):
    """``(ExrImage, path)``: the given EXR, or ``out_dir/reference.exr`` (rendered if missing).

    The rendered reference has ``grid.reference_spp`` spp and seed
    :data:`REFERENCE_SEED`; a cached one of another size or spp is an error.
    """
    from monitor.io import read_exr

    shape = (grid.resolution, grid.resolution)
    if given is not None:
        ref = read_exr(given)
        if ref.shape != shape:
            raise ValueError(f"reference {given} is {ref.shape[1]}x{ref.shape[0]} but the study renders "
                             f"{grid.resolution}x{grid.resolution}; give --resolution {ref.shape[1]}")
        return ref, Path(given)
    path = Path(out_dir) / "reference.exr"
    ref = read_exr(path) if path.exists() else None
    if ref is not None and "monitor.odd_spp" not in ref.attributes:
        ref = None  # made before references kept their halves: the same seed renders it again, halves and all
    if ref is not None:
        seed = ref.attributes.get("monitor.reference_seed")
        if ref.shape != shape or ref.spp != grid.reference_spp or seed != str(REFERENCE_SEED):
            raise ValueError(
                f"{path} is {ref.shape[1]}x{ref.shape[0]} at {ref.spp} spp (seed {seed}), but this study "
                f"asks for {grid.resolution}x{grid.resolution} at {grid.reference_spp} spp (seed "
                f"{REFERENCE_SEED}); choose another --out or give --reference FILE"
            )
        return ref, path
    return render_reference(path, None, grid.resolution, grid.reference_spp, progress=progress), path


def render_reference(path, scene, resolution: int, spp: int, *, progress: Progress | None = None):
    """Render and write a study's reference EXR; return it as read back (an :class:`~monitor.io.ExrImage`).

    Seed :data:`REFERENCE_SEED`, ``spp`` in two or more passes, so that the file also holds the
    means of the even and of the odd passes (layers ``even`` and ``odd``, their spp in
    ``monitor.even_spp`` and ``monitor.odd_spp``): two independent renders, whose distance says
    how far the reference itself is from the truth (:func:`reference_noise`).
    ``scene``: a scene file, None for the bundled box.
    """
    from monitor.io import read_exr, write_exr
    from monitor.render import ProgressiveRenderer

    r = ProgressiveRenderer(None if scene is None else str(scene), seed=REFERENCE_SEED, resolution=resolution)
    r.render_spp(spp, pass_spp=max(1, spp // 2), progress=None if progress is None else
                 lambda done, total: progress(done, total, {"reference_spp": done}))
    even, odd = r.half_images()
    channels = {"RGB": r.image(), **{f"{name}.{c}": half[..., i] for name, half in (("even", even), ("odd", odd))
                               for i, c in enumerate("RGB")}, "shape_id": r.ids.astype(np.uint32)}
    write_exr(path, channels, attributes={
        **r.exr_attributes(spp), "monitor.reference_seed": str(REFERENCE_SEED),
        "monitor.even_spp": float(r.count_even.mean()), "monitor.odd_spp": float(r.count_odd.mean())})
    return read_exr(path)


def reference_noise(reference, settings) -> float | None:
    """How far ``reference`` (an :class:`~monitor.io.ExrImage`) is from the truth, in Delta E_L, as ``settings``
    (a :class:`~monitor.loop.RenderSettings`: scene, resolution, viewing) judge it; None without halves.

    The even and odd passes that :func:`render_reference` keeps are independent renders of ``N_e``
    and ``N_o`` spp: their distance (full map) times ``sqrt(N_e N_o) / (N_e + N_o)`` is the whole's,
    as the ``split`` policy scales it. A distance to the reference adds this noise in quadrature
    to the image's own (:func:`judged`; docs/stopping.md, "Judging against a reference").
    """
    from monitor.distance import Comparison
    from monitor.loop import build

    n_e, n_o = (reference.attributes.get(f"monitor.{h}_spp") for h in ("even", "odd"))
    if not (n_e and n_o):
        return None
    even, odd = (np.stack([reference.channels[f"{half}.{c}"] for c in "RGB"], axis=-1) for half in ("even", "odd"))
    renderer, _, _ = build(settings)
    halves = Comparison(even, odd, **comparison_view(settings, renderer)).full_map().mean
    return float(halves) * math.sqrt(n_e * n_o) / (n_e + n_o)


def comparison_view(settings, renderer) -> dict:
    """The :class:`~monitor.distance.Comparison` keywords of a study's render: its ids, camera and viewing."""
    return {"ids": renderer.ids, "fov_x": renderer.fov_x, "fov_y": renderer.fov_y,
            "viewing": settings.viewing_of(renderer)}


def judged(distance, noise: float | None):
    """An image's distance from the truth: its distance to the reference with the reference's own
    ``noise`` (:func:`reference_noise`; None: not known, nothing taken out) taken out in quadrature."""
    if distance is None or not noise:
        return distance
    return math.sqrt(max(float(distance) ** 2 - noise**2, 0.0))


def true_seed(pass_index: int) -> int:
    """Centres of the true distance after pass ``pass_index``: the same for every run."""
    return int(np.random.SeedSequence([_TRUE_TAG, int(pass_index)]).generate_state(1)[0])


def _settings(spec: dict, reference_path):
    from monitor.loop import RenderSettings

    extra = {} if spec["lag"] is None else {"lag": spec["lag"]}
    return RenderSettings(
        resolution=spec["resolution"], policy=spec["policy"],
        reference=None if reference_path is None else str(reference_path), threshold=spec["threshold"],
        patience=spec["patience"], pass_spp=spec["pass_spp"], min_spp=0.0, max_spp=float(spec["max_spp"]),
        allocation=spec["allocation"], seed=spec["seed"], n=spec["n"], sampling=spec["sampling"],
        scale=spec["scale"], rate=spec["rate"], viewing=spec["viewing"], **extra,
    )


def _build(spec: dict, reference: np.ndarray):
    """``(settings, renderer, monitor)``; the reference policy reads the reference from a temporary EXR."""
    from monitor.io import write_exr
    from monitor.loop import build

    with tempfile.TemporaryDirectory(prefix="monitor-stopping-") as tmp:
        path = write_exr(Path(tmp) / "reference.exr", {"RGB": reference}) if spec["policy"] == "reference" else None
        settings = _settings(spec, path)
        renderer, monitor, _ = build(settings)
    return settings, renderer, monitor


def run_one(spec: dict, reference: np.ndarray) -> dict:
    """Carry out one run of the study (a :func:`~monitor.experiments.sweep.sweep` task); see the module docstring.

    Returns the row (without its ``run_id``): ``spec``'s fields, the results at
    the stop and the oracle, ``seconds`` (the only fields that vary between
    identical runs) and ``trace`` (one dict per pass).
    """
    from monitor.distance import Comparison
    from monitor.loop import passes

    t_start = time.perf_counter()
    settings, renderer, monitor = _build(spec, np.asarray(reference, dtype=np.float32))
    view = comparison_view(settings, renderer)  # the truth is judged as the monitor judges
    threshold, max_spp = float(spec["threshold"]), float(spec["max_spp"])
    trace, stop, oracle = [], None, None
    seconds = {"render": 0.0, "monitor": 0.0, "truth": 0.0}
    previous = None
    for record, decision in passes(renderer, monitor, settings):  # past a stop too, with its allocation
        seconds["render"] += record["render_seconds"]
        seconds["monitor"] += record["monitor_seconds"]
        t0 = time.perf_counter()
        k = record["pass_index"]
        image = renderer.image()
        truth = Comparison(reference, image, **view)
        g = truth.global_distance(n=spec["true_n"], seed=true_seed(k), sampling="uniform")
        true = judged(g.mean, spec["reference_noise"])
        true_stderr = g.stderr * g.mean / true if true else None  # d sqrt(d^2 - n^2) / dd = d / sqrt(...)
        lag1 = None if previous is None else Comparison(previous[1], image, **view).global_distance(
            n=spec["true_n"], seed=true_seed(k), sampling="uniform").mean
        trace.append({
            "pass_index": k, "spp": record["spp"], "spp_before": None if previous is None else previous[0],
            "samples": record["samples"], "stop": record["stop"], "reason": record["reason"],
            "raw_distance": record["raw_distance"], "distance": record["distance"], "stderr": record["stderr"],
            "true_distance": number(true), "true_stderr": number(true_stderr), "lag1_raw": number(lag1),
            "rate_exponent": record.get("rate_exponent"),
        })
        if stop is None and decision.stop:
            full = truth.full_map()
            stop = {"stop_pass": k, "stop_spp": record["spp"], "stop_reason": record["reason"],
                    "stop_estimate": record["distance"], "stop_stderr": record["stderr"],
                    "stop_true": number(true), "stop_true_stderr": number(true_stderr),
                    "stop_full_mean": number(judged(full.mean, spec["reference_noise"])),
                    "stop_p95": number(full.percentiles["p95"])}
        if oracle is None and true < threshold:
            oracle = {"oracle_pass": k, "oracle_spp": record["spp"], "oracle_true": number(true)}
        seconds["truth"] += time.perf_counter() - t0
        previous = (record["spp"], image)
        if record["spp"] >= max_spp or (stop is not None and oracle is not None and record["spp"]
                                        >= spec["tail"] * max(stop["stop_spp"], oracle["oracle_spp"])):
            break
    oracle = oracle or {"oracle_pass": None, "oracle_spp": None, "oracle_true": None}
    converged = stop["stop_reason"] == "converged"
    seconds["total"] = time.perf_counter() - t_start
    return {
        **spec, **stop, **oracle,
        "converged": converged,
        "false_stop": bool(converged and not stop["stop_true"] < threshold),
        "stop_over_oracle": None if oracle["oracle_spp"] is None else stop["stop_spp"] / oracle["oracle_spp"],
        "final_spp": trace[-1]["spp"], "passes": len(trace),
        "total_samples": int(sum(t["samples"] for t in trace)),
        "confidence": monitor.confidence, "seconds": seconds, "trace": trace,
    }


def describe(row: dict) -> str:
    """One progress line for a finished run."""
    if "reference_spp" in row and "policy" not in row:
        return f"reference: {row['reference_spp']} spp"
    oracle = "not reached" if row["oracle_spp"] is None else f"{row['oracle_spp']:.0f} spp"
    lag = "" if row["lag"] is None else f" lag {row['lag']}"
    true = "n/a" if row["stop_true"] is None else f"{row['stop_true']:.3f}"
    return (f"{row['policy']}{lag} {row['allocation']} seed {row['seed']}: stop at {row['stop_spp']:.0f} spp "
            f"({row['stop_reason']}), true distance {true}; oracle {oracle}; {row['seconds']['total']:.1f} s")
