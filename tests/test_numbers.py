"""calharp.numbers: the one home of the number formatting of the CLI, the report and plots."""

import doctest
import math

import numpy as np

import calharp.numbers as nb


def test_examples():
    assert doctest.testmod(nb).failed == 0


def test_every_style_writes_a_missing_figure_its_way():
    for v in (None, float("nan"), math.inf, -np.inf, np.float32("nan")):
        assert nb.is_missing(v)
        assert nb.fixed(v, width=4) == "   -"
        assert nb.table(v, " px") == nb.short(v, "%") == nb.caption(v) == "n/a"
    assert not nb.is_missing(0.0) and nb.fixed(np.float64(-0.5), 2) == "-0.50"


def test_the_places_that_show_figures_use_these():
    import calharp.report
    from calharp import plot
    from calharp.cli import options
    from calharp.report import page, verdict

    assert options.fmt is nb.fixed and plot.fmt_px is nb.caption
    assert page._f is nb.table and calharp.report._f is nb.table and verdict.fmt is nb.short
