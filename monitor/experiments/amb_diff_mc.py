"""The paper's amb / diff / MC comparison (Section VI), reproduced on Mitsuba's Cornell box.

:func:`run` renders, from one loaded scene (so the shape ids, the field of view and the
white luminance are shared), the paper's three test images and a higher-spp reference
with :class:`monitor.render.ProgressiveRenderer`:

- ``amb``: direct light with shadows plus an ambient term times the albedo, the ambient
  being progressive radiosity's estimate (:mod:`monitor.experiments.integrators`);
- ``diff``: path tracing limited to one indirect (diffuse) bounce;
- ``mc``: full path tracing at ``spp_mc`` (256 in the paper), rendered as a ladder
  1, 2, 4, ... spp whose snapshots feed the FLIP judge;
- ``reference``: full path tracing at ``spp_reference`` with an independent seed;
- ``amb-fit``: ``amb`` with the ambient set to the scene's measured mean indirect
  radiance, a sensitivity check of the paper's ordering d(amb, mc) > d(diff, mc).

For every pair (the paper's amb/mc and diff/mc, and each test image against the
reference) and both poolings (mean, Section V-B; median, Section VI-B-1) it computes the
full distance map, the Monte Carlo global distance at n = 1000 and 2000 with its relative
error against the full-map mean (one seed, and the mean absolute error over several
seeds), and the adaptive quadtree map, each timed. It writes the figures mirroring the
paper's Figs. 7, 8 and 11, the renders and raw maps as EXR, and ``report.md``,
``report.csv`` and ``report.json`` setting the paper's numbers beside ours.

References
----------
Albin et al. (2002), Section VI (Figs. 7, 8, 11; d(diff, mc) = 3.37 over all pixels,
3.40 by Monte Carlo; 35 min, 16 s and 8 min on a 200 MHz MIPS R10000).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import platform
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from ..jsonsafe import jsonable
from ..options import POOLS
from .tables import csv_text, fmt, markdown_table

__all__ = ["PAPER", "PAPER_RENDER_SECONDS", "PAIRS", "POOLS", "SAMPLE_SIZES", "Report", "run",
           "machine_description", "paper_table"]

#: The paper's Section VI numbers: 512 x 512 images, Cornell_mc at 256 spp, a 200 MHz
#: MIPS R10000. All distances and times are for the pair diff/mc.
PAPER = {
    "full_mean": 3.37,
    "mc2000": 3.40,
    "adaptive_mean": 3.37,
    "seconds_full": 35 * 60,
    "seconds_mc2000": 16,
    "seconds_adaptive": 8 * 60,
}
#: The paper's render times in seconds (its renderers, its machine).
PAPER_RENDER_SECONDS = {"amb": 3 * 60 + 27, "diff": 4 * 60 + 9, "mc": 14 * 3600 + 5 * 60 + 13}

#: (test, reference) pairs, the paper's two first.
PAIRS = (
    ("amb", "mc"), ("diff", "mc"),
    ("amb", "reference"), ("diff", "reference"), ("mc", "reference"),
    ("amb-fit", "mc"), ("amb-fit", "reference"),
)
#: Pixels of the Monte Carlo global distance (the paper: about 2000).
SAMPLE_SIZES = (1000, 2000)

#: Defaults of :func:`run` (and of ``monitor experiment amb-diff-mc``): the paper's image side
#: and Cornell_mc spp, the reference's spp, the most spp of amb and diff, the error statistics' seeds.
RESOLUTION = 512
SPP_MC = 256
SPP_REFERENCE = 4096
SPP_OTHER_MAX = 1024
N_SEEDS = 10

Progress = Callable[[str, int, int], None]


@dataclass(frozen=True)
class Report:
    """What :func:`run` measured and wrote.

    Attributes
    ----------
    out_dir : Path
    params : dict
        The run's resolved parameters (resolution, spp, seeds, ambient, viewing).
    machine : str
        This machine, in words.
    renders : dict
        Per image: spp, seconds, integrator, mean luminance.
    rows : list of dict
        One per (test, reference, pool): full map, Monte Carlo and adaptive results.
    paper : list of dict
        The long-form comparison (quantity, pair, pool, ours, paper, unit), as in
        ``report.csv``.
    ordering : dict
        The paper's check d(amb, mc) > d(diff, mc) per pool, and the amb-fit variant.
    judge : monitor.experiments.judge.Judgement or None
    files : list of str
        Every file written.
    markdown : str
        The text of ``report.md``.
    """

    out_dir: Path
    params: dict
    machine: str
    renders: dict
    rows: list
    paper: list
    ordering: dict
    judge: object = None
    files: list = field(default_factory=list)
    markdown: str = ""

    def row(self, test: str, reference: str, pool: str = "mean") -> dict:
        """The measurements of one pair and pooling."""
        for r in self.rows:
            if (r["test"], r["reference"], r["pool"]) == (test, reference, pool):
                return r
        raise KeyError(f"no row for {test} against {reference} with {pool} pooling")

    def to_dict(self) -> dict:
        """JSON-serialisable summary (no images; non-finite numbers as None)."""
        return jsonable({
            "out_dir": str(self.out_dir), "params": self.params, "machine": self.machine,
            "renders": self.renders, "rows": self.rows, "paper": self.paper,
            "ordering": self.ordering, "judge": None if self.judge is None else self.judge.to_dict(),
            "files": list(self.files),
        })


# --------------------------------------------------------------------------- checks


def _check_int(name: str, value, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ValueError(f"{name} must be an int of at least {minimum}, got {value!r}")
    return int(value)


def _check(resolution, spp_mc, spp_reference, spp_other, seed, n_seeds):
    resolution = _check_int("resolution", resolution, 8)
    spp_mc = _check_int("spp_mc", spp_mc, 1)
    spp_reference = _check_int("spp_reference", spp_reference, 1)
    if spp_reference <= spp_mc:
        raise ValueError(
            f"spp_reference must exceed spp_mc so that the reference is the better estimate, "
            f"got spp_reference={spp_reference} <= spp_mc={spp_mc}"
        )
    spp_other = min(SPP_OTHER_MAX, spp_reference) if spp_other is None else _check_int("spp_other", spp_other, 1)
    seed = _check_int("seed", seed, 0)
    n_seeds = _check_int("n_seeds", n_seeds, 1)
    return resolution, spp_mc, spp_reference, spp_other, seed, n_seeds


def machine_description() -> str:
    """This machine in words: CPU model, logical CPUs, OS, load at the time of asking."""
    cpu = platform.processor() or ""
    try:
        with open("/proc/cpuinfo") as f:
            names = [line.split(":", 1)[1].strip() for line in f if line.startswith("model name")]
        cpu = names[0] if names else cpu
    except OSError:
        pass
    words = f"{cpu or platform.machine()} ({os.cpu_count()} logical CPUs), {platform.system()} {platform.release()}"
    if hasattr(os, "getloadavg"):
        words += f", load average {os.getloadavg()[0]:.1f} at the start"
    return words


def _render_seed(seed: int, index: int) -> int:
    """An independent 63-bit renderer seed per image of the run."""
    return int(np.random.SeedSequence([seed, index]).generate_state(1, np.uint64)[0] >> np.uint64(1))


# --------------------------------------------------------------------------- rendering


@dataclass
class _Render:
    image: np.ndarray
    spp: int
    seconds: float
    integrator: dict
    snapshots: dict = field(default_factory=dict)


def _render(scene, integrator: dict, spp: int, seed: int, stage: str, progress: Progress,
            levels=()) -> tuple[_Render, object]:
    """Render ``spp`` samples per pixel in bounded passes; snapshot the image at ``levels``."""
    from monitor.render import ProgressiveRenderer

    t0 = time.perf_counter()
    renderer = ProgressiveRenderer(scene, seed=seed, integrator=integrator)
    done, snapshots = 0, {}
    for target in sorted(set(levels) | {spp}):
        start = done
        renderer.render_spp(target - start, progress=lambda d, _: progress(stage, start + d, spp))
        done = target
        snapshots[target] = renderer.image()
    return _Render(renderer.image(), spp, time.perf_counter() - t0, integrator, snapshots), renderer


def _ladder(spp_mc: int) -> list[int]:
    """1, 2, 4, ... up to and including ``spp_mc``."""
    levels = [2**k for k in range(int(math.log2(spp_mc)) + 1)]
    return levels if levels[-1] == spp_mc else levels + [spp_mc]


# --------------------------------------------------------------------------- distances


def _analyse(reference, test, pool: str, view: dict, seed: int, n_seeds: int, progress, stage):
    """Full map, Monte Carlo at SAMPLE_SIZES (one seed and ``n_seeds``), adaptive map."""
    from monitor.distance import Comparison

    c = Comparison(reference, test, **view, pool=pool)
    full = c.full_map(progress=lambda d, t: progress(stage, d, t))
    row = {"pool": pool, "full_mean": full.mean, "full_p95": full.percentiles["p95"],
           "full_undefined": full.undefined, "seconds_full": full.seconds}
    for n in SAMPLE_SIZES:
        # Section V-D's draws, uniform with replacement
        runs = [c.global_distance(n=n, seed=seed + s, sampling="uniform") for s in range(n_seeds)]
        errors = np.array([(g.mean - full.mean) / full.mean for g in runs])
        row.update({
            f"mc{n}": runs[0].mean, f"mc{n}_stderr": runs[0].stderr,
            f"rel_err_{n}": float(errors[0]), f"mean_abs_rel_err_{n}": float(np.abs(errors).mean()),
            f"seconds_mc{n}": runs[0].seconds,
        })
    adaptive = c.adaptive_map(seed=seed)
    row.update({
        "adaptive_mean": adaptive.mean, "adaptive_leaves": len(adaptive.leaves),
        "adaptive_evaluated": adaptive.evaluated, "seconds_adaptive": adaptive.seconds,
        "adaptive_params": {k: adaptive.params[k] for k in ("alpha", "k", "min_size", "n")},
    })
    return row, full, adaptive


# --------------------------------------------------------------------------- run


def run(
    out_dir, *, resolution: int = RESOLUTION, spp_mc: int = SPP_MC, spp_reference: int = SPP_REFERENCE,
    spp_other: int | None = None, seed: int = 0, n_seeds: int = N_SEEDS, scene=None, ambient=None,
    judge: bool = True, progress: Progress | None = None,
) -> Report:
    """Reproduce the paper's Section VI comparison and write its figures and report.

    Parameters
    ----------
    out_dir : str or Path
        Folder for the figures, EXR files and reports (created).
    resolution : int
        Square film side in pixels, at least 8 (the paper: 512).
    spp_mc : int
        Samples per pixel of Cornell_mc (the paper: 256).
    spp_reference : int
        Samples per pixel of the reference; must exceed ``spp_mc``.
    spp_other : int, optional
        Samples per pixel of amb and diff (default ``min(SPP_OTHER_MAX, spp_reference)``), so that
        their own noise is small against their bias.
    seed : int
        Seeds every render (independently per image) and every Monte Carlo draw; the
        several-seed errors use ``seed, seed + 1, ..., seed + n_seeds - 1``.
    n_seeds : int
        Seeds of the mean absolute relative error of the Monte Carlo global distance.
    scene : None, path or dict
        The scene (default: the bundled Cornell box, ``scenes/cornell-box.xml``).
    ambient : float or (3,) RGB, optional
        Ambient radiance of amb (default: progressive radiosity's estimate,
        :func:`monitor.experiments.integrators.radiosity_ambient`).
    judge : bool
        Score the spp ladder and amb / diff against the reference with FLIP too
        (needs ``flip-evaluator``).
    progress : callable(stage, done, total), optional
        Called as long work advances; stages name the render or the pair.

    Returns
    -------
    Report

    Raises
    ------
    ValueError
        Bad parameters (one line each), a scene that does not load, or one without a
        white luminance.
    """
    from monitor.render import PASS_SAMPLES, load_scene

    from . import integrators

    resolution, spp_mc, spp_reference, spp_other, seed, n_seeds = _check(
        resolution, spp_mc, spp_reference, spp_other, seed, n_seeds)
    if ambient is not None:
        ambient = integrators.check_ambient(ambient)
    progress = progress or (lambda stage, done, total: None)
    machine = machine_description()
    t_start = time.perf_counter()

    integrators.register()
    loaded = load_scene(scene, resolution=resolution)
    ambient_rgb = integrators.radiosity_ambient(loaded) if ambient is None else ambient
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    fit_rgb = integrators.indirect_ambient(loaded, seed=seed)
    specs = {
        "reference": integrators.integrator_dict("mc"),
        "mc": integrators.integrator_dict("mc"),
        "amb": integrators.integrator_dict("amb", ambient=ambient_rgb),
        "diff": integrators.integrator_dict("diff"),
        "amb-fit": integrators.integrator_dict("amb", ambient=fit_rgb),
    }
    plan = {"reference": spp_reference, "mc": spp_mc, "amb": spp_other, "diff": spp_other, "amb-fit": spp_other}
    renders, renderer = {}, None
    for index, (name, spp) in enumerate(plan.items()):
        renders[name], renderer = _render(
            loaded, specs[name], spp, _render_seed(seed, index), name, progress,
            levels=_ladder(spp_mc) if name == "mc" else ())
    if renderer.white_luminance is None:
        raise ValueError("the scene's emitters give no white luminance; use a scene with an area light")
    from monitor.viewing import Viewing

    # The paper's observer in the scene (Section V-A): the emitter viewing reproduces Section VI.
    view = {"ids": renderer.ids, "fov_x": renderer.fov_x, "viewing": Viewing.emitter(renderer.white_luminance)}

    rows, maps = [], {}
    for test, ref in PAIRS:
        for pool in POOLS:
            stage = f"{test}/{ref} ({pool})"
            row, full, adaptive = _analyse(renders[ref].image, renders[test].image, pool, view, seed,
                                           n_seeds, progress, stage)
            rows.append({"test": test, "reference": ref, **row})
            maps[(test, ref, pool)] = (full, adaptive)

    judgement = None
    if judge:
        from .judge import judge as run_judge

        ref_image = renders["reference"].image
        pairs = [(f"mc, {k} spp" if k == spp_mc else f"{k} spp", ref_image, renders["mc"].snapshots[k])
                 for k in _ladder(spp_mc)]
        pairs += [("amb", ref_image, renders["amb"].image), ("diff", ref_image, renders["diff"].image)]
        judgement = run_judge(pairs, **view, seed=seed, progress=lambda d, t: progress("judge", d, t))

    params = {
        "resolution": resolution, "spp_mc": spp_mc, "spp_reference": spp_reference,
        "spp_other": spp_other, "seed": seed, "n_seeds": n_seeds,
        "scene": "bundled Cornell box" if scene is None else "scene dict" if isinstance(scene, dict) else str(scene),
        "ambient": ambient_rgb.tolist(),
        "ambient_source": "radiosity_ambient" if ambient is None else "given",
        "ambient_fit": fit_rgb.tolist(), "fov_x": renderer.fov_x,
        "white_luminance": renderer.white_luminance, "pass_samples": PASS_SAMPLES,
        "render_seeds": {name: _render_seed(seed, i) for i, name in enumerate(plan)},
    }
    ordering = _ordering(rows)
    render_summary = _render_summary(renders)
    paper_rows = _paper_rows(rows, render_summary)
    files = _write_images(out, renders, maps, renderer, judgement, _ladder(spp_mc))
    params["seconds_total"] = time.perf_counter() - t_start
    report = Report(out_dir=out, params=params, machine=machine, renders=render_summary, rows=rows,
                    paper=paper_rows, ordering=ordering, judge=judgement, files=files)
    markdown = _markdown(report)
    files += _write_reports(out, report, markdown)
    return dataclasses.replace(report, files=files, markdown=markdown)


def _render_summary(renders: dict) -> dict:
    from monitor.colour import luminance

    out = {}
    for name, r in renders.items():
        spec = {k: (list(v) if k == "ambient" else v) for k, v in r.integrator.items()}
        out[name] = {"spp": r.spp, "seconds": r.seconds, "integrator": spec,
                     "mean_luminance": float(luminance(r.image.astype(np.float64)).mean())}
    return out


def _ordering(rows) -> dict:
    """The paper's expectation d(amb, mc) > d(diff, mc) on full-map means, per pool."""
    out = {}
    for pool in POOLS:
        d = {t: next(r["full_mean"] for r in rows if (r["test"], r["reference"], r["pool"]) == (t, "mc", pool))
             for t in ("amb", "diff", "amb-fit")}
        out[pool] = {"amb_mc": d["amb"], "diff_mc": d["diff"], "amb_fit_mc": d["amb-fit"],
                     "holds": bool(d["amb"] > d["diff"]), "holds_with_fit": bool(d["amb-fit"] > d["diff"])}
    return out


