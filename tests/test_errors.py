"""calharp.errors: the library names the parameter at fault in its own words; the command line
alone spells it as a flag."""

import ast
import pickle
import re
from pathlib import Path

import numpy as np
import pytest

from calharp.cli import main
from calharp.cli.options import flag, words
from calharp.errors import (
    DegenerateModelError,
    InputError,
    MissingDependency,
    Name,
    OutputError,
    ParameterError,
    Text,
    spelled,
)
from calharp.fit import fit_model
from calharp.models import RadialModel
from calharp.models.base import model_for_frame
from calharp.models.formats import CameraCalibration
from calharp.models.testing import synthetic_lines

SRC = Path(__file__).resolve().parents[1] / "src" / "calharp"


def test_text_reads_in_the_library_words_and_is_spelled_by_its_reader():
    t = Text("x.png: lower ", Name("max_pixels"), ", use fewer ", Name("jobs"), " or else")
    assert t == "x.png: lower max_pixels, use fewer jobs or else"
    assert t.names == ("max_pixels", "jobs")
    assert words(t) == "x.png: lower --max-pixels, use fewer --jobs or else"
    assert t.spelled(str.upper) == "x.png: lower MAX_PIXELS, use fewer JOBS or else"
    # a Text inside a Text keeps its names; a plain string is left as it is
    assert words(Text("a: ", t)) == "a: " + words(t)
    assert words("plain --x text") == "plain --x text"
    assert spelled(ValueError("no text"), flag) == "no text"
    # the Python words of a name can differ from its parameter's
    n = Name("allow_single_orientation", "allow_single_orientation=True")
    assert words(Text("pass ", n)) == "pass --allow-single-orientation"


def test_errors_are_the_builtins_callers_catch_and_survive_pickling():
    e = ParameterError("p.png: raise ", Name("max_pixels"), value=10)
    assert isinstance(e, InputError) and isinstance(e, ValueError)
    assert (e.parameter, e.value) == ("max_pixels", 10)
    assert issubclass(OutputError, InputError)
    assert issubclass(DegenerateModelError, ValueError)
    assert isinstance(MissingDependency(Name("scheduler"), " needs Dask"), ImportError)
    back = pickle.loads(pickle.dumps(e))  # across worker processes
    assert type(back) is ParameterError and str(back) == str(e)
    assert (back.parameter, back.value) == ("max_pixels", 10)
    assert words(back) == "p.png: raise --max-pixels"
    t = pickle.loads(pickle.dumps(e.text))
    assert isinstance(t, Text) and t.names == ("max_pixels",)


def test_the_single_orientation_refusal_names_its_parameter():
    true = RadialModel((1200, 900), [0.02], centre=(600.0, 450.0))
    lines = synthetic_lines(true, (0.0,), spacing=90.0, step=30.0, noise_px=0.02,
                            rng=np.random.default_rng(0))
    with pytest.raises(ParameterError, match=r"pass allow_single_orientation=True to fit") as e:
        fit_model(lines, degree=5, image_size=(1200, 900))
    assert (e.value.parameter, e.value.value) == ("allow_single_orientation", False)
    assert words(e.value).endswith("(pass --allow-single-orientation to fit anyway)")


def test_a_model_for_another_size_names_scale_model():
    k = np.array([[500.0, 0, 400.0], [0, 500.0, 300.0], [0, 0, 1]])
    m = CameraCalibration(k, np.zeros(5), image_size=(800, 600))  # one that can be rescaled
    with pytest.raises(ParameterError, match="pass scale_model=True if the photo") as e:
        model_for_frame(m, 400, 300)
    assert e.value.parameter == "scale_model" and e.value.value is False
    assert "pass --scale-model if the photo" in words(e.value)
    with pytest.raises(ParameterError, match=r"photo.png: scale_model: the model is for") as e:
        model_for_frame(m, 400, 400, scale=True, name="photo.png")
    assert words(e.value).startswith("photo.png: --scale-model: the model is for")


def test_the_command_line_spells_the_parameter_as_its_flag(tmp_path, capsys):
    import cv2

    from calharp.synth import HarpScene, Look, RadialLens, Strings, render

    paths = []
    for seed in (1, 2):  # two photos, every string in one orientation
        p = tmp_path / f"h{seed}.png"
        cv2.imwrite(str(p), render(HarpScene(480, 360, Strings(n_strings=8),
                                             lens=RadialLens.for_image(480, 360, k1=0.02),
                                             look=Look(seed=seed))).image)
        paths.append(str(p))
    assert main(["calibrate", *paths, "-o", str(tmp_path / "m.json"), "-q"]) == 1  # no progress
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1
    assert err.rstrip().endswith("(pass --allow-single-orientation to fit anyway)")
    assert "allow_single_orientation" not in err
    assert not (tmp_path / "m.json").exists()


# a flag of the command line in a text; "a calharp measure --json file" and "a calharp
# calibrate --json report" name a kind of file, not a flag to give
_FLAG = re.compile(r"(^|[\s(,;:])(?<!calharp measure )(?<!calharp calibrate )--[a-z]")


def _raised_strings(tree: ast.AST):
    for node in ast.walk(tree):
        if isinstance(node, ast.Raise) and node.exc is not None:
            for sub in ast.walk(node.exc):
                if isinstance(sub, ast.Constant) and isinstance(sub.value, str):
                    yield node.lineno, sub.value


def test_no_library_error_names_a_command_line_flag():
    """Outside cli/, what is raised names parameters in the library's words (a Name), never a
    flag of the command line: the CLI alone spells them."""
    found = []
    for path in sorted(SRC.rglob("*.py")):
        if "cli" in path.relative_to(SRC).parts:
            continue
        for line, s in _raised_strings(ast.parse(path.read_text(encoding="utf-8"))):
            if _FLAG.search(s):
                found.append(f"{path.relative_to(SRC)}:{line}: {s!r}")
    assert not found, "\n".join(found)


def test_no_decision_names_a_command_line_flag():
    """The decisions' and notices' words (calharp.decisions), which Python users and the JSON
    read, name no flag of the command line either."""
    tree = ast.parse((SRC / "decisions.py").read_text(encoding="utf-8"))
    found = [f"decisions.py:{n.lineno}: {n.value!r}" for n in ast.walk(tree)
             if isinstance(n, ast.Constant) and isinstance(n.value, str)
             and _FLAG.search(n.value)]
    assert not found, "\n".join(found)
