import cv2
import numpy as np
import pytest
import tifffile

from calharp.errors import ParameterError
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
    with pytest.raises(ParameterError, match="above the limit.*raise it with max_pixels") as e:
        read_image(p, max_pixels=1000)
    assert (e.value.parameter, e.value.value) == ("max_pixels", 1000)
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


# --- the one output writer ------------------------------------------------------------------

from calharp.io import (  # noqa: E402
    TEMP_PREFIX,
    OutputError,
    clean_stale_temps,
    protected_inputs,
    read_pixels,
    write_text_atomic,
)


def test_writer_refuses_inputs_and_folders(tmp_path):
    photo = tmp_path / "a.png"
    photo.write_bytes(b"photo")
    link = tmp_path / "link.png"
    link.symlink_to(photo)
    with protected_inputs([photo]):
        for dest in (photo, link):  # the input by any name
            with pytest.raises(OutputError, match="one of the inputs"):
                write_text_atomic(dest, "x")
    assert photo.read_bytes() == b"photo"
    write_text_atomic(photo.with_suffix(".json"), "ok")  # outside the context: allowed
    with pytest.raises(OutputError, match="is a folder"):
        write_text_atomic(tmp_path, "x")


def test_writer_writes_through_links(tmp_path):
    real = tmp_path / "data" / "r.json"
    real.parent.mkdir()
    real.write_text("old")
    link = tmp_path / "link.json"
    link.symlink_to(real)
    write_text_atomic(link, "new")
    assert link.is_symlink() and real.read_text() == "new"
    dangling = tmp_path / "dangling.json"
    dangling.symlink_to(tmp_path / "data" / "later.json")
    write_text_atomic(dangling, "created")
    assert dangling.is_symlink() and (tmp_path / "data" / "later.json").read_text() == "created"


def test_writer_fifo_is_written_not_replaced(tmp_path):
    import os
    import threading

    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    got = []
    reader = threading.Thread(target=lambda: got.append(open(fifo, "rb").read()))
    reader.start()
    write_text_atomic(fifo, "through the pipe\n")
    reader.join(10)
    assert got == [b"through the pipe\n"]
    assert fifo.is_fifo()  # not replaced by a plain file
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(TEMP_PREFIX)]


def test_writer_dash_is_stdout(capfdbinary):
    write_text_atomic("-", "to stdout\n")
    assert capfdbinary.readouterr().out == b"to stdout\n"


def test_writer_follows_umask_and_keeps_modes(tmp_path):
    import os

    old = os.umask(0o027)
    try:
        write_text_atomic(tmp_path / "new.json", "x")
        assert (tmp_path / "new.json").stat().st_mode & 0o777 == 0o640
    finally:
        os.umask(old)
    existing = tmp_path / "kept.json"
    existing.write_text("x")
    existing.chmod(0o604)
    write_text_atomic(existing, "y")
    assert existing.stat().st_mode & 0o777 == 0o604


def test_writer_model_files_follow_the_umask(tmp_path):
    """Model files were written 0600 (mkstemp); now as every other output."""
    import os

    from calharp.models import RadialModel, save_model

    old = os.umask(0o022)
    try:
        save_model(RadialModel((64, 48), k=[0.01]), tmp_path / "m.json")
    finally:
        os.umask(old)
    assert (tmp_path / "m.json").stat().st_mode & 0o777 == 0o644


def test_writer_creates_folders_and_disk_full_is_one_line(tmp_path, monkeypatch):
    write_text_atomic(tmp_path / "new" / "dir" / "r.json", "x")
    assert (tmp_path / "new" / "dir" / "r.json").read_text() == "x"

    import errno

    def full(p):
        p.write_text("partial")
        raise OSError(errno.ENOSPC, "No space left on device")

    with pytest.raises(OutputError, match="no space left on the device") as exc:
        write_atomic(tmp_path / "full.json", full)
    assert "\n" not in str(exc.value)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["new"]  # no temporary file left