# --------------------------------------------------------------------------- the paper beside ours


def _unit(key: str) -> str:
    if key.startswith("seconds"):
        return "s"
    if "rel_err" in key:
        return "fraction"
    if key in ("adaptive_leaves",):
        return "leaves"
    if key in ("full_undefined", "adaptive_evaluated"):
        return "pixels"
    return "dE_L"


def _paper_rows(rows, renders) -> list[dict]:
    """Long-form rows: every measured quantity, with the paper's value where it gives one."""
    out = []
    for r in rows:
        for key, value in r.items():
            if key in ("test", "reference", "pool", "adaptive_params"):
                continue
            paper = PAPER.get(key) if (r["test"], r["reference"]) == ("diff", "mc") else None
            out.append({"quantity": key, "test": r["test"], "reference": r["reference"], "pool": r["pool"],
                        "ours": value, "paper": paper, "unit": _unit(key)})
    for name, info in renders.items():
        out.append({"quantity": "render_seconds", "test": name, "reference": "", "pool": "",
                    "ours": info["seconds"], "paper": PAPER_RENDER_SECONDS.get(name), "unit": "s"})
    return out


# --------------------------------------------------------------------------- files


def _write_images(out: Path, renders, maps, renderer, judgement, ladder) -> list[str]:
    """Figs. 7, 8, 11, the judge's figures, and the renders and maps as EXR."""
    from monitor.display import false_grey, plot_convergence, quadtree_overlay, tonemap, write_png
    from monitor.io import write_exr

    files = []
    for name, r in renders.items():
        stem = name.replace("-", "_")
        files.append(write_exr(out / f"cornell_{stem}.exr", {"RGB": r.image, "shape_id": renderer.ids},
                               attributes=renderer.exr_attributes(r.spp)))
        png = f"fig7_{stem}.png" if name in ("amb", "diff", "mc") else f"{stem}.png"
        files.append(write_png(out / png, tonemap(r.image)))
    for (test, ref, pool), (full, adaptive) in maps.items():
        stem = f"{test}_{ref}".replace("-", "_")
        files.append(write_exr(out / "maps" / f"{stem}_{pool}.exr",
                               {"distance": full.map, "adaptive": adaptive.map},
                               attributes={"monitor.params": json.dumps(jsonable(full.params), sort_keys=True)}))
        if ref == "mc" and test in ("amb", "diff") and pool == "median":
            files.append(write_png(out / f"fig8_{stem}.png", false_grey(full.map)))
            files.append(write_png(out / f"fig11_{stem}.png",
                                   quadtree_overlay(false_grey(adaptive.map), adaptive.leaves)))
    if judgement is not None:
        from .judge import plot_agreement

        for mode in judgement.params["modes"]:
            files.append(plot_agreement(judgement, out / f"judge_{mode.lower()}.png", mode=mode))
        ladder_pairs = judgement.pairs[: len(ladder)]
        files.append(plot_convergence(
            ladder, [p.llab for p in ladder_pairs], out / "convergence.png",
            stderr=[p.llab_stderr for p in ladder_pairs],
            title="Cornell_mc against the reference (LLAB global distance, n = 2000)"))
    return [str(f) for f in files]


