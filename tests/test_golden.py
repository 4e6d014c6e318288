"""Every command's outputs are the golden ones (tests/golden/, written by tests/golden/regen.py).

The command lines of ``regen.RUNS`` are run in-process on the bundled photo and on small
synthetic harps, and what they print and write is compared with the stored outputs: keys,
texts, counts and exit statuses exactly, floats to a relative 1e-7. An intentional change of
output regenerates the goldens (``python tests/golden/regen.py``) in the same commit, with the
reason in its message; any other difference is a bug.
"""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

_SPEC = importlib.util.spec_from_file_location(
    "calharp_golden_regen", Path(__file__).resolve().parent / "golden" / "regen.py")
assert _SPEC is not None and _SPEC.loader is not None
regen = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(regen)


@pytest.fixture(scope="module")
def outputs(tmp_path_factory: pytest.TempPathFactory) -> dict:
    return regen.produce(tmp_path_factory.mktemp("golden"))


@pytest.mark.parametrize("run", list(regen.RUNS))
def test_outputs_are_the_golden_ones(outputs: dict, run: str) -> None:
    want = json.loads((regen.GOLDEN / f"{run}.json").read_text(encoding="utf-8"))
    diffs = list(regen.differences(outputs[run], want))
    assert not diffs, (f"calharp {' '.join(want['argv'])}: {len(diffs)} difference(s) from "
                       "tests/golden/ (regenerate with tests/golden/regen.py only if the change "
                       "is intended):\n" + "\n".join(diffs[:30]))


def test_the_comparison_sees_a_change() -> None:
    """The comparison is not blind: a float beyond the tolerance, a key, a text, a count."""
    want = {"a": 1.0, "b": [1, 2], "c": "x", "d": {"e": 0.0}}
    assert not list(regen.differences({"a": 1.0 + 1e-9, "b": [1, 2], "c": "x",
                                       "d": {"e": 1e-12}}, want))
    for got in ({"a": 1.0 + 1e-6, "b": [1, 2], "c": "x", "d": {"e": 0.0}},
                {"a": 1.0, "b": [1, 3], "c": "x", "d": {"e": 0.0}},
                {"a": 1.0, "b": [1, 2, 3], "c": "x", "d": {"e": 0.0}},
                {"a": 1.0, "b": [1, 2], "c": "y", "d": {"e": 0.0}},
                {"a": 1.0, "b": [1, 2], "c": "x", "d": {}},
                {"a": 1.0, "b": [1, 2], "c": "x", "d": {"e": 0.0}, "f": None},
                {"a": None, "b": [1, 2], "c": "x", "d": {"e": 0.0}}):
        assert list(regen.differences(got, want)), got


def test_volatile_parts_are_taken_out(tmp_path: Path) -> None:
    w = str(tmp_path)
    assert regen.normal_text(f"{w}/a.png at 2026-12-18T06:41:13+00:00 by calharp 0.1.0", w) \
        == "a.png at <date> by calharp <version>"
    assert regen.normal_json({"calharp_version": "0.1.0", "provenance": {"date": "x", "n": 1}},
                             w) == {"provenance": {"n": 1}}
