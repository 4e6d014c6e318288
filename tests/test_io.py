import cv2
import numpy as np
import pytest
import tifffile

from calharp.io import InputError, as_image_data, read_image, write_atomic, write_json_atomic


@pytest.fixture()
def gray8():
    rng = np.random.default_rng(0)
    return (rng.random((60, 80)) * 255).astype(np.uint8)


@pytest.mark.parametrize("ext", [".png", ".pgm", ".tif"])
def test_lossless_8_and_16_bit(tmp_path, gray8, ext):
    g16 = gray8.astype(np.uint16) * 257 + 3
    for arr in (gray8, g16):
        p = tmp_path / f"im{arr.dtype}{ext}"
        if ext == ".tif":
            tifffile.imwrite(p, arr)
        else:
            cv2.imwrite(str(p), arr)
        im = read_image(p)
        assert im.gray.dtype == np.float32
        scale = 255.0 / 65535.0 if arr.dtype == np.uint16 else 1.0
        assert np.allclose(im.gray, arr * scale, atol=1e-4)
        assert im.bit_depth == (16 if arr.dtype == np.uint16 else 8)


def test_16_bit_keeps_precision(tmp_path):
    ramp = np.tile(np.arange(60000, 60100, dtype=np.uint16), (20, 1))
    p = tmp_path / "ramp.png"
    cv2.imwrite(str(p), ramp)
    g = read_image(p).gray
    # steps of one 16-bit level survive (they would vanish in 8 bits)
    assert np.allclose(np.diff(g[0]), 255 / 65535, atol=2e-5)  # float32 ulp at 233


def test_colour_luminance_and_channels(tmp_path):
    rgb = np.zeros((10, 12, 3), np.uint8)
    rgb[..., 0], rgb[..., 1], rgb[..., 2] = 100, 50, 200
    p = tmp_path / "c.png"
    cv2.imwrite(str(p), rgb[..., ::-1])  # OpenCV writes BGR
    assert read_image(p, channel="r").gray[0, 0] == 100
    assert read_image(p, channel="g").gray[0, 0] == 50
    assert read_image(p, channel="b").gray[0, 0] == 200
    lum = 0.2126 * 100 + 0.7152 * 50 + 0.0722 * 200
    assert read_image(p).gray[0, 0] == pytest.approx(lum, abs=1e-3)
    gray_p = tmp_path / "g.png"
    cv2.imwrite(str(gray_p), rgb[..., 0])
    with pytest.raises(InputError, match="image is gray"):
        read_image(gray_p, channel="r")


def test_jpeg(tmp_path, gray8):
    p = tmp_path / "a.jpg"
    cv2.imwrite(str(p), gray8)
    assert read_image(p).gray.shape == (60, 80)


@pytest.mark.parametrize("ext,match", [(".png", "truncated PNG"), (".jpg", "truncated JPEG"),
                                       (".pgm", "truncated or corrupt PNM"),
                                       (".tif", "cannot read TIFF")])
def test_truncated_files(tmp_path, gray8, ext, match):
    p = tmp_path / f"full{ext}"
    if ext == ".tif":
        tifffile.imwrite(p, gray8)
    else:
        cv2.imwrite(str(p), gray8)
    data = p.read_bytes()
    t = tmp_path / f"trunc{ext}"
    t.write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError, match=match) as exc:
        read_image(t)
    assert str(t) in str(exc.value)


def test_not_an_image_and_missing(tmp_path):
    p = tmp_path / "notes.png"
    p.write_text("hello")
    with pytest.raises(InputError, match="not a PNG"):
        read_image(p)
    q = tmp_path / "notes.bmpx"
    q.write_text("hello")
    with pytest.raises(InputError, match="not a readable image"):
        read_image(q)
    with pytest.raises(InputError, match="no such file"):
        read_image(tmp_path / "nothere.png")
    with pytest.raises(InputError, match="a folder with no photo"):
        read_image(tmp_path)


def test_pixel_limit(tmp_path, gray8):
    p = tmp_path / "a.png"
    cv2.imwrite(str(p), gray8)
    with pytest.raises(InputError, match="above the limit.*--max-pixels"):
        read_image(p, max_pixels=1000)
    assert read_image(p, max_pixels=4800).width == 80
    with pytest.raises(InputError, match="above the limit"):
        as_image_data(gray8, max_pixels=100)


def test_raw_needs_rawpy_or_reads(tmp_path):
    p = tmp_path / "x.dng"
    p.write_bytes(b"not a raw file")
    with pytest.raises(InputError, match="RAW"):
        read_image(p)


def test_raw_green_plane_geometry(monkeypatch, tmp_path):
    """The two greens of each RGGB cell average to the cell centre: x_sensor = 2 x + 0.5."""
    rawpy = pytest.importorskip("rawpy")

    class FakeRaw:
        def __init__(self):
            yy, xx = np.mgrid[0:8, 0:10]
            self.raw_image_visible = (100 + xx + 10 * yy).astype(np.uint16)
            self.raw_colors_visible = np.array([[0, 1], [3, 2]])[yy % 2, xx % 2]
            self.color_desc = b"RGBG"
            self.black_level_per_channel = [0, 0, 0, 0]
            self.white_level = 255

        def __enter__(self):
            return self

        def __exit__(self, *a):
            return False

    monkeypatch.setattr(rawpy, "imread", lambda path: FakeRaw())
    p = tmp_path / "x.dng"
    p.write_bytes(b"x")
    im = read_image(p)
    assert im.gray.shape == (4, 5) and (im.width, im.height) == (10, 8)
    assert (im.scale, im.offset) == (2.0, 0.5)
    # green sites (0,1) and (1,0) of cell (0,0): values 101 and 110 -> mean at (0.5, 0.5)
    assert im.gray[0, 0] == pytest.approx((101 + 110) / 2)
    # a linear ramp sampled at the cell centre x = 2 * col + 0.5
    assert im.gray[1, 2] == pytest.approx(100 + (2 * 2 + 0.5) + 10 * (2 * 1 + 0.5))


def test_write_atomic_leaves_nothing_on_failure(tmp_path):
    dest = tmp_path / "out.json"
    write_json_atomic(dest, {"a": 1})
    assert dest.read_text().strip().startswith("{")

    def boom(p):
        p.write_text("partial")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError):
        write_atomic(dest, boom)
    assert '"a": 1' in dest.read_text()  # the old file is untouched
    assert sorted(x.name for x in tmp_path.iterdir()) == ["out.json"]
