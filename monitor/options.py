"""Every choice and default of the monitor, declared once.

The metric (:class:`monitor.distance.Comparison`), the stopping rule
(:class:`monitor.stopping.ConvergenceMonitor`), the render loop, the
experiments and the command line all take their choices and defaults from here.

References
----------
Albin et al. 2002, Sections IV-B (surround), V-B (thresholds, pooling), V-D
(global distance); docs/reading-the-paper.md.
"""

from __future__ import annotations

#: Declared input colour spaces (Section V-A): Mitsuba's rgb variants, the paper's files, XYZ.
COLOUR_SPACES = ("srgb-linear", "cie-rgb", "xyz")
#: How dist(p) pools Delta E_L over the target (Section V-B step 10, VI-B-1).
POOLS = ("mean", "median")
#: F_S interpolated (Section VI-B-1) or Table I as printed.
SURROUNDS = ("smooth", "table")
#: The paper's chroma (Luo 1996) or colour-science's (Fairchild 2013).
CHROMAS = ("luo1996", "fairchild2013")
#: What the convergence monitor measures the current estimate against.
POLICIES = ("previous", "split", "reference")
#: How the Monte Carlo centres are drawn: a jittered grid per stage, or uniformly (Section V-D).
SAMPLINGS = ("stratified", "uniform")
#: How the next pass's samples are spread over the pixels.
ALLOCATIONS = ("adaptive", "uniform")

#: Imperceptibility and acceptability thresholds in Delta E_L (Section V-B).
IMPERCEPTIBLE = 2.5
ACCEPTABLE = 6.0
#: The stopping threshold's default: the imperceptibility threshold.
THRESHOLD = IMPERCEPTIBLE
#: Calibration multiplier of the ``previous`` and ``split`` estimates (docs/stopping.md);
#: ``reference`` needs none.
DEFAULT_SCALE = 1.05
#: Pixels of the Monte Carlo global distance (Section V-D).
GLOBAL_N = 2000
#: Consecutive below-threshold updates the stop rule needs to stop.
PATIENCE = 2
#: One-sided confidence that the Monte Carlo mean is below the threshold.
CONFIDENCE = 0.95
#: How the observer sees the image (monitor.viewing): on a display (the default), in the
#: scene (the paper's emitter white), or against a given white.
VIEWINGS = ("display", "emitter", "white")
#: Adapting luminance L of the white in cd/m^2 (Section IV-B; the paper's value).
LUMINANCE = 6.83e5
#: Percentiles of the pooled distance that are reported.
PERCENTILES = (50, 90, 95, 99)
#: How the Monte Carlo centres are drawn by default everywhere: the convergence monitor,
#: the command line and :meth:`monitor.Comparison.global_distance` (``uniform`` is the paper's).
MONITOR_SAMPLING = "stratified"
#: Samples per pixel of one pass near the stop (the first passes are smaller, PASS_GROWTH; those far
#: from the stop may be larger, FAR_GROWTH; one that confirms a stop is half as large).
PASS_SPP = 4
#: A pass adds at most this share of the mean spp so far (and at least 1 spp): the stop
#: rule needs PATIENCE updates below the threshold in a row, so the update grid must be
#: fine where a scene converges in a few passes.
PASS_GROWTH = 0.25
#: While the monitor's estimate is FAR_RATIO times the threshold or more, a pass may add up
#: to FAR_GROWTH of the spp so far: under 1 / sqrt(spp) the stop is then 4 times the spp
#: away or more, and near the stop the estimate reads at most about 1.5 times the truth
#: (docs/stopping.md, "The pass schedule"). Nearer, passes keep their size.
FAR_GROWTH = 0.5
FAR_RATIO = 2.0
#: Mean samples per pixel at which a render stops at the latest.
MAX_SPP = 1024
#: Film width and height of ``monitor demo`` and the experiments, in pixels (``monitor
#: render`` keeps the scene film's own size).
RESOLUTION = 128
#: Side of the colour-dispersion window in pixels (Section V-C figures).
DISPERSION_WINDOW = 10
