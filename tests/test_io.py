"""EXR, ID and .dist files: round trips against OpenEXR itself, and every bad-input path."""

import json
import struct

import numpy as np
import OpenEXR
import pytest

from monitor.io import (
    ImageError,
    atomic_path,
    read_dist,
    read_exr,
    read_ids,
    read_image,
    write_dist,
    write_exr,
)


def _openexr_write(path, channels, header=None):
    """Write with the OpenEXR bindings directly, independent of monitor.io."""
    hdr = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    hdr.update(header or {})
    OpenEXR.File(hdr, channels).write(str(path))
    return path


def _rgb(h=6, w=9, seed=1):
    return np.random.default_rng(seed).random((h, w, 3), dtype=np.float32)


ATTRS = {
    "monitor.fov_x": 39.3077,
    "monitor.white_luminance": 17.5,
    "monitor.colour_space": "cie-rgb",
    "monitor.spp": 64,
    "monitor.shape_names": json.dumps(["light", "floor", "back"]),
}


# --------------------------------------------------------------------------- round trips


def test_round_trip_rgb_ids_and_attributes(tmp_path):
    rgb = _rgb()
    ids = (np.arange(54, dtype=np.uint32).reshape(6, 9) % 3).astype(np.uint32)
    spp = np.full((6, 9), 4, np.float16)
    path = write_exr(tmp_path / "a.exr", {"RGB": rgb, "shape_id": ids, "spp": spp}, attributes=ATTRS)

    im = read_exr(path)
    np.testing.assert_array_equal(im.rgb, rgb)
    assert im.rgb.dtype == np.float32 and im.shape == (6, 9)
    assert im.shape_ids.dtype == np.uint32
    np.testing.assert_array_equal(im.shape_ids, ids)
    assert im.channels["spp"].dtype == np.float32
    np.testing.assert_array_equal(im.channels["spp"], 4.0)
    assert set(im.channels) == {"shape_id", "spp"}
    assert im.attributes == ATTRS  # 39.3077 survives EXR's 32-bit float attribute
    assert (im.fov_x, im.white_luminance, im.colour_space, im.spp) == (39.3077, 17.5, "cie-rgb", 64)
    assert im.shape_names == ["light", "floor", "back"]


def test_written_file_has_the_pixel_types_openexr_reports(tmp_path):
    write_exr(
        tmp_path / "t.exr",
        {"RGB": _rgb().astype(np.float64), "shape_id": np.ones((6, 9), np.int64),
         "h": np.zeros((6, 9), np.float16)},
    )
    with OpenEXR.File(str(tmp_path / "t.exr"), separate_channels=True) as f:
        types = {name: c.type() for name, c in f.channels().items()}
    assert types == {
        "R": OpenEXR.FLOAT, "G": OpenEXR.FLOAT, "B": OpenEXR.FLOAT,
        "shape_id": OpenEXR.UINT, "h": OpenEXR.HALF,
    }


def test_reads_a_file_written_by_openexr_with_a_layer(tmp_path):
    rgb = _rgb()
    path = _openexr_write(
        tmp_path / "l.exr",
        {f"beauty.{c}": rgb[..., i].copy() for i, c in enumerate("RGB")}
        | {"depth.Z": np.ones((6, 9), np.float32)},
        {"monitor.fov_x": 40.0},
    )
    im = read_exr(path)
    np.testing.assert_array_equal(im.rgb, rgb)
    assert set(im.channels) == {"depth.Z"}
    assert im.fov_x == 40.0 and im.white_luminance is None and im.shape_ids is None
    assert im.colour_space is None and im.spp is None and im.shape_names is None


def test_several_layers_need_a_choice(tmp_path):
    rgb = _rgb()
    channels = {f"{layer}.{c}": rgb[..., i].copy() * k
                for k, layer in ((1, "a"), (2, "b")) for i, c in enumerate("RGB")}
    path = _openexr_write(tmp_path / "ab.exr", channels)
    with pytest.raises(ImageError, match=r"several RGB layers \(a, b\).*layer="):
        read_exr(path)
    np.testing.assert_array_equal(read_exr(path, layer="b").rgb, rgb * 2)
    with pytest.raises(ImageError, match=r"no layer 'c' with R, G, B"):
        read_exr(path, layer="c")


def test_integer_valued_float_shape_id_is_accepted(tmp_path):
    ids = np.array([[0, 1, 2], [3, 4, 5]], np.float32)
    path = _openexr_write(tmp_path / "f.exr", {"R": ids, "G": ids, "B": ids, "shape_id": ids})
    im = read_exr(path)
    assert im.channels["shape_id"].dtype == np.float32
    assert im.shape_ids.dtype == np.uint32
    np.testing.assert_array_equal(im.shape_ids, ids.astype(np.uint32))