def _write_reports(out: Path, report: Report, markdown: str) -> list[str]:
    from monitor.io import write_text

    columns = ("quantity", "test", "reference", "pool", "ours", "paper", "unit")
    rows = list(report.paper)
    if report.judge is not None:
        for row in report.judge.rows():
            for mode in report.judge.params["modes"]:
                rows.append({"quantity": f"flip_{mode}", "test": row["label"], "reference": "reference",
                             "pool": "", "ours": row[f"flip_{mode}"], "paper": "", "unit": "FLIP"})
            rows.append({"quantity": "llab_judge", "test": row["label"], "reference": "reference",
                         "pool": "mean", "ours": row["llab"], "paper": "", "unit": "dE_L"})
        for mode, rho in report.judge.spearman.items():
            rows.append({"quantity": f"spearman_{mode}", "test": "all", "reference": "reference",
                         "pool": "mean", "ours": rho, "paper": "", "unit": "rho"})
    contents = {"report.md": markdown, "report.csv": csv_text(rows, columns),
                "report.json": json.dumps(report.to_dict(), indent=1, allow_nan=False) + "\n"}
    return [str(write_text(out / name, text)) for name, text in contents.items()]


# --------------------------------------------------------------------------- report.md


def _seconds(s) -> str:
    if s is None:
        return "n/a"
    if s >= 7200:
        return f"{s / 3600:.1f} h ({s:.0f} s)"
    if s >= 120:
        return f"{s / 60:.1f} min ({s:.0f} s)"
    return f"{s:.2f} s" if s < 10 else f"{s:.1f} s"


