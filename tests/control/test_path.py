import math

import numpy as np
import pytest

from lbdrake.control.path import Path, pure_pursuit_steer


def test_arc_length_and_extension():
    p = Path([[0, 0], [3, 0], [3, 4]])
    assert p.length == pytest.approx(7.0)
    np.testing.assert_allclose(p.point_at(5.0), [3, 2])
    np.testing.assert_allclose(p.point_at(-1.5), [-1.5, 0])  # before the first point
    np.testing.assert_allclose(p.point_at(8.0), [3, 5])  # after the last
    assert p.heading_at(5.0) == pytest.approx(math.pi / 2)


def test_project_gives_arc_length_and_signed_offset():
    p = Path([[0, 0], [3, 0], [3, 4]])
    s, lat = p.project([1.0, 0.5])
    assert s == pytest.approx(1.0) and lat == pytest.approx(0.5)  # left of the path is +
    s, lat = p.project([-2.0, -0.2])
    assert s == pytest.approx(-2.0) and lat == pytest.approx(-0.2)
    s, lat = p.project([3.5, 2.0])
    assert s == pytest.approx(5.0) and lat == pytest.approx(-0.5)


def test_project_is_the_closest_point_of_a_dense_sampling():
    rng = np.random.default_rng(7)
    for _ in range(20):
        path = Path(np.cumsum(rng.normal(size=(rng.integers(2, 6), 2)) * 3.0, axis=0))
        s_dense = np.linspace(-20.0, path.length + 20.0, 40001)  # includes both extensions
        dense = path.points_at(s_dense)
        for q in rng.normal(size=(20, 2)) * 6.0:
            s, lat = path.project(q)
            d_best = np.min(np.linalg.norm(dense - q, axis=1))
            assert np.linalg.norm(path.point_at(s) - q) == pytest.approx(d_best, abs=2e-3)
            assert abs(lat) <= np.linalg.norm(path.point_at(s) - q) + 1e-9


def test_pure_pursuit_steers_toward_the_path():
    p = Path([[0, 0], [10, 0]])
    assert pure_pursuit_steer(0, 0, 0, p, 1.0, 0.4) == pytest.approx(0.0)
    assert pure_pursuit_steer(0, 0.5, 0, p, 1.0, 0.4) < 0  # left of the path: steer right
    assert pure_pursuit_steer(0, -0.5, 0, p, 1.0, 0.4) > 0


def test_bad_paths_are_rejected():
    with pytest.raises(ValueError):
        Path([[0, 0]])
    with pytest.raises(ValueError):
        Path([[0, 0], [0, 0], [1, 1]])


def test_crossing_of_two_paths_is_where_they_meet():
    from lbdrake.control.path import Path

    rover = Path([[0.0, 0.0], [2.0, 0.0], [2.0, 3.0]])
    lane = Path([[-1.0, 2.0], [5.0, 2.0]])
    assert rover.crossing(lane) == pytest.approx((2.0 + 2.0, 3.0))  # 2 m along, then 2 m up
    # The other path's end segments extend (an agent starts before its first point) ...
    assert Path([[0.0, 0.0], [10.0, 0.0]]).crossing(Path([[4.0, 5.0], [4.0, 3.0]])) == pytest.approx((4.0, 5.0))
    # ... but parallel paths and a crossing beyond this path's end do not meet.
    assert Path([[0.0, 0.0], [10.0, 0.0]]).crossing(Path([[0.0, 1.0], [10.0, 1.0]])) is None
    assert Path([[0.0, 0.0], [1.0, 0.0]]).crossing(Path([[4.0, 5.0], [4.0, 3.0]])) is None