def test_write_creates_parent_folders(tmp_path):
    path = write_exr(tmp_path / "x" / "y" / "a.exr", {"R": np.zeros((2, 3), np.float32)})
    assert path.exists() and list(path.parent.iterdir()) == [path]


# --------------------------------------------------------------------------- bad files


def test_a_file_openexr_cannot_write_is_an_os_error_naming_it():
    """OpenEXR's RuntimeError named the temporary file; the command line shows an OSError in one line."""
    with pytest.raises(OSError, match=r'^cannot write /proc/x\.exr: Cannot open image file "/proc/x\.exr"'):
        write_exr("/proc/x.exr", {"RGB": np.zeros((4, 4, 3), np.float32)})


@pytest.mark.parametrize("fraction", [0.5, 0.9, 0.999, 0.05])
def test_truncated_exr_raises_image_error_quietly(tmp_path, capfd, fraction):
    whole = write_exr(tmp_path / "whole.exr", {"RGB": _rgb(64, 64), "shape_id": np.ones((64, 64), np.uint32)})
    data = whole.read_bytes()
    cut = tmp_path / "cut.exr"
    cut.write_bytes(data[: int(len(data) * fraction)])
    capfd.readouterr()
    with pytest.raises(ImageError, match=r"cut\.exr (is truncated or corrupt|is not an OpenEXR)"):
        read_exr(cut)
    out, err = capfd.readouterr()
    assert out == "" and err == ""  # OpenEXR's own messages must not reach the terminal


def test_text_file_named_exr(tmp_path):
    path = tmp_path / "notes.exr"
    path.write_text("this is not an image\n")
    with pytest.raises(ImageError, match=r"notes\.exr is not an OpenEXR file"):
        read_exr(path)


def test_missing_file_and_folder(tmp_path):
    with pytest.raises(ImageError, match=r"nope\.exr: no such EXR file"):
        read_exr(tmp_path / "nope.exr")
    with pytest.raises(ImageError, match=r"is a folder"):
        read_exr(tmp_path)


def test_missing_rgb_channels_lists_what_is_there(tmp_path):
    path = _openexr_write(tmp_path / "z.exr", {"Z": np.ones((2, 2), np.float32), "A": np.ones((2, 2), np.float32)})
    with pytest.raises(ImageError, match=r"z\.exr has no R, G, B \(or X, Y, Z, or Y\) channels \(found: A, Z\)"):
        read_exr(path)


def test_a_luminance_channel_alone_reads_as_its_grey(tmp_path):
    # what a Mitsuba film with pixel_format luminance_alpha writes: Y and A
    y = np.array([[0.0, 0.25], [1.0, 3.5]], np.float32)
    image = read_exr(_openexr_write(tmp_path / "y.exr", {"Y": y, "A": np.ones((2, 2), np.float32)}))
    np.testing.assert_array_equal(image.rgb, np.repeat(y[..., None], 3, axis=-1))
    assert image.colour_space == "srgb-linear" and list(image.channels) == ["A"]
    # R = G = B in linear sRGB has the luminance Y (the primaries' Y weights sum to 1)
    np.testing.assert_allclose(image.rgb @ np.array([0.2126, 0.7152, 0.0722]), y, rtol=1e-6)


@pytest.mark.parametrize("dtype", [np.float16, np.float32])
def test_non_whole_shape_id_names_the_value_as_stored(tmp_path, dtype):
    ids = np.array([[0, 1], [1.5, 2]], dtype)
    path = _openexr_write(tmp_path / "i.exr", {"R": ids, "G": ids, "B": ids, "shape_id": ids})
    with pytest.raises(ImageError, match=r"channel shape_id holds shape ids that are not whole numbers "
                                         r"\(e\.g\. 1\.5 at row 1, column 0\).*-1 is fine"):
        read_exr(path)
    ids[1, 0] = np.nan
    path = _openexr_write(tmp_path / "n.exr", {"R": ids, "G": ids, "B": ids, "shape_id": ids})
    with pytest.raises(ImageError, match=r"not whole numbers \(e\.g\. nan at row 1, column 0\)"):
        read_exr(path)


