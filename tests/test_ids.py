"""The primary-ray shape-ID buffer against Mitsuba's own geometry and the scene's layout."""

from __future__ import annotations

import math

import numpy as np
import pytest

mi = pytest.importorskip("mitsuba")

from monitor.render import BACKGROUND, load_scene, shape_ids  # noqa: E402

RES = 32


@pytest.fixture(scope="module")
def scene():
    return load_scene(resolution=RES)


@pytest.fixture(scope="module")
def ids_names(scene):
    return shape_ids(scene)


@pytest.fixture(scope="module")
def face_ids_names(scene):
    return shape_ids(scene, face_ids=True)


def _centre_hits(scene):
    """Mitsuba's full surface interaction for every pixel-centre ray, as numpy arrays."""
    import drjit as dr

    sensor = scene.sensors()[0]
    w, h = sensor.film().size()
    y, x = np.mgrid[0:h, 0:w]
    pos = mi.Point2f(((x.ravel() + 0.5) / w).astype(np.float32), ((y.ravel() + 0.5) / h).astype(np.float32))
    ray, _ = sensor.sample_ray(0.0, 0.5, pos, mi.Point2f(0.5, 0.5))
    si = scene.ray_intersect(ray)
    dr.eval(si)
    p = np.stack([np.asarray(si.p[k]) for k in range(3)], -1).reshape(h, w, 3)
    n = np.stack([np.asarray(si.n[k]) for k in range(3)], -1).reshape(h, w, 3)
    return p, n, np.asarray(si.is_valid()).reshape(h, w)


def _pixel_of(point, fov_deg=39.3077, eye_z=3.9, res=RES):
    """(row, col) of a world point seen by the Cornell box camera (pinhole looking down -z)."""
    t = math.tan(math.radians(fov_deg) / 2)
    depth = eye_z - point[2]
    u = point[0] / depth / t
    v = point[1] / depth / t
    return int((1 - v) / 2 * res), int((1 + u) / 2 * res)


def test_names_are_scene_shapes_then_background(scene, ids_names):
    ids, names = ids_names
    assert names == [s.id() for s in scene.shapes()] + [BACKGROUND]
    assert set(names[:-1]) == {
        "light", "floor", "ceiling", "back", "green-wall", "red-wall", "small-box", "large-box"
    }


def test_ids_are_exact_integers_in_range(ids_names):
    ids, names = ids_names
    assert ids.dtype == np.uint32 and ids.shape == (RES, RES)
    assert ids.max() < len(names)
    # every shape of the box is seen somewhere
    assert set(np.unique(ids)) == set(range(len(names)))


def test_known_pixels(ids_names):
    ids, names = ids_names
    named = np.array(names)[ids]
    mid = RES // 2
    assert named[1, mid] == "ceiling"
    assert named[_pixel_of((0.0, 0.99, 0.01))] == "light"
    assert named[mid, 2] == "red-wall"  # left
    assert named[mid, RES - 3] == "green-wall"  # right
    assert named[mid - 4, mid] == "back"
    assert named[RES - 2, mid] == "floor"
    assert named[_pixel_of((0.335, -0.4, 0.38 + 0.3))] == "small-box"  # its front face
    assert named[_pixel_of((-0.33, 0.0, -0.28 + 0.3))] == "large-box"
    assert named[0, 0] == BACKGROUND  # the camera sees past the box's front edges


def test_ids_agree_with_hit_points_and_bounding_boxes(scene, ids_names):
    """Each pixel's hit point lies on the shape its id names (Mitsuba's own bboxes)."""
    ids, names = ids_names
    p, _, valid = _centre_hits(scene)
    background = ids == len(names) - 1
    assert not (background & valid).any()
    # where the plain centre ray slips through a seam, the id comes from a nudged ray
    assert (~valid & ~background).sum() <= 2
    valid &= ~background
    for i, shape in enumerate(scene.shapes()):
        box = shape.bbox()
        lo, hi = np.array(box.min) - 1e-4, np.array(box.max) + 1e-4
        inside = np.all((p >= lo) & (p <= hi), axis=-1)
        assert inside[(ids == i) & valid].all(), names[i]