def paper_table(report: Report) -> list[str]:
    """The Markdown table setting the paper's Section VI numbers beside ours."""
    mean, median = (report.row("diff", "mc", p) for p in POOLS)
    amb_mean, amb_median = (report.row("amb", "mc", p) for p in POOLS)
    paper_rel = (PAPER["mc2000"] - PAPER["full_mean"]) / PAPER["full_mean"]
    lines = [
        ("d(diff, mc), full map (all pixels)", f"{PAPER['full_mean']:.2f}", fmt(mean["full_mean"]),
         fmt(median["full_mean"])),
        ("d(diff, mc), Monte Carlo, n = 2000", f"{PAPER['mc2000']:.2f}", fmt(mean["mc2000"]), fmt(median["mc2000"])),
        ("d(diff, mc), adaptive map", f"{PAPER['adaptive_mean']:.2f}", fmt(mean["adaptive_mean"]),
         fmt(median["adaptive_mean"])),
        ("d(amb, mc), full map", "not given (expected > d(diff, mc))", fmt(amb_mean["full_mean"]),
         fmt(amb_median["full_mean"])),
        ("relative error of Monte Carlo n = 2000 vs full", f"{paper_rel:+.2%}",
         f"{mean['rel_err_2000']:+.2%}", f"{median['rel_err_2000']:+.2%}"),
        ("time, full distance map", f"{PAPER['seconds_full'] // 60} min", _seconds(mean["seconds_full"]),
         _seconds(median["seconds_full"])),
        ("time, Monte Carlo global distance (n = 2000)", f"{PAPER['seconds_mc2000']} s",
         _seconds(mean["seconds_mc2000"]), _seconds(median["seconds_mc2000"])),
        ("time, adaptive map", f"{PAPER['seconds_adaptive'] // 60} min", _seconds(mean["seconds_adaptive"]),
         _seconds(median["seconds_adaptive"])),
    ]
    return markdown_table(("quantity", "paper (512 px, 200 MHz R10K)", "ours, mean pooling", "ours, median pooling"), lines)


