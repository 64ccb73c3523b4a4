"""The primary-ray shape-ID buffer: which scene shape each pixel's centre ray hits.

The perceptual distance splits each focus window into the *target* (pixels of the
centre pixel's object) and its *surround* (paper Section IV-C). The split needs exact
integer ids, so they come from one ray through each pixel centre, never from a filtered
AOV (Mitsuba's ``aov`` integrator blends JIT registry ids across a pixel footprint).

Id layout (``names[i]`` is the name of id ``i``):

- ``face_ids=False``: id ``i`` is ``scene.shapes()[i]``, named by its scene ``id``.
- ``face_ids=True``: shapes are listed in the same order, but a mesh made of several
  planar faces (a box: 12 triangles, 6 faces) gets one id per face, named
  ``"<shape id>/<face>"``; ``<face>`` is the face normal's dominant world axis (``+x``,
  ``-y``, ...) when those are distinct within the shape, else ``f0``, ``f1``, ....
  Single-face shapes (rectangles, spheres) and curved meshes (more than
  :data:`MAX_FACES` planar faces) keep one id.
- An instance (``shapegroup`` and ``instance``) is one object: a hit on any of its shapes gets
  the instance's id, as listed in ``scene.shapes()``.
- Rays that hit nothing get the last id, ``len(names) - 1``, named ``"background"``.
  A centre ray that slips through the crack where two shapes meet is retried with the
  tiny offsets of :data:`SEAM_NUDGES` first (the id of a surface, not of the void).

References
----------
Albin et al. (2002), Section IV-C and steps 4-5 of Section V-B (target and surround).
"""

from __future__ import annotations

import numpy as np

__all__ = ["BACKGROUND", "MAX_FACES", "SEAM_NUDGES", "shape_ids"]

#: Name of the id given to pixels whose centre ray leaves the scene.
BACKGROUND = "background"

#: Meshes with more distinct planes than this are curved surfaces: one id, not one per face.
MAX_FACES = 64

_AXES = ("x", "y", "z")


def _shape_name(shape, index: int) -> str:
    name = shape.id()
    return name if name else f"shape{index}"


def _mesh_arrays(shape):
    """``(vertices (n, 3), faces (m, 3))`` of a mesh shape, or None for analytic shapes."""
    import mitsuba as mi

    if not shape.is_mesh():
        return None
    params = mi.traverse(shape)
    if "vertex_positions" not in params.keys() or "faces" not in params.keys():
        return None  # e.g. Mitsuba's rectangle: a mesh inside, but one plane anyway
    vertices = np.asarray(params["vertex_positions"], dtype=np.float64).reshape(-1, 3)
    faces = np.asarray(params["faces"], dtype=np.int64).reshape(-1, 3)
    return vertices, faces


