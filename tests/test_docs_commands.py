"""Every `calharp` command of the docs runs as written, in order, on the files the repository
ships (the bundled harp photo) and those the page's earlier commands write (`calharp synth`
photos, small to keep this test short); judge.md's chessboard step reads the shared data's
chessboards (skipped without them). The `python benchmarks/...` lines of docs/benchmarks.md are
not run: they take minutes."""

import glob
import shlex
import shutil
from pathlib import Path

import pytest

from calharp.cli import main

pytestmark = pytest.mark.slow  # the whole module (see CONTRIBUTING.md)

ROOT = Path(__file__).resolve().parents[1]
BUNDLED = ROOT / "src" / "calharp" / "data"
# docs/cli.md is the generated reference: usage synopses, not commands
PAGES = ["README.md", *sorted(f"docs/{p.name}" for p in (ROOT / "docs").glob("*.md")
                              if p.name != "cli.md")]


def _commands(page: Path) -> list[list[str]]:
    out, inside = [], False
    for line in page.read_text().splitlines():
        if line.startswith("```"):
            inside = not inside
            continue
        if inside and line.startswith("calharp "):
            out.append(shlex.split(line, comments=True)[1:])
    return out


def _shell(argv: list[str]) -> list[str]:
    """Globs expanded as a shell would."""
    out = []
    for a in argv:
        out += sorted(glob.glob(a)) or [a] if "*" in a else [a]
    return out


@pytest.mark.parametrize("page", [p for p in PAGES if _commands(ROOT / p)])
def test_every_command_of_the_page_runs(page, tmp_path, monkeypatch, capsys):
    from conftest import SHARED_DATA

    shutil.copy(BUNDLED / "harp_test.png", tmp_path / "harp_test.png")
    boards = SHARED_DATA / "harp_pjlab_sensorscalibration" / "chessboards"
    if boards.exists():
        shutil.copytree(boards, tmp_path / "chessboards")
    monkeypatch.chdir(tmp_path)
    skipped = []
    for argv in _commands(ROOT / page):
        if argv[0] == "chessboard" and not boards.exists():
            skipped.append(argv)
            continue
        if skipped and any(s[s.index("-o") + 1] in argv for s in skipped if "-o" in s):
            skipped.append(argv)  # reads what a skipped command would have written
            continue
        rc = main(_shell(argv))
        assert rc == 0, f"{page}: calharp {shlex.join(argv)} exited {rc}"
    capsys.readouterr()
    if skipped:
        pytest.skip(f"{len(skipped)} commands need the shared chessboards")
