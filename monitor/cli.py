"""The ``monitor`` command line: a thin front over the Python API.

Each subcommand has one ``add_<name>(subparsers)`` function that registers its parser
and sets ``run`` to the function carrying it out; :data:`SUBCOMMANDS` lists them and
:func:`main` builds the one it runs and dispatches. The metric core is imported inside the subcommands, so
``monitor --help`` stays fast.

Expected failures (unreadable images, bad parameters, no usable Dr.Jit backend, files
that cannot be written) print ``monitor: error: <one line>`` on stderr and return 2; a
bad combination of flags also names the subcommand's ``--help``. A reader that closes
stdout early (``| head``) ends the command quietly.

The subcommands agree on their names: ``--sampling`` (stratified by default, ``uniform``
the paper's draws) everywhere, ``--quadtree`` for ``compare``'s adaptive quadtree map,
``--allocation {adaptive,uniform}`` for how ``render`` spreads its samples.
"""

from __future__ import annotations

import argparse
import csv
import gc
import io
import json
import math
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

from monitor import options
from monitor.argtypes import (
    folder, non_negative_float, non_negative_int, positive_float, positive_int, resolution, scene_parameter,
)
from monitor.backend import BackendError
from monitor.jsonsafe import jsonable, number
from monitor.progress import ProgressBar, pass_line

__all__ = ["main", "console", "build_parser", "SUBCOMMANDS", "add_compare", "run_compare"]

#: Columns of the --csv file, in order; ``params`` holds the resolved parameters as JSON.
CSV_COLUMNS = (
    "reference", "test", "mean", "stderr", "n", "seed", "full_mean",
    "p50", "p90", "p95", "p99", "adaptive_mean", "adaptive_leaves", "invalid",
    "seconds_global", "seconds_full", "seconds_adaptive", "seconds_total", "params",
)


class _Parser(argparse.ArgumentParser):
    """argparse with the CLI's one-line error format."""

    def error(self, message):
        self.exit(2, f"monitor: error: {message} (see '{self.prog} --help')\n")


class CommandError(ValueError):
    """A bad combination of command-line inputs, found after parsing."""


def _version() -> str:
    from importlib import metadata

    try:
        return metadata.version("monitor")
    except metadata.PackageNotFoundError:  # running from a source tree without install
        import monitor

        return getattr(monitor, "__version__", "unknown (not installed)")


# --------------------------------------------------------------------------- compare


def _metric_options(p) -> None:
    """The LLAB distance's own options, shared by ``compare`` and ``render``."""
    p.add_argument("--luminance", type=positive_float, default=options.LUMINANCE, metavar="CD_M2",
                   help="adapting luminance L in cd/m^2 (default: %(default)g)")
    p.add_argument("--pool", choices=options.POOLS, default=options.POOLS[0],
                   help="pooling of Delta E_L over the target (default: %(default)s)")
    p.add_argument("--surround", choices=options.SURROUNDS, default=options.SURROUNDS[0],
                   help="surround factors from Yb (default: %(default)s)")
    p.add_argument("--chroma", choices=options.CHROMAS, default=options.CHROMAS[0],
                   help="LLAB chroma form (default: %(default)s)")


def _viewing_options(p, *, default: str | None) -> None:
    """``--viewing``, ``--exposure``, ``--white-luminance``: how the observer sees the images (monitor.viewing)."""
    p.add_argument("--viewing", choices=options.VIEWINGS, default=default,
                   help="display: the picture as a screen shows it (exposure, clipped at 1, white 1); emitter: "
                        "the scene's brightest emitter is white (the paper); white: --white-luminance Y is the white "
                        + ("(default: %(default)s)" if default else "(default: the viewing the reference's header "
                                                                   "records, monitor.viewing or an emitter white "
                                                                   "monitor.white_luminance, else the test's, else "
                                                                   "display)"))
    p.add_argument("--exposure", type=float, metavar="EV",
                   help="display viewing: stops of exposure before the clip (default: 0)")
    p.add_argument("--white-luminance", type=positive_float, metavar="Y",
                   help="an explicit white: the input luminance mapped to Y = 100, nothing clipped")