def test_stale_temporaries_are_cleaned(tmp_path):
    import os
    import time

    old = tmp_path / f"{TEMP_PREFIX}123-abc-r.json"
    young = tmp_path / f"{TEMP_PREFIX}124-def-r.json"
    other = tmp_path / ".someone-elses.tmp"
    for p in (old, young, other):
        p.write_text("partial")
    t = time.time() - 7200
    os.utime(old, (t, t))
    os.utime(other, (t, t))
    write_text_atomic(tmp_path / "r.json", "x")  # a write in the folder cleans stale ones
    assert not old.exists() and young.exists() and other.exists()
    assert clean_stale_temps(tmp_path, max_age_s=0) == 1 and not young.exists()


def test_sigterm_leaves_no_temporary(tmp_path):
    """A SIGTERM during a write (the command line turns it into an exception) cleans up."""
    import subprocess
    import sys
    import textwrap

    script = textwrap.dedent(f"""
        import os, signal, time
        from calharp.cli import run_guarded
        from calharp.io import write_atomic

        def slow(p):
            p.write_text("partial")
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(5)

        raise SystemExit(run_guarded(lambda: write_atomic({str(tmp_path / 'o.json')!r}, slow),
                                     "test", False))
    """)
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 143 and "terminated" in r.stderr
    assert list(tmp_path.iterdir()) == []


# --- reading: bad files are one-line InputErrors ---------------------------------------------


@pytest.mark.parametrize("ext", [".pgm", ".ppm", ".bmp", ".webp", ".png", ".jpg", ".tif"])
def test_zero_byte_files(tmp_path, ext):
    p = tmp_path / f"empty{ext}"
    p.write_bytes(b"")
    with pytest.raises(InputError, match="empty|cannot read|not a"):
        read_image(p)


def test_device_and_fifo_inputs_are_refused(tmp_path):
    import os

    for dev in ("/dev/null", "/dev/zero"):  # read, never written: refused before any read
        with pytest.raises(InputError, match="not a regular file"):
            read_image(dev)
    fifo = tmp_path / "f.png"
    os.mkfifo(fifo)
    with pytest.raises(InputError, match="not a regular file"):
        read_pixels(fifo)


def test_decoder_errors_are_input_errors(tmp_path):
    hdr = tmp_path / "huge.hdr"  # a Radiance header declaring 50000 x 50000
    hdr.write_bytes(b"#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n-Y 50000 +X 50000\n" + b"\0" * 64)
    with pytest.raises(InputError, match="above the limit"):
        read_image(hdr)
    junk = tmp_path / "junk.webp"
    junk.write_bytes(b"RIFF\x10\x00\x00\x00WEBPVP8 " + bytes(range(200)))
    with pytest.raises(InputError):
        read_image(junk)


