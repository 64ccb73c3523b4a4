"""How the observer sees the image: on a display, in the scene, or against a given white.

The paper's observers stand in the scene, adapted to its one light source
(Section V-A): the white is the light's luminance. That reading breaks on the
scenes people render (a small bright light out of frame divides every distance;
point lights have no radiance; an environment's white is one direction of it),
so the viewing is an explicit choice, recorded in every output:

- ``display`` (the default): the observer looks at the picture the tool writes.
  Linear RGB times ``2**exposure``, clipped to [0, 1] per channel as a display
  clips it, white = 1. The same transform makes every picture
  (:func:`monitor.display.tonemap`), so the picture a user judges is the one
  the metric judges.
- ``emitter``: the paper's observer in the scene, white = the luminance of the
  scene's brightest emitter, nothing clipped (the amb/diff/MC reproduction).
- ``white``: an explicit white luminance, nothing clipped.

Folded into the metric's input: ``display`` with exposure ``e`` is the white
``2**-e`` with every channel clipped at ``2**-e`` (in input units), so the
metric takes one white and one clip level whatever the model.

References
----------
Albin et al. 2002, Section V-A; docs/reading-the-paper.md section 6.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .options import VIEWINGS


@dataclass(frozen=True)
class Viewing:
    """One viewing model, resolved: what the metric scales to Y = 100 and where it clips.

    Build it with :meth:`display`, :meth:`emitter` or :meth:`white` (or
    :meth:`resolve` from the command line's options).
    """

    model: str = "display"
    exposure: float = 0.0
    white_luminance: float = 1.0

    def __post_init__(self):
        if self.model not in VIEWINGS:
            raise ValueError(f"viewing must be one of {', '.join(VIEWINGS)}, got {self.model!r}")
        if not math.isfinite(self.exposure):
            raise ValueError(f"exposure must be a finite number of stops, got {self.exposure!r}")
        if not (math.isfinite(self.white_luminance) and self.white_luminance > 0):
            raise ValueError(f"white luminance must be a finite positive luminance, got {self.white_luminance!r}")
        if self.model != "display" and self.exposure != 0:
            raise ValueError(f"exposure applies to the display viewing only, got exposure {self.exposure} "
                             f"with viewing {self.model!r}")

    @classmethod
    def display(cls, exposure: float = 0.0) -> "Viewing":
        """The picture as a display shows it: ``rgb * 2**exposure`` clipped to [0, 1], white 1."""
        return cls("display", float(exposure), 2.0 ** -float(exposure))

    @classmethod
    def emitter(cls, white_luminance: float) -> "Viewing":
        """The paper's observer in the scene: the brightest emitter's luminance (input units) is white."""
        return cls("emitter", 0.0, float(white_luminance))

    @classmethod
    def white(cls, white_luminance: float) -> "Viewing":
        """An explicit white luminance (input units), nothing clipped."""
        return cls("white", 0.0, float(white_luminance))

    @classmethod
    def resolve(cls, model: str = "display", *, exposure: float = 0.0, white_luminance: float | None = None,
                emitter_white=None) -> "Viewing":
        """The viewing a user asked for: ``white_luminance`` given means ``white``.

        ``emitter_white``: a callable giving the scene's brightest emitter luminance,
        called only for the ``emitter`` model (it may raise with the way out).
        """
        if white_luminance is not None:
            if model not in ("display", "white") or exposure != 0:
                raise ValueError("a white luminance is a viewing of its own; give it without --viewing or --exposure")
            return cls.white(white_luminance)
        if model == "emitter":
            if emitter_white is None:
                raise ValueError("the emitter viewing needs the scene's emitters; give --white-luminance instead")
            return cls.emitter(emitter_white() if callable(emitter_white) else emitter_white)
        if model == "white":
            raise ValueError("the white viewing needs --white-luminance Y")
        return cls.display(exposure)

    @classmethod
    def of(cls, viewing: "Viewing | None", white_luminance: float | None) -> "Viewing | None":
        """The API's ``viewing=`` or ``white_luminance=`` (the explicit white) as one value; None if neither."""
        if viewing is not None and white_luminance is not None:
            raise ValueError("give viewing or white_luminance, not both (white_luminance is Viewing.white)")
        if viewing is not None and not isinstance(viewing, Viewing):
            raise TypeError(f"viewing must be a monitor.viewing.Viewing, got {type(viewing).__name__}")
        return cls.white(white_luminance) if white_luminance is not None else viewing

    def __str__(self) -> str:
        if self.model == "display":
            return f"display at {self.exposure:g} EV"
        return f"{'emitter' if self.model == 'emitter' else 'explicit'} white {self.white_luminance:g}"

    @property
    def clip(self) -> float | None:
        """Input value at which each channel is clipped (display), or None."""
        return self.white_luminance if self.model == "display" else None

    def exposure_hint(self, rgb, *, colour_space: str = "srgb-linear") -> float | None:
        """A display exposure (EV) that shows ``rgb`` (linear ``colour_space``, (..., 3)) well, or None where
        this one does.

        A display viewing judges the picture it shows: one nearly black (its brightest 1 % of
        pixels under 1/16 of white) shows little of its noise, one mostly clipped white none,
        and either stops early. The hint puts the brightest 1 % near white, or the median
        below it; None for the other viewings (nothing is clipped or shown) and a picture
        already between those bounds.
        """
        import numpy as np

        if self.model != "display":
            return None
        y = _finite_luminance(rgb, colour_space, scale=2.0**self.exposure)
        if y.size == 0:
            return None
        bright, median = np.percentile(y, [99, 50])
        if 0 < bright < 1 / 16:
            return self.exposure + math.ceil(math.log2(1 / bright)) - 1  # the brightest 1 % in [1/2, 1)
        if median >= 1:
            return self.exposure - math.ceil(math.log2(2 * median))
        return None

    def white_hint(self, rgb, *, colour_space: str = "srgb-linear") -> float | None:
        """A white luminance (input units) for ``rgb`` whose brightest 1 % lie far above this viewing's
        white, or None: only the unclipped viewings (emitter, white), where nothing caps them.

        LLAB is a model of colours up to the white (Y = 100) and reads differences above it far
        too large, so a white set too low makes every distance large. The hint is the brightest
        1 %'s luminance, given when it passes twice the white.
        """
        import numpy as np

        if self.model == "display":
            return None
        y = _finite_luminance(rgb, colour_space)
        bright = float(np.percentile(y, 99)) if y.size else 0.0
        return bright if bright > 2 * self.white_luminance else None

    @property
    def params(self) -> dict:
        """JSON-serialisable: enough to rebuild it with :meth:`from_params`."""
        return {"viewing": self.model, "exposure": self.exposure, "white_luminance": self.white_luminance}

    @classmethod
    def from_params(cls, params: dict) -> "Viewing":
        """The viewing :attr:`params` (or an EXR header's ``monitor.viewing`` fields) describe."""
        return cls(str(params["viewing"]), float(params.get("exposure", 0.0)), float(params["white_luminance"]))


def _finite_luminance(rgb, colour_space: str, *, scale: float = 1.0):
    """The finite values of ``scale`` times ``rgb``'s pixel luminances (input units), flat: what the hints rank."""
    import numpy as np

    from .colour import luminance

    y = luminance(rgb, colour_space=colour_space) * scale
    return y[np.isfinite(y)]