def add_compare(subparsers) -> None:
    """Register ``monitor compare REFERENCE TEST [TEST ...]``."""
    p = subparsers.add_parser(
        "compare", help=HELP["compare"],
        description=(
            "LLAB distance of each TEST from REFERENCE (Albin et al. 2002): the Monte Carlo "
            "global distance always, the full map with --full (or --out), the adaptive "
            "quadtree map with --quadtree. Viewing, colour space and white default to the "
            "reference's monitor.* header attributes (else the test's). A PNG or JPEG is a "
            "picture as a screen shows it: its sRGB values are decoded and judged under the "
            "display viewing; it has no field of view (give --fov-x or --ppd)."
        ),
    )
    p.add_argument("reference", help="reference image: an EXR (linear RGB, optional shape_id channel or "
                                     "Mitsuba shape_index AOV named shape_id.I) or a PNG/JPEG picture")
    p.add_argument("test", nargs="+", help="test image of the same size; several (a render's passes, say) give "
                                           "one result each, a JSON line or CSV row apiece")
    p.add_argument("--layer", metavar="NAME",
                   help="the colour layer of both EXRs, NAME.R, NAME.G, NAME.B (a multilayer EXR's, "
                        "e.g. ViewLayer.Combined); default: plain R, G, B, else the only RGB layer")
    p.add_argument("--ids", metavar="FILE",
                   help="ID buffer (.exr with a shape_id, shape_id.I or single channel, or .npy); "
                        "default: the reference's ids channel, else the test's, else none")
    view = p.add_mutually_exclusive_group()
    view.add_argument("--fov-x", type=positive_float, metavar="DEG",
                      help="horizontal field of view in degrees (default: monitor.fov_x)")
    view.add_argument("--ppd", type=positive_float, metavar="N",
                      help="pixels per degree of visual angle, for images without a camera")
    p.add_argument("--colour-space", choices=options.COLOUR_SPACES,
                   help="RGB space of the inputs (default: monitor.colour_space, else srgb-linear)")
    _viewing_options(p, default=None)
    _metric_options(p)
    p.add_argument("--samples", type=positive_int, default=options.GLOBAL_N, metavar="N",
                   help="centre pixels of the Monte Carlo global distance (default: %(default)s)")
    p.add_argument("--seed", type=non_negative_int, default=0, metavar="S",
                   help="seed of every random draw (default: 0)")
    p.add_argument("--sampling", choices=options.SAMPLINGS, default=options.MONITOR_SAMPLING,
                   help="global distance draws: one per cell of a jittered grid, or uniform with "
                        "replacement (the paper) (default: %(default)s)")
    p.add_argument("--full", action="store_true", help="compute the full distance map")
    p.add_argument("--quadtree", action="store_true",
                   help="compute the adaptive quadtree map (Section V-E; not render's --allocation)")
    p.add_argument("--alpha", type=non_negative_float,
                   help="quadtree: percent of samples within +-k for a leaf (core default)")
    p.add_argument("--k", type=non_negative_float, help="quadtree: tolerance in Delta E_L (core default)")
    p.add_argument("--min-size", type=positive_int, metavar="PX",
                   help="quadtree: smallest region side in pixels (core default)")
    p.add_argument("--region-samples", type=positive_int, metavar="N",
                   help="quadtree: pixels drawn per region (core default)")
    p.add_argument("--dispersion", action="store_true",
                   help="also write the colour-dispersion maps of Section V-C (needs --out)")
    p.add_argument("--dispersion-window", type=positive_int, default=options.DISPERSION_WINDOW, metavar="PX",
                   help="dispersion window side in pixels (default %(default)s, the paper's figures)")
    p.add_argument("--out", type=folder, metavar="DIR",
                   help="write distance.exr/.png/.dist, distance-colour.png (implies --full) "
                        "and, with --quadtree, adaptive.exr/.png and adaptive-leaves.json")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument("--csv", metavar="FILE", help="append one row of results to FILE")
    p.add_argument("--progress", action="store_true",
                   help="draw the full-map progress bar even when stderr is not a terminal")
    p.set_defaults(run=run_compare)


def _from_files(name, ref, test, flag):
    """A header value from the reference, else the test; an error when they disagree."""
    a, b = getattr(ref, name), getattr(test, name)
    if a is not None and b is not None:
        same = a == b if isinstance(a, str) else math.isclose(a, b, rel_tol=1e-6)
        if not same:
            raise CommandError(
                f"{ref.path} and {test.path} disagree on monitor.{name} ({a} vs {b}); "
                f"pass {flag} to choose"
            )
    return a if a is not None else b


def _resolve(args, ref, test, given_ids=None):
    """Keyword arguments for Comparison (besides the images) and the ids' source; ``given_ids``: those
    read from ``--ids FILE``, once for every test."""
    if given_ids is not None:
        ids, source = given_ids, str(args.ids)
    elif ref.ids_channel is not None:
        ids, source = ref.shape_ids, f"{ref.path}:{ref.ids_channel}"
    elif test.ids_channel is not None:
        ids, source = test.shape_ids, f"{test.path}:{test.ids_channel}"
    else:
        ids, source = None, None

    if args.fov_x is not None:
        view = {"fov_x": args.fov_x}
    elif args.ppd is not None:
        view = {"ppd": args.ppd}
    elif _from_files("ppd", ref, test, "--ppd") is not None:  # judged in pixels per degree when rendered
        view = {"ppd": _from_files("ppd", ref, test, "--ppd")}
    else:
        fov_x = _from_files("fov_x", ref, test, "--fov-x")
        if fov_x is None:
            raise CommandError(
                f"no field of view: {ref.path} has no monitor.fov_x attribute; "
                "pass --fov-x DEG or --ppd N"
            )
        view = {"fov_x": fov_x}

    colour_space = args.colour_space or _from_files(
        "colour_space", ref, test, "--colour-space") or options.COLOUR_SPACES[0]
    kwargs = dict(
        ids=ids, **view, colour_space=colour_space, viewing=_viewing(args, ref, test),
        luminance=args.luminance, pool=args.pool, surround=args.surround, chroma=args.chroma,
    )
    return kwargs, source


def _viewing(args, ref, test):
    """The viewing asked for, else the one the reference's (else the test's) header records, else the display."""
    from monitor.viewing import Viewing

    recorded = ref.viewing or test.viewing
    asked = _asked_viewing(args, ref, recorded)
    viewing = asked or recorded or Viewing.display()
    for image in (ref, test):  # what a screen shows of a picture is its code values: nothing to expose or clip
        if image.picture and viewing != Viewing.display():
            raise CommandError(f"{image.path} is a display picture (sRGB code values), judged only as a screen "
                               f"shows it; use --viewing display at 0 EV, not {viewing}")
    if asked is None and None not in (ref.viewing, test.viewing) and ref.viewing != test.viewing:
        print(f"monitor: note: {ref.path} records the viewing '{ref.viewing}' and {test.path} '{test.viewing}'; "
              "both are judged with the reference's (--viewing chooses another)", file=sys.stderr)
    return viewing


