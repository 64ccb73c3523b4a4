"""``monitor experiment scenes``: the scene-suite study's command line (registered in :mod:`.cli`)."""

from __future__ import annotations

import json

from monitor.argtypes import folder, non_negative_int, positive_float, positive_int

from .tables import written

__all__ = ["add_scenes", "run_scenes", "scenes_grid"]


def add_scenes(subparsers) -> None:
    """Register ``monitor experiment scenes``; its defaults are :class:`~monitor.experiments.scenes.Grid`'s."""
    from .scenes import METHODS, SUITE, Grid

    d = Grid.__dataclass_fields__
    p = subparsers.add_parser(
        "scenes",
        help="scene-suite study: the monitor's stop and allocation against fixed spp and Cycles-style sampling",
        description=(
            "Render every scene of the suite (scenes/*.xml) with every method (the monitor with adaptive and "
            "uniform allocation, Cycles-style adaptive sampling, fixed spp) and seed, measuring after every "
            "pass the true distance to a cached high-spp reference; report false stops, spp at stop over "
            "oracle spp, samples at equal true distance and the Cycles threshold each scene needs "
            "(report.md / report.csv / scenes.csv / report.json, PNGs). Runs are rows of DIR/runs.jsonl: "
            "run again to resume."
        ),
    )
    p.add_argument("--out", type=folder, required=True, metavar="DIR",
                   help="folder for runs.jsonl, the kept images and reports")
    p.add_argument("--references", type=folder, metavar="DIR",
                   help="folder of cached references, shared by studies (default: ~/.cache/monitor/references, "
                        "or under $XDG_CACHE_HOME)")
    p.add_argument("--scenes", nargs="+", default=list(SUITE), metavar="NAME",
                   help="scene names in scenes/ or scene files (default: the suite)")
    p.add_argument("--methods", nargs="+", choices=METHODS, default=list(METHODS), help="methods (default: all)")
    p.add_argument("--seeds", nargs="+", type=non_negative_int, default=list(d["seeds"].default), metavar="S",
                   help="renderer seeds (default: %(default)s)")
    for name, kind, what in (("resolution", positive_int, "square image side in pixels"),
                             ("pass_spp", positive_int, "samples per pixel per pass"),
                             ("threshold", positive_float, "stopping threshold in Delta E_L"),
                             ("max_spp", positive_int, "spp at which every run ends"),
                             ("reference_spp", positive_int, "spp of each scene's reference"),
                             ("fixed_spp", positive_int, "spp of the fixed-spp method"),
                             ("cycles_threshold", positive_float, "Cycles' noise threshold")):
        p.add_argument("--" + name.replace("_", "-"), type=kind, default=d[name].default,
                       help=f"{what} (default: %(default)s)")
    p.add_argument("--viewing", choices=("display", "emitter"), default=d["viewing"].default,
                   help="how monitor and truth see the image (default: %(default)s)")
    p.add_argument("--tail", type=positive_float, default=d["tail"].default, metavar="F",
                   help="traced runs go on to F times the later of their stop and oracle spp, for replays of "
                        "other stop rules (default: %(default)g: they end at the later of the two)")
    p.add_argument("--no-judge", action="store_true", help="skip FLIP after every pass")
    p.add_argument("--workers", type=positive_int, metavar="K", help="local worker processes (default: the CPUs)")
    p.add_argument("--ray", metavar="ADDRESS",
                   help="run on Ray: a cluster address, 'auto' or 'local'; needs pip install 'monitor[ray]'")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object on stdout")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    p.set_defaults(run=run_scenes)


def scenes_grid(args):
    """The :class:`~monitor.experiments.scenes.Grid` of parsed ``monitor experiment scenes`` arguments."""
    from .scenes import Grid

    return Grid(scenes=tuple(args.scenes), methods=tuple(args.methods), seeds=tuple(args.seeds),
                resolution=args.resolution, pass_spp=args.pass_spp, threshold=args.threshold,
                max_spp=args.max_spp, reference_spp=args.reference_spp, fixed_spp=args.fixed_spp,
                cycles_threshold=args.cycles_threshold, viewing=args.viewing, judge=not args.no_judge,
                tail=args.tail)


def run_scenes(args) -> int:
    """Carry out ``monitor experiment scenes``; returns the exit status."""
    from monitor.progress import run_lines

    from .scenes import describe, run, scene_lines
    from .sweep import import_ray

    if args.ray is not None:
        import_ray()
    study = run(args.out, scenes_grid(args), workers=args.workers, ray=args.ray, references=args.references,
                progress=None if args.quiet else run_lines(describe))
    if args.json:
        print(json.dumps(study.to_dict(), allow_nan=False))
        return 0
    lines = scene_lines(study.summary)
    lines.append(f"{len(study.rows)} runs")
    lines += written(study.files, study.out_dir)
    print("\n".join(lines))
    return 0
