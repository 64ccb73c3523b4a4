"""A user's render to its stop against ``mi.render`` at the same spp, each in its own process.

    python benchmarks/whole_render.py --resolution 512 --repeats 3
    python benchmarks/whole_render.py --checkpoints 128 512 1024

The first form alternates, ``--repeats`` times: ``monitor render`` of the
bundled Cornell box to its stop (defaults: policy previous, adaptive sampling,
the tree's default viewing), then a process that loads the same scene file, calls
``mi.render`` at the spp the render stopped at, on the variant ``monitor`` picks (CUDA
where present), and writes the EXR. Both wall
times, and their CPU times (user + system, steadier on a shared machine), include
Python's start, imports, scene loading and writing the result; the median ratio
comes with a 95 % interval (order statistics: needs 6 repeats or more).
The second form renders four passes at each size (the monitor then holds
its first snapshots and allocation map) and times writing the render's
checkpoint (size on disk, seconds per write, fsync included).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCENE = ROOT / "monitor" / "data" / "cornell-box.xml"

MI_RENDER = """
import sys, mitsuba as mi
mi.set_variant(sys.argv[5])
res, spp, out = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3]
scene = mi.load_file(sys.argv[4], res=res)
image = mi.render(scene, spp=spp, seed=0)
mi.Bitmap(image).write(out)
"""


def timed(cmd) -> tuple[float, float]:
    """Wall and CPU seconds (user + system) of ``cmd``; the CPU time varies less on a shared machine."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def median_interval(values, level: float = 0.95) -> list[float]:
    """A distribution-free interval for the median (order statistics, binomial ranks): the VM's
    speed drifts by 10-20 % between neighbouring runs, so one run's ratio says little."""
    x, n = sorted(values), len(values)
    cdf = [sum(math.comb(n, i) for i in range(k + 1)) / 2**n for k in range(n)]
    k = max([j for j in range(n // 2) if cdf[j] <= (1 - level) / 2], default=None)
    return [float("nan")] * 2 if k is None else [x[k], x[n - 1 - k]]  # ranks k+1 and n-k, 1-based


def whole_render(resolution: int, repeats: int, extra: list[str]) -> dict:
    from monitor.backend import variant

    rows, chosen = [], variant()  # mi.render runs on the variant monitor render picks (CUDA where present)
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(repeats):
            out = Path(tmp) / f"r{k}"
            ours, ours_cpu = timed([sys.executable, "-m", "monitor.cli", "render", "--resolution", str(resolution),
                                    "--out", str(out), "--quiet", *extra])
            last = json.loads((out / "log.json").read_text())["records"][-1]
            spp = int(round(last["spp"]))
            theirs, theirs_cpu = timed([sys.executable, "-c", MI_RENDER, str(resolution), str(spp),
                                        str(Path(tmp) / "mi.exr"), str(SCENE), chosen])
            rows.append({"monitor_s": ours, "mi_render_s": theirs, "monitor_cpu_s": ours_cpu,
                         "mi_render_cpu_s": theirs_cpu, "spp": spp, "reason": last["reason"],
                         "distance": last["distance"], "load": os.getloadavg()[0]})
            print(f"run {k}: monitor render {ours:.2f} s ({ours_cpu:.2f} s CPU) to {last['reason']} at {spp} spp, "
                  f"mi.render {theirs:.2f} s ({theirs_cpu:.2f} s CPU), ratio {ours / theirs:.2f} "
                  f"(CPU {ours_cpu / theirs_cpu:.2f}), load {os.getloadavg()[0]:.1f}", file=sys.stderr)
    out = {"resolution": resolution, "variant": chosen, "runs": rows}
    for key, a, b in (("ratio", "monitor_s", "mi_render_s"), ("cpu_ratio", "monitor_cpu_s", "mi_render_cpu_s")):
        ratios = [r[a] / r[b] for r in rows]
        out[f"{key}_median"], out[f"{key}_range"] = statistics.median(ratios), [min(ratios), max(ratios)]
        out[f"{key}_median_95"] = median_interval(ratios)
    out.update(monitor_s_median=statistics.median(r["monitor_s"] for r in rows),
               mi_render_s_median=statistics.median(r["mi_render_s"] for r in rows))
    return out


def checkpoints(sizes: list[int], passes: int = 4) -> list[dict]:
    """Render ``passes`` passes of the bundled box at each size and time writing its checkpoint (3 writes)."""
    from monitor.loop import RenderSettings, RenderStart, build, passes as render_passes, source_digests, write_checkpoint

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for res in sizes:
            settings = RenderSettings(resolution=res)
            renderer, monitor, _ = build(settings)
            start = RenderStart(settings, renderer, monitor, source_digests(settings))
            for record, decision in render_passes(renderer, monitor, settings):
                start.records.append(record)
                if len(start.records) == passes:
                    break
            path = Path(tmp) / f"c{res}.npz"
            seconds = []
            for _ in range(3):
                t0 = time.perf_counter()
                write_checkpoint(path, start, decision.next_budget)
                seconds.append(time.perf_counter() - t0)
            rows.append({"resolution": res, "bytes": path.stat().st_size, "write_s": statistics.median(seconds),
                         "write_s_range": [min(seconds), max(seconds)]})
            print(f"{res}²: checkpoint {path.stat().st_size / 2**20:.1f} MiB, "
                  f"{statistics.median(seconds) * 1000:.0f} ms per write "
                  f"({min(seconds) * 1000:.0f}-{max(seconds) * 1000:.0f})", file=sys.stderr)
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--resolution", type=int, default=512)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--checkpoints", type=int, nargs="*", help="time checkpoint writes at these sizes instead")
    ap.add_argument("render_options", nargs=argparse.REMAINDER, help="more `monitor render` options, after --")
    args = ap.parse_args(argv)
    extra = [a for a in args.render_options if a != "--"]
    if args.checkpoints:
        result = {"checkpoints": checkpoints(args.checkpoints)}
    else:
        result = whole_render(args.resolution, args.repeats, extra)
    print(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