def _asked_viewing(args, ref, recorded):
    """The viewing the options ask for, or None."""
    from monitor.viewing import Viewing

    if args.viewing is None and args.exposure is None and args.white_luminance is None:
        return None

    def emitter_white():
        if recorded is None or recorded.model != "emitter":
            raise CommandError(f"--viewing emitter needs the scene's emitter white, which {ref.path} does not "
                               "record; give that white instead of --viewing emitter: --white-luminance Y")
        return recorded.white_luminance

    model = args.viewing or ("white" if args.white_luminance is not None else "display")
    return Viewing.resolve(model, exposure=args.exposure or 0.0, white_luminance=args.white_luminance,
                           emitter_white=emitter_white)


def _note_no_ids(*images) -> None:
    """Say that no shape ids are used: which Mitsuba index AOVs (``<name>.I``) a file has instead, or
    that without them each focus is all target (the distance then differs from a judged render's)."""
    said = False
    for image in images:
        unused = sorted(name for name in image.channels if name.endswith(".I"))
        if unused:
            said = True
            print(f"monitor: note: {image.path} has {', '.join(unused)} (a Mitsuba shape_index or prim_index "
                  "AOV) but no shape_id channel, so no shape ids are used; name a shape_index AOV "
                  "shape_id (aovs=\"shape_id:shape_index\") or pass --ids FILE", file=sys.stderr)
    if not said:
        print("monitor: note: neither image has a shape_id channel, so each pixel's whole focus is its target "
              "(Section IV-C splits it by the shape each pixel shows); monitor render writes one, or pass --ids FILE",
              file=sys.stderr)


def _percentiles(full, glob):
    """Pooled-distance percentiles: of the full map when computed, else of the samples."""
    import numpy as np

    if full is not None:
        return {f"p{q}": number(full.percentiles.get(f"p{q}")) for q in options.PERCENTILES}, "full"
    values = np.asarray(glob.values, dtype=np.float64)
    values = values[np.isfinite(values)]
    if values.size == 0:
        return {f"p{q}": None for q in options.PERCENTILES}, "samples"
    return {f"p{q}": number(np.percentile(values, q)) for q in options.PERCENTILES}, "samples"


#: The files ``compare --out`` may write (the maps as ``monitor.display.write_dispersion`` names them).
_COMPARE_OUTPUT = (r"(distance|adaptive)(\.exr|\.png|\.dist|-colour\.png|-leaves\.json)"
                   r"|dispersion(\.exr|_\w+\.png)|summary\.png")


def _write_outputs(out, full, adaptive, attributes, dispersion=None, images=()) -> list[str]:
    """Write every output into a staging folder, then move them into ``out`` together.

    ``images``: ``(label, linear sRGB)`` pairs shown beside the maps in ``summary.png``.
    An earlier comparison's outputs that this one does not replace are named in a note,
    and left where they are (they may be the user's to keep).
    """
    import numpy as np

    from monitor.display import colour_mapped, false_grey, plot_summary, quadtree_overlay, tonemap, write_png
    from monitor.io import leftovers, write_dist, write_exr

    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    try:
        staging = Path(tempfile.mkdtemp(prefix=f".{out.name}.staging-", dir=out.parent))
    except OSError as e:  # named by the folder asked for, not the staging folder's made-up name
        raise type(e)(e.errno, e.strerror, str(out)) from None
    try:
        dmap = np.asarray(full.map, dtype=np.float32)
        write_exr(staging / "distance.exr", {"distance": dmap}, attributes=attributes)
        write_png(staging / "distance.png", false_grey(dmap))
        write_png(staging / "distance-colour.png", colour_mapped(dmap))
        write_dist(staging / "distance.dist", dmap)
        if adaptive is not None:
            amap = np.asarray(adaptive.map, dtype=np.float32)
            write_exr(staging / "adaptive.exr", {"distance": amap}, attributes=attributes)
            write_png(staging / "adaptive.png", quadtree_overlay(false_grey(amap), adaptive.leaves))
            leaves = [[int(v) for v in leaf[:4]] + [number(leaf[4])] for leaf in adaptive.leaves]
            (staging / "adaptive-leaves.json").write_text(
                json.dumps({"columns": ["y0", "x0", "h", "w", "value"], "leaves": leaves}) + "\n"
            )
        if dispersion is not None:
            from monitor.display import write_dispersion

            write_dispersion(dispersion, staging)
        panels = [(label, tonemap(rgb), "image") for label, rgb in images]
        panels.append((f"full map, mean {full.mean:.2f}", dmap, "distance"))
        if adaptive is not None:
            panels.append((f"adaptive map, {len(adaptive.leaves)} leaves", amap, "distance"))
        plot_summary(staging / "summary.png", panels)
        out.mkdir(parents=True, exist_ok=True)
        written = []
        for f in sorted(staging.iterdir()):
            os.replace(f, out / f.name)
            written.append(str(out / f.name))
        stale = leftovers(out, written, _COMPARE_OUTPUT)
        if stale:
            print(f"monitor: note: {out} still holds {', '.join(stale)} of an earlier comparison, which this one "
                  "does not replace", file=sys.stderr)
        return written
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def _check_csv(path) -> None:
    """Fail before any work when ``path`` exists with other columns than ours."""
    path = Path(path)
    if path.is_dir():
        raise CommandError(f"--csv {path} is a folder; give a file name")
    if path.exists() and path.stat().st_size > 0:
        with open(path, newline="") as f:
            header = next(csv.reader(f), [])
        if tuple(header) != CSV_COLUMNS:
            raise CommandError(
                f"--csv {path} has columns {','.join(header)}, not monitor's "
                f"({','.join(CSV_COLUMNS)}); give a new file"
            )