@pytest.mark.parametrize("res", [64, 256])
def test_no_cracks_inside_the_box(res):
    """The walls meet at seams that are not watertight; no centre ray may fall through them."""
    ids, names = shape_ids(load_scene(resolution=res))
    b = ids == len(names) - 1
    isolated = b[1:-1, 1:-1] & ~b[:-2, 1:-1] & ~b[2:, 1:-1] & ~b[1:-1, :-2] & ~b[1:-1, 2:]
    assert not isolated.any()
    assert not b[res // 8 : -res // 8, res // 8 : -res // 8].any()


def test_non_square_film():
    scene = load_scene(resolution=(24, 16))
    ids, names = shape_ids(scene)
    assert ids.shape == (16, 24)
    # the vertical axis is the smaller one: the walls are 4.6 to 7.7 pixels off centre
    assert names[ids[8, 6]] == "red-wall" and names[ids[8, 17]] == "green-wall"
    assert names[ids[8, 1]] == BACKGROUND


def test_face_ids_distinguish_faces_of_each_box(scene, ids_names, face_ids_names):
    ids, names = ids_names
    fids, fnames = face_ids_names
    assert fnames[-1] == BACKGROUND and fids.max() < len(fnames)
    for box in ("small-box", "large-box"):
        faces = [n for n in fnames if n.startswith(box + "/")]
        assert len(faces) == 6  # a cube: 12 triangles, 6 faces
        seen = {fnames[i] for i in np.unique(fids[ids == names.index(box)])}
        assert len(seen) >= 2 and seen <= set(faces)
    # face ids refine shape ids: stripping the face gives back the shape's name
    coarse = np.array([n.split("/")[0] for n in fnames])[fids]
    assert np.array_equal(coarse, np.array(names)[ids])
    # walls and the light keep one id each
    assert {"light", "floor", "ceiling", "back", "green-wall", "red-wall"} <= set(fnames)


def test_face_labels_match_surface_normals(scene, face_ids_names):
    """A face named ``+y`` is hit where Mitsuba's surface normal points mostly along +y."""
    fids, fnames = face_ids_names
    _, n, _ = _centre_hits(scene)
    axes = {"x": 0, "y": 1, "z": 2}
    checked = 0
    for i, name in enumerate(fnames):
        if "/" not in name or not (fids == i).any():
            continue
        label = name.split("/")[1]
        k, sign = axes[label[1]], 1 if label[0] == "+" else -1
        normals = n[fids == i]
        assert (np.abs(normals).argmax(axis=1) == k).all(), name
        assert (np.sign(normals[:, k]) == sign).all(), name
        checked += 1
    assert checked >= 4
    # the small box's top is seen from the camera, above its front face
    top = np.argwhere(fids == fnames.index("small-box/+y"))
    front = np.argwhere(fids == fnames.index("small-box/+z"))
    assert top[:, 0].mean() < front[:, 0].mean()


def test_an_instance_is_one_object_with_its_own_id():
    """Two instances of a shapegroup (a sphere and a cube): each instance is one id, the floor another."""
    mi.set_variant(mi.variant())
    group = {"type": "shapegroup",
             "ball": {"type": "sphere", "radius": 0.4},
             "block": {"type": "cube", "to_world": mi.ScalarTransform4f().translate([0.9, 0, 0]).scale(0.3)}}
    scene = mi.load_dict({
        "type": "scene",
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": mi.ScalarTransform4f().look_at(origin=[0, 1, 6], target=[0, 0.5, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": 48, "height": 32}},
        "floor": {"type": "rectangle", "to_world": mi.ScalarTransform4f().rotate([1, 0, 0], -90).scale(5)},
        "group": group,
        "left": {"type": "instance", "shapegroup": {"type": "ref", "id": "group"},
                 "to_world": mi.ScalarTransform4f().translate([-1, 0.5, 0])},
        "right": {"type": "instance", "shapegroup": {"type": "ref", "id": "group"},
                  "to_world": mi.ScalarTransform4f().translate([0.5, 0.5, 0])},
    }, optimize=False)
    ids, names = shape_ids(scene)
    assert names == [s.id() or f"shape{i}" for i, s in enumerate(scene.shapes())] + [BACKGROUND]
    left, right = names.index("left"), names.index("right")
    row = ids[16]  # through both instances' spheres and cubes
    assert set(np.unique(ids)) == set(range(len(names)))
    assert (np.flatnonzero(row == left).max() < np.flatnonzero(row == right).min())
    assert (row == left).sum() > 8 and (row == right).sum() > 8
