"""The commands of the docs run as written: those whose inputs the repository ships (the bundled
harp photo) or an earlier command of the same page writes are executed in order."""

import shlex
import shutil
from pathlib import Path

import pytest

from calharp.cli import main

ROOT = Path(__file__).resolve().parents[1]
BUNDLED = ROOT / "src" / "calharp" / "data"


def _commands(page: Path) -> list[list[str]]:
    out, inside = [], False
    for line in page.read_text().splitlines():
        if line.startswith("```"):
            inside = not inside
            continue
        if inside and line.startswith("calharp "):
            out.append(shlex.split(line.split(" #")[0])[1:])
    return out


def _inputs(argv: list[str]) -> list[str]:
    """The arguments that name input files or folders (not outputs)."""
    outs = {"-o", "--output", "--json", "--plot", "--csv"}
    names = []
    for k, a in enumerate(argv):
        if a.startswith("-") or (k and argv[k - 1] in outs):
            continue
        if "." in Path(a).name or a.endswith("/"):
            names.append(a)
    return names


@pytest.mark.parametrize("page", ["judge.md"])
def test_walkthrough_runs_on_the_bundled_harp(page, tmp_path, monkeypatch, capsys):
    shutil.copy(BUNDLED / "harp_test.png", tmp_path / "harp_test.png")
    monkeypatch.chdir(tmp_path)
    ran = []
    for argv in _commands(ROOT / "docs" / page):
        if not all((tmp_path / f).exists() for f in _inputs(argv)):
            continue  # an input the repository does not ship (the chessboards, pjlab.yml)
        assert main(argv) == 0, " ".join(argv)
        ran.append(argv[0])
    capsys.readouterr()
    # the harp calibration of the walkthrough writes its model, and the exports of it run
    assert "calibrate" in ran and (tmp_path / "harp.json").exists()