def _append_csv(path, row: dict) -> None:
    """Append ``row`` (header first when the file is new), atomically: copy, add, replace."""
    from monitor.io import atomic_path

    path = Path(path)
    old = path.read_text() if path.exists() else ""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    if not old:
        writer.writerow(CSV_COLUMNS)
    elif not old.endswith("\n"):
        buf.write("\n")
    writer.writerow(["" if row[c] is None else row[c] for c in CSV_COLUMNS])
    with atomic_path(path) as tmp:
        tmp.write_text(old + buf.getvalue())


def _csv_row(summary: dict) -> dict:
    pct, sec = summary["percentiles"], summary["seconds"]
    return {
        **{k: summary[k] for k in ("reference", "test", "mean", "stderr", "n", "seed",
                                   "full_mean", "adaptive_mean", "adaptive_leaves", "invalid")},
        **{f"p{q}": pct.get(f"p{q}") for q in options.PERCENTILES},
        **{f"seconds_{k}": sec.get(k) for k in ("global", "full", "adaptive", "total")},
        "params": json.dumps(summary["params"], sort_keys=True),
    }


def _figure(x, digits=4) -> str:
    """A result as the human output prints it ("nan" where there is none)."""
    return "nan" if x is None else f"{x:.{digits}g}"


def _human(summary: dict) -> str:
    from monitor.viewing import Viewing

    f = _figure
    sec = summary["seconds"]
    pct = summary["percentiles"]
    lines = [
        f"global distance {f(summary['mean'])} +- {f(summary['stderr'], 2)} "
        f"(n = {summary['n']}, seed {summary['seed']}, {sec['global']:.2f} s)"
    ]
    if summary["full_mean"] is not None or sec.get("full") is not None:
        lines.append(f"full-map mean   {f(summary['full_mean'])} ({sec['full']:.2f} s)")
    lines.append(
        f"percentiles ({summary['percentiles_from']}): "
        + ", ".join(f"{q} {f(v)}" for q, v in pct.items())
    )
    if summary["adaptive_leaves"] is not None:
        lines.append(
            f"adaptive mean   {f(summary['adaptive_mean'])} over {summary['adaptive_leaves']} "
            f"leaves ({sec['adaptive']:.2f} s)"
        )
    lines.append(f"invalid pixels  {summary['invalid']}")
    lines.append(f"viewing         {Viewing.from_params(summary['params'])}")
    for path in summary["outputs"]:
        lines.append(f"wrote {path}")
    return "\n".join(lines)


def _row(summary: dict, *, width: int, header: bool) -> str:
    """One test's line of the several-tests table (its header first when ``header``)."""
    f = _figure
    columns = [("distance", f(summary["mean"])), ("stderr", f(summary["stderr"]))]
    if summary["full_mean"] is not None:
        columns.append(("full map", f(summary["full_mean"])))
    if summary["adaptive_mean"] is not None:
        columns.append(("adaptive", f(summary["adaptive_mean"])))
    columns += [("p95", f(summary["percentiles"].get("p95"))), ("invalid", str(summary["invalid"]))]
    line = f"{summary['test']:<{width}}" + "".join(f"  {v:>9}" for _, v in columns)
    return (f"{'test':<{width}}" + "".join(f"  {k:>9}" for k, _ in columns) + "\n" + line) if header else line


def run_compare(args) -> int:
    """Carry out ``monitor compare``; returns the exit status."""
    t_start = time.perf_counter()
    if not args.quadtree:
        given = [flag for flag, v in (("--alpha", args.alpha), ("--k", args.k),
                                      ("--min-size", args.min_size),
                                      ("--region-samples", args.region_samples)) if v is not None]
        if given:
            raise CommandError(f"{', '.join(given)}: only used with --quadtree; add it or drop them")
    if args.dispersion and args.out is None:
        raise CommandError("--dispersion writes pictures: give --out DIR")
    if args.out is not None and len(args.test) > 1:
        raise CommandError(f"--out holds the maps of one comparison, and {len(args.test)} tests were given; "
                           "give one TEST with --out, or run compare once per test")
    if args.csv is not None:
        _check_csv(args.csv)

    from monitor.io import read_ids, read_image

    # inputs are checked before the core (and Dr.Jit) is imported: bad files fail fast
    ref = read_image(args.reference, layer=args.layer)
    resolved, given_ids = [], None
    for path in args.test:  # every test read and checked before any result: an error stays the only line
        test = read_image(path, layer=args.layer)
        if test.rgb.shape != ref.rgb.shape:
            raise CommandError(f"{ref.path} and {test.path} must have the same shape, got {ref.rgb.shape} and "
                               f"{test.rgb.shape}")
        if args.ids is not None and given_ids is None:  # read once, after the first test as before
            given_ids = read_ids(args.ids, ref.shape)
        resolved.append(_resolve(args, ref, test, given_ids))
    several, width = len(args.test) > 1, max(len(str(path)) for path in args.test)
    for i, (path, (kwargs, ids_source)) in enumerate(zip(args.test, resolved)):
        if several:  # read again in turn: one test image at a time in memory, however many are given
            test = read_image(path, layer=args.layer)
        summary = _compare(args, ref, test, kwargs, ids_source, t_start, note_ids=i == 0)
        t_start = time.perf_counter()
        if args.csv is not None:
            _append_csv(args.csv, _csv_row(summary))
        if args.json:
            print(json.dumps(summary, allow_nan=False), flush=True)
        elif several:  # a row per test, as they come
            print(_row(summary, width=width, header=i == 0), flush=True)
        else:
            print(_human(summary))
    if not args.json:
        kwargs = resolved[0][0]
        _exposure_note(kwargs["viewing"], ref.rgb, "reference", "the distance reads small",
                       colour_space=kwargs["colour_space"])
        _white_note(kwargs["viewing"], ref.rgb, "reference", colour_space=kwargs["colour_space"])
    return 0


