"""An independent judge: NVIDIA FLIP against the LLAB global distance, by rank agreement.

The same image pairs are scored twice: by the LLAB global distance of
:class:`monitor.distance.Comparison` (paper Section V-D, mean pooling, Monte Carlo over
``n`` pixels drawn uniformly, the paper's draw) and by the mean FLIP error (Andersson et al. 2020; HDR-FLIP 2021) of the
PyPI package ``flip-evaluator``. The two metrics have different scales, so what is
compared is the *order* they put the pairs in: Spearman's rank correlation.

Both metrics see the same viewing geometry: FLIP's pixels per degree are the image
width over the camera's horizontal field of view, as in the LLAB visual field
(equation 1). LDR-FLIP gets :func:`monitor.display.tonemap` (clip, sRGB encode) of
both images, as they are shown in the report's figures; HDR-FLIP gets the linear
radiance.

References
----------
Albin et al. (2002), Section V-D.
Andersson, P., Nilsson, J., Akenine-Moller, T., Oskarsson, M., Astrom, K., Fairchild,
M. D. (2020). FLIP: A Difference Evaluator for Alternating Images. Proc. ACM Comput.
Graph. Interact. Tech. 3(2).
Spearman, C. (1904). The proof and measurement of association between two things.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

__all__ = [
    "MODES",
    "FlipScore",
    "JudgedPair",
    "Judgement",
    "flip",
    "spearman",
    "judge",
    "plot_agreement",
]

#: FLIP's two dynamic ranges.
MODES = ("LDR", "HDR")


@dataclass(frozen=True)
class FlipScore:
    """Mean FLIP error of a pair and its (H, W) float32 error map in [0, 1]."""

    mean: float
    map: np.ndarray = field(repr=False)
    mode: str = "LDR"
    ppd: float = 0.0
    seconds: float = 0.0


def _flip_module():
    try:
        import flip_evaluator
    except ModuleNotFoundError:
        raise ModuleNotFoundError(
            "the FLIP judge needs the flip-evaluator package; pip install flip-evaluator"
        ) from None
    return flip_evaluator


def _image(name: str, a) -> np.ndarray:
    a = np.asarray(a)
    if a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"{name} must be an (H, W, 3) image, got shape {a.shape}")
    return a


def flip(reference, test, *, mode: str = "LDR", ppd: float, exposure: float = 0.0) -> FlipScore:
    """Score ``test`` against ``reference`` with NVIDIA FLIP.

    Parameters
    ----------
    reference, test : array_like, (H, W, 3)
        Linear sRGB radiance (1 = display white for the LDR tone mapping).
    mode : {'LDR', 'HDR'}
        LDR: both images through :func:`monitor.display.tonemap` (with ``exposure``),
        as sRGB in [0, 1]. HDR: the linear values (non-finite and negative set to 0).
    ppd : float
        Pixels per degree of visual angle (the LLAB visual field's: width / fov_x).
    exposure : float
        Stops of exposure for the LDR tone mapping.

    Returns
    -------
    FlipScore

    Raises
    ------
    ValueError
        Mismatched shapes, an unknown mode, a non-positive ``ppd``, or (HDR) a reference
        without any light (FLIP cannot pick exposures for it).
    ModuleNotFoundError
        ``flip-evaluator`` is not installed.
    """
    from monitor.display import tonemap

    ref, tst = _image("reference", reference), _image("test", test)
    if ref.shape != tst.shape:
        raise ValueError(f"reference and test must have the same shape, got {ref.shape} and {tst.shape}")
    if mode not in MODES:
        raise ValueError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
    if not (np.isfinite(ppd) and ppd > 0):
        raise ValueError(f"ppd must be a positive number of pixels per degree, got {ppd}")
    fl = _flip_module()
    t0 = time.perf_counter()
    if mode == "LDR":
        a = tonemap(ref, exposure=exposure).astype(np.float32) / 255.0
        b = tonemap(tst, exposure=exposure).astype(np.float32) / 255.0
    else:
        clean = lambda x: np.where(np.isfinite(x) & (x > 0), x, 0.0).astype(np.float32)  # noqa: E731
        a, b = clean(ref), clean(tst)
        if not a.max() > 0:
            raise ValueError("the HDR reference holds no positive value; FLIP cannot choose exposures")
    error_map, mean, _ = fl.evaluate(
        np.ascontiguousarray(a), np.ascontiguousarray(b), mode, applyMagma=False,
        parameters={"ppd": float(ppd)},
    )
    return FlipScore(
        mean=float(mean), map=np.asarray(error_map, dtype=np.float32).reshape(ref.shape[:2]),
        mode=mode, ppd=float(ppd), seconds=time.perf_counter() - t0,
    )


def spearman(x, y) -> float:
    """Spearman's rank correlation (:func:`scipy.stats.spearmanr`, ties given their mean rank).

    Parameters
    ----------
    x, y : array_like, (n,)
        Paired finite scores, n >= 2.

    Returns
    -------
    float
        In [-1, 1]; NaN when either variable is constant.
    """
    import warnings

    from scipy import stats

    a, b = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    if a.ndim != 1 or a.shape != b.shape:
        raise ValueError(f"x and y must be 1-D of equal length, got shapes {a.shape} and {b.shape}")
    if a.size < 2:
        raise ValueError(f"Spearman's correlation needs at least 2 pairs, got {a.size}")
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise ValueError("values must be finite to be ranked")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", stats.ConstantInputWarning)  # constant input: NaN, as documented
        rho = float(stats.spearmanr(a, b).statistic)
    # a ratio of small whole numbers, as exact as its float noise allows: 0.9 must not read 0.8999999999999998
    return round(rho, 12)


@dataclass(frozen=True)
class JudgedPair:
    """One pair's LLAB global distance (with standard error) and FLIP means by mode."""

    label: str
    llab: float
    llab_stderr: float
    flip: dict
    seconds: dict


@dataclass(frozen=True)
class Judgement:
    """Scores of every pair and the Spearman agreement of LLAB with FLIP per mode."""

    pairs: list
    spearman: dict
    params: dict

    def ranks(self, mode: str = "LDR") -> tuple[np.ndarray, np.ndarray]:
        """``(LLAB ranks, FLIP ranks)``, 1 = closest to its reference, ties averaged."""
        from scipy.stats import rankdata

        self._check_mode(mode)
        return (rankdata([p.llab for p in self.pairs]),
                rankdata([p.flip[mode] for p in self.pairs]))

    def _check_mode(self, mode):
        modes = self.params["modes"]
        if mode not in modes:
            raise ValueError(f"mode must be one of the judged modes {', '.join(modes)}, got {mode!r}")

    def disagreement(self, mode: str = "LDR") -> str:
        """One sentence, from the data, on the pair whose two ranks differ most."""
        llab_rank, flip_rank = self.ranks(mode)
        gap = np.abs(llab_rank - flip_rank)
        n = len(self.pairs)
        if not gap.max() > 0:
            return f"LLAB and {mode}-FLIP put all {n} pairs in the same order."
        worst = int(np.argmax(gap))
        p = self.pairs[worst]
        return (
            f"LLAB and {mode}-FLIP disagree most on {p.label}: LLAB ranks it {llab_rank[worst]:g} "
            f"of {n} (d = {p.llab:.3g}), FLIP {flip_rank[worst]:g} (mean {p.flip[mode]:.3g}), "
            f"where rank 1 is the pair closest to its reference."
        )

    def rows(self) -> list[dict]:
        """One dict per pair: label, llab, llab_stderr, flip_<mode>, ranks."""
        out = []
        ranks = {m: self.ranks(m) for m in self.params["modes"]}
        for i, p in enumerate(self.pairs):
            row = {"label": p.label, "llab": p.llab, "llab_stderr": p.llab_stderr}
            row["rank_llab"] = float(ranks[self.params["modes"][0]][0][i])
            for m in self.params["modes"]:
                row[f"flip_{m}"] = p.flip[m]
                row[f"rank_flip_{m}"] = float(ranks[m][1][i])
            out.append(row)
        return out

    def to_dict(self) -> dict:
        return {"pairs": self.rows(), "spearman": dict(self.spearman), "params": dict(self.params),
                "disagreement": {m: self.disagreement(m) for m in self.params["modes"]}}


def judge(
    pairs, *, ids=None, fov_x: float, viewing=None, white_luminance: float | None = None, n: int = 2000,
    seed: int = 0,
    modes=MODES, exposure: float = 0.0, progress: Callable[[int, int], None] | None = None,
) -> Judgement:
    """Score every pair with LLAB and FLIP and measure their rank agreement.

    Parameters
    ----------
    pairs : sequence of (label, reference, test)
        Labels (str) and (H, W, 3) linear sRGB images, all of one size.
    ids : (H, W) int array, optional
        Shape ids of the LLAB target (Section IV-C), shared by all pairs.
    fov_x : float
        Horizontal field of view in degrees (LLAB's visual field and FLIP's ppd).
    viewing, white_luminance
        How LLAB sees the images (:class:`monitor.viewing.Viewing`, default the
        display), or an explicit white (the input luminance mapped to Y = 100).
    n, seed
        Pixels and seed of the LLAB Monte Carlo global distance.
    modes : sequence of {'LDR', 'HDR'}
    exposure : float
        Stops of exposure of the LDR tone mapping.
    progress : callable(done, total), optional
        Called after each pair.

    Returns
    -------
    Judgement
    """
    from monitor.distance import Comparison

    pairs = list(pairs)
    if len(pairs) < 2:
        raise ValueError(f"the judge needs at least 2 pairs to rank, got {len(pairs)}")
    modes = tuple(modes)
    if not modes or any(m not in MODES for m in modes):
        raise ValueError(f"modes must be a non-empty subset of {MODES}, got {modes}")
    labels = [p[0] for p in pairs]
    if len(set(labels)) != len(labels):
        raise ValueError(f"pair labels must be distinct, got {labels}")
    width = _image("reference", pairs[0][1]).shape[1]
    ppd = width / float(fov_x)
    judged = []
    for i, (label, reference, test) in enumerate(pairs):
        g = Comparison(reference, test, ids=ids, fov_x=fov_x, viewing=viewing,
                       white_luminance=white_luminance).global_distance(n=n, seed=seed, sampling="uniform")
        scores = {m: flip(reference, test, mode=m, ppd=ppd, exposure=exposure) for m in modes}
        judged.append(JudgedPair(
            label=str(label), llab=g.mean, llab_stderr=g.stderr,
            flip={m: s.mean for m, s in scores.items()},
            seconds={"llab": g.seconds, **{f"flip_{m}": s.seconds for m, s in scores.items()}},
        ))
        if progress is not None:
            progress(i + 1, len(pairs))
    rho = {m: spearman([p.llab for p in judged], [p.flip[m] for p in judged]) for m in modes}
    params = {"n": int(n), "seed": seed, "modes": list(modes), "ppd": ppd, "exposure": exposure,
              "fov_x": float(fov_x), **{k: v for k, v in g.params.items() if k in ("viewing", "white_luminance")},
              "pool": "mean"}
    return Judgement(pairs=judged, spearman=rho, params=params)


def plot_agreement(judgement: Judgement, path, *, mode: str = "LDR") -> Path:
    """Scatter of LLAB global distance against mean FLIP error, one labelled point per pair.

    Both axes logarithmic (the spp ladder spans decades); the title gives Spearman's rho.
    Written as PNG, atomically; returns ``path``.
    """
    from monitor.display import new_figure, save_figure

    judgement._check_mode(mode)
    x = np.array([p.llab for p in judgement.pairs])
    y = np.array([p.flip[mode] for p in judgement.pairs])
    fig = new_figure(6.4, 4.8)
    ax = fig.add_subplot()
    positive = bool(np.all(x > 0) and np.all(y > 0))
    if positive:
        ax.set_xscale("log")
        ax.set_yscale("log")
    ax.plot(x, y, "o", color="C0")
    for p, xi, yi in zip(judgement.pairs, x, y):
        ax.annotate(p.label, (xi, yi), textcoords="offset points", xytext=(4, 3), fontsize="small")
    ax.set_xlabel(r"LLAB global distance ($\Delta E_L$)")
    ax.set_ylabel(f"mean {mode}-FLIP error")
    ax.set_title(f"Rank agreement: Spearman $\\rho$ = {judgement.spearman[mode]:.3f} ({len(x)} pairs)")
    ax.grid(True, which="both", alpha=0.3)
    return save_figure(fig, path)
