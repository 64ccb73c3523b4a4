"""Perceptual stopping for progressive rendering: the convergence monitor as a hook.

A progressive loop, any loop, calls :meth:`ConvergenceMonitor.update` after each
pass with plain arrays (the radiance sum, the per-pixel sample count, optionally
the shape ids and the even/odd half buffers) and gets a :class:`Decision`: stop
or go on, why, the estimated perceptual distance of the current image to the
converged one with its standard error, and, with an
:class:`~monitor.allocation.Allocator`, the per-pixel sample budget of the next
pass. The monitor knows nothing of the renderer.

- :mod:`.policies`: what each policy compares and its correction;
- :mod:`.sequential`: the centres a decision needs, and the standard error;
- :mod:`.rule`: the stop rule (:class:`StopRule`) and the policies' default scale;
- :mod:`.monitor`: :class:`ConvergenceMonitor`, measure, allocate, commit.

docs/stopping.md gives the theory of the corrections and of the standard error.

References
----------
Albin et al. 2002, Sections IV-A, V-D and VI-B (threshold 2.5, the imperceptibility
threshold of Section V-B).
"""

from ..options import SAMPLINGS
from .monitor import REFRESH, STATE_VERSION, ConvergenceMonitor, Decision
from . import policies
from .policies import focus_sum
from .rule import StopRule, Verdict, default_scale
from .sequential import SEQUENTIAL_BATCH, SEQUENTIAL_Z, SEQUENTIAL_Z_ABOVE

__all__ = ["REFRESH", "SAMPLINGS", "SEQUENTIAL_BATCH", "SEQUENTIAL_Z", "SEQUENTIAL_Z_ABOVE", "STATE_VERSION",
           "ConvergenceMonitor", "Decision", "StopRule", "Verdict", "default_scale", "focus_sum", "policies"]