def _compare(args, ref, test, kwargs, ids_source, t_start, *, note_ids: bool) -> dict:
    """One test against the reference: the distances ``args`` ask for, written where they ask; its summary."""
    from monitor.distance import Comparison

    comparison = Comparison(ref.rgb, test.rgb, **kwargs)
    seconds = {"setup": time.perf_counter() - t_start}

    glob = comparison.global_distance(n=args.samples, seed=args.seed, sampling=args.sampling)
    seconds["global"] = glob.seconds
    if ids_source is None and note_ids:  # after every error it could end in: an error stays one line
        _note_no_ids(ref, test)
    full = adaptive = None
    full_wanted = args.full or args.out is not None
    if full_wanted:
        show = args.progress or (not args.json and sys.stderr.isatty())
        full = comparison.full_map(progress=ProgressBar(sys.stderr) if show else None)
        seconds["full"] = full.seconds
    if args.quadtree:
        options = {name: value for name, value in (
            ("alpha", args.alpha), ("k", args.k), ("min_size", args.min_size),
            ("n", args.region_samples)) if value is not None}
        adaptive = comparison.adaptive_map(**options, seed=args.seed)
        seconds["adaptive"] = adaptive.seconds

    dispersion = None
    if args.dispersion:
        from monitor.dispersion import dispersion_maps

        dispersion = dispersion_maps(
            ref.rgb, test.rgb, window=args.dispersion_window, colour_space=kwargs["colour_space"],
            white_luminance=kwargs["viewing"].white_luminance,
        )
        seconds["dispersion"] = dispersion.seconds

    params = jsonable({
        **comparison.params,
        "reference": str(ref.path), "test": str(test.path), "ids": ids_source,
        "samples": args.samples, "seed": args.seed, "sampling": args.sampling,
        **({"adaptive": {k: v for k, v in adaptive.params.items() if k in ("alpha", "k", "min_size", "n")}}
           if adaptive is not None else {}),
    })
    outputs = []
    if args.out is not None:
        t_write = time.perf_counter()
        attributes = {"monitor.params": json.dumps(params, sort_keys=True)}
        from monitor.colour import to_srgb_linear

        images = [(f"{name}: {Path(exr.path).name}", to_srgb_linear(exr.rgb, colour_space=kwargs["colour_space"]))
                  for name, exr in (("reference", ref), ("test", test))]
        outputs = _write_outputs(args.out, full, adaptive, attributes, dispersion, images)
        seconds["write"] = time.perf_counter() - t_write
    seconds["total"] = time.perf_counter() - t_start

    percentiles, percentiles_from = _percentiles(full, glob)
    summary = {
        "reference": str(ref.path),
        "test": str(test.path),
        "mean": number(glob.mean),
        "stderr": number(glob.stderr),
        "n": int(glob.n),
        "seed": int(glob.seed),
        "full_mean": number(full.mean) if full is not None else None,
        "percentiles": percentiles,
        "percentiles_from": percentiles_from,
        "adaptive_mean": number(adaptive.mean) if adaptive is not None else None,
        "adaptive_leaves": len(adaptive.leaves) if adaptive is not None else None,
        "adaptive_evaluated": int(adaptive.evaluated) if adaptive is not None else None,
        "invalid": int(comparison.invalid),
        "undefined": int(glob.undefined),
        "full_undefined": int(full.undefined) if full is not None else None,
        "seconds": {k: number(v) for k, v in seconds.items()},
        "params": params,
        "outputs": outputs,
    }
    return summary


def _exposure_note(viewing, rgb, what: str, so: str, *, colour_space: str = "srgb-linear") -> None:
    """A note when the display viewing shows ``rgb`` nearly black or clipped white (:meth:`Viewing.exposure_hint`)."""
    hint = viewing.exposure_hint(rgb, colour_space=colour_space)
    if hint is not None:
        print(f"note: at {viewing.exposure:g} EV the {what} is mostly "
              f"{'dark' if hint > viewing.exposure else 'clipped white'}, which hides its noise, so {so}; "
              f"judge it as you will view it, e.g. --exposure {hint:g}")


def _white_note(viewing, rgb, what: str, *, colour_space: str = "srgb-linear") -> None:
    """A note when an unclipped viewing's white lies far below ``rgb``'s brightest pixels
    (:meth:`Viewing.white_hint`)."""
    white = viewing.white_hint(rgb, colour_space=colour_space)
    if white is not None:
        print(f"note: the {what}'s brightest 1 % of pixels are {white / viewing.white_luminance:.3g} times the "
              f"{viewing}, and LLAB reads differences above its white far too large; give a white of at least "
              f"--white-luminance {white:.3g}, or judge it as displayed (--viewing display)")


# --------------------------------------------------------------------------- render, demo


