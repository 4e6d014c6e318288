"""What a fresh ``calharp measure`` process loads, and the small numpy replacements of the scipy
calls that used to be on the measurement path (each checked against scipy itself)."""

import subprocess
import sys

import numpy as np
import pytest
from scipy.ndimage import median_filter
from scipy.spatial import cKDTree

from calharp.lines import _nearest
from calharp.strings import pairs_within
from calharp.trace import running_median

_CHILD = r"""
import sys
from calharp.cli import build_parser
import calharp.cli.measure, calharp.cli.options, calharp.batch, calharp.parallel
import calharp.models.base
from calharp.pipeline import measure_image
measure_image(sys.argv[1])
heavy = sorted(m for m in sys.modules
               if m.split(".")[0] in ("scipy", "matplotlib", "PIL", "tifffile", "numba"))
print(" ".join(heavy))
"""


@pytest.mark.slow
def test_a_measurement_imports_no_scipy_nor_matplotlib(harp_photo):
    out = subprocess.run([sys.executable, "-c", _CHILD, str(harp_photo)], capture_output=True,
                         text=True, check=True).stdout.strip()
    assert out == ""


_CLI_CHILD = r"""
import atexit, runpy, sys
def loaded():
    heavy = sorted(m for m in sys.modules if m.split(".")[0] in ("scipy", "matplotlib", "PIL")
                   or m in ("numpy.ma", "json", "csv") or m.startswith((
                       "numpy.polynomial", "numpy.ma.", "calharp.models", "calharp.fit")))
    sys.__stdout__.write("LOADED " + " ".join(heavy) + "\n")
atexit.register(loaded)
sys.argv = ["calharp", *sys.argv[1:]]
runpy.run_module("calharp", run_name="__main__", alter_sys=True)
"""


@pytest.mark.parametrize("ext", [".png", ".pgm"])
def test_calharp_measure_loads_no_model_nor_numpy_polynomial(harp_photo, tmp_path, ext):
    """The command as a user runs it: no distortion model's modules without --model, no
    numpy.polynomial (its fits are done in place), no numpy.ma (np.median and np.percentile
    import it: calharp._stats has them), no scipy, no matplotlib without --plot, no Pillow for
    a PNG or a PGM (their sizes are read from their headers by hand), no json nor csv when
    only the table is printed."""
    import cv2

    photo = tmp_path / f"harp{ext}"
    cv2.imwrite(str(photo), cv2.imread(str(harp_photo), cv2.IMREAD_GRAYSCALE))
    out = subprocess.run([sys.executable, "-c", _CLI_CHILD, "measure", str(photo), "-q"],
                         capture_output=True, text=True, check=True).stdout
    assert [ln for ln in out.splitlines() if ln.startswith("LOADED")] == ["LOADED "]


@pytest.mark.parametrize("header", [b"P5\n640 480\n255\n",
                                    b"P5\n# by a scanner\n# 2\n 64\t48 255\n",
                                    b"P6 7\n5\n65535\n", b"P2\n3 2\n255\n"])
def test_pnm_size_from_its_header_equals_pillows(tmp_path, header):
    from PIL import Image

    from calharp.io import _pnm_size

    w, h = _pnm_size(header)
    magic = header[:2]
    per = {b"P2": 0, b"P5": 1, b"P6": 3}[magic] * (2 if b"65535" in header else 1)
    body = b" ".join([b"0"] * (w * h)) + b"\n" if magic == b"P2" else bytes(w * h * per)
    f = tmp_path / "x.pnm"
    f.write_bytes(header + body)
    with Image.open(f) as im:
        assert im.size == (w, h)
    assert _pnm_size(b"P5\n# no size") is None


