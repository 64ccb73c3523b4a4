"""The ``monitor experiment`` command line: one ``add_<name>(subparsers)`` per study.

:func:`add_experiment` registers ``monitor experiment <name>``; each experiment adds its
own sub-subcommand through a function in :data:`EXPERIMENTS`. The studies themselves are
imported inside the ``run_*`` functions, so ``monitor --help`` stays fast.
"""

from __future__ import annotations

import json
import sys

from monitor import options
from monitor.argtypes import folder, lag, non_negative_float, non_negative_int, positive_float, positive_int

from .tables import written

__all__ = ["EXPERIMENTS", "add_experiment", "add_amb_diff_mc", "run_amb_diff_mc", "add_stopping",
           "run_stopping", "stopping_grid"]


def add_amb_diff_mc(subparsers) -> None:
    """Register ``monitor experiment amb-diff-mc``; its defaults are :func:`~monitor.experiments.amb_diff_mc.run`'s."""
    from . import amb_diff_mc as d

    p = subparsers.add_parser(
        "amb-diff-mc",
        help="reproduce the paper's amb/diff/MC comparison (Section VI)",
        description=(
            "Render Cornell_amb, Cornell_diff, Cornell_mc and a high-spp reference of the bundled "
            "Cornell box; compute full, Monte Carlo and adaptive distance maps (mean and median "
            "pooling) with their times; score the pairs with FLIP; write Figs. 7, 8, 11, EXR maps "
            "and report.md / report.csv / report.json into --out."
        ),
    )
    p.add_argument("--out", type=folder, required=True, metavar="DIR",
                   help="folder for figures, maps and reports")
    p.add_argument("--resolution", type=positive_int, default=d.RESOLUTION, metavar="PX",
                   help="square image side in pixels, at least 8 (default: %(default)s, the paper's)")
    p.add_argument("--spp-mc", type=positive_int, default=d.SPP_MC, metavar="N",
                   help="samples per pixel of Cornell_mc (default: %(default)s, the paper's)")
    p.add_argument("--spp-reference", type=positive_int, default=d.SPP_REFERENCE, metavar="N",
                   help="samples per pixel of the reference, above --spp-mc (default: %(default)s)")
    p.add_argument("--spp-other", type=positive_int, metavar="N",
                   help=f"samples per pixel of amb and diff (default: min({d.SPP_OTHER_MAX}, --spp-reference))")
    p.add_argument("--seed", type=non_negative_int, default=0, metavar="S",
                   help="seed of every render and random draw (default: 0)")
    p.add_argument("--n-seeds", type=positive_int, default=d.N_SEEDS, metavar="K",
                   help="seeds of the Monte Carlo error statistics (default: %(default)s)")
    p.add_argument("--ambient", type=non_negative_float, metavar="L",
                   help="grey ambient radiance of amb (default: progressive radiosity's estimate)")
    p.add_argument("--no-judge", action="store_true", help="skip the FLIP judge")
    p.add_argument("--json", action="store_true", help="print the report as one JSON object on stdout")
    p.add_argument("--progress", action="store_true",
                   help="draw progress bars even when stderr is not a terminal")
    p.set_defaults(run=run_amb_diff_mc)


