"""The import graph of calharp's modules has no cycle (every import counted, at module level or
inside a function): each module builds on those below it, models/base below models/io."""

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src" / "calharp"


def _modules() -> dict[str, Path]:
    out = {}
    for p in SRC.rglob("*.py"):
        parts = list(p.relative_to(SRC.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = p
    return out


def _targets(mod: str, node: ast.Import | ast.ImportFrom, is_pkg: bool,
             mods: dict[str, Path]) -> list[str]:
    if isinstance(node, ast.Import):
        names = [a.name for a in node.names]
    else:
        if node.level:
            pkg = mod.split(".") if is_pkg else mod.split(".")[:-1]
            pkg = pkg[: len(pkg) - (node.level - 1)]
            base = ".".join(pkg + ([node.module] if node.module else []))
        else:
            base = node.module or ""
        # "from . import x" imports the module x when there is one, else a name of the package
        names = [f"{base}.{a.name}" if f"{base}.{a.name}" in mods else base for a in node.names]
    out = []
    for n in names:
        while n not in mods and "." in n:
            n = n.rsplit(".", 1)[0]
        if n in mods:
            out.append(n)
    return out


def import_graph() -> dict[str, set[str]]:
    """Module -> the calharp modules it imports. An import of one of its own packages
    (``from .. import __version__``) is left out: a package is run before its submodules."""
    mods = _modules()
    graph = {}
    for m, p in mods.items():
        is_pkg = p.name == "__init__.py"
        deps = set()
        for node in ast.walk(ast.parse(p.read_text(encoding="utf-8"))):
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                deps.update(d for d in _targets(m, node, is_pkg, mods)
                            if d != m and not m.startswith(d + "."))
        graph[m] = deps
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_the_checker_finds_a_cycle():
    g = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert cycles(g) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_cycle():
    graph = import_graph()
    assert "calharp.models.io" in graph["calharp.models"]  # the graph is read, not empty
    assert "calharp.models.base" in graph["calharp.models.io"]
    assert cycles(graph) == []


def test_the_command_line_is_on_top():
    """Nothing outside cli/ imports the command line."""
    graph = import_graph()
    up = sorted(m for m, deps in graph.items() if not m.startswith("calharp.cli")
                and any(d.startswith("calharp.cli") for d in deps) and m != "calharp.__main__")
    assert up == []


# -- cli/ parses, calls the library and speaks: what it may import -----------------------------
#: The library's names the command line may import, by module: the commands' library
#: functions and result types, the errors it words, the options' types and ranges, the writers
#: of its outputs, and the words the library gives (describe, blur_text). A helper that
#: computes (a model fitted to a frame, the uncertainty's peak, the fit's or the lines'
#: numerics) is not among them: the library's command returns the figure, the CLI words it.
CLI_MAY_IMPORT: dict[str, set[str]] = {
    "calharp": {"__version__", "report"},
    "calharp._preload": {"in_background"},
    "calharp._memory": {"other_cpu_free", "pause_collector", "prefault_heap",
                        "resume_collector", "reuse_freed_memory"},
    "calharp.batch": {"measure"},
    "calharp.calibration": {"calibrate", "preload", "read_calibration_report"},
    "calharp.chessboard": {"MAX_CORNERS_SIDE", "calibrate_chessboard"},
    "calharp.comparison": {"compare", "field_plot_names", "model_labels"},
    "calharp.counts": {"n_strings"},
    "calharp.decisions": {"describe"},
    "calharp.errors": {"OutputClash", "Text", "spelled"},
    "calharp.export": {"TERMS", "fit_camera", "fit_simplest"},
    "calharp.io": {"InputError", "OutputError", "expand_inputs", "natural_key",
                   "protect_inputs", "write_atomic", "write_json_atomic", "write_text_atomic"},
    "calharp.lines": {"LineParams"},
    "calharp.models": {"save_model"},
    "calharp.models.base": {"DegenerateModelError", "check_correction", "check_model_file"},
    "calharp.models.composite": {"CompositeModel"},
    "calharp.models.formats": {"write_calibration"},
    "calharp.models.io": {"load_any_model"},
    "calharp.numbers": {"fixed"},
    "calharp.outliers": {"line_outlier_rule"},
    "calharp.parallel": {"executor"},
    "calharp.pipeline": {"MeasureParams"},
    "calharp.plot": {"keep_backdrop", "photo_plot_paths", "plot_field", "plot_photo",
                     "plot_residuals", "preload"},
    "calharp.quality": {"blur_text", "harp_doubts"},
    "calharp.ranges": {"OPEN_LOW", "PARAM_RANGES"},
    "calharp.results": {"MeasureResult"},
    "calharp.synth": {"HarpScene", "Look", "Props", "Strings", "lens_for", "render"},
    "calharp.undistort": {"plan_outputs", "undistort_file"},
    "calharp.validation": {"validate"},
}
#: numpy in cli/: what of it each module may touch (to catch the fit's LinAlgError, to print
#: an array, a type annotation); no array is computed there.
CLI_NUMPY: dict[str, set[str]] = {"calibrate.py": {"linalg"}, "chessboard.py": {"array2string"},
                                  "synth.py": {"ndarray"}}
#: other numerical packages in cli/: synth encodes the picture it renders (cv2, tifffile);
#: report starts matplotlib's import in a thread while the photos are measured.
CLI_PACKAGES: dict[str, set[str]] = {"synth.py": {"cv2", "tifffile"},
                                     "report.py": {"matplotlib"}}


def cli_violations(name: str, source: str) -> list[str]:
    """What a cli/ module's source imports or uses beyond :data:`CLI_MAY_IMPORT`,
    :data:`CLI_NUMPY` and :data:`CLI_PACKAGES`."""
    out = []
    numerics = {"numpy", "scipy", "cv2", "tifffile", "matplotlib", "PIL", "skimage"}
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.ImportFrom) and node.level >= 2:
            mod = "calharp" + (f".{node.module}" if node.module else "")
            extra = {a.name for a in node.names} - CLI_MAY_IMPORT.get(mod, set())
            if extra:
                out.append(f"{name}: from {mod} import {', '.join(sorted(extra))}")
        elif isinstance(node, (ast.Import, ast.ImportFrom)) and not getattr(node, "level", 0):
            mods = ([a.name for a in node.names] if isinstance(node, ast.Import)
                    else [node.module or ""])
            for m in mods:
                top = m.split(".")[0]
                if top in numerics - {"numpy"} and top not in CLI_PACKAGES.get(name, set()):
                    out.append(f"{name}: import {m}")
                if top == "numpy" and name not in CLI_NUMPY:
                    out.append(f"{name}: import {m}")
        elif (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
              and node.value.id == "np" and node.attr not in CLI_NUMPY.get(name, set())):
            out.append(f"{name}: np.{node.attr}")
    return out


def test_the_cli_checker_finds_a_computation():
    src = ("from ..models.base import model_for_frame, check_model_file\n"
           "import numpy as np\nimport scipy.ndimage\nx = np.asarray([1])\n")
    assert cli_violations("measure.py", src) == [
        "measure.py: from calharp.models.base import model_for_frame",
        "measure.py: import numpy", "measure.py: import scipy.ndimage", "measure.py: np.asarray"]
    assert cli_violations("calibrate.py", "import numpy as np\nnp.asarray(1)\n") == [
        "calibrate.py: np.asarray"]
    assert cli_violations("report.py", "from .. import report as rep\n") == []


def test_the_command_line_imports_no_computation():
    """cli/ imports from the library only its commands, results, errors, options and
    writers (:data:`CLI_MAY_IMPORT`), and computes no array."""
    found = []
    for p in sorted((SRC / "cli").glob("*.py")):
        found += cli_violations(p.name, p.read_text(encoding="utf-8"))
    assert found == []
