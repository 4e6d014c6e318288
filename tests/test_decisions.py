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


def test_the_fits_and_cross_validations_notes_read_as_they_always_have():
    """The notes of fit_model and cross_validate, once strings built where they were told, are
    Notices; their words are those strings."""
    assert describe(Notice("modulo_homography")) == (
        "straightness cannot see a homography of the corrected image: the fitted model is "
        "defined modulo a homography (poly: affine part fixed to the identity and 2 projective "
        "terms fixed by a[u^2] + b[uv] = 0, a[uv] + b[v^2] = 0); compare models with "
        "field_difference")
    assert str(Notice("opencv_nominal_focal", figures={"focal_px": 1000.1234567})) == (
        "opencv: the focal length f = 1000.12 px is a nominal normalisation, unobservable from "
        "straightness (only k1/f^2, k2/f^4, ... matter)")
    assert str(Notice("opencv_rational_cancel", figures={"terms": ["k4", "k6"]})) == (
        "opencv: k4, k6 are large: numerator and denominator of the rational term nearly "
        "cancel, so the coefficients are poorly determined even though the map is (compare "
        "maps with field_difference)")
    assert str(Notice("composite_residual", figures={
        "physical": "opencv", "degree": 5, "weight": 0.01, "max_px": 0.12345,
        "rms_px": 0.04321})) == (
        "composite: opencv then a polynomial residual of degree 5 (ridge weight 0.01, chosen by "
        "held-out orientations); the residual moves the physical correction by up to 0.123 px "
        "(0.0432 px RMS) modulo a homography")
    assert str(Notice("held_out_kept_lines", figures={"fit": "full"})) == (
        "held-out figures use the lines and points the full fit kept")
    tried = [{"split": "orientations", "fold": 2, "orientations": 3},
             {"split": "photos", "fold": None, "orientations": None}]
    weaker = Notice("weaker_split", figures={"split": "lines", "needed": 4, "tried": tried,
                                             "affordable": True})
    assert str(weaker) == (
        "held out by lines: the set cannot afford a stronger split (the model needs 4 line "
        "orientations in every training fold; orientations: fold 2 would keep 3; photos: the "
        "set has one)")
    unafforded = Notice("weaker_split", figures={**weaker.figures, "affordable": False})
    assert str(unafforded) == (
        str(weaker) + "; its held-out figures mostly measure an unconstrained model")
    assert str(Notice("weak_training_folds", figures={"needed": 4,
                                                      "folds": [(0, 3), (1, 2)]})) == (
        "WARNING: training folds with fewer than 4 line orientations (fold, orientations) "
        "[(0, 3), (1, 2)]: their held-out figures mostly measure the unconstrained model")
    assert str(Notice("alternate_lines")) == (
        "alternate lines held out within photos: neighbouring lines carry nearly the same "
        "information, so this underestimates the error on a new photo")
    scored = {"physical": "opencv prism", "degree": 5, "weight": 0.01, "weights": [0.001, 0.01],
              "first": True, "other": "radial"}
    assert str(Notice("composite_weight_optimistic", "composite", scored)) == (
        str(Notice("composite_scored", "composite", scored)) + "; its weight was chosen on the "
        "same held-out orientations, so its held-out figure is slightly optimistic")
