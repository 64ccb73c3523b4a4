"""The perceptual-stopping study: does the monitor stop when the image is done?

:func:`run` renders the bundled Cornell box over a grid of runs (policy x
threshold x pass size x adaptive or uniform allocation x seed, and ``lag`` for
the ``previous`` policy) with :func:`monitor.loop.passes`, the loop ``monitor
render`` uses, and after every pass also measures the *true* distance: the
global distance (n = 2000, centres drawn with a seed fixed per pass index, the
same for every run) of the current image to a high-spp reference rendered with
a seed no run uses. Each run goes on past the monitor's first stop, until the
true distance is below the threshold (the *oracle* spp), and then on to
``tail`` times the later of the stop and the oracle (so that a replay of the
stop rule under a more cautious calibration finds its stop in the trace), or to
``max_spp``; an adaptive run keeps allocating from the monitor's last map after
it stops, so its oracle spp measures adaptive sampling throughout. The runs are
carried out by :func:`monitor.experiments.sweep.sweep` (local processes or Ray,
resumable); each gives one row of ``runs.jsonl`` with its settings, the
per-pass trace and:

- at the monitor's first stop: spp, reason, the true global distance, the full
  map's mean and 95th percentile against the reference;
- the oracle spp, the final spp and the total samples traced.

The summary (``report.md``, ``report.csv``, ``report.json``) gives, per policy
and allocation: the *false-stop rate* (converged stops whose true distance is
not below the threshold, over converged stops), the median and IQR of spp at
stop over oracle spp, and the mean true distance at stop; adaptive against
uniform: the median oracle spp of each (the samples to reach the threshold, at
equal true distance: the threshold) and their ratio; and the calibration data
(``calibration.csv``): the raw distance each policy measures, its
calibrated estimate, the raw literal previous-pass (lag 1) distance and the true
distance against spp, averaged over seeds, with the ratios true / raw and
true / calibrated. A replay of the recorded traces gives the factor on the
calibration (``scale``) that would have kept the false-stop rate within 5 %:
the estimate and its standard error are both proportional to ``scale``, and
the allocation's weights are scale-free, so the stop under another scale
follows from the trace alone (:func:`replay_stop`). It is exact at factor 1
and close otherwise: the monitor's sequential sampling stops evaluating
centres once its decision is clear, so another scale would have drawn a few
more or fewer of the same centres.

Figures: ``traces.png`` (estimate and true distance against spp, threshold
drawn), ``stop_vs_oracle.png`` (spp at stop against oracle spp),
``adaptive_vs_uniform.png`` (true distance against spp) and ``calibration.png``
(raw, calibrated and true distance, and their ratios, against spp).

Modules: :mod:`.grid` (the runs and their specs), :mod:`.runs` (the reference and
one run), :mod:`.summary` (the tables, the replay), :mod:`.report` (figures and
files); :func:`run` joins them.

References
----------
Albin et al. 2002, Sections V-B (threshold 2.5) and V-D (global distance);
docs/stopping.md (the previous-pass distance against the true distance, and the calibration).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from pathlib import Path

from monitor.jsonsafe import jsonable

from ..sweep import ROWS, sweep
from .grid import REFERENCE_SEED, STUDY_VERSION, TRUE_N, Grid
from .report import markdown, stop_lines, write_figures, write_reports
from .runs import Progress, describe, digest, reference_image, reference_noise, run_one
from .summary import TARGET, calibrate, interpolated_oracle, replay_stop, summarise

__all__ = ["Grid", "REFERENCE_SEED", "STUDY_VERSION", "Study", "TARGET", "TRUE_N", "calibrate", "describe",
           "interpolated_oracle", "replay_stop", "reference_image", "run", "run_one", "stop_lines", "summarise"]


@dataclass(frozen=True)
class Study:
    """What :func:`run` measured and wrote."""

    out_dir: Path
    grid: Grid
    reference: str
    rows: list = field(repr=False, default_factory=list)
    summary: dict = field(repr=False, default_factory=dict)
    files: list = field(default_factory=list)
    markdown: str = field(repr=False, default="")
    seconds: float = 0.0

    def to_dict(self) -> dict:
        return jsonable({"out_dir": str(self.out_dir), "grid": dataclasses.asdict(self.grid),
                         "reference": self.reference, "summary": self.summary, "files": self.files,
                         "seconds": self.seconds, "runs": len(self.rows)})


def run(out_dir, grid: Grid | None = None, *, reference=None, workers: int | None = None, ray: str | None = None,
        progress: Progress | None = None) -> Study:
    """Run (or resume) the study in ``out_dir`` and write its summary and figures.

    Parameters
    ----------
    out_dir : str or Path
        Folder of ``reference.exr``, ``runs.jsonl``, the reports and figures.
    grid : Grid, optional
        The runs (default: :class:`Grid`'s defaults).
    reference : str or Path, optional
        An EXR of the scene at the grid's resolution to use as the reference
        instead of rendering ``out_dir/reference.exr``.
    workers, ray
        As :func:`monitor.experiments.sweep.sweep`.
    progress : callable(done, total, row), optional
        After the reference's passes and after every run (see :func:`describe`).

    The report quotes the command line that runs the same grid (:meth:`Grid.command`).
    """
    from monitor.loop import RenderSettings

    t0 = time.perf_counter()
    grid = grid or Grid()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ref, ref_path = reference_image(out, grid, given=reference, progress=progress)
    if reference is not None and ref.spp is not None and ref.spp != grid.reference_spp:
        grid = dataclasses.replace(grid, reference_spp=int(ref.spp))  # the given file's, as its header records it
    rgb = ref.rgb
    noise = reference_noise(ref, RenderSettings(resolution=grid.resolution, viewing=grid.viewing))
    specs = grid.specs(digest(rgb), noise)
    rows = sweep(run_one, specs, out, shared=rgb, workers=workers, ray=ray, progress=progress)
    study = Study(out_dir=out, grid=grid, reference=str(ref_path), rows=rows, summary=summarise(rows),
                  seconds=time.perf_counter() - t0)
    files = [str(ref_path), str(out / ROWS), *write_figures(out, rows)]
    text = markdown(dataclasses.replace(study, files=files), grid.command(out, reference=reference))
    files += write_reports(out, dataclasses.replace(study, files=files), text)
    return dataclasses.replace(study, files=files, markdown=text)