def _ordering_text(report: Report) -> list[str]:
    out = []
    for pool, o in report.ordering.items():
        verdict = "holds" if o["holds"] else "does NOT hold"
        fit = "still holds" if o["holds_with_fit"] else "does not hold"
        out.append(
            f"- {pool} pooling: d(amb, mc) = {fmt(o['amb_mc'])} vs d(diff, mc) = {fmt(o['diff_mc'])}: "
            f"the paper's ordering {verdict}. With the ambient set to the measured mean indirect "
            f"radiance (amb-fit), d(amb-fit, mc) = {fmt(o['amb_fit_mc'])}: the ordering {fit}."
        )
    return out


def _markdown(report: Report) -> str:
    p = report.params
    lines = [
        "# amb / diff / MC reproduction (Albin et al. 2002, Section VI)",
        "",
        f"Cornell box ({p['scene']}), {p['resolution']} x {p['resolution']} px; Cornell_mc at "
        f"{p['spp_mc']} spp, reference at {p['spp_reference']} spp, amb and diff at {p['spp_other']} spp; "
        f"seed {p['seed']}. Viewing: fov_x = {p['fov_x']:.4g} deg, white luminance "
        f"{p['white_luminance']:.4g}. Ambient radiance of amb (RGB) "
        f"{', '.join(f'{v:.4g}' for v in p['ambient'])} ({p['ambient_source']}); amb-fit "
        f"{', '.join(f'{v:.4g}' for v in p['ambient_fit'])} (measured mean indirect radiance).",
        "",
        f"Our machine: {report.machine}. Total wall time {_seconds(p['seconds_total'])}.",
        "",
        "## The paper beside ours",
        "",
        *paper_table(report),
        "",
        "## The paper's ordering d(amb, mc) > d(diff, mc)",
        "",
        *_ordering_text(report),
        "",
        "## Monte Carlo global distance against the full-map mean",
        "",
        f"Relative error (MC - full) / full with seed {p['seed']}, and the mean absolute relative "
        f"error over {p['n_seeds']} seeds.",
        "",
    ]
    mc_lines = []
    for r in report.rows:
        mc_lines.append((f"{r['test']}/{r['reference']}", r["pool"], fmt(r["full_mean"], 4),
                         *(x for n in SAMPLE_SIZES for x in (
                             f"{fmt(r[f'mc{n}'], 4)} +- {fmt(r[f'mc{n}_stderr'], 2)}",
                             f"{r[f'rel_err_{n}']:+.2%}", f"{r[f'mean_abs_rel_err_{n}']:.2%}"))))
    header = ["pair", "pool", "full mean"]
    for n in SAMPLE_SIZES:
        header += [f"MC n={n}", f"rel. err n={n}", f"mean abs rel. err n={n}"]
    lines += markdown_table(header, mc_lines)
    lines += ["", "## Full and adaptive maps", ""]
    lines += markdown_table(
        ("pair", "pool", "full mean", "p95", "full map time", "adaptive mean", "leaves", "pixels evaluated",
         "adaptive time"),
        [(f"{r['test']}/{r['reference']}", r["pool"], fmt(r["full_mean"], 4), fmt(r["full_p95"], 4),
          _seconds(r["seconds_full"]), fmt(r["adaptive_mean"], 4), r["adaptive_leaves"], r["adaptive_evaluated"],
          _seconds(r["seconds_adaptive"])) for r in report.rows])
    lines += ["", "## Renders", ""]
    y_ref = report.renders["reference"]["mean_luminance"]
    lines += markdown_table(
        ("image", "integrator", "spp", "time (ours)", "time (paper)", "mean luminance", "vs reference"),
        [(name, _integrator_words(info["integrator"]), info["spp"], _seconds(info["seconds"]),
          _seconds(PAPER_RENDER_SECONDS.get(name)), fmt(info["mean_luminance"], 4),
          f"{info['mean_luminance'] / y_ref - 1:+.1%}")
         for name, info in report.renders.items()])
    lines += ["", "The paper's render times are for its own renderers on its machine.", ""]
    if report.judge is not None:
        lines += _judge_markdown(report.judge)
    lines += [
        "## Figures",
        "",
        "- Fig. 7 (test images, clipped and sRGB-encoded): fig7_amb.png, fig7_diff.png, fig7_mc.png; "
        "also reference.png and amb_fit.png",
        "- Fig. 8 (false-grey distance maps, median pooling, black below 2.5, white above 6.0): "
        "fig8_amb_mc.png, fig8_diff_mc.png",
        "- Fig. 11 (adaptive maps, median pooling, with the quadtree leaves): fig11_amb_mc.png, "
        "fig11_diff_mc.png",
        "- raw maps: maps/<test>_<reference>_<pool>.exr (channels distance, adaptive); renders: "
        "cornell_<image>.exr (RGB, shape_id, monitor.* attributes, usable with `monitor compare`)",
        "",
    ]
    return "\n".join(lines)