@pytest.mark.parametrize("dtype", [np.float64, np.float32, np.int64, np.uint8])
def test_median_and_percentile_equal_numpys_to_the_bit(dtype):
    from calharp._stats import median, percentile

    rng = np.random.default_rng(4)

    def same(a, b):
        return (np.array_equal(a, b, equal_nan=True) and type(a) is type(b)
                and np.asarray(a).dtype == np.asarray(b).dtype and np.shape(a) == np.shape(b))

    for shape in [(1,), (2,), (7,), (8,), (1000,), (4, 6), (7, 3), (64, 25)]:
        for with_nan in (False, True):
            x = (rng.normal(50, 20, shape) if np.dtype(dtype).kind == "f"
                 else rng.integers(0, 100, shape)).astype(dtype)
            if with_nan:
                if x.dtype.kind != "f" or x.size < 3:
                    continue
                x.flat[x.size // 3] = np.nan
            for axis in [None, *range(x.ndim)]:
                assert same(median(x, axis=axis), np.median(x, axis=axis)), (shape, axis)
                if x.dtype.kind == "f" and (axis is None or x.ndim == 2):
                    for q in (0, 0.5, 33.3, 50, 90, 95, 99.5, 100):
                        assert same(percentile(x, q, axis=axis),
                                    np.percentile(x, q, axis=axis)), (shape, axis, q)
    # a vector's shortcut: its sign of zero and its NaN as numpy's, along axis -1 too
    for x in (np.full(5, -0.0), np.full(6, -0.0), np.array([-0.0, np.nan, 1.0]),
              np.array([3.0, -1.0, np.inf, 2.0])):
        x = x.astype(dtype) if np.dtype(dtype).kind == "f" else x
        for axis in (None, 0, -1):
            m, ref = median(x, axis=axis), np.median(x, axis=axis)
            assert same(m, ref) and np.signbit(m) == np.signbit(ref), (x, axis)


_BLAS_CHILD = r"""
import atexit, runpy, sys
def threads():
    from calharp.fit._lsq import _openblas_pairs
    sys.__stdout__.write("BLAS " + " ".join(str(int(g())) for g, _ in _openblas_pairs()) + "\n")
atexit.register(threads)
sys.argv = ["calharp", *sys.argv[1:]]
runpy.run_module("calharp", run_name="__main__", alter_sys=True)
"""


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="OpenBLAS found via /proc")
def test_the_command_line_measures_with_one_blas_thread_unless_told(harp_photo, tmp_path):
    import os

    from calharp.fit._lsq import _openblas_pairs

    if not _openblas_pairs():
        pytest.skip("numpy's BLAS is not an OpenBLAS")
    env = {k: v for k, v in os.environ.items()
           if k not in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS")}
    photo = tmp_path / "icon.png"
    import cv2

    cv2.imwrite(str(photo), cv2.resize(cv2.imread(str(harp_photo)), (480, 300)))

    def blas(extra):
        out = subprocess.run([sys.executable, "-c", _BLAS_CHILD, "measure", str(photo), "-q"],
                             capture_output=True, text=True, env={**env, **extra}).stdout
        return [ln.split()[1:] for ln in out.splitlines() if ln.startswith("BLAS")][0]

    assert set(blas({})) == {"1"}
    assert set(blas({"OPENBLAS_NUM_THREADS": "2"})) == {"2"}


def test_chebyshev_fit_equals_numpys_to_the_bit():
    from calharp.lines import _chebyshev_fit

    rng = np.random.default_rng(2)
    for n, deg in [(12, 1), (40, 4), (400, 5), (37, 0), (25, 2)]:
        x = np.sort(rng.uniform(-1, 1, n))
        y = np.sin(3 * x) + rng.normal(0, 0.1, n)
        want = np.polynomial.chebyshev.chebval(x, np.polynomial.chebyshev.chebfit(x, y, deg))
        assert np.array_equal(_chebyshev_fit(x, y, deg), want)


def test_poly_basis_equals_the_one_of_numpys_legendre_basis_to_the_bit():
    from calharp.straightness import _poly_basis

    for n, deg in [(5, 1), (60, 1), (60, 3), (301, 5)]:
        u = np.linspace(-1.0, 1.0, n) ** 3
        q, _ = np.linalg.qr(np.polynomial.legendre.legvander(u, deg))
        assert np.array_equal(_poly_basis(u, deg), q)


@pytest.mark.parametrize("n", [1, 2, 7, 8, 33, 200, 201])
def test_running_median_equals_scipys_median_filter(n):
    rng = np.random.default_rng(n)
    x = rng.normal(size=n)
    x[::5] = x[0]  # ties
    for size in sorted({1, 2, 3, 4, 8, 9, 33, 41, n}):
        if size <= n:
            assert np.array_equal(running_median(x, size),
                                  median_filter(x, size=size, mode="nearest"))


@pytest.mark.parametrize("n", [2, 3, 7, 100, 1101])
def test_the_bar_fits_running_median_and_row_means_equal_scipy_and_numpy(n):
    # calharp.profiles' own: the sheet's level along a string (odd windows, ends repeated)
    # and the means of a row's few sheet pixels, to the bit
    from calharp.profiles import _row_mean, _running_median

    rng = np.random.default_rng(n)
    v = rng.normal(100.0, 30.0, n)
    v[::4] = v[1]  # ties
    for size in (1, 3, 7, 15):
        assert np.array_equal(_running_median(v, size),
                              median_filter(v, size=size, mode="nearest")), size
    a = rng.normal(100.0, 30.0, (n, 9)) * rng.uniform(0.0, 10.0, (n, 1))
    for cols in (np.s_[:, :3], np.s_[:, -3:], np.s_[:, 2:4]):
        assert np.array_equal(_row_mean(a[cols]), a[cols].mean(axis=1))
    f = np.asfortranarray(a)
    assert np.array_equal(_row_mean(f[:, :3]), f[:, np.arange(9) < 3].mean(axis=1))


@pytest.mark.parametrize("n, m, r", [(50, 60, 30.0), (3000, 2000, 80.0), (200, 300, 5000.0),
                                     (1, 1, 1.0), (500, 10, 0.5), (0, 5, 1.0)])
def test_pairs_within_equal_a_kd_trees(n, m, r):
    rng = np.random.default_rng(m)
    a = rng.uniform(-100, 4000, (n, 2))
    b = rng.uniform(0, 4000, (m, 2))
    k = min(5, n, m)
    b[:k] = a[:k] + 0.3  # close pairs
    got = list(zip(*(x.tolist() for x in pairs_within(a, b, r)), strict=True))
    ref = []
    if n:
        d = cKDTree(a).sparse_distance_matrix(cKDTree(b), r, output_type="ndarray")
        ref = sorted(zip(d["i"].tolist(), d["j"].tolist(), strict=True))
    assert got == ref


def test_nearest_equals_a_kd_trees_query():
    rng = np.random.default_rng(3)
    p = rng.uniform(0, 100, (2000, 2))
    q = rng.uniform(-20, 120, (40, 2))
    q[0] = p[7] + [3.0, 4.0]  # at distance 5 from its nearest: the bound is strict
    tree = cKDTree(p)
    for bound in (1.0, 5.0, 30.0):
        d_ref, i_ref = tree.query(q, distance_upper_bound=bound)
        d, i = _nearest(q, p, bound)
        assert np.array_equal(d, d_ref)
        assert np.array_equal(i, i_ref)


def test_nearest_within_its_window_equals_the_search_of_all_points():
    # _nearest looks only at the points within the bound along one axis: the same distances
    # and indices (of equally near points, the first) as over all points, on lines along x
    # and along y, with repeated points (ties) and points at the bound
    rng = np.random.default_rng(5)
    for trial in range(40):
        t = np.sort(rng.uniform(0.0, 2500.0, 2000))
        p = np.column_stack([t, 300.0 + 0.002 * (t - 1200.0) ** 2 / 100 + rng.normal(0, 0.5,
                                                                                   len(t))])
        p[::7] = p[3::7][: len(p[::7])] if trial % 2 else p[::7]   # repeated points: ties
        if trial % 3 == 0:
            p = p[:, ::-1].copy()   # a line along y
        p = p[rng.permutation(len(p))] if trial % 4 == 1 else p
        q = p[rng.integers(0, len(p), 41)] + rng.normal(0.0, 30.0, (41, 2))
        q[0] = p[11] + [60.0, 80.0]  # at 100 from p[11]
        # equally near points on either side along the axis, the first one further along
        q[1] = p[20] + [50.0, 50.0]
        p[5], p[9] = q[1] + [3.0, 4.0], q[1] + [-3.0, 4.0]
        for bound in (5.0, 63.0, 100.0, 126.0):
            d2 = (q[:, 0:1] - p[:, 0]) ** 2 + (q[:, 1:2] - p[:, 1]) ** 2
            nn = np.argmin(d2, axis=1)
            dist = np.sqrt(d2[np.arange(len(q)), nn])
            far = ~(dist < bound)
            d, i = _nearest(q, p, bound)
            assert np.array_equal(d, np.where(far, np.inf, dist))
            assert np.array_equal(i, np.where(far, len(p), nn))


@pytest.mark.parametrize("dtype, top", [(np.uint8, 256), (np.uint16, 65536)])
def test_luminance_tables_equal_the_products_and_sums_of_float32(dtype, top):
    from calharp.io import _LUMA, _luminance

    rng = np.random.default_rng(top)
    w = _LUMA.astype(np.float32)
    for shape in [(1, 1, 3), (7, 5, 3), (120, 161, 3), (3, 1, 3)]:
        rgb = rng.integers(0, top, shape, dtype=dtype)
        for view in (rgb, rgb[..., ::-1], rgb[:, ::2]):  # the decoder's BGR flipped; strided
            f = view.astype(np.float32)
            out = _luminance(view, np.float32)
            assert out.dtype == np.float32
            assert np.array_equal(out, (f[..., 0] * w[0] + f[..., 1] * w[1]) + f[..., 2] * w[2])
            if shape[0] * shape[1] > 1:  # what numpy's contraction gave before (not on 1 pixel)
                assert np.array_equal(out, np.tensordot(f, w, axes=([2], [0])))


def test_bilinear_equals_scipys_map_coordinates():
    from scipy.ndimage import map_coordinates

    from calharp.lines import bilinear

    rng = np.random.default_rng(0)
    img = rng.uniform(0, 255, (60, 81)).astype(np.float32)
    x, y = rng.uniform(-5, 86, 4000), rng.uniform(-5, 65, 4000)
    x[:50], y[50:100] = np.round(x[:50]), np.round(y[50:100])  # on pixel centres, off the edge
    ref = map_coordinates(img, [y, x], order=1, mode="nearest")
    got = bilinear(img, x, y)
    assert got.dtype == ref.dtype
    assert np.array_equal(got, ref)


@pytest.mark.parametrize("shape", [(8, 101), (64, 1001), (20, 333)])
def test_gradient_norms_do_not_depend_on_where_memory_falls(shape):
    from calharp.edges import _gradient

    rng = np.random.default_rng(1)
    blurred = rng.normal(0, 20, shape).astype(np.float32)
    first = _gradient(blurred)[2]
    for k in range(40):
        junk = np.empty(int(rng.integers(1, 4096)), dtype=np.uint8)  # moves the next allocation
        assert np.array_equal(_gradient(blurred)[2], first), k
        del junk


def test_the_plot_reads_a_jpeg_reduced_to_its_picture(tmp_path):
    import cv2

    from calharp.io import read_image
    from calharp.plot import display_scale, shown_plane

    rng = np.random.default_rng(2)
    h, w = 1200, 4000
    photo = np.clip(120 + np.linspace(0, 80, w)[None, :] + rng.normal(0, 2, (h, w)), 0, 255)
    rgb = np.stack([photo, photo * 0.9, photo * 0.8], axis=2).astype(np.uint8)
    jpg, png = tmp_path / "p.jpg", tmp_path / "p.png"
    cv2.imwrite(str(jpg), rgb, [cv2.IMWRITE_JPEG_QUALITY, 95])
    cv2.imwrite(str(png), rgb[:300, :1000])
    # shown at 2000 px: decoded at half size; at 800 px: a quarter (never below the picture)
    for max_size, k in ((2000, 2), (800, 4), (4000, 1)):
        plane = shown_plane(jpg, w, h, max_size=max_size)
        assert plane.shape == (h // k, w // k)
        assert max(plane.shape) >= max(w, h) * display_scale(w, h, max_size, 640)
        full = cv2.resize(read_image(jpg).gray, (w // k, h // k), interpolation=cv2.INTER_AREA)
        assert np.abs(plane.astype(float) - full).mean() < 3.0  # luma against luminance
    g = shown_plane(jpg, w, h, channel="g")
    assert g.shape == (h // 2, w // 2) and abs(float(g.mean()) - 0.9 * photo.mean()) < 2
    assert np.array_equal(shown_plane(png, 1000, 300), read_image(png).gray)


def test_batches_go_to_both_cores_by_default_only_when_that_pays(tmp_path, monkeypatch):
    import os

    import cv2

    from calharp import parallel

    big = [tmp_path / f"big{i}.png" for i in range(2)]
    small = [tmp_path / f"small{i}.jpg" for i in range(6)]
    for p in big:
        cv2.imwrite(str(p), np.zeros((2000, 2100), np.uint8))  # 4.2 Mpx each
    for p in small:
        cv2.imwrite(str(p), np.zeros((600, 800), np.uint8))
    other = tmp_path / "x.tif"
    other.write_bytes(b"II*\0")
    monkeypatch.setattr(parallel, "usable_cpus", lambda: 2)
    monkeypatch.setattr(os, "getloadavg", lambda: (0.3, 0.3, 0.3))
    assert parallel._pixels(big[0]) == 2000 * 2100 and parallel._pixels(small[0]) == 480000
    assert parallel._pixels(other) == 0 and parallel._pixels(tmp_path / "none.png") == 0
    assert parallel.auto_jobs(big) == 2
    assert parallel.auto_jobs(big[:1]) == 1  # one photo
    assert parallel.auto_jobs(small) == 1  # 2.9 Mpx in all: the pool's start would not pay
    assert parallel.auto_jobs([*small, other]) == 1
    monkeypatch.setattr(os, "getloadavg", lambda: (3.0, 3.0, 3.0))
    assert parallel.auto_jobs(big) == 1  # the CPUs are busy
    monkeypatch.setattr(parallel, "usable_cpus", lambda: 1)
    monkeypatch.setattr(os, "getloadavg", lambda: (0.0, 0.0, 0.0))
    assert parallel.auto_jobs(big) == 1


@pytest.mark.parametrize("n, t, m", [(50, 30.0, 1), (1100, 30.0, 1), (5000, 30.0, 1),
                                     (800, 10.0, 2), (300, 60.0, 1), (40, 1.5, 1)])
def test_smoothing_covariance_from_the_band_equals_the_dense_product(n, t, m):
    from calharp.straightness import (
        KERNEL_TRUNCATE,
        _resample_uniform,
        gaussian_sigma,
        smoothing_covariance,
    )

    rng = np.random.default_rng(n)
    pts = np.column_stack([np.arange(n) + rng.normal(0, 0.1, n), rng.normal(0, 0.3, n)])
    spacing = float(np.mean(np.hypot(*np.diff(pts, axis=0).T)))
    k = len(_resample_uniform(pts, spacing / m))
    sigma, step = gaussian_sigma(t) * m, max(1, round(m * t))
    idx = np.arange(((k - 1) % step) // 2, k, step)
    d = np.arange(k)[None, :] - idx[:, None]
    w = np.where(np.abs(d) > np.ceil(KERNEL_TRUNCATE * sigma), 0.0, np.exp(-0.5 * (d / sigma) ** 2))
    w /= w.sum(axis=1, keepdims=True)
    np.testing.assert_allclose(smoothing_covariance(pts, t=t, m=m), w @ w.T, rtol=0, atol=1e-15)


_FAULTS_CHILD = r"""
import resource, sys
import numpy as np
if sys.argv[1] == "reuse":
    from calharp._memory import reuse_freed_memory
    assert reuse_freed_memory()
z = np.ones((16296, 9))  # the size of the bar fit's temporaries on a 2 Mpx photo (1.2 MB)
def step():
    a = z * 2.0
    b = a * z
    return float((b + a)[0, 0])
step()
r0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(20):
    step()
print((resource.getrusage(resource.RUSAGE_SELF).ru_minflt - r0) / 20)
"""


_PREFAULT_CHILD = r"""
import resource, sys
import calharp._memory as mem
assert mem.reuse_freed_memory()
if sys.argv[1] == "prefault":
    mem.other_cpu_free = lambda: True  # whatever the machine's load (tested below)
    mem.prefault_heap().join()
import numpy as np
r0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
# a measurement's first arrays: 25 of 1.2 MB alive at once (30 MB of fresh heap)
keep = [np.ones((16296, 9)) for _ in range(25)]
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - r0)
"""


def test_the_heap_is_touched_ahead_on_the_other_core():
    # a fresh process maps each page of its first arrays one fault at a time: prefault_heap
    # takes them in a thread at start-up and gives the memory back to the allocator
    import platform

    if platform.libc_ver()[0] != "glibc":
        pytest.skip("glibc's allocator only")

    def faults(mode):
        return int(subprocess.run([sys.executable, "-c", _PREFAULT_CHILD, mode],
                                  capture_output=True, text=True, check=True).stdout.split()[-1])

    plain = faults("plain")
    if plain < 1000:  # 7300 with 4 kB pages
        pytest.skip(f"the kernel maps these pages in bulk here ({plain} faults: huge pages)")
    assert faults("prefault") < 0.05 * plain


@pytest.mark.parametrize(("words", "here"), [
    (["measure", "a.png"], True), (["calibrate", "a.png", "-o", "m.json"], True),
    (["measure", "a.png", "-j", "1"], True), (["measure", "a.png", "--jobs=1"], True),
    (["measure", "d/", "-j", "2"], False), (["measure", "d/", "-j2"], False),
    (["measure", "d/", "--jobs", "0"], False), (["measure", "d/", "--jobs=4"], False),
    (["measure", "d/", "--scheduler", "tcp://h:8786"], False),
    (["measure", "d/", "--scheduler=tcp://h:8786"], False),
    (["measure", "--", "-j2"], True), (["export", "--model", "m.json"], False),
    (["synth", "a.png"], False), ([], False)])
def test_the_heap_is_touched_ahead_only_where_photos_are_measured(words, here):
    from calharp.cli import measures_here

    assert measures_here(words) is here


@pytest.mark.parametrize(("cpus", "load", "free"),
                         [(2, 0.9, True), (2, 1.6, False), (1, 0.0, False), (4, 3.4, True)])
def test_the_heap_is_touched_ahead_only_when_a_cpu_is_free(monkeypatch, cpus, load, free):
    import os

    from calharp import _memory

    monkeypatch.setattr(_memory, "usable_cpus", lambda: cpus)
    monkeypatch.setattr(os, "getloadavg", lambda: (load, load, load))
    assert _memory.other_cpu_free() is free
    if not free:
        assert _memory.prefault_heap() is None


def test_freed_arrays_memory_reused_without_page_faults():
    # glibc maps each array over its mmap threshold afresh and returns it when freed, so
    # every temporary pays a page fault per 4 kB page; calharp._memory keeps them on the heap
    import platform

    if platform.libc_ver()[0] != "glibc":
        pytest.skip("glibc's allocator only")

    def faults(mode):
        out = subprocess.run([sys.executable, "-c", _FAULTS_CHILD, mode], capture_output=True,
                             text=True, check=True).stdout
        return float(out.split()[-1])

    plain = faults("plain")
    if plain < 100:
        pytest.skip(f"this allocator reuses such arrays already ({plain:.0f} faults a step)")
    assert faults("reuse") < 0.05 * plain


_EXIT_CHILD = r"""
import atexit, pathlib, sys, tempfile, threading, time
out = pathlib.Path(sys.argv[1])
if sys.argv[2] == "library":
    import numpy  # noqa: F401  (not a fresh command-line process: Python's own exit)


class Finalised:
    def __del__(self):
        (out / "finalised").write_text("1")


keep = Finalised()
atexit.register(lambda: (out / "atexit").write_text("1"))
scratch = tempfile.TemporaryDirectory(dir=out)  # removed by its finaliser at exit
(pathlib.Path(scratch.name) / "f").write_text("1")


def late():
    time.sleep(0.3)
    (out / "thread").write_text("1")


threading.Thread(target=late).start()
sys.argv = ["calharp", *sys.argv[3:]]
from calharp.cli import entry
entry()
"""


@pytest.mark.parametrize("how", ["program", "library"])
def test_the_program_ends_without_finalising_once_its_work_is_safe(harp_photo, tmp_path, how):
    """A fresh ``calharp`` process skips the interpreter's finalisation (an object freed by it
    would write "finalised") but waits for its threads, runs the atexit functions (temporary
    folders removed), flushes a long standard output whole and keeps the exit status; where
    numpy was imported first, Python's own exit runs as before."""
    out = tmp_path / how
    out.mkdir()
    r = subprocess.run([sys.executable, "-c", _EXIT_CHILD, str(out), how, "measure",
                        str(harp_photo), "--json", "-", "--raw-points"], capture_output=True,
                       text=True)
    assert r.returncode == 0, r.stderr
    assert (out / "atexit").exists() and (out / "thread").exists()
    assert [p.name for p in out.iterdir() if p.is_dir()] == []  # the temporary folder
    assert (out / "finalised").exists() == (how == "library")
    import json

    doc = json.loads(r.stdout)  # 1.7 MB through a pipe, whole
    assert len(doc["images"][0]["lines"]) > 10
    bad = subprocess.run([sys.executable, "-c", _EXIT_CHILD, str(out), how, "measure",
                          str(tmp_path / "absent.png")], capture_output=True, text=True)
    assert bad.returncode == 1 and "absent.png" in bad.stderr


def _twins(**kw):
    """The same class made by dataclasses.dataclass and by calharp._record.record."""
    import dataclasses

    from calharp._record import record

    def body():
        class Rec:
            """A record."""
            a: int
            b: object = None
            c: list = dataclasses.field(default_factory=list, repr=False, hash=False)
            d: float = dataclasses.field(default=0.5, compare=False)
            e: str = dataclasses.field(default="e", hash=False)
        return Rec
    return dataclasses.dataclass(**kw)(body()), record(**kw)(body())


@pytest.mark.parametrize("kw", [{}, {"frozen": True}, {"eq": False}, {"frozen": True, "eq": False}])
def test_records_repr_compare_and_hash_as_dataclasses_do(kw):
    import dataclasses
    import threading

    dc, rc = _twins(**kw)
    assert dataclasses.is_dataclass(rc) and rc.__match_args__ == dc.__match_args__
    assert [f.name for f in dataclasses.fields(rc)] == [f.name for f in dataclasses.fields(dc)]
    args = [(1,), (1, "x", [2], 0.25, "f"), (2, 3.0), (1, None, [9], 7.0)]
    for a in args:
        d, r = dc(*a), rc(*a)
        assert repr(r) == repr(d).replace(dc.__qualname__, rc.__qualname__)
        assert dataclasses.asdict(r) == dataclasses.asdict(d)
        assert dataclasses.replace(r, a=5).a == 5
        for b in args:
            assert (r == rc(*b)) == (d == dc(*b))
            assert (r != rc(*b)) == (d != dc(*b))
        assert (r == a) is False and r.__eq__(a) is d.__eq__(a)
        if dc.__hash__ is None:
            assert rc.__hash__ is None
        elif kw.get("eq", True):
            assert hash(r) == hash(d) == hash((a[0], a[1] if len(a) > 1 else None))
        else:
            assert hash(r) == object.__hash__(r)
    if kw.get("frozen"):
        # what may be assigned and deleted, on the class and on a plain subclass of it:
        # the same as on the frozen dataclass, with the same messages
        def outcome(obj, act):
            try:
                act(obj)
            except dataclasses.FrozenInstanceError as e:
                return str(e)
            return vars(obj).get("z", "deleted")

        acts = [lambda o: setattr(o, "a", 2), lambda o: setattr(o, "z", 3),
                lambda o: delattr(o, "a"), lambda o: delattr(o, "b"),
                lambda o: (object.__setattr__(o, "z", 4), setattr(o, "z", 5))]
        for d_cls, r_cls in ((dc, rc), (type("Sub", (dc,), {}), type("Sub", (rc,), {}))):
            got = [outcome(r_cls(1), act) for act in acts]
            assert got == [outcome(d_cls(1), act) for act in acts]
            assert "cannot assign to field 'a'" in got
        r = rc(1, "x")
        object.__setattr__(r, "b", "y")  # as a __post_init__ does
        assert r.b == "y"
    # a record holding itself: '...' where the dataclass writes it, from any thread
    r, d = rc(1), dc(1)
    object.__setattr__(r, "b", r)
    object.__setattr__(d, "b", d)
    assert repr(r) == repr(d).replace(dc.__qualname__, rc.__qualname__) == \
        f"{rc.__qualname__}(a=1, b=..., d=0.5, e='e')"
    seen = []
    t = threading.Thread(target=lambda: seen.append(repr(r)))
    t.start()
    t.join()
    assert seen == [repr(r)]


def test_the_measurement_results_repr_and_compare_as_dataclasses(harp_photo):
    """The records of a real measurement: repr and == as dataclass's compiled methods give."""
    import dataclasses

    from calharp.pipeline import measure_image

    res = measure_image(harp_photo)
    lines = res.lines[:3] + [res.summary, res.quality]
    for obj in lines:
        cls = type(obj)
        fs = dataclasses.fields(obj)
        twin = dataclasses.dataclass(frozen=True)(type(cls.__name__, (), {
            "__annotations__": {f.name: "object" for f in fs},
            **{f.name: dataclasses.field(repr=f.repr, compare=f.compare, hash=f.hash)
               for f in fs},
            "__qualname__": cls.__qualname__}))
        t = twin(**{f.name: getattr(obj, f.name) for f in fs})
        assert repr(obj) == repr(t)
        other = dataclasses.replace(obj)
        assert (obj == other) is True

        def hashed(x):
            try:
                return hash(x)
            except TypeError as e:  # a field holds an array: unhashable, both ways
                return str(e)
        assert hashed(obj) == hashed(t)


_GC_CHILD = r"""
import gc, sys
starts = []
gc.callbacks.append(lambda phase, info: starts.append(1) if phase == "start" else None)
if sys.argv[1] == "library":
    import numpy
import calharp._memory as M
seen = {}
resume = M.resume_collector


def watched():
    seen.setdefault("at_resume", (len(starts) - before, gc.isenabled(), "cv2" in sys.modules,
                                  "calharp.pipeline" in sys.modules))
    resume()


pause = M.pause_collector


def paused():  # collections are counted from the pause (one may come before it)
    global before
    pause()
    before = len(starts)


M.resume_collector, M.pause_collector = watched, paused
from calharp.cli import main
before = len(starts)
status = main(sys.argv[2:])
print(status, seen.get("at_resume"), gc.isenabled(), gc.get_freeze_count() > 10000)
"""


@pytest.mark.parametrize("how", ["program", "library"])
def test_no_garbage_collection_while_a_fresh_measure_loads_its_modules(harp_photo, tmp_path,
                                                                      how):
    """A fresh ``calharp measure`` runs no collection until numpy, OpenCV and calharp's
    measurement path are loaded, then collects as usual with those objects frozen; the
    collector is on again after a failed run too; called from Python (numpy loaded), the
    collector is left alone."""
    def child(*words):
        r = subprocess.run([sys.executable, "-c", _GC_CHILD, how, *words], capture_output=True,
                           text=True)
        return r.stdout.split(maxsplit=1)[0], r.stdout.split(maxsplit=1)[1].strip()

    status, rest = child("measure", str(harp_photo), "-q")
    assert status == "0"
    if how == "program":
        assert rest == "(0, False, True, True) True True"
    else:
        assert rest.startswith("(") and not rest.startswith("(0,") and rest.endswith(
            "True False")
    status, rest = child("measure", str(tmp_path / "absent.png"), "-q")
    assert status == "1" and rest.endswith("True True" if how == "program" else "True False")


@pytest.mark.parametrize("shape", [(7, 7), (10, 12), (160, 3000), (300, 5)])
def test_nonzero_pixels_by_opencv_equal_numpys_flatnonzero(shape):
    from calharp.edges import _BORDER, _inner_to_linear, _nonzero_to_linear

    rng = np.random.default_rng(shape[1])
    full = (shape[0] + 2 * _BORDER, shape[1] + 2 * _BORDER)
    for density in (0.0, 0.001, 0.3, 1.0):
        m = ((rng.random(shape) < density) * 255).astype(np.uint8)
        want = _inner_to_linear(np.flatnonzero(m), full)
        got = _nonzero_to_linear(m, full)
        assert got.dtype == want.dtype and np.array_equal(got, want)
