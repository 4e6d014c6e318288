"""The golden outputs of every command: what calharp writes, fixed so that a change shows.

Each run below is one ``calharp`` command line, run in-process in a scratch folder on the
bundled photo and on small synthetic photos (rendered by ``calharp synth`` first, so the run
needs nothing but the checkout). Its golden file ``tests/golden/<run>.json`` holds the exit
status, the lines of stdout and stderr, and every file it wrote: JSON files as their data,
an HTML page as its text (tags and attributes kept, the embedded pictures' bytes left out),
other files as their lines. Volatile parts are taken out explicitly (:data:`VOLATILE_KEYS`,
:func:`normal_text`): the calharp version, dates, the scratch folder's path, the progress
lines of long runs.

``tests/test_golden.py`` runs the same command lines and compares: keys, texts and counts
exactly, JSON floats to a relative tolerance of :data:`REL` (:data:`ABS` near zero).

Regenerate after an intentional output change, in the same commit, with the reason in the
commit message::

    python tests/golden/regen.py            # rewrites tests/golden/*.json
    python tests/golden/regen.py --check    # only compares, as the test does
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import re
import shutil
import sys
import tempfile
from collections.abc import Iterator
from html.parser import HTMLParser
from pathlib import Path
from typing import Any

GOLDEN = Path(__file__).resolve().parent
BUNDLED = GOLDEN.parents[1] / "src" / "calharp" / "data" / "harp_test.png"

#: relative tolerance of JSON floats, and the absolute one for values near zero
REL = 1e-7
ABS = 1e-10

#: dictionary keys left out wherever they are (they change with the version or the clock)
VOLATILE_KEYS = frozenset({"calharp_version", "date"})

#: the small synthetic harps: four orientations to calibrate on, one held out (480 x 360 px,
#: 8 strings, a barrel lens moving the corners by 8 px)
_SYNTH = ["--width", "480", "--height", "360", "--strings", "8", "--corner-shift", "-8"]
PHOTOS = {"s000.png": ("0", "1"), "s045.png": ("45", "2"), "s090.png": ("90", "3"),
          "s135.png": ("135", "4")}
CAL = list(PHOTOS)

#: run name -> (command line, the files it writes). Run in this order (later runs read the
#: files of earlier ones).
RUNS: dict[str, tuple[list[str], list[str]]] = {
    "synth": (["synth", "s020.png", *_SYNTH, "--angle", "20", "--seed", "5",
               "--truth", "s020_truth.json"], ["s020_truth.json"]),
    "measure_bundled": (["measure", "harp_test.png", "--json", "measure_bundled.json",
                         "--csv", "measure_bundled.csv"],
                        ["measure_bundled.json", "measure_bundled.csv"]),
    "measure_synth": (["measure", "s000.png", "s045.png", "--json", "measure_synth.json",
                       "--raw-points"], ["measure_synth.json"]),
    "calibrate": (["calibrate", *CAL, "-o", "model.json", "--json", "calibration.json"],
                  ["model.json", "calibration.json"]),
    "measure_model": (["measure", "--model", "model.json", "s020.png", "--json",
                       "measure_model.json"], ["measure_model.json"]),
    "validate": (["validate", "--model", "model.json", "s020.png", "--json", "validate.json",
                  "--csv", "validate.csv"], ["validate.json", "validate.csv"]),
    "export": (["export", "--model", "model.json", "--to", "opencv", "-o", "opencv.yml"],
               ["opencv.yml"]),
    "compare": (["compare", "--model", "model.json", "--model", "opencv.yml", "s020.png",
                 "--json", "compare.json"], ["compare.json"]),
    "report_json_bundled": (["report", "measure_bundled.json", "-o", "report_bundled.html"],
                            ["report_bundled.html"]),
    "report_json_model": (["report", "measure_synth.json", "--model", "model.json",
                           "--calibration", "calibration.json", "-o", "report_model.html"],
                          ["report_model.html"]),
    "report_photos": (["report", "s020.png", "s000.png", "--model", "model.json",
                       "--calibration", "calibration.json", "-o", "report_photos.html"],
                      ["report_photos.html"]),
}

_PROGRESS = re.compile(r"^calharp \w+: \d+/\d+ (done|failed) .* \(\d+ s\)$")
_DATE = re.compile(r"\d{4}-\d\d-\d\d[T ]\d\d:\d\d(:\d\d(\.\d+)?)?([+-]\d\d:?\d\d|Z)?")
_VERSION = re.compile(r"\bcalharp(_version)?([ =:\"']+)v?\d+\.\d+(\.\d+)?([a-z0-9.+-]*)")


def normal_text(s: str, work: str) -> str:
    """A text with its volatile parts replaced: the scratch folder, dates, the version."""
    s = s.replace(work + os.sep, "").replace(work, "<work>")
    s = _DATE.sub("<date>", s)
    return _VERSION.sub(lambda m: f"calharp{m.group(1) or ''}{m.group(2)}<version>", s)


def normal_json(d: Any, work: str) -> Any:
    """JSON data with the volatile keys left out and its texts made :func:`normal_text`."""
    if isinstance(d, dict):
        return {k: normal_json(v, work) for k, v in d.items() if k not in VOLATILE_KEYS}
    if isinstance(d, list):
        return [normal_json(v, work) for v in d]
    if isinstance(d, str):
        return normal_text(d, work)
    return d


class _Page(HTMLParser):
    """An HTML page as lines: each tag with its attributes, each text; embedded pictures
    (``data:`` URIs) as their kind only."""

    def __init__(self) -> None:
        super().__init__(convert_charrefs=True)
        self.out: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        shown = []
        for k, v in attrs:
            if v is not None and v.startswith("data:"):
                v = v.split(",", 1)[0] + ",..."
            shown.append(f"{k}={v!r}" if v is not None else k)
        self.out.append(f"<{tag} {' '.join(shown)}>" if shown else f"<{tag}>")

    def handle_endtag(self, tag: str) -> None:
        self.out.append(f"</{tag}>")

    def handle_data(self, data: str) -> None:
        if data.strip():
            self.out.append(data.strip())


def page_lines(text: str) -> list[str]:
    """The lines an HTML page is compared by (see :class:`_Page`)."""
    p = _Page()
    p.feed(text)
    p.close()
    return p.out


def read_output(path: Path, work: str) -> Any:
    """A written file as it is compared: JSON as data, HTML as :func:`page_lines`, else lines."""
    text = path.read_text(encoding="utf-8")
    if path.suffix == ".json":
        return normal_json(json.loads(text), work)
    if path.suffix == ".html":
        return [normal_text(s, work) for s in page_lines(text)]
    return [normal_text(s, work) for s in text.splitlines()]


def _synth_photos(work: Path) -> None:
    from calharp.cli import main

    shutil.copyfile(BUNDLED, work / "harp_test.png")
    for name, (angle, seed) in PHOTOS.items():
        with contextlib.redirect_stdout(io.StringIO()):
            rc = main(["synth", name, *_SYNTH, "--angle", angle, "--seed", seed])
        if rc != 0:
            raise RuntimeError(f"calharp synth {name} failed ({rc})")


@contextlib.contextmanager
def _inside(folder: Path) -> Iterator[None]:
    old = os.getcwd()
    os.chdir(folder)
    try:
        yield
    finally:
        os.chdir(old)


def produce(work: Path, only: set[str] | None = None) -> dict[str, dict[str, Any]]:
    """Run every command line of :data:`RUNS` in the folder `work` and return, per run, what
    is compared: ``{"argv", "exit", "stdout", "stderr", "files"}``."""
    from calharp.cli import main

    work = work.resolve()
    w = str(work)
    out: dict[str, dict[str, Any]] = {}
    with _inside(work):
        _synth_photos(work)
        for name, (argv, files) in RUNS.items():
            so, se = io.StringIO(), io.StringIO()
            with contextlib.redirect_stdout(so), contextlib.redirect_stderr(se):
                rc = main(list(argv))
            if only is not None and name not in only:
                continue
            err = [normal_text(s, w) for s in se.getvalue().splitlines()
                   if not _PROGRESS.match(s)]
            out[name] = {
                "argv": argv, "exit": rc,
                "stdout": [normal_text(s, w) for s in so.getvalue().splitlines()],
                "stderr": err,
                "files": {f: read_output(work / f, w) for f in files},
            }
    return out


def differences(got: Any, want: Any, where: str = "") -> Iterator[str]:
    """Where `got` differs from `want`: keys, texts, integers and booleans exactly, floats
    within :data:`REL` (:data:`ABS` near zero)."""
    if isinstance(want, dict) and isinstance(got, dict):
        if list(got) != list(want):
            missing = [k for k in want if k not in got]
            extra = [k for k in got if k not in want]
            yield (f"{where or '/'}: keys differ (missing {missing}, extra {extra})" if
                   missing or extra else f"{where or '/'}: keys in another order")
        for k in want:
            if k in got:
                yield from differences(got[k], want[k], f"{where}/{k}")
        return
    if isinstance(want, list) and isinstance(got, list):
        if len(got) != len(want):
            yield f"{where}: {len(got)} items, golden {len(want)}"
        for i, (g, w) in enumerate(zip(got, want, strict=False)):
            yield from differences(g, w, f"{where}[{i}]")
        return
    if (isinstance(want, float) and isinstance(got, (int, float))
            and not isinstance(got, bool)):
        if not (math.isclose(got, want, rel_tol=REL, abs_tol=ABS)
                or (math.isnan(got) and math.isnan(want))):
            yield f"{where}: {got!r}, golden {want!r}"
        return
    if type(got) is not type(want) or got != want:
        yield f"{where}: {got!r}, golden {want!r}"


def _dump(d: Any, indent: str = "") -> str:
    """JSON, one key a line, lists of numbers (points, rows) on one line: reviewable diffs."""
    inner = indent + " "
    if isinstance(d, dict) and d:
        items = [f"{inner}{json.dumps(k)}: {_dump(v, inner)}" for k, v in d.items()]
        return "{\n" + ",\n".join(items) + f"\n{indent}}}"
    if isinstance(d, list) and d and not all(
            isinstance(v, (int, float, type(None))) or (isinstance(v, list) and len(v) <= 3
                                                        and all(not isinstance(x, (dict, list))
                                                                for x in v)) for v in d):
        return "[\n" + ",\n".join(inner + _dump(v, inner) for v in d) + f"\n{indent}]"
    return json.dumps(d, ensure_ascii=False, allow_nan=True, separators=(",", ":"))


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    check = "--check" in args
    with tempfile.TemporaryDirectory(prefix="calharp-golden-") as tmp:
        got = produce(Path(tmp))
    bad = 0
    for name, d in got.items():
        path = GOLDEN / f"{name}.json"
        if check:
            want = json.loads(path.read_text(encoding="utf-8"))
            diffs = list(differences(d, want))
            bad += bool(diffs)
            for s in diffs[:20]:
                print(f"{name}: {s}")
        else:
            path.write_text(_dump(d) + "\n", encoding="utf-8")
            print(f"wrote {path.relative_to(GOLDEN.parents[1])}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
