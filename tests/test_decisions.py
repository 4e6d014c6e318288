"""calharp.decisions: decisions and notices are data (code, subject, figures); their words are
written once, and read as they always have."""

import pytest

from calharp.decisions import GIVEN, Decision, Notice, describe


def test_a_decision_reads_in_the_words_calibrate_always_printed():
    d = Decision("best_within_uncertainty", "radial", {
        "split": "orientations", "mean_line_rms_px": 0.01234, "n_scored": 3,
        "max_field_sigma_px": 0.2, "better": "opencv prism", "better_mean_line_rms_px": 0.0101,
        "better_field_sigma_max_px": 0.456})
    assert str(d) == describe(d) == (
        "radial: predicts held-out lines (by orientations) to 0.0123 px mean line RMS, the best "
        "of 3 candidates scored whose 1-sigma uncertainty modulo a homography is within 0.2 px "
        "(opencv prism predicts 0.0101 px, but its uncertainty reaches 0.456 px)")
    r = Decision("radial_too_few_orientations", "radial", {"n_orientations": 2, "needed": 4})
    assert str(r) == ("radial (k1..k3, p1, p2, free centre): the lines cannot constrain a "
                      "polynomial (2 line orientations, 4 needed; no validation: the model was "
                      "not chosen by prediction)")
    deg = Decision("degree_held_out", figures={
        "split": "photos", "held_out_mean_line_rms_px": {"3": 0.02, "5": 0.01512}})
    assert str(deg) == "held-out photos: 3: 0.0200 px, 5: 0.0151 px"
    assert str(GIVEN) == "given" and GIVEN.code == "given"


def test_notices_and_plain_strings():
    n = Notice("too_few_orientations", "poly 5", {"n_orientations": 3, "needed": 4})
    assert describe(n) == ("not scored: the set has 3 line orientation(s), the family needs 4")
    assert describe("already words") == "already words" and describe(None) is None
    with pytest.raises(ValueError, match="unknown Notice code"):
        Notice("no_such_code")
    # frozen: a decision is a record, not a message to edit
    with pytest.raises(AttributeError):
        n.code = "other"  # type: ignore[misc]
