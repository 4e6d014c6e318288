"""Property-based tests (issue 20): whatever a file given to a command holds, or whatever an
option's value is, the command either does its work or says in one line why not, exits
non-zero, and writes or changes nothing. In-process calls of the CLI's main."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import cv2
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from calharp.cli import main  # noqa: E402
from calharp.synth import HarpScene, Look, Strings, render  # noqa: E402

FAST = settings(max_examples=25, deadline=10_000, derandomize=True,
                suppress_health_check=[HealthCheck.function_scoped_fixture,
                                       HealthCheck.too_slow])

json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-10**6, 10**6)
    | st.floats(allow_nan=False, allow_infinity=False) | st.text(max_size=12),
    lambda kids: st.lists(kids, max_size=4) | st.dictionaries(st.text(max_size=8), kids,
                                                               max_size=4),
    max_leaves=12)


def _state(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def _check(rc: int, err: str, before: dict[str, str], after: dict[str, str],
           outputs: list[Path]) -> None:
    """The property: success, or one plain line, a non-zero exit and nothing written."""
    assert "Traceback" not in err and "internal error" not in err, err
    inputs_after = {k: v for k, v in after.items() if k in before}
    assert inputs_after == before, "an input was changed"
    if rc != 0:
        lines = [ln for ln in err.splitlines() if ln.strip() and "warning" not in ln]
        assert 1 <= len(lines) <= 2 and all(ln.startswith("calharp") for ln in lines), err
        assert set(after) == set(before), f"written on failure: {set(after) - set(before)}"
        assert not any(o.exists() for o in outputs)


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    d = tmp_path_factory.mktemp("prop")
    photo = d / "harp.png"
    cv2.imwrite(str(photo), render(HarpScene(400, 300, Strings(n_strings=4),
                                             look=Look(noise=0.5, seed=4))).image)
    res = d / "r.json"
    j = d / "j.jsonl"
    assert main(["measure", str(photo), "--json", str(res), "--journal", str(j), "-q"]) == 0
    return d, photo, json.loads(res.read_text()), j.read_text().splitlines()


def _mutate(data, path: list, value):
    """``data`` with the value at ``path`` (keys or indices, as far as they go) replaced."""
    if not path:
        return value
    k, rest = path[0], path[1:]
    if isinstance(data, dict) and data:
        key = list(data)[k % len(data)] if isinstance(k, int) else k
        return {**data, key: _mutate(data.get(key), rest, value)}
    if isinstance(data, list) and data:
        i = k % len(data) if isinstance(k, int) else 0
        return [*data[:i], _mutate(data[i], rest, value), *data[i + 1:]]
    return value


paths = st.lists(st.integers(0, 50), min_size=0, max_size=5)


@pytest.mark.slow
@FAST
@given(where=paths, value=json_values)
def test_report_on_any_results_file(world, tmp_path_factory, capsys, where, value):
    d0, photo, good, _ = world
    d = tmp_path_factory.mktemp("r")
    r = d / "r.json"
    bad = _mutate(good, where, value)
    r.write_text(json.dumps(bad))
    out = d / "page.html"
    before = _state(d)
    rc = main(["report", str(r), "-o", str(out)])
    _check(rc, capsys.readouterr().err, before, _state(d), [out])


@FAST
@given(where=paths, value=json_values)
def test_report_on_any_calibration_report(world, tmp_path_factory, capsys, where, value):
    _, photo, _, _ = world
    d = tmp_path_factory.mktemp("c")
    good = {"schema": "calharp.calibrate/1", "model": "none.json",
            "photos": [{"path": str(photo), "n_lines": 8}]}
    cal = d / "cal.json"
    cal.write_text(json.dumps(_mutate(good, where, value)))
    out = d / "page.html"
    before = _state(d)
    rc = main(["report", str(photo), "--calibration", str(cal), "-o", str(out)])
    _check(rc, capsys.readouterr().err, before, _state(d), [out])


@pytest.mark.slow
@FAST
@given(line=st.integers(0, 5), where=paths, value=json_values,
       raw=st.sampled_from([None, "", "{", "[]", "null", "\x00\xff", '{"schema": 1}']))
def test_resume_from_any_journal(world, tmp_path_factory, capsys, line, where, value, raw):
    _, photo, _, lines = world
    d = tmp_path_factory.mktemp("j")
    j = d / "j.jsonl"
    lines = list(lines)
    i = line % len(lines)
    if raw is not None:
        lines[i] = raw
    else:
        lines[i] = json.dumps(_mutate(json.loads(lines[i]), where, value))
    j.write_text("\n".join(lines) + "\n")
    out = d / "o.json"
    before = _state(d)
    rc = main(["measure", str(photo), "--journal", str(j), "--resume", "--json", str(out), "-q"])
    after = _state(d)
    err = capsys.readouterr().err
    assert "Traceback" not in err and "internal error" not in err, err
    if rc != 0:
        assert after == before, "the journal or an output changed on a refusal"
        assert not out.exists()


#: every numeric option with a range (the measurement and batch options wherever a command
#: takes them, and each command's own), with what each command needs around them
NUMERIC = {
    "measure": ["-t", "-m", "--sigma", "--low", "--high", "--min-length", "--max-gap",
                "--lsd-scale", "--max-pixels", "--jobs", "--camera-id", "--max-string-width"],
    "validate": ["-t", "-m", "--sigma", "--low", "--lsd-scale", "--jobs", "--camera-id"],
    "calibrate": ["-t", "--sigma", "--min-length", "--max-pixels", "--jobs"],
    "compare": ["-t", "--sigma", "--max-gap", "--camera-id"],
    "report": ["-t", "--sigma", "--high", "--camera-id"],
    "calibrate ": ["--fit-t", "--max-uncertainty"],
    "undistort": ["--order", "--max-pixels", "--max-map-error", "--camera-id"],
    "synth": ["--width", "--height", "--strings", "--angle", "--string-width", "--spacing",
              "--k1", "--k2", "--corner-shift", "--noise", "--contrast", "--background",
              "--blur", "--ring", "--corner-frame", "--sheet-border", "--supersample",
              "--seed", "--vignetting"],
    "chessboard": ["--square"],
    "export": ["--camera-id"],
}
REST = {
    "measure": ["X.png"], "validate": ["X.png", "--model", "M.json"],
    "calibrate": ["X.png", "-o", "O.json"], "compare": ["X.png", "--model", "M.json"],
    "report": ["X.png", "-o", "O.html"], "calibrate ": ["X.png", "-o", "O.json"],
    "undistort": ["X.png", "--model", "M.json", "-o", "OUT"], "synth": ["O.png"],
    "chessboard": ["X.png", "--pattern", "9x6", "-o", "O.yml"],
    "export": ["--model", "M.json", "--to", "colmap", "-o", "O.txt"],
}
bad_numbers = st.sampled_from(["nan", "inf", "-inf", "1e400", "-1e9", "1e12", "abc", "",
                               "0x10", "1,5", "--", "1e-400j"]) | st.text(max_size=6).filter(
    lambda s: not _is_number(s))


def _is_number(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True


@FAST
@given(cmd_opt=st.sampled_from([(c, o) for c, opts in NUMERIC.items() for o in opts]),
       value=bad_numbers)
def test_any_bad_option_value_is_one_usage_line(tmp_path_factory, capsys, cmd_opt, value):
    cmd, opt = cmd_opt
    d = tmp_path_factory.mktemp("o")
    rest = [str(d / a) if a[0].isupper() else a for a in REST[cmd]]
    before = _state(d)
    rc = main([cmd.strip(), *rest, f"{opt}={value}"])
    err = capsys.readouterr().err
    assert rc == 2, (cmd, opt, value, rc, err)
    _check(rc, err, before, _state(d), [])