def test_corrupt_jpeg_is_flagged(tmp_path):
    from calharp.synth import HarpScene, Look, Strings, render

    ok, buf = cv2.imencode(".jpg", render(HarpScene(400, 300, Strings(n_strings=3),
                                                    look=Look(seed=1))).image)
    data = bytearray(buf.tobytes())
    good = tmp_path / "good.jpg"
    good.write_bytes(bytes(data))
    assert read_image(good).width == 400
    rng = np.random.default_rng(0)
    n = len(data)
    data[n // 2:n // 2 + 200] = rng.integers(0, 256, 200, dtype=np.uint8).tobytes()
    bad = tmp_path / "bad.jpg"
    bad.write_bytes(bytes(data))
    with pytest.raises(InputError, match="corrupt JPEG"):
        read_image(bad)


def test_png_with_bytes_after_iend_is_fine(tmp_path, gray8):
    p = tmp_path / "trailing.png"
    cv2.imwrite(str(p), gray8)
    p.write_bytes(p.read_bytes() + b"appended by some tool" * 10)
    assert np.array_equal(read_image(p).gray, gray8.astype(np.float32))


def test_nan_float_tiff_is_an_input_error(tmp_path):
    arr = np.full((40, 50), 100.0, np.float32)
    arr[5:10, 5:10] = np.nan
    p = tmp_path / "nan.tif"
    tifffile.imwrite(p, arr)
    with pytest.raises(InputError, match="NaN or infinite"):
        read_image(p)


@pytest.mark.parametrize("bits", [10, 12, 14])
def test_10_12_14_bit_data_in_16_bit_files_gets_the_full_range(tmp_path, bits):
    ramp = np.tile(np.linspace(0, 2**bits - 1, 64).astype(np.uint16), (8, 1))
    p = tmp_path / f"b{bits}.png"
    cv2.imwrite(str(p), ramp)
    g = read_image(p).gray
    assert g.max() == pytest.approx(255.0) and g.min() == 0.0
    # precision kept: one sensor level is 255 / (2^bits - 1) units
    assert np.allclose(g[0], ramp[0] * (255.0 / (2**bits - 1)), atol=1e-4)


@pytest.mark.parametrize("lo,hi", [(0.0, 65535.0), (0.0, 4.0), (-1000.0, -900.0),
                                   (0.0, 1.0), (0.0, 255.0)])
def test_float_images_are_normalised_by_their_range(lo, hi):
    x = np.linspace(lo, hi, 100).reshape(10, 10)
    g = as_image_data(x).gray
    assert g.dtype == np.float32
    if (lo, hi) == (0.0, 255.0):
        assert np.allclose(g, x)
    else:
        assert g.min() == pytest.approx(0.0, abs=1e-4) and g.max() == pytest.approx(255.0)
        assert np.allclose(np.diff(g.ravel()), 255.0 / 99, rtol=1e-4)  # linear, uniform


def test_no_pillow_global_side_effects(tmp_path, gray8):
    """Reading photos leaves Pillow's decompression-bomb check and truncation flag alone."""
    from PIL import Image, ImageFile

    bomb, trunc = Image.MAX_IMAGE_PIXELS, ImageFile.LOAD_TRUNCATED_IMAGES
    p = tmp_path / "a.jpg"
    cv2.imwrite(str(p), gray8)
    q = tmp_path / "b.tif"
    tifffile.imwrite(q, gray8)
    read_image(p)
    read_image(q)
    read_image(tmp_path / "a.jpg", max_pixels=10**9)
    assert (Image.MAX_IMAGE_PIXELS, ImageFile.LOAD_TRUNCATED_IMAGES) == (bomb, trunc)
    assert bomb is not None


def test_folders_include_bmp_and_webp(tmp_path, gray8):
    from calharp.io import expand_inputs

    for ext in (".bmp", ".webp", ".png"):
        cv2.imwrite(str(tmp_path / f"a{ext}"), gray8)
    (tmp_path / f"{TEMP_PREFIX}1-x-a.png").write_bytes(b"partial")
    found = [p.rsplit("/", 1)[-1] for p in expand_inputs([str(tmp_path)])]
    assert found == ["a.bmp", "a.png", "a.webp"]


def test_folders_in_natural_order(tmp_path, gray8):
    """harp2 before harp10, as a person numbers photos (and the report lists them)."""
    from calharp.io import expand_inputs, natural_key

    for name in ("harp10.png", "harp2.png", "Harp1.png", "harp1b.png", "harp01.png"):
        cv2.imwrite(str(tmp_path / name), gray8)
    found = [p.rsplit("/", 1)[-1] for p in expand_inputs([str(tmp_path)])]
    assert found == ["Harp1.png", "harp01.png", "harp1b.png", "harp2.png", "harp10.png"]
    assert sorted(["b10", "b9", "a100"], key=natural_key) == ["a100", "b9", "b10"]


# --- property-based: random and mutated image files never give an internal error -------------

from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


def _seed_files():
    rng = np.random.default_rng(3)
    g = (rng.random((24, 32)) * 255).astype(np.uint8)
    out = {}
    for ext in (".png", ".jpg", ".pgm", ".bmp", ".webp"):
        out[ext] = cv2.imencode(ext, g)[1].tobytes()
    out[".png16"] = cv2.imencode(".png", g.astype(np.uint16) * 64)[1].tobytes()
    import io as _io

    buf = _io.BytesIO()
    tifffile.imwrite(buf, g)
    out[".tif"] = buf.getvalue()
    return out


SEEDS = _seed_files()
FIXTURE = [HealthCheck.function_scoped_fixture]


def _read_or_input_error(path):
    try:
        im = read_image(path, max_pixels=10**6)
    except InputError as exc:
        assert "\n" not in str(exc).strip()
        return
    assert im.gray.dtype == np.float32 and np.all(np.isfinite(im.gray))


@settings(max_examples=120, deadline=None, suppress_health_check=FIXTURE)
@given(kind=st.sampled_from(sorted(SEEDS)),
       ops=st.lists(st.tuples(st.integers(0, 10**6), st.integers(0, 2), st.integers(0, 255)),
                    min_size=1, max_size=6))
def test_mutated_image_headers_never_internal_error(tmp_path, kind, ops):
    b = bytearray(SEEDS[kind])
    for pos, op, val in ops:
        i = pos % min(len(b), 64 if pos % 2 else len(b))  # half of the edits in the header
        if op == 0:
            b[i] = val
        elif op == 1:
            del b[i:i + 1 + val % 16]
        else:
            b[i:i] = bytes([val]) * (1 + val % 4)
    p = tmp_path / f"m{'.png' if kind == '.png16' else kind}"
    p.write_bytes(bytes(b))
    _read_or_input_error(p)


@settings(max_examples=60, deadline=None, suppress_health_check=FIXTURE)
@given(data=st.binary(max_size=300),
       ext=st.sampled_from([".png", ".jpg", ".tif", ".pgm", ".bmp", ".webp", ".hdr", ".dng"]))
def test_random_bytes_never_internal_error(tmp_path, data, ext):
    p = tmp_path / f"r{ext}"
    p.write_bytes(data)
    _read_or_input_error(p)


def test_12_bit_and_float_harps_are_measured_like_8_bit():
    """12-bit data in 16-bit files and floats in 0..4 or offset by -1000 gave "0 LSD segments"."""
    from calharp import measure_image
    from calharp.synth import HarpScene, Look, Strings, render

    harp = render(HarpScene(480, 360, Strings(n_strings=4),
                            look=Look(noise=0.5, bit_depth=16, seed=2)))
    ref = measure_image(harp.image)
    assert len(ref.lines) == 8
    twelve = (harp.image >> 4).astype(np.uint16)  # a 12-bit sensor's values in a 16-bit file
    as_float = harp.image.astype(np.float64) / 65535.0
    for img in (twelve, as_float * 4.0, as_float * 100.0 - 1000.0, as_float * 65535.0):
        r = measure_image(img)
        assert len(r.lines) == 8
        assert r.summary.mean_line_rms_px == pytest.approx(ref.summary.mean_line_rms_px,
                                                           abs=0.01)


@pytest.mark.parametrize("opts", [{}, {"progressive": True}, {"quality": 20, "subsampling": 0},
                                  {"exif": b"Exif\x00\x00MM\x00*\x00\x00\x00\x08\x00\x00"}])
def test_jpeg_size_from_frame_header_matches_pillow(tmp_path, opts):
    import io as _io

    from PIL import Image

    from calharp.io import _jpeg_size

    rng = np.random.default_rng(0)
    for w, h in ((37, 53), (640, 480), (1, 9)):
        buf = _io.BytesIO()
        Image.fromarray(rng.integers(0, 255, (h, w), dtype=np.uint8)).save(buf, "JPEG", **opts)
        assert _jpeg_size(buf.getvalue()) == (w, h)
    assert _jpeg_size(b"\xff\xd8\xff\xda\x00\x02") is None      # scan before any frame
    assert _jpeg_size(b"\xff\xd8\x00\x00") is None              # not a marker