@pytest.mark.parametrize("dtype", [np.float16, np.float32, np.uint32])
def test_shape_ids_of_any_channel_type_are_labels(tmp_path, dtype):
    """-1 ("no hit"), 0xFFFFFFFF and large HALF values are read as given, without numpy warnings."""
    import warnings

    if dtype == np.uint32:
        ids, want = np.array([[0, 7], [0xFFFFFFFF, 7]], np.uint32), np.uint32
    else:
        ids, want = np.array([[-1, 7], [65504 if dtype == np.float16 else 2.0**40, 7]], dtype), np.int64
    rgb = np.ones((2, 2), np.float32)
    path = _openexr_write(tmp_path / "ids.exr", {"R": rgb, "G": rgb, "B": rgb, "shape_id": ids})
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a HALF 65504 once overflowed a comparison with 2**32 - 1
        im = read_exr(path)
        labels = im.shape_ids
        from_ids = read_ids(path, (2, 2))
    assert labels.dtype == want and from_ids.dtype == want
    np.testing.assert_array_equal(labels, ids.astype(np.float64))
    np.testing.assert_array_equal(from_ids, labels)
    assert im.ids_channel == "shape_id"
    from monitor.distance import shape_labels

    kernel = shape_labels(labels)  # the metric's view: which pixels share a label, and nothing else
    assert kernel[0, 1] == kernel[1, 1] and len({kernel[0, 0], kernel[0, 1], kernel[1, 0]}) == 3


def _mitsuba_aov_exr(path, aovs):
    """A 16x8 render of two spheres by Mitsuba's aov integrator, written by Mitsuba itself."""
    mi = pytest.importorskip("mitsuba")
    from monitor.render import ensure_variant

    ensure_variant()
    scene = mi.load_dict({
        "type": "scene", "integrator": {"type": "aov", "aovs": aovs},
        "sensor": {"type": "perspective", "film": {"type": "hdrfilm", "width": 16, "height": 8,
                                                    "rfilter": {"type": "box"}}},
        "a": {"type": "sphere", "center": [0, 0, 5], "radius": 1},
        "b": {"type": "sphere", "center": [1.5, 0, 5], "radius": 0.7},
        "light": {"type": "constant"},
    })
    mi.render(scene, spp=1)
    scene.sensors()[0].film().bitmap().write(str(path))
    return path


def test_mitsubas_shape_index_aov_is_read_as_shape_ids(tmp_path):
    """aovs="shape_id:shape_index" writes channel shape_id.I: the ids of two spheres and the void."""
    path = _mitsuba_aov_exr(tmp_path / "aov.exr", "shape_id:shape_index")
    im = read_exr(path)
    assert "shape_id.I" in im.channels and im.ids_channel == "shape_id.I"
    assert len(np.unique(im.shape_ids)) == 3
    np.testing.assert_array_equal(read_ids(path, (8, 16)), im.shape_ids)
    # another name is not guessed: prim_index AOVs end in .I too
    other = read_exr(_mitsuba_aov_exr(tmp_path / "si.exr", "si:shape_index,pi:prim_index"))
    assert {"si.I", "pi.I"} <= set(other.channels) and other.ids_channel is None and other.shape_ids is None


def test_attribute_of_the_wrong_type(tmp_path):
    r = np.ones((2, 2), np.float32)
    path = _openexr_write(tmp_path / "a.exr", {"R": r, "G": r, "B": r}, {"monitor.fov_x": "wide"})
    with pytest.raises(ImageError, match=r"monitor\.fov_x is 'wide' \(str\); it must be float"):
        read_exr(path)
    path = _openexr_write(tmp_path / "b.exr", {"R": r, "G": r, "B": r}, {"monitor.shape_names": "[1, 2]"})
    with pytest.raises(ImageError, match=r"shape_names must be a JSON list of strings"):
        read_exr(path)


# --------------------------------------------------------------------------- bad writes


def test_write_exr_rejects_bad_input(tmp_path):
    z = np.zeros((2, 3), np.float32)
    cases = [
        ({}, None, r"non-empty dict"),
        ({"RGB": z}, None, r"'RGB' must have shape \(H, W, 3\), got \(2, 3\)"),
        ({"R": z, "G": np.zeros((3, 3), np.float32)}, None, r"same \(H, W\) shape"),
        ({"R": np.zeros((0, 3), np.float32)}, None, r"at least one pixel, got shape \(0, 3\)"),
        ({"R": z.astype(bool)}, None, r"dtype bool; EXR stores"),
        ({"R": np.full((2, 3), -1)}, None, r"outside \[0, 2\*\*32 - 1\]"),
        ({"R": z}, {"monitor.names": ["a"]}, r"type list; header attributes must be float, int or str"),
        ({"R": z}, {"dataWindow": 1}, r"'dataWindow' is not allowed"),
        ({"R": z}, {"monitor.big": 2**40}, r"does not fit EXR's 32-bit int"),
    ]
    for channels, attributes, message in cases:
        with pytest.raises(ValueError, match=message):
            write_exr(tmp_path / "bad.exr", channels, attributes=attributes)
    assert list(tmp_path.iterdir()) == []