def _planar_faces(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, list[str]]:
    """Group triangles into planes: ``(group of each triangle, label of each group)``.

    Triangles with the same unit normal and plane offset (to 1e-4) form one face;
    groups are numbered in order of their first triangle.
    """
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    normal = np.cross(b - a, c - a)
    length = np.linalg.norm(normal, axis=1, keepdims=True)
    normal = np.divide(normal, length, out=np.zeros_like(normal), where=length > 0)
    plane = np.round(np.concatenate([normal, (normal * a).sum(1, keepdims=True)], axis=1), 4)
    _, first, inverse = np.unique(plane, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(np.argsort(first))  # renumber groups by first appearance
    group = order[inverse.ravel()]
    normals = normal[np.sort(first)]
    axis = np.abs(normals).argmax(axis=1)
    labels = [("+" if n[k] >= 0 else "-") + _AXES[k] for n, k in zip(normals, axis)]
    if len(set(labels)) != len(labels):
        labels = [f"f{k}" for k in range(len(labels))]
    return group, labels


def _id_tables(shapes, face_ids: bool):
    """Per shape: its first id and, for split meshes, the id offset of each triangle."""
    names: list[str] = []
    first_id = np.zeros(len(shapes), dtype=np.int64)
    triangle_group: dict[int, np.ndarray] = {}
    for i, shape in enumerate(shapes):
        first_id[i] = len(names)
        name = _shape_name(shape, i)
        mesh = _mesh_arrays(shape) if face_ids else None
        if mesh is not None:
            group, labels = _planar_faces(*mesh)
            if 1 < len(labels) <= MAX_FACES:
                triangle_group[i] = group
                names.extend(f"{name}/{label}" for label in labels)
                continue
        names.append(name)
    names.append(BACKGROUND)
    return names, first_id, triangle_group


#: Pixel offsets tried, in order, for a centre ray that hits nothing. Shapes meet at
#: seams that are not watertight (each wall is its own mesh), so a ray aimed exactly at a
#: shared edge can slip through; a nudge of 1/64 pixel finds the surface behind the crack.
#: Rays that really leave the scene miss every nudge.
SEAM_NUDGES = ((0.0, 0.0), (1 / 64, 1 / 64), (-1 / 64, -1 / 64), (1 / 64, -1 / 64), (-1 / 64, 1 / 64))


def _trace(scene, sensor, x, y, size):
    """(registry id, primitive index, hit?) of the rays through film points ``(x, y)``, in pixels."""
    import drjit as dr
    import mitsuba as mi

    width, height = size
    position = mi.Point2f((x / width).astype(np.float32), (y / height).astype(np.float32))
    ray, _ = sensor.sample_ray(sensor.shutter_open(), 0.5, position, mi.Point2f(0.5, 0.5))
    hit = scene.ray_intersect_preliminary(ray, coherent=False)
    # A hit through an instance names the instance (one of scene.shapes()): the instance is the object.
    instance = dr.reinterpret_array(mi.UInt32, hit.instance)
    registry = dr.select(instance != 0, instance, dr.reinterpret_array(mi.UInt32, hit.shape))
    valid = hit.is_valid()
    dr.eval(registry, hit.prim_index, valid)
    return (
        np.asarray(registry, dtype=np.int64),
        np.asarray(hit.prim_index, dtype=np.int64),
        np.asarray(valid, dtype=bool),
    )


def _centre_hits(scene, sensor):
    """Registry id of the shape hit by each pixel-centre ray, its primitive index, validity."""
    width, height = (int(v) for v in sensor.film().crop_size())
    row, col = np.divmod(np.arange(width * height), width)
    registry = np.zeros(width * height, dtype=np.int64)
    prim = np.zeros(width * height, dtype=np.int64)
    valid = np.zeros(width * height, dtype=bool)
    todo = np.arange(width * height)
    for dx, dy in SEAM_NUDGES:
        r, p, v = _trace(scene, sensor, col[todo] + 0.5 + dx, row[todo] + 0.5 + dy, (width, height))
        registry[todo[v]], prim[todo[v]], valid[todo[v]] = r[v], p[v], True
        todo = todo[~v]
        if not todo.size:
            break
    return registry, prim, valid, (height, width)


def shape_ids(scene, *, face_ids: bool = False, sensor=None) -> tuple[np.ndarray, list[str]]:
    """Exact shape ids of the primary ray through each pixel centre.

    Parameters
    ----------
    scene : mitsuba.Scene
    face_ids : bool
        Split planar-faced meshes (the Cornell box's boxes) into one id per face.
    sensor : mitsuba.Sensor, optional
        Defaults to the scene's first sensor; the buffer has its film's crop size.

    Returns
    -------
    ids : ndarray, (H, W) uint32
        Row 0 is the top of the image, like ``mi.render``'s output.
    names : list of str
        ``names[i]`` names id ``i``; the last entry is ``"background"`` (see the module
        docstring for the layout).
    """
    import drjit as dr
    import mitsuba as mi

    from .scene import SceneError

    sensor = sensor if sensor is not None else scene.sensors()[0]
    shapes = list(scene.shapes())
    names, first_id, triangle_group = _id_tables(shapes, face_ids)
    registry, prim, valid, shape2d = _centre_hits(scene, sensor)

    # JIT registry id -> index in scene.shapes(); registry ids are small positive integers
    shape_registry = np.array(
        [int(dr.reinterpret_array(mi.UInt32, mi.ShapePtr(s))[0]) for s in shapes], dtype=np.int64
    )
    lookup = np.full(max(int(shape_registry.max(initial=0)), int(registry.max(initial=0))) + 1, -1)
    lookup[shape_registry] = np.arange(len(shapes))
    index = np.where(valid, lookup[registry], len(shapes))
    if (index < 0).any():
        raise SceneError("a pixel-centre ray hit a shape that is not in scene.shapes(); give the scene "
                         "its shapes directly or as instances of a shapegroup")

    background = len(names) - 1
    ids = np.full(index.shape, background, dtype=np.int64)
    hit = index < len(shapes)
    ids[hit] = first_id[index[hit]]
    for i, group in triangle_group.items():
        on = index == i
        ids[on] += group[prim[on]]
    return ids.reshape(shape2d).astype(np.uint32), names
