"""study.report.smallest_fit_view: the fit resolution the sensitivity measurements support."""

from __future__ import annotations

import pytest

from difftrans.study.report import FIT_VIEW_TOL, smallest_fit_view


def rows(case, model, looks):
    return [{"case": case, "model": model, "fit_res": r, "look": v} for r, v in looks.items()]


def test_the_smallest_view_within_the_tolerance_of_every_larger_one():
    got = smallest_fit_view(rows("skin", "lut", {16: 0.70, 32: 0.795, 64: 0.80, 128: 0.803})
                            + rows("skin", "wrap", {16: 0.345, 32: 0.35, 64: 0.351, 128: 0.35}))
    assert got["per_case"] == {("skin", "lut"): 32, ("skin", "wrap"): 16}
    assert got["fit_res"] == 32 and got["largest"] == 128


def test_a_look_that_dips_and_recovers_is_not_converged():
    """32 is within 0.01 of 64 but not of 128: the rule compares with every larger view."""
    got = smallest_fit_view(rows("marble", "lut", {32: 0.80, 64: 0.805, 128: 0.83}))
    assert got["per_case"][("marble", "lut")] == 128


def test_the_overall_choice_covers_every_case_and_the_tolerance_is_inclusive():
    r = (rows("a", "lut", {16: 0.5, 32: 0.5 + FIT_VIEW_TOL / 2, 64: 0.5})
         + rows("b", "lut", {16: 0.4, 32: 0.43, 64: 0.43 + FIT_VIEW_TOL}))
    got = smallest_fit_view(r)
    assert got["per_case"] == {("a", "lut"): 16, ("b", "lut"): 32}
    assert got["fit_res"] == 32
    assert smallest_fit_view(rows("c", "m", {64: 0.2}))["fit_res"] == 64


def test_bad_rows_name_the_field():
    with pytest.raises(ValueError, match="^rows: no sensitivity rows"):
        smallest_fit_view([])
    with pytest.raises(ValueError, match="^rows: each row needs"):
        smallest_fit_view([{"case": "a", "model": "m", "look": 0.1}])