def test_atomic_path_keeps_the_old_file_on_failure(tmp_path):
    target = tmp_path / "keep.exr"
    target.write_bytes(b"old")
    with pytest.raises(RuntimeError, match="boom"):
        with atomic_path(target) as tmp:
            tmp.write_bytes(b"half-written")
            raise RuntimeError("boom")
    assert target.read_bytes() == b"old"
    assert list(tmp_path.iterdir()) == [target]


# --------------------------------------------------------------------------- ids


def test_read_ids_npy_and_exr(tmp_path):
    ids = np.arange(12).reshape(3, 4)
    np.save(tmp_path / "ids.npy", ids)
    got = read_ids(tmp_path / "ids.npy", (3, 4, 3))
    assert got.dtype == np.uint32
    np.testing.assert_array_equal(got, ids)

    one = _openexr_write(tmp_path / "one.exr", {"objid": ids.astype(np.uint32)})
    np.testing.assert_array_equal(read_ids(one, (3, 4)), ids)
    rgb = _rgb(3, 4)
    named = _openexr_write(
        tmp_path / "named.exr",
        {"R": rgb[..., 0].copy(), "G": rgb[..., 1].copy(), "B": rgb[..., 2].copy(),
         "shape_id": ids.astype(np.uint32)},
    )
    np.testing.assert_array_equal(read_ids(named, (3, 4)), ids)


def test_read_ids_errors(tmp_path):
    np.save(tmp_path / "ids.npy", np.zeros((3, 4), np.int32))
    with pytest.raises(ImageError, match=r"ids must have the image's shape \(4, 4\), got \(3, 4\)"):
        read_ids(tmp_path / "ids.npy", (4, 4))
    np.save(tmp_path / "neg.npy", -np.ones((3, 4), np.int32))  # -1, "no hit", is a label like any other
    np.testing.assert_array_equal(read_ids(tmp_path / "neg.npy", (3, 4)), -np.ones((3, 4)))
    np.save(tmp_path / "half.npy", np.full((3, 4), 0.5))
    with pytest.raises(ImageError, match=r"half\.npy holds shape ids that are not whole numbers \(e\.g\. 0\.5"):
        read_ids(tmp_path / "half.npy", (3, 4))
    (tmp_path / "junk.npy").write_text("junk")
    with pytest.raises(ImageError, match=r"junk\.npy is not a readable \.npy array"):
        read_ids(tmp_path / "junk.npy", (3, 4))
    with pytest.raises(ImageError, match=r"ids must be an \.exr or \.npy file, got '\.png'"):
        read_ids(tmp_path / "ids.png", (3, 4))
    with pytest.raises(ImageError, match=r"no such ID file"):
        read_ids(tmp_path / "gone.npy", (3, 4))
    rgb = _rgb(3, 4)
    many = _openexr_write(tmp_path / "rgb.exr", {c: rgb[..., i].copy() for i, c in enumerate("RGB")})
    with pytest.raises(ImageError, match=r"none of the id channels shape_id, shape_id\.I, shape_index\.I and several channels \(B, G, R\).*shape_id:shape_index"):
        read_ids(many, (3, 4))


# --------------------------------------------------------------------------- .dist


def test_dist_round_trip_and_byte_layout(tmp_path):
    d = np.random.default_rng(3).random((5, 7)).astype(np.float32) * 10
    d[2, 3] = np.nan
    path = write_dist(tmp_path / "out" / "map.dist", d)
    raw = path.read_bytes()
    assert len(raw) == 5 * 7 * 4  # no header
    # little-endian float32, row-major: pixel (0, 1) is the second value, (1, 0) the eighth
    assert struct.unpack("<f", raw[4:8])[0] == d[0, 1]
    assert struct.unpack("<f", raw[28:32])[0] == d[1, 0]
    back = read_dist(path, (5, 7))
    assert back.dtype == np.float32
    np.testing.assert_array_equal(back, d)  # NaN compares equal in assert_array_equal


