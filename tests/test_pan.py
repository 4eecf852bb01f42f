"""Pan geometry: preset cell counts, masks, and bad geometry."""

import pickle

import numpy as np
import pytest

from granular_env import Pan


@pytest.mark.parametrize("radius, cells", [(10, 317), (13, 529), (17, 901), (21, 1373)])
def test_round_presets_hold_the_gauss_circle_counts(radius, cells):
    pan = Pan.round(radius_cells=radius)
    assert pan.num_cells == cells
    ys, xs = np.nonzero(pan.inside)
    cx, cy = pan.centre
    assert np.all((xs - cx) ** 2 + (ys - cy) ** 2 <= radius**2)
    # one ring of outside cells all round
    assert not pan.inside[0].any() and not pan.inside[-1].any()
    assert not pan.inside[:, 0].any() and not pan.inside[:, -1].any()


def test_default_pan_is_a_26cm_frying_pan():
    pan = Pan.round()
    assert pan.cell == pytest.approx(0.26 / 21)
    assert pan.wall_height == pytest.approx(0.05)
    assert pan.radius == pytest.approx(10 * pan.cell)


def test_wall_cells_are_inside_cells_touching_the_outside():
    pan = Pan.round(10)
    wall = pan.wall
    assert np.all(pan.inside[wall])
    cy, cx = 11, 11
    assert not wall[cy, cx]
    assert wall[cy, cx + 10] and wall[cy + 10, cx]


def test_rectangle_has_width_times_depth_cells():
    pan = Pan.rectangle(21, 15)
    assert pan.num_cells == 21 * 15
    assert pan.shape == (17, 23)


def test_pan_pickles():
    pan = Pan.round(13)
    copy = pickle.loads(pickle.dumps(pan))
    assert np.array_equal(copy.inside, pan.inside) and copy.cell == pan.cell


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda: Pan.round(radius_cells=1.5), r"radius_cells must be in \[2, 200\]"),
        (lambda: Pan.round(radius_cells=10, diameter=0), "diameter must be a finite number > 0"),
        (lambda: Pan([[0, 0], [8, 0], [2, 2], [0, 8]], cell=0.01, wall_height=0.05), "convex"),
        (lambda: Pan([[0, 0], [8, 0], [0, 8]], cell=0.0, wall_height=0.05), "cell must be a finite number > 0"),
        (lambda: Pan([[0, 0], [8, 0], [0, 8]], cell=-1, wall_height=0.05), "cell must be a finite number > 0"),
        (lambda: Pan([[0, 0], [8, 0], [0, 8]], cell=0.01, wall_height=0), "wall_height"),
        (lambda: Pan([[0, 0], [8, 0]], cell=0.01, wall_height=0.05), r"shape \(N >= 3, 2\)"),
        (lambda: Pan.rectangle(2, 10), "width_cells must be in 3..401, got 2"),
    ],
)
def test_bad_geometry_raises_value_error(make, message):
    with pytest.raises(ValueError, match=message):
        make()


def test_wrong_types_raise_type_error():
    with pytest.raises(TypeError, match="radius_cells must be a number"):
        Pan.round(radius_cells="10")
    with pytest.raises(TypeError, match="width_cells must be an int"):
        Pan.rectangle(10.5, 10)
