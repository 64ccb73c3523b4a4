"""Experiments built on the metric and the renderer.

- :mod:`.amb_diff_mc`: the paper's Section VI comparison of Cornell_amb, Cornell_diff and
  Cornell_mc, with its integrators (:mod:`.integrators`), figures and report.
- :mod:`.judge`: NVIDIA FLIP as an independent judge, and Spearman rank agreement.
- :mod:`.stopping`: the perceptual-stopping study (false stops, spp at stop over oracle spp,
  adaptive against uniform, the calibration data), run by :mod:`.sweep` locally or on Ray.
- :mod:`.scenes`: the scene-suite study (``scenes/``): the monitor against fixed spp and
  Cycles-style adaptive sampling (:mod:`monitor.baselines`) where error is uneven.
- :mod:`.cli`: ``monitor experiment <name>``.

Nothing heavy is imported here, so ``monitor --help`` stays fast.
"""