def run_amb_diff_mc(args) -> int:
    """Carry out ``monitor experiment amb-diff-mc``; returns the exit status."""
    from monitor.progress import StageBars

    from .amb_diff_mc import paper_table, run

    show = args.progress or (not args.json and sys.stderr.isatty())
    try:
        report = run(
            args.out, resolution=args.resolution, spp_mc=args.spp_mc, spp_reference=args.spp_reference,
            spp_other=args.spp_other, seed=args.seed, n_seeds=args.n_seeds, ambient=args.ambient,
            judge=not args.no_judge, progress=StageBars() if show else None,
        )
    except ModuleNotFoundError as e:  # flip-evaluator missing: a one-line error, not a traceback
        raise ValueError(f"{e}; or pass --no-judge") from None
    if args.json:
        print(json.dumps(report.to_dict(), allow_nan=False))
        return 0
    lines = paper_table(report)
    for pool, o in report.ordering.items():
        lines.append(f"d(amb, mc) > d(diff, mc), {pool} pooling: {o['amb_mc']:.3f} > {o['diff_mc']:.3f} "
                     f"{'holds' if o['holds'] else 'does NOT hold'}")
    if report.judge is not None:
        for mode, rho in report.judge.spearman.items():
            lines.append(f"Spearman LLAB vs {mode}-FLIP: {rho:.3f}. {report.judge.disagreement(mode)}")
    lines += written(report.files, report.out_dir)
    print("\n".join(lines))
    return 0


def add_stopping(subparsers) -> None:
    """Register ``monitor experiment stopping``; its defaults are :class:`~monitor.experiments.stopping.Grid`'s."""
    from .stopping.grid import Grid

    d = Grid()
    p = subparsers.add_parser(
        "stopping",
        help="perceptual-stopping study: does the monitor stop when the image is done?",
        description=(
            "Render the bundled Cornell box over a grid (policy x threshold x pass size x allocation x "
            "seed) and measure, after every pass, the true distance to a high-spp reference; report the "
            "false-stop rate, spp at stop over oracle spp, adaptive against uniform samples, and the "
            "calibration of the monitor's estimate (report.md / report.csv / report.json, "
            "calibration.csv, PNGs). Runs are rows of DIR/runs.jsonl: run again to resume."
        ),
    )
    p.add_argument("--out", type=folder, required=True, metavar="DIR",
                   help="folder for the reference, runs.jsonl and reports")
    p.add_argument("--policies", nargs="+", choices=options.POLICIES,
                   default=list(d.policies), help="policies (default: all three)")
    p.add_argument("--thresholds", nargs="+", type=positive_float, default=list(d.thresholds), metavar="T",
                   help="imperceptibility thresholds in Delta E_L (default: %(default)s)")
    p.add_argument("--pass-spp", nargs="+", type=positive_int, default=list(d.pass_spp), metavar="N",
                   help="samples per pixel per pass (default: %(default)s)")
    p.add_argument("--allocations", nargs="+", choices=options.ALLOCATIONS, default=list(d.allocations),
                   help="sample allocations (default: both)")
    p.add_argument("--seeds", type=positive_int, default=len(d.seeds), metavar="K",
                   help="seeds 0..K-1 (default: %(default)s)")
    p.add_argument("--first-seed", type=non_negative_int, default=d.seeds[0], metavar="S",
                   help="first seed (default: %(default)s)")
    p.add_argument("--lags", nargs="+", type=lag, default=list(d.lags), metavar="LAG",
                   help="what policy previous compares against: 'half' or passes back (default: half)")
    p.add_argument("--scale", type=positive_float,
                   help=f"calibration multiplier (default: {options.DEFAULT_SCALE} for previous and split, 1 for reference)")
    p.add_argument("--no-rate", dest="rate", action="store_false",
                   help="policy previous: keep the calibration fixed where its estimate falls slower than "
                        "1/sqrt(spp) (docs/stopping.md)")
    p.add_argument("--patience", type=positive_int, default=d.patience,
                   help="passes below the threshold to stop (default: %(default)s)")
    p.add_argument("--samples", type=positive_int, default=d.n, metavar="N",
                   help="pixels of the monitor's global distance per pass, at most (default: %(default)s)")
    p.add_argument("--sampling", choices=options.SAMPLINGS, default=d.sampling,
                   help="how the monitor draws those pixels (default: %(default)s)")
    p.add_argument("--resolution", type=positive_int, default=d.resolution, metavar="PX",
                   help="square image side in pixels (default: %(default)s)")
    p.add_argument("--viewing", choices=("display", "emitter"), default=d.viewing,
                   help="how monitor and truth see the image: as a display shows it, or against the "
                        "scene's emitter white (the paper) (default: %(default)s)")
    p.add_argument("--max-spp", type=positive_int, default=d.max_spp,
                   help="spp at which every run ends (default: %(default)s)")
    p.add_argument("--reference-spp", type=positive_int, default=d.reference_spp,
                   help="spp of the rendered reference (default: %(default)s)")
    p.add_argument("--reference", metavar="FILE",
                   help="reference EXR at --resolution instead of rendering one (its header's monitor.spp is the "
                        "reference spp)")
    p.add_argument("--tail", type=positive_float, default=d.tail, metavar="F",
                   help="runs go on to F times the later of the monitor's stop and the oracle spp, for the "
                        "replayed calibration (default: %(default)g; 1 ends at the later of the two)")
    p.add_argument("--workers", type=positive_int, metavar="K",
                   help="local worker processes (default: the number of CPUs)")
    p.add_argument("--ray", metavar="ADDRESS",
                   help="run on Ray: a cluster address, 'auto' (the running cluster) or 'local' (start one); "
                        "needs pip install 'monitor[ray]'")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object on stdout")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    p.set_defaults(run=run_stopping)


