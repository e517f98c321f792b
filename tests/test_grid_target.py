"""calib.target: the dot-grid object frame and the command-line parsers."""

import numpy as np
import pytest

from calib.target import DotGrid, dot_grid_from_strings, parse_grid, parse_length_mm


def test_points_follow_the_object_frame():
    g = DotGrid(7, 7, 19.0, 9.5)
    p = g.points_in_obj()
    assert p.shape == (49, 3)
    np.testing.assert_array_equal(p[g.index(3, 3)], [0.0, 0.0, 0.0])  # origin at the centre dot
    np.testing.assert_array_equal(p[g.index(3, 4)], [19.0, 0.0, 0.0])  # x along the columns
    np.testing.assert_array_equal(p[g.index(4, 3)], [0.0, 19.0, 0.0])  # y along the rows
    np.testing.assert_array_equal(g.rows_cols()[10], [1, 3])  # row-major index


def test_even_grid_is_centred_between_dots():
    g = DotGrid(8, 10, 25.0, 15.0)
    p = g.points_in_obj()
    np.testing.assert_allclose(p.mean(axis=0), 0.0, atol=1e-12)
    np.testing.assert_allclose(p[0], [-112.5, -87.5, 0.0])


@pytest.mark.parametrize("text, expected", [("7x7", (7, 7)), ("8X10", (8, 10)), (" 3 x 5 ", (3, 5))])
def test_parse_grid(text, expected):
    assert parse_grid(text) == expected


@pytest.mark.parametrize("text", ["0x7", "7x0", "1x7", "7", "7x", "x7", "-3x3", "7x7x7", "a x b", ""])
def test_parse_grid_rejects(text):
    with pytest.raises(ValueError, match="grid"):
        parse_grid(text)


@pytest.mark.parametrize("text, mm", [("19mm", 19.0), ("0.75in", 19.05), ("1.9 cm", 19.0),
                                      (".5m", 500.0), ("2.5e1MM", 25.0), ("19", 19.0)])
def test_parse_length(text, mm):
    assert parse_length_mm(text) == pytest.approx(mm, rel=1e-12)  # exact up to float rounding


@pytest.mark.parametrize("text", ["-1mm", "0mm", "-19", "mm", "19 furlongs", "19px", "1,5mm", ""])
def test_parse_length_rejects(text):
    with pytest.raises(ValueError, match="length"):
        parse_length_mm(text)


def test_dot_grid_validation():
    assert dot_grid_from_strings("7x7", "19mm", "9.5mm") == DotGrid(7, 7, 19.0, 9.5)
    for bad in (dict(rows=1), dict(cols=2.5), dict(pitch_mm=-1.0), dict(dot_diameter_mm=0.0),
                dict(dot_diameter_mm=19.0), dict(pitch_mm=float("nan"))):
        kwargs = dict(rows=7, cols=7, pitch_mm=19.0, dot_diameter_mm=9.5) | bad
        with pytest.raises(ValueError, match="DotGrid"):
            DotGrid(**kwargs)