def _render_options(p, *, size=None) -> None:
    """The flags ``render`` and ``demo`` share; ``size``: the default film size (None: the scene's)."""
    from monitor.loop import RenderSettings

    d = RenderSettings()
    p.add_argument("--policy", choices=options.POLICIES, default=d.policy,
                   help="what the distance is measured against (default: %(default)s)")
    p.add_argument("--reference", metavar="FILE", help="high-spp EXR for --policy reference")
    p.add_argument("--threshold", type=positive_float, default=d.threshold,
                   help="imperceptibility threshold in Delta E_L (default: %(default)s)")
    p.add_argument("--patience", type=positive_int, default=d.patience,
                   help="consecutive passes below the threshold before stopping (default: %(default)s)")
    p.add_argument("--pass-spp", type=positive_int, default=d.pass_spp,
                   help="mean spp per pass once the render has 4 times that, and near its stop; the first "
                        "passes are 1, 2, 4 ... spp, larger while the distance is twice the threshold, half "
                        "as large after a pass below it (default: %(default)s)")
    p.add_argument("--min-spp", type=non_negative_float, default=d.min_spp, help="never stop below this mean spp")
    p.add_argument("--max-spp", type=positive_int, default=int(d.max_spp),
                   help="stop at this mean spp, a whole number as every pass's mean is (default: %(default)s)")
    p.add_argument("--time-budget", type=positive_float, metavar="SECONDS", help="stop after this wall-clock time")
    p.add_argument("--allocation", choices=options.ALLOCATIONS, default=d.allocation,
                   help="adaptive: distance maps steer the next pass's samples; uniform: the same spp "
                        "everywhere (default: %(default)s)")
    p.add_argument("--samples", type=positive_int, default=d.n, metavar="N",
                   help="pixels of the Monte Carlo global distance per pass, at most (default: %(default)s)")
    p.add_argument("--sampling", choices=options.SAMPLINGS, default=d.sampling,
                   help="how those pixels are drawn: a jittered grid per stage, or uniformly (the paper) "
                        "(default: %(default)s)")
    _viewing_options(p, default=d.viewing)
    _metric_options(p)
    p.add_argument("--no-rate", dest="rate", action="store_false",
                   help="policy previous: keep the calibration fixed where the distance falls slower than "
                        "1/sqrt(spp) (rare bright paths; see docs/stopping.md)")
    p.add_argument("--seed", type=non_negative_int, default=d.seed, help="seed of the render and the monitor")
    p.add_argument("--resolution", type=resolution, default=size, metavar="W[xH]",
                   help="film size in pixels, W for a square film (default: "
                        + ("the scene film's own" if size is None else "x".join(map(str, size))) + ")")
    p.add_argument("--box-filter", action="store_true",
                   help="render a film whose reconstruction filter is not a box with a box filter, "
                        "the loop's own, instead of refusing it")
    p.add_argument("--ppd", type=positive_float, metavar="N",
                   help="pixels per degree of visual angle the render is judged at, instead of the "
                        "camera's field of view (needed for an orthographic camera)")
    p.add_argument("--max-depth", type=positive_int,
                   help="path depth of the scene's integrator, nested ones for a wrapper such as aov (default: "
                        "the scene's)")
    p.add_argument("--face-ids", action="store_true", help="one shape id per box face")
    p.add_argument("--json", action="store_true", help="print the final record as one JSON object")
    p.add_argument("--quiet", action="store_true", help="no per-pass progress line")
    p.add_argument("--force", action="store_true", help="replace a render already in --out")
    p.add_argument("--checkpoint-every", type=non_negative_float, default=d.checkpoint_every, metavar="SECONDS",
                   help="write the checkpoint and the pictures of the image so far (render.png, spp.png, "
                        "distance.png) at most this often (0: every pass); always at the stop and at Ctrl-C "
                        "(default: %(default)s)")


def add_render(subparsers) -> None:
    p = subparsers.add_parser(
        "render", help=HELP["render"],
        description="Progressive Mitsuba render that stops when the LLAB distance says it is done.",
    )
    p.add_argument("scene", nargs="?", help="Mitsuba scene file (default: the bundled Cornell box)")
    p.add_argument("-D", "--define", type=scene_parameter, action="append", default=[], metavar="NAME=VALUE",
                   help="a value for the scene file's $NAME, as mitsuba -D does (repeat for more)")
    p.add_argument("--sensor", type=non_negative_int, default=0, metavar="N",
                   help="which of the scene's sensors renders, in file order (default: %(default)s)")
    _render_options(p)
    p.add_argument("--out", type=folder, metavar="DIR", default="out/render",
                   help="output folder (default: %(default)s)")
    p.add_argument("--resume", metavar="DIR", help="continue the render checkpointed in DIR")
    p.set_defaults(run=run_render)


def add_demo(subparsers) -> None:
    p = subparsers.add_parser("demo", help=HELP["demo"],
                              description="monitor render on the bundled Cornell box, written to out/demo.")
    _render_options(p, size=(options.RESOLUTION, options.RESOLUTION))
    p.add_argument("--out", type=folder, metavar="DIR", default="out/demo",
                   help="output folder (default: %(default)s)")
    p.set_defaults(run=run_render, scene=None, resume=None)