def stopping_grid(args):
    """The :class:`~monitor.experiments.stopping.Grid` of parsed ``monitor experiment stopping`` arguments."""
    from .stopping import Grid

    return Grid(
        policies=tuple(args.policies), thresholds=tuple(args.thresholds), pass_spp=tuple(args.pass_spp),
        allocations=tuple(args.allocations), seeds=tuple(range(args.first_seed, args.first_seed + args.seeds)),
        lags=tuple(args.lags), resolution=args.resolution, max_spp=args.max_spp,
        reference_spp=args.reference_spp, patience=args.patience, scale=args.scale, rate=args.rate, n=args.samples,
        sampling=args.sampling, tail=args.tail, viewing=args.viewing,
    )


def run_stopping(args) -> int:
    """Carry out ``monitor experiment stopping``; returns the exit status."""
    from monitor.progress import run_lines

    from .stopping import describe, run, stop_lines
    from .sweep import import_ray

    if args.ray is not None:
        import_ray()  # the one-line error naming the extra, before any rendering
    grid = stopping_grid(args)
    progress = None if args.quiet else run_lines(describe)
    study = run(args.out, grid, reference=args.reference, workers=args.workers, ray=args.ray,
                progress=progress)
    if args.json:
        print(json.dumps(study.to_dict(), allow_nan=False))
        return 0
    lines = stop_lines(study.summary)
    for a in study.summary["allocation"]:
        ratio = a["ratio_of_medians"]
        lines.append(f"adaptive / uniform oracle spp, {a['policy']} maps: "
                     + ("n/a" if ratio is None else f"{ratio:.3f}") + " (target <= 0.5)")
    lines.append(f"{len(study.rows)} runs")
    lines += written(study.files, study.out_dir)
    print("\n".join(lines))
    return 0


#: One registering function per ``monitor experiment`` sub-subcommand; add yours here.
from .scenes_cli import add_scenes  # noqa: E402

EXPERIMENTS = [add_amb_diff_mc, add_stopping, add_scenes]


def add_experiment(subparsers, help: str) -> None:
    """Register ``monitor experiment`` (``help``: its line in ``monitor --help``) and every sub-subcommand
    of :data:`EXPERIMENTS`."""
    p = subparsers.add_parser(
        "experiment", help=help,
        description="Studies built on the metric and the renderer; each writes its figures and report.",
    )
    sub = p.add_subparsers(dest="experiment", metavar="EXPERIMENT")
    for register in EXPERIMENTS:
        register(sub)

    def usage(args) -> int:
        p.print_help(sys.stderr)
        return 2

    p.set_defaults(run=usage)
