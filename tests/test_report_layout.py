"""calharp report laid out by a browser, as a person opens it: headless Chromium (through
playwright, on the system's chromium) at desktop (1400 px) and phone (390 px) width.

At 1400 px no element runs past its box and the page does not scroll sideways; each photo's
verdict has at most 3 items; a photo's section is at most 3,500 px tall. At 390 px the page does
not scroll sideways either (the tables reflow). On the bundled real photo, on a thin-string
photo (the bundled photo downscaled 3x by area averaging) and on a 10-photo synthetic set with a
calibration of 7 of them (the other 3 held out, marked as such).

Skipped when playwright or a chromium binary is not installed (fresh clones elsewhere);
``.ci/run`` installs both.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from calharp.cli import main

pytestmark = pytest.mark.slow  # the whole module (see CONTRIBUTING.md)

MAX_ITEMS = 3
MAX_SECTION_PX = 3500
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
        "--disable-component-update", "--disable-sync", "--no-first-run"]

# What the page measures of itself: sideways scrolling, elements past their parent's box or
# whose content overflows them (SVG internals excluded: they are clipped by their viewport),
# the verdict items of each photo and each photo section's height.
LAYOUT_JS = """() => {
  const de = document.documentElement;
  const out = {scroll: de.scrollWidth - de.clientWidth, over: [], items: {}, sections: {}};
  const name = e => e.tagName.toLowerCase() + (e.id ? '#' + e.id : '') +
      (typeof e.className === 'string' && e.className ? '.' + e.className.split(' ')[0] : '');
  for (const el of document.querySelectorAll('body *')) {
    if (el.closest('svg') && el.tagName.toLowerCase() !== 'svg') continue;
    const r = el.getBoundingClientRect();
    if (r.width === 0 && r.height === 0) continue;
    const p = el.parentElement, q = p.getBoundingClientRect();
    if (r.right > q.right + 1 || r.left < q.left - 1)
      out.over.push(name(el) + ' in ' + name(p) + ': ' + Math.round(r.left - q.left) + '..' +
                    Math.round(r.right - q.right));
    if (el.clientWidth > 0 && el.scrollWidth > el.clientWidth + 1)
      out.over.push(name(el) + ' content ' + (el.scrollWidth - el.clientWidth) + ' px wider');
  }
  for (const li of document.querySelectorAll('.verdict li.vphoto'))
    out.items[li.dataset.photo] = li.querySelectorAll(':scope > ul.items > li.vi').length;
  for (const s of document.querySelectorAll('section.photo'))
    out.sections[s.dataset.photo || s.id] = s.getBoundingClientRect().height;
  return out;
}"""


def _chromium() -> str | None:
    for c in (os.environ.get("CALHARP_CHROMIUM"), "/usr/bin/chromium",
              shutil.which("chromium"), shutil.which("chromium-browser")):
        if c and Path(c).is_file():
            return c
    return None


@pytest.fixture(scope="module")
def browser():
    sync_api = pytest.importorskip("playwright.sync_api",
                                   reason="playwright not installed (pip install playwright)")
    exe = _chromium()
    if exe is None:
        pytest.skip("no chromium binary (apt-get install chromium)")
    with sync_api.sync_playwright() as p:
        try:
            b = p.chromium.launch(executable_path=exe, args=ARGS)
        except Exception as exc:  # noqa: BLE001 - a browser that cannot start here
            pytest.skip(f"chromium does not start: {str(exc).splitlines()[0]}")
        yield b
        b.close()


def layout(browser, page: Path, width: int, shot: Path | None = None) -> dict:
    pg = browser.new_page(viewport={"width": width, "height": 900})
    try:
        pg.goto(page.as_uri())
        if shot is not None:
            pg.screenshot(path=str(shot), full_page=True)
        return pg.evaluate(LAYOUT_JS)
    finally:
        pg.close()


def check(browser, page: Path, n_photos: int) -> dict:
    desk = layout(browser, page, 1400)
    assert desk["scroll"] <= 0, f"{page.name} scrolls sideways by {desk['scroll']} px"
    assert desk["over"] == [], desk["over"][:10]
    assert len(desk["sections"]) == n_photos
    tall = {k: round(v) for k, v in desk["sections"].items() if v > MAX_SECTION_PX}
    assert not tall, f"photo sections taller than {MAX_SECTION_PX} px: {tall}"
    many = {k: n for k, n in desk["items"].items() if n > MAX_ITEMS}
    assert not many, f"more than {MAX_ITEMS} verdict items: {many}"
    phone = layout(browser, page, 390)
    assert phone["scroll"] <= 0, f"{page.name} scrolls sideways by {phone['scroll']} px"
    assert phone["over"] == [], phone["over"][:10]
    return desk


def test_real_photo(browser, harp_photo, tmp_path):
    page = tmp_path / "real.html"
    assert main(["report", str(harp_photo), "-o", str(page)]) == 0
    desk = check(browser, page, 1)
    assert 1 <= desk["items"]["harp_test.png"] <= MAX_ITEMS  # it warns: SNR 61 < 100


def test_thin_string_photo(browser, harp_photo, tmp_path):
    img = cv2.imread(str(harp_photo), cv2.IMREAD_UNCHANGED)
    h, w = img.shape[:2]
    thin = tmp_path / "thin.png"
    cv2.imwrite(str(thin), cv2.resize(img, (w // 3, h // 3), interpolation=cv2.INTER_AREA))
    # beside it, a photo with no string and a long name: its error, a long unbroken path, must
    # wrap on a phone too
    blank = tmp_path / ("a_photo_with_no_string_and_a_long_name_" * 3 + ".png")
    cv2.imwrite(str(blank), np.full((120, 160), 128, np.uint8))
    page = tmp_path / "thin.html"
    assert main(["report", str(thin), str(blank), "-o", str(page)]) == 1
    check(browser, page, 2)


def test_synthetic_set_with_held_out_photos(browser, tmp_path):
    d = tmp_path / "set"
    d.mkdir()
    for k in range(1, 11):
        assert main(["synth", str(d / f"harp{k}.png"), "--width", "320", "--height", "240",
                     "--strings", "5", "--angle", str(18 * (k - 1)), "--corner-shift", "-4",
                     "--seed", str(k)]) == 0
    fitted = [str(d / f"harp{k}.png") for k in range(1, 8)]
    model, cal = tmp_path / "model.json", tmp_path / "cal.json"
    assert main(["calibrate", *fitted, "-o", str(model), "--json", str(cal), "--validate",
                 "0", "-q"]) == 0
    page = tmp_path / "set.html"
    assert main(["report", str(d), "--calibration", str(cal), "-o", str(page)]) == 0
    desk = check(browser, page, 10)
    # natural order, and the 3 photos the model was not fitted to marked as held out
    assert list(desk["sections"]) == [f"harp{k}.png" for k in range(1, 11)]
    text = page.read_text(encoding="utf-8")
    for k in range(1, 11):
        sec = text.split(f'data-photo="harp{k}.png"><h3>')[1].split("</h3>")[0]
        assert ('class="role held"' in sec) == (k > 7) and ('class="role fit"' in sec) == (
            k <= 7)
    assert "7 fitted, 3 held out" in text
    assert "corrected by the model: held-out photos (3)" in text
    assert "After the correction of the held-out photos" in text