def test_dist_errors(tmp_path):
    path = write_dist(tmp_path / "m.dist", np.zeros((4, 4), np.float32))
    with pytest.raises(ImageError, match=r"m\.dist holds 64 bytes, but a \.dist for shape \(4, 5\) holds 80"):
        read_dist(path, (4, 5))
    with pytest.raises(ImageError, match=r"no such \.dist file"):
        read_dist(tmp_path / "none.dist", (4, 4))
    with pytest.raises(ValueError, match=r"dist must be an \(H, W\) map, got shape \(4, 4, 1\)"):
        write_dist(tmp_path / "n.dist", np.zeros((4, 4, 1)))


def test_pictures_read_as_decoded_srgb_judged_as_shown(tmp_path):
    from PIL import Image

    from monitor.colour import srgb_decode

    code = np.random.default_rng(3).integers(0, 256, (5, 7, 3), dtype=np.uint8)
    want = srgb_decode(code / 255.0).astype(np.float32)
    Image.fromarray(code).save(tmp_path / "rgb.png")
    Image.fromarray(np.dstack([code, np.full((5, 7), 9, np.uint8)])).save(tmp_path / "rgba.png")  # alpha dropped
    Image.fromarray(code).quantize(256).save(tmp_path / "palette.png")
    for name in ("rgb.png", "rgba.png"):
        image = read_image(tmp_path / name)
        assert image.picture and image.rgb.dtype == np.float32 and np.array_equal(image.rgb, want)
        assert image.fov_x is None and image.shape_ids is None and image.colour_space == "srgb-linear"
        assert (image.viewing.model, image.viewing.exposure, image.viewing.white_luminance) == ("display", 0, 1)
    palette = read_image(tmp_path / "palette.png")  # a palette's colours, as RGB
    assert palette.rgb.shape == (5, 7, 3) and np.abs(palette.rgb - want).max() < 0.05
    grey16 = (np.arange(35, dtype=np.uint16).reshape(5, 7) * 1800)
    Image.fromarray(grey16).save(tmp_path / "grey16.png")
    image = read_image(tmp_path / "grey16.png")
    np.testing.assert_allclose(image.rgb, np.repeat(srgb_decode(grey16 / 65535.0)[..., None], 3, -1), atol=1e-7)
    smooth = np.dstack([*np.meshgrid(np.arange(16) * 16, np.arange(16) * 8, indexing="ij"), np.full((16, 16), 99)])
    Image.fromarray(smooth.astype(np.uint8)).save(tmp_path / "photo.jpg", quality=95, subsampling=0)
    np.testing.assert_allclose(read_image(tmp_path / "photo.jpg").rgb, srgb_decode(smooth / 255.0), atol=0.04)
    write_exr(tmp_path / "linear.exr", {"RGB": want}, attributes=ATTRS)  # an EXR is read as read_exr reads it
    exr = read_image(tmp_path / "linear.exr")
    assert not exr.picture and np.array_equal(exr.rgb, want) and exr.fov_x == pytest.approx(39.3077)


def test_bad_pictures_are_refused_naming_the_fix(tmp_path, monkeypatch):
    from PIL import Image

    Image.fromarray(np.zeros((4, 4), np.float32)).save(tmp_path / "float.tif")
    with pytest.raises(ImageError, match=r"float\.tif holds floating-point values, which are not display code "
                                         r"values; give linear images as EXR"):
        read_image(tmp_path / "float.tif")
    Image.fromarray(np.zeros((64, 64, 3), np.uint8) + 7).save(tmp_path / "whole.png")
    (tmp_path / "cut.png").write_bytes((tmp_path / "whole.png").read_bytes()[:60])
    with pytest.raises(ImageError, match=r"cut\.png is truncated or corrupt \(.*\); export it again"):
        read_image(tmp_path / "cut.png")
    (tmp_path / "notes.txt").write_text("not an image")
    with pytest.raises(ImageError, match=r"notes\.txt is neither an OpenEXR file nor a picture Pillow reads"):
        read_image(tmp_path / "notes.txt")
    with pytest.raises(ImageError, match=r"gone\.png: no such image file; check the path"):
        read_image(tmp_path / "gone.png")
    with pytest.raises(ImageError, match=r"whole\.png is a picture, not an EXR: it has no layer 'L'; drop --layer"):
        read_image(tmp_path / "whole.png", layer="L")
    with monkeypatch.context() as m:  # Pillow refuses pictures past twice its pixel limit
        m.setattr(Image, "MAX_IMAGE_PIXELS", 1000)
        with pytest.raises(ImageError, match=r"whole\.png: Image size \(4096 pixels\) exceeds limit .*; give an image "
                                             r"that large as EXR"):
            read_image(tmp_path / "whole.png")
