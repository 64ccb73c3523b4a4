"""Mitsuba integrators for the paper's test set (Section VI-A): amb, diff and mc.

=========  ==================================================================  ==========================
name       what it computes                                                    Mitsuba integrator
=========  ==================================================================  ==========================
``amb``    direct light with shadows (emitter sampling) + emission seen        ``amb`` (this module,
           directly + a constant ambient radiance times the diffuse albedo     registered in Python)
``diff``   global illumination limited to one indirect bounce                  ``path``, ``max_depth=3``
``mc``     full Monte Carlo path tracing                                       ``path``, ``max_depth=8``
=========  ==================================================================  ==========================

Depth convention of Mitsuba 3's ``path`` (its plugin documentation): "A value of 1 will
only render directly visible light sources. 2 will lead to single-bounce (direct-only)
illumination, and so on." So ``max_depth=2`` is direct light and ``max_depth=3`` adds
exactly one indirect bounce (camera -> surface -> surface -> light). Every BSDF of the
bundled Cornell box is ``diffuse``, so that one bounce is the paper's "evaluation of the
diffuse component"; Russian roulette starts at ``rr_depth=5`` and never acts on it.

The ambient radiance
--------------------
A ray tracer's ambient term stands for all the light that has bounced at least once.
Cornell_amb is a *local* illumination method, so its default ambient comes from the scene
description alone, without a global-illumination solve: the ambient term of progressive
radiosity (Cohen, Chen, Wallace and Greenberg 1988). With the area-weighted mean
reflectance ``rho`` of all surfaces and the emitted radiance ``L_e`` of every area light
of area ``A_e``, in radiance units, per RGB channel (:func:`radiosity_ambient`)::

    L_amb = rho / (1 - rho) * sum(L_e * A_e) / sum(A)

``sum(L_e A_e) / sum(A)`` is the mean radiance the surfaces reflect once the light's whole
power has landed on them (Lambertian: power ``pi L_e A_e``, spread over the total area
``sum(A)``); the geometric series ``rho + rho**2 + ...`` adds the later bounces. It assumes a
closed room: light leaving through an opening (the Cornell box's open front) is counted as
if it stayed, so for the bundled box it overestimates the true mean indirect radiance.

:func:`indirect_ambient` measures that true mean instead (path tracing from points spread
uniformly over every surface): the best a single constant can do, used by the
experiment as a sensitivity check on the paper's ordering d(amb, mc) > d(diff, mc).

References
----------
Albin et al. (2002), Section VI-A (Cornell_amb, Cornell_diff, Cornell_mc).
Cohen, M. F., Chen, S. E., Wallace, J. R., Greenberg, D. P. (1988). A progressive
refinement approach to fast radiosity image generation. SIGGRAPH '88, Section 4.2.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "TEST_SET",
    "DIFF_DEPTH",
    "MC_DEPTH",
    "AmbientIntegrator",
    "check_ambient",
    "register",
    "radiosity_ambient",
    "indirect_ambient",
    "integrator_dict",
]

#: The paper's three test images, in its order.
TEST_SET = ("amb", "diff", "mc")
#: ``path`` depth of Cornell_diff: emission, direct light and one indirect bounce.
DIFF_DEPTH = 3
#: ``path`` depth of Cornell_mc and the reference (the bundled scene's and mi.cornell_box's).
MC_DEPTH = 8

_REGISTERED: set[str] = set()
#: The integrator class per Mitsuba variant (its base class is the variant's).
_CLASSES: dict = {}


def _ambient_class():
    """The ``mi.SamplingIntegrator`` subclass of the active variant, defined on first use."""
    import drjit as dr
    import mitsuba as mi

    if mi.variant() in _CLASSES:
        return _CLASSES[mi.variant()]

    class _Ambient(mi.SamplingIntegrator):
        """Direct light with shadows plus ``ambient`` times the diffuse albedo.

        Properties: ``ambient`` (float or RGB radiance, required), ``hide_emitters``
        (bool, default false).
        """

        def __init__(self, props):
            super().__init__(props)
            if "ambient" not in props.keys():
                raise ValueError(
                    "the amb integrator needs an 'ambient' radiance (float or RGB); "
                    "monitor.experiments.integrators.integrator_dict('amb', scene) computes one"
                )
            self.ambient_rgb = tuple(float(v) for v in check_ambient(props["ambient"]))
            self.hide_emitters = bool(props.get("hide_emitters", False))

        def sample(self, scene, sampler, ray, medium=None, active=True):
            ray = mi.Ray3f(ray)
            active = mi.Bool(active)
            si = scene.ray_intersect(ray, active)
            valid = active & si.is_valid()

            # emission seen directly (the environment's too, where the ray escapes)
            result = mi.Spectrum(0.0)
            if not self.hide_emitters:
                result += si.emitter(scene, active).eval(si, active)

            bsdf = si.bsdf(ray)
            ctx = mi.BSDFContext()
            # direct light: one shadow-tested emitter sample (unbiased for area lights)
            active_em = valid & mi.has_flag(bsdf.flags(), mi.BSDFFlags.Smooth)
            ds, em_weight = scene.sample_emitter_direction(si, sampler.next_2d(active), True, active_em)
            active_em &= ds.pdf != 0.0
            bsdf_value = bsdf.eval(ctx, si, si.to_local(ds.d), active_em)  # includes the cosine
            result += dr.select(active_em, em_weight * bsdf_value, 0.0)

            # ambient: uniform incident radiance L_amb reflects as albedo * L_amb
            albedo = bsdf.eval_diffuse_reflectance(si, valid)
            result += dr.select(valid, albedo * mi.Color3f(*self.ambient_rgb), 0.0)
            return result, valid, []

        def aov_names(self):
            return []

        def to_string(self):
            return f"AmbientIntegrator[ambient={self.ambient_rgb}, hide_emitters={self.hide_emitters}]"

    _CLASSES[mi.variant()] = _Ambient
    return _Ambient


def AmbientIntegrator(props):  # noqa: N802 - the plugin constructor Mitsuba calls
    """Build the ``amb`` integrator from Mitsuba ``props`` (see :func:`register`)."""
    return _ambient_class()(props)


def check_ambient(ambient) -> np.ndarray:
    """``ambient`` (a float or an RGB triple of radiance) as a checked (3,) float64 array."""
    try:
        value = np.asarray(ambient, dtype=np.float64).ravel()
    except (TypeError, ValueError):
        value = np.full(2, np.nan)  # reported below
    if value.size not in (1, 3) or not np.all(np.isfinite(value)) or np.any(value < 0):
        raise ValueError(f"ambient must be a non-negative float or RGB triple, got {ambient!r}")
    return np.broadcast_to(value, 3).copy()


def register() -> str:
    """Register the ``amb`` integrator with Mitsuba for the active variant; returns it.

    Activates a JIT RGB variant first (:func:`monitor.render.ensure_variant`) when none
    usable is set. Safe to call any number of times.

    Raises
    ------
    monitor.backend.BackendError
        No Dr.Jit backend can run kernels here.
    """
    import mitsuba as mi

    from monitor.render import ensure_variant

    variant = ensure_variant()
    if variant not in _REGISTERED:
        mi.register_integrator("amb", AmbientIntegrator)
        _REGISTERED.add(variant)
    return variant


def _diffuse_rgb(bsdf, uv: np.ndarray) -> np.ndarray:
    """(n, 3) diffuse reflectance of ``bsdf`` at surface coordinates ``uv``."""
    import drjit as dr
    import mitsuba as mi

    si = dr.zeros(mi.SurfaceInteraction3f, len(uv))
    si.uv = mi.Point2f(uv[:, 0], uv[:, 1])
    si.wi = mi.Vector3f(0, 0, 1)
    si.sh_frame = mi.Frame3f(mi.Vector3f(0, 0, 1))
    value = bsdf.eval_diffuse_reflectance(si)
    return np.stack([np.asarray(value[c], dtype=np.float64) for c in range(3)], axis=-1)


def radiosity_ambient(scene) -> np.ndarray:
    """The default ambient radiance of ``amb``: progressive radiosity's ambient term.

    ``L_amb = rho / (1 - rho) * sum(L_e A_e) / sum(A)`` per RGB channel, with ``rho`` the
    area-weighted mean diffuse reflectance of all shapes and ``L_e`` the mean radiance
    (over a 4x4 grid of surface coordinates) of every shape's area emitter. See the
    module docstring for the derivation and its closed-room assumption.

    Parameters
    ----------
    scene : mitsuba.Scene

    Returns
    -------
    ndarray, (3,) float64
        Linear RGB radiance, in the scene's units (for the bundled Cornell box about
        (0.313, 0.114, 0.042), luminance 0.151).

    Raises
    ------
    ValueError
        No shape carries an area emitter (environment and delta lights have no area to
        average), or the mean reflectance is 1 or more: pass ``ambient`` explicitly.

    References
    ----------
    Cohen, Chen, Wallace and Greenberg (1988), Section 4.2.
    """
    from monitor.render import emitter_rgb, uv_grid

    uv = uv_grid()
    area_total = 0.0
    reflected = np.zeros(3)
    emitted = np.zeros(3)
    for shape in scene.shapes():
        area = float(np.asarray(shape.surface_area()).ravel()[0])
        area_total += area
        if shape.bsdf() is not None:
            reflected += area * _diffuse_rgb(shape.bsdf(), uv).mean(axis=0)
        if shape.emitter() is not None:
            emitted += area * emitter_rgb(shape.emitter(), uv).mean(axis=0)
    if not (area_total > 0 and np.any(emitted > 0)):
        raise ValueError(
            "the scene has no area emitter to estimate the ambient radiance from; "
            "give ambient explicitly (e.g. ambient=0.1)"
        )
    rho = reflected / area_total
    if np.any(rho >= 1):
        raise ValueError(
            f"mean surface reflectance {np.round(rho, 4).tolist()} reaches 1, so the ambient "
            "series diverges; give ambient explicitly"
        )
    return rho / (1.0 - rho) * emitted / area_total


def _surface_points(scene, samples: int, rng):
    """Points spread over every shape with a BSDF, proportionally to area.

    Returns ``(p, n, weight)``: (m, 3) positions and normals, (m,) area per point.
    """
    import mitsuba as mi

    shapes = [s for s in scene.shapes() if s.bsdf() is not None]
    areas = np.array([float(np.asarray(s.surface_area()).ravel()[0]) for s in shapes])
    counts = np.maximum(1, np.rint(samples * areas / areas.sum()).astype(np.int64))
    points, normals = [], []
    for shape, count in zip(shapes, counts):
        u = rng.random((count, 2))
        ps = shape.sample_position(0.0, mi.Point2f(u[:, 0], u[:, 1]))
        # a planar shape returns one normal for all its points: broadcast it
        for out, v in ((points, ps.p), (normals, ps.n)):
            out.append(np.broadcast_to(np.stack([np.asarray(v[i]) for i in range(3)], -1), (count, 3)))
    return np.concatenate(points), np.concatenate(normals), np.repeat(areas / counts, counts)


def indirect_ambient(scene, *, samples: int = 1 << 16, seed: int = 0, max_depth: int = MC_DEPTH) -> np.ndarray:
    """The scene's mean indirect radiance: the best single ambient constant.

    Points are spread over all surfaces proportionally to area; from each, one
    cosine-distributed ray on the side of its normal is path traced with directly seen
    emitters hidden, so the estimate is the light that arrives after at least one
    bounce. The cosine-weighted mean of incident radiance is the irradiance over pi, the
    uniform radiance that a Lambertian surface would reflect the same way.

    Parameters
    ----------
    scene : mitsuba.Scene
    samples : int
        Number of surface points (one ray each).
    seed : int
        Seeds the points and the paths.
    max_depth : int
        Path depth of the camera path this stands in for; the paths from the surface
        get one segment less.

    Returns
    -------
    ndarray, (3,) float64
        Linear RGB radiance in the scene's units (bundled Cornell box: about
        (0.132, 0.060, 0.021), luminance 0.073).
    """
    import drjit as dr
    import mitsuba as mi

    if int(samples) < 1:
        raise ValueError(f"samples must be a positive number of surface points, got {samples}")
    if int(max_depth) < 2:
        raise ValueError(f"max_depth must be at least 2 for any indirect light, got {max_depth}")
    register()
    rng = np.random.default_rng(seed)
    p, n, weight = _surface_points(scene, int(samples), rng)
    sampler = mi.load_dict({"type": "independent"})
    sampler.seed(int(rng.integers(0, 2**32)), len(p))
    frame = mi.Frame3f(mi.Vector3f(n[:, 0], n[:, 1], n[:, 2]))
    it = dr.zeros(mi.Interaction3f, len(p))
    it.p, it.n = mi.Point3f(p[:, 0], p[:, 1], p[:, 2]), frame.n
    ray = it.spawn_ray(frame.to_world(mi.warp.square_to_cosine_hemisphere(sampler.next_2d())))
    path = mi.load_dict({"type": "path", "max_depth": int(max_depth) - 1, "hide_emitters": True})
    radiance, _, _ = path.sample(scene, sampler, mi.RayDifferential3f(ray), None, True)
    rgb = np.stack([np.asarray(radiance[c], dtype=np.float64) for c in range(3)], -1)
    rgb = np.where(np.isfinite(rgb), rgb, 0.0)
    return (rgb * weight[:, None]).sum(axis=0) / weight.sum()


def integrator_dict(name: str, scene=None, *, ambient=None, max_depth: int = MC_DEPTH) -> dict:
    """The ``mi.load_dict`` description of one of the paper's test-set integrators.

    Parameters
    ----------
    name : {'amb', 'diff', 'mc'}
    scene : mitsuba.Scene, optional
        Needed for ``amb`` when ``ambient`` is None (:func:`radiosity_ambient`).
    ambient : float or (3,) RGB, optional
        Ambient radiance of ``amb`` in the scene's units; 0 gives pure direct light.
    max_depth : int
        ``path`` depth of ``mc`` (default :data:`MC_DEPTH`).

    Returns
    -------
    dict
        For ``amb`` registers the plugin first (:func:`register`).
    """
    if name not in TEST_SET:
        raise ValueError(f"integrator name must be one of {', '.join(TEST_SET)}, got {name!r}")
    if name == "diff":
        return {"type": "path", "max_depth": DIFF_DEPTH}
    if name == "mc":
        if isinstance(max_depth, bool) or not isinstance(max_depth, (int, np.integer)) or not (
            max_depth == -1 or max_depth >= 1
        ):
            raise ValueError(f"max_depth must be -1 (unbounded) or a positive int, got {max_depth!r}")
        return {"type": "path", "max_depth": int(max_depth)}
    register()
    if ambient is None:
        if scene is None:
            raise ValueError("amb needs the scene (to estimate the ambient radiance) or ambient")
        ambient = radiosity_ambient(scene)
    import mitsuba as mi

    return {"type": "amb", "ambient": mi.ScalarColor3f(*(float(v) for v in check_ambient(ambient)))}