def run_render(args) -> int:
    from dataclasses import asdict

    from monitor.display import preload
    from monitor.loop import RESUMABLE, RenderExists, RenderSettings, ResumeRefused, render_until_converged

    progress = None if args.quiet else pass_line(args.threshold, max_spp=args.max_spp)
    preload()  # the pictures' matplotlib import runs beside the passes, not after the stop
    if args.resume:
        given = _resume_settings(args)
        if resumable := [k for k in given if k in RESUMABLE]:
            print(f"monitor: resuming {args.resume} with "
                  + ", ".join(f"{_flag(k)} {getattr(args, k)}" for k in resumable), file=sys.stderr)
        try:
            result = render_until_converged(out_dir=args.resume, resume=True, progress=progress,
                                            **{_SETTING.get(k, k): v for k, v in given.items()})
        except ResumeRefused as e:
            flags = [("SCENE" if k == "scene" else _flag(k)) for k in given if _SETTING.get(k, k) in e.names]
            raise ValueError(f"--resume continues the render in {args.resume} with its own settings: "
                             f"{', '.join(flags)} cannot change mid-render (only {', '.join(map(_flag, RESUMABLE))} "
                             "can; the render's own values may be repeated)") from None
    else:
        if args.max_spp < args.min_spp:  # the stop rule's own message would name its parameters, not the flags
            raise CommandError(f"--max-spp {args.max_spp} is below --min-spp {args.min_spp:g}; "
                               "raise --max-spp or lower --min-spp")
        settings = RenderSettings(
            scene=args.scene, parameters=tuple(getattr(args, "define", ())), sensor=getattr(args, "sensor", 0),
            resolution=args.resolution,
            box_filter=args.box_filter, ppd=args.ppd,
            policy=args.policy, reference=args.reference,
            threshold=args.threshold, patience=args.patience, pass_spp=args.pass_spp,
            min_spp=args.min_spp, max_spp=args.max_spp, time_budget=args.time_budget,
            allocation=args.allocation, seed=args.seed, n=args.samples, sampling=args.sampling,
            max_depth=args.max_depth, face_ids=args.face_ids, luminance=args.luminance, pool=args.pool,
            surround=args.surround, chroma=args.chroma, viewing=args.viewing,
            exposure=0.0 if args.exposure is None else args.exposure, white_luminance=args.white_luminance,
            checkpoint_every=args.checkpoint_every, rate=args.rate,
        )
        try:
            result = render_until_converged(settings, out_dir=args.out, overwrite=args.force, progress=progress)
        except RenderExists:
            if args.command != "demo":
                raise
            raise CommandError(f"{args.out} already holds a demo render; pass --force to replace it, "  # no --resume
                               "or choose another --out") from None
    final = result.final
    if args.json:
        print(json.dumps({"final": final, "settings": asdict(result.settings), "outputs": result.outputs},
                         allow_nan=False, default=number))
    else:
        d = final.get("distance")
        print(f"stopped: {final.get('reason')} at {final.get('spp', 0):.1f} spp"
              + ("" if d is None else f", distance {d:.3f} +- {final['stderr']:.3f}")
              + f"; outputs in {Path(result.outputs[0]).parent}")
        if result.image is not None:
            _exposure_note(result.settings.viewing_of(None), result.image, "picture", "the render stops early")
        alpha, scale = final.get("rate_exponent"), final.get("scale")
        floor = result.settings.scale or options.DEFAULT_SCALE
        if alpha is not None and alpha <= 0:  # the falling rule held every stop back
            print(f"note: the distance grew with spp (like spp^{-alpha:.2f}): the samples are still finding light that "
                  "only rare paths reach (a lamp behind glass), and nothing is called converged while it grows; render "
                  "longer, or compare with a reference (--policy reference --reference FILE; docs/stopping.md)")
        elif alpha is not None and scale is not None and scale > 1.1 * floor:  # the rate raised it
            print(f"note: the distance fell like spp^-{alpha:.2f}, slower than noise's spp^-0.5 (rare bright paths: "
                  f"caustics, fireflies); its estimate was raised {scale:.2f}x to match, and such a scene can still "
                  "stop a little early: a reference of far more samples settles it (--policy reference --reference "
                  "FILE; its own noise adds to the distance, docs/stopping.md)")
    return 0


#: Options that only shape what ``render --resume`` prints, not the render.
_RESUME_OUTPUT = ("command", "resume", "quiet", "json")


def _flag(dest: str) -> str:
    return "--" + dest.replace("_", "-")


#: The render options whose :class:`~monitor.loop.RenderSettings` field has another name.
_SETTING = {"define": "parameters", "samples": "n"}


def _resume_settings(args) -> dict:
    """The render settings given with ``--resume`` (option name -> value, in ``--help`` order); an option
    that is no setting of the render (``--out``, ``--force``) is an error.

    Given means on the command line (``args.argv``), default values included: the
    options are parsed again with every default (each name ``args`` has) None, which
    no option given a value on the command line has. The loop compares them with the
    render's own (:class:`~monitor.loop.ResumeRefused`).
    """
    from dataclasses import fields

    from monitor.loop import RenderSettings

    parser = build_parser(args.command)
    for p in (parser, parser.subcommands[args.command]):
        p.set_defaults(**dict.fromkeys(vars(args)))
    again = vars(parser.parse_args(args.argv))
    given = [k for k, v in again.items() if v is not None and k not in _RESUME_OUTPUT]
    settings = {f.name for f in fields(RenderSettings)}
    other = [_flag(k) for k in given if _SETTING.get(k, k) not in settings]
    if other:
        raise ValueError(f"--resume continues the render in {args.resume}, in its own folder: "
                         f"{', '.join(other)} cannot be given with it")
    return {k: tuple(args.define) if k == "define" else getattr(args, k) for k in given}


# --------------------------------------------------------------------------- dispatch

def add_experiment(subparsers) -> None:
    """Register ``monitor experiment`` (its sub-subcommands live in :mod:`monitor.experiments.cli`)."""
    from monitor.experiments.cli import add_experiment as register

    register(subparsers, HELP["experiment"])


#: One registering function per subcommand; add yours here, with its line in :data:`HELP`.
SUBCOMMANDS = {"compare": add_compare, "render": add_render, "demo": add_demo, "experiment": add_experiment}

