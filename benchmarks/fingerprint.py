"""Hashes of what the monitor decides and maps, to show a refactor changes none of it.

Covers the bundled pair's full, global, adaptive and dispersion maps, the
library hook driven by a numpy noise process (every policy, adaptive budgets),
`monitor demo`'s log and image, and a reduced stopping study's table. Timings
and paths are left out; everything else is hashed as computed.

    python benchmarks/fingerprint.py --out fp.json            # write
    python benchmarks/fingerprint.py --check fp.json          # compare, exit 1 on a difference
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "monitor" / "data"
TIMING = ("seconds", "elapsed", "time", "wall", "_s")


def digest(*arrays) -> str:
    h = hashlib.sha256()
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(str(a.dtype).encode() + str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()[:16]


def untimed(obj):
    """``obj`` without timing fields (keys naming seconds, elapsed, time) or paths."""
    if isinstance(obj, dict):
        return {k: untimed(v) for k, v in obj.items()
                if not any(t in k for t in TIMING) and k not in ("out", "path", "scene", "reference")}
    if isinstance(obj, list):
        return [untimed(v) for v in obj]
    return obj


def text_digest(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:16]


def maps() -> dict:
    import monitor
    from monitor.dispersion import dispersion_maps
    from monitor.io import read_exr

    ref, test = read_exr(DATA / "cornell-1024spp.exr"), read_exr(DATA / "cornell-16spp.exr")
    opts = dict(ids=ref.shape_ids, fov_x=ref.fov_x, white_luminance=ref.white_luminance)
    out = {}
    for pool in ("mean", "median"):
        cmp = monitor.Comparison(ref.rgb, test.rgb, pool=pool, **opts)
        out[f"full_map[{pool}]"] = digest(cmp.full_map().map)
    cmp = monitor.Comparison(ref.rgb, test.rgb, **opts)
    for sampling in ("uniform", "stratified"):
        g = cmp.global_distance(n=2000, seed=3, sampling=sampling)
        out[f"global[{sampling}]"] = digest(np.array([g.mean, g.stderr]), g.values)
    quad = cmp.adaptive_map(alpha=90, k=1.0)
    out["adaptive"] = digest(quad.map, np.array([quad.mean]))
    disp = dispersion_maps(ref.rgb, test.rgb)
    out["dispersion"] = digest(*[v for _, v in sorted(vars(disp).items()) if isinstance(v, np.ndarray)])
    return out


def hook() -> dict:
    """The README's noise-process loop, for each policy, with adaptive budgets."""
    from monitor.allocation import Allocator
    from monitor.stopping import ConvergenceMonitor

    out = {}
    for policy in ("previous", "split", "reference"):
        rng = np.random.default_rng(0)
        h, w = 48, 64
        yy, xx = np.mgrid[0:h, 0:w]
        truth = np.stack([0.2 + 0.5 * xx / w, 0.3 + 0.3 * yy / h, np.full((h, w), 0.25)], axis=-1)
        truth[:, w // 2:] = (0.6, 0.2, 0.1)
        ids = (xx >= w // 2).astype(np.uint32)
        extra = {"reference": truth} if policy == "reference" else {}
        mon = ConvergenceMonitor(policy=policy, threshold=2.5, patience=2, max_spp=4096, fov_x=40.0, ids=ids,
                                 white_luminance=1.0, allocation=Allocator(floor=0.25, spread=2), **extra)
        total, count = np.zeros((h, w, 3)), np.zeros((h, w))
        halves = [np.zeros((h, w, 3)), np.zeros((h, w)), np.zeros((h, w, 3)), np.zeros((h, w))]
        budget = np.full((h, w), 8)
        trail = []
        for k in range(200):
            sample = rng.gamma(4.0 * budget[..., None], truth / 4.0)
            total += sample
            count += budget
            halves[2 * (k % 2)] += sample
            halves[2 * (k % 2) + 1] += budget
            kw = {"half": tuple(halves)} if policy == "split" else {}
            d = mon.update(total, count, **kw)
            trail.append([d.stop, d.reason, d.distance, d.stderr, d.spp, d.centres])
            if d.stop:
                break
            budget = d.next_budget
            trail.append(digest(budget))
        out[f"hook[{policy}]"] = text_digest(trail)
    return out


def run(cmd, **kw):
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, **kw)


def demo(tmp: Path) -> dict:
    from monitor.io import read_exr

    out_dir = tmp / "demo"
    run([sys.executable, "-m", "monitor.cli", "demo", "--out", str(out_dir), "--quiet", "--force"])
    log = json.loads((out_dir / "log.json").read_text())
    img = read_exr(out_dir / "render.exr")
    last = log["records"][-1]
    return {"demo.stop": f"{last['reason']} {last['spp']} {last['distance']:.6f}",
            "demo.log": text_digest(untimed(log["records"])),
            "demo.image": digest(img.rgb)}


def study(tmp: Path, reference: Path | None) -> dict:
    out_dir = tmp / "study"
    cmd = [sys.executable, "-m", "monitor.cli", "experiment", "stopping", "--out", str(out_dir),
           "--seeds", "2", "--quiet"]
    if reference is not None:
        cmd += ["--reference", str(reference)]
    run(cmd)
    rows = list(csv.DictReader((out_dir / "report.csv").open()))
    return {"study.report": text_digest(untimed(rows))}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, help="write the hashes to this JSON file")
    ap.add_argument("--check", type=Path, help="compare with the hashes in this JSON file")
    ap.add_argument("--reference", type=Path, help="the study's 128² reference EXR (else rendered, ~30 s)")
    ap.add_argument("--skip", nargs="*", default=[], choices=("maps", "hook", "demo", "study"))
    args = ap.parse_args(argv)
    result = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        if "maps" not in args.skip:
            result.update(maps())
        if "hook" not in args.skip:
            result.update(hook())
        if "demo" not in args.skip:
            result.update(demo(tmp))
        if "study" not in args.skip:
            result.update(study(tmp, args.reference))
    print(json.dumps(result, indent=1))
    if args.out:
        args.out.write_text(json.dumps(result, indent=1) + "\n")
    if args.check:
        want = json.loads(args.check.read_text())
        diff = [k for k in result if k in want and want[k] != result[k]]
        for k in diff:
            print(f"DIFFERS {k}: {want[k]} -> {result[k]}", file=sys.stderr)
        return 1 if diff else 0
    return 0


if __name__ == "__main__":
    sys.exit(main())