def _integrator_words(spec: dict) -> str:
    if spec.get("type") == "amb":
        return "amb (direct + ambient x albedo)"
    return f"{spec.get('type')}, max_depth {spec.get('max_depth')}"


def _judge_markdown(judgement) -> list[str]:
    modes = judgement.params["modes"]
    rows = judgement.rows()
    header = ["pair (against the reference)", "LLAB global distance", "LLAB rank"]
    for m in modes:
        header += [f"{m}-FLIP mean", f"{m}-FLIP rank"]
    lines = [
        "## Independent judge: NVIDIA FLIP",
        "",
        f"LLAB global distance (mean pooling, n = {judgement.params['n']}) and mean FLIP error "
        f"(flip-evaluator, {judgement.params['ppd']:.3g} pixels per degree, the LLAB field's), "
        "each pair against the high-spp reference. Rank 1 is the closest.",
        "",
        *markdown_table(header, [
            (r["label"], f"{fmt(r['llab'], 4)} +- {fmt(r['llab_stderr'], 2)}", fmt(r["rank_llab"]),
             *(x for m in modes for x in (fmt(r[f"flip_{m}"], 4), fmt(r[f"rank_flip_{m}"]))))
            for r in rows]),
        "",
    ]
    for m in modes:
        rho = judgement.spearman[m]
        target = "meets" if rho >= 0.9 else "misses"
        lines.append(f"- Spearman rank agreement, LLAB vs {m}-FLIP: rho = {fmt(rho, 3)} over {len(rows)} pairs "
                     f"({target} the 0.9 target). {judgement.disagreement(m)}")
    lines += ["", "Figures: " + ", ".join(f"judge_{m.lower()}.png" for m in modes)
              + ", convergence.png (the spp ladder).", ""]
    return lines
