"""Render the bundled image pair: the Cornell box at 128x128, 16 spp and 1024 spp.

Writes ``monitor/data/cornell-16spp.exr`` and ``monitor/data/cornell-1024spp.exr``
(channels R, G, B float32 linear sRGB, ``shape_id`` uint32; header attributes
``monitor.fov_x``, ``monitor.white_luminance``, ``monitor.colour_space``,
``monitor.spp``, ``monitor.shape_names``) with :class:`monitor.render.ProgressiveRenderer`
at uniform allocation. The two renders use different seeds, so the 16 spp image is
independent of the reference.

Run from the repository root::

    python scenes/make_bundled_pair.py [--out monitor/data]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))  # run from a checkout without installing

from monitor.io import write_exr  # noqa: E402
from monitor.render import ProgressiveRenderer  # noqa: E402

RESOLUTION = 128
#: (spp, seed, samples per pass) of each image.
RENDERS = ((16, 16, 16), (1024, 1024, 64))


def render(spp: int, seed: int, pass_spp: int, resolution: int = RESOLUTION) -> ProgressiveRenderer:
    """The bundled Cornell box rendered to ``spp`` in uniform passes of ``pass_spp``."""
    renderer = ProgressiveRenderer(resolution=resolution, seed=seed)
    for _ in range(spp // pass_spp):
        renderer.render_pass(pass_spp)
    return renderer


def write(path: Path, renderer: ProgressiveRenderer, spp: int) -> Path:
    """Write ``renderer``'s image, ids and viewing attributes as one EXR."""
    return write_exr(
        path,
        {"RGB": renderer.image(), "shape_id": renderer.ids},
        attributes=renderer.exr_attributes(spp),
    )


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "monitor" / "data")
    args = parser.parse_args(argv)
    for spp, seed, pass_spp in RENDERS:
        renderer = render(spp, seed, pass_spp)
        print(write(args.out / f"cornell-{spp}spp.exr", renderer, spp))
    return 0


if __name__ == "__main__":
    sys.exit(main())