#: Each subcommand's line in ``monitor --help``.
HELP = {
    "compare": "perceptual distance of one or more test images from a reference (EXR, or PNG/JPEG pictures)",
    "render": "render a scene until it is perceptually converged",
    "demo": "perceptual render of the bundled Cornell box",
    "experiment": "run a study (amb-diff-mc, stopping, scenes)",
}

#: Flags that were renamed so that every subcommand means one thing by a name: old -> new.
RENAMED = {
    "compare": {"--adaptive": "--quadtree"},
    "render": {"--adaptive": "--allocation adaptive", "--uniform": "--allocation uniform"},
    "demo": {"--adaptive": "--allocation adaptive", "--uniform": "--allocation uniform"},
}

#: Failures reported as one line and exit status 2 (ImageError and CommandError are ValueErrors).
EXPECTED_ERRORS = (ValueError, OSError, BackendError, MemoryError)


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The ``monitor`` parser with every subcommand of :data:`SUBCOMMANDS`, or with ``command``'s alone
    in full and the others by name and help line.

    A subcommand's options take their defaults from what runs it (the render's settings, the
    studies' grids), whose imports another subcommand does not need: main() builds the one it runs.
    """
    parser = _Parser(prog="monitor", description="Perceptual convergence monitor (LLAB distance maps).")
    parser.add_argument("--version", action="version", version=f"monitor {_version()}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, register in SUBCOMMANDS.items():
        if command in (None, name):
            register(subparsers)
        else:
            subparsers.add_parser(name, help=HELP[name])
    parser.subcommands = subparsers.choices  # main() reports unknown flags on the subcommand's parser
    return parser


def _one_line(error: BaseException) -> str:
    if isinstance(error, MemoryError):
        return f"out of memory ({' '.join(str(error).split()) or 'MemoryError'}); use a smaller image or resolution"
    text = str(error) or type(error).__name__
    if isinstance(error, OSError) and error.strerror:  # "cannot ...: reason", not "[Errno 17] File exists: 'x'"
        text = error.strerror if error.filename is None else f"{error.filename}: {error.strerror}"
        if isinstance(error, (FileExistsError, NotADirectoryError)) and error.filename is not None:
            text = f"{error.filename}: a file stands where a folder is needed; choose another path"
    return " ".join(text.split())


def main(argv=None) -> int:
    """Run ``monitor`` with ``argv`` (default: ``sys.argv[1:]``); returns the exit status."""
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(argv[0] if argv and argv[0] in SUBCOMMANDS else None)
    try:
        args, unknown = parser.parse_known_args(argv)
        if unknown:
            _unknown_flags(parser.subcommands.get(args.command, parser), args.command, unknown)
        args.argv = argv
    except SystemExit as e:  # --help, --version and usage errors
        return e.code if isinstance(e.code, int) else 0 if e.code is None else 2
    if getattr(args, "run", None) is None:
        parser.print_help(sys.stderr)
        return 2
    checkpoint = None
    try:
        status = args.run(args)
        sys.stdout.flush()  # a closed pipe fails here, inside the handler, not at exit
        return status
    except BrokenPipeError:
        return _closed_stdout()
    except EXPECTED_ERRORS as e:
        if not _interrupted(e):
            hint = f" (see 'monitor {args.command} --help')" if isinstance(e, CommandError) else ""
            print(f"monitor: error: {_one_line(e)}{hint}", file=sys.stderr)
            return 2
    except KeyboardInterrupt as e:
        checkpoint = getattr(e, "checkpoint", None)  # monitor.loop.Interrupted: the one the render wrote
    except RuntimeError as e:  # Dr.Jit wraps a Ctrl-C that lands inside a traced loop
        if not _interrupted(e):
            raise
    # a resume's checkpoint is kept as it was; a new render's exists only once it has written one
    resume = getattr(args, "resume", None) or (None if checkpoint is None else checkpoint.parent)
    hint = f"; continue with: monitor render --resume {resume}" if resume and getattr(args, "command", "") in ("render", "demo") else ""
    print(f"monitor: interrupted{hint}", file=sys.stderr)
    return 130


def _unknown_flags(parser, command, unknown) -> None:
    """argparse's error for ``unknown`` arguments, from the subcommand's parser, naming renamed flags' new names."""
    renamed = RENAMED.get(command, {})
    new = [f"{old} is now {renamed[old]}" for old in unknown if old in renamed]
    parser.error(f"unrecognized arguments: {' '.join(unknown)}" + (f" ({'; '.join(new)})" if new else ""))


def _closed_stdout() -> int:
    """The reader of stdout went away (``| head``): end quietly with SIGPIPE's status, 128 + 13."""
    try:
        # what is still buffered would fail again when Python flushes stdout at exit
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError, io.UnsupportedOperation):  # a stdout without a descriptor (tests)
        pass
    return 141


def _interrupted(error: BaseException) -> bool:
    """Whether ``error`` is, or was caused by, a KeyboardInterrupt."""
    seen = set()
    while error is not None and id(error) not in seen:
        if isinstance(error, KeyboardInterrupt):
            return True
        seen.add(id(error))
        error = error.__cause__ or error.__context__
    return False


def console() -> None:
    """The ``monitor`` command: :func:`main`, then exit without the interpreter's last collections.

    At exit Python collects every object still tracked, a whole matplotlib and Dr.Jit's modules after a
    render (docs/benchmarks.md); frozen, they are left to the exit (no file or lock of ours waits on a
    finaliser: each is closed where it is written).
    """
    status = main()
    gc.freeze()
    sys.exit(status)


if __name__ == "__main__":
    console()
