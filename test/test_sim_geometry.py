"""Ray casting and polygon helpers against analytic answers."""

import math

import numpy as np
import pytest

from s2l_slam.sim.geometry import (
    circle_polygon,
    compose,
    points_in_polygon,
    polygon_segments,
    ray_cast,
    ray_hits,
)

SQUARE = polygon_segments(np.array([[-5.0, -5.0], [5.0, -5.0], [5.0, 5.0], [-5.0, 5.0]]))


def test_square_room_distances_are_analytic():
    angles = np.linspace(-math.pi, math.pi, 721)
    ranges, index = ray_cast(SQUARE, (0.0, 0.0), angles, 20.0)
    expected = 5.0 / np.maximum(np.abs(np.cos(angles)), np.abs(np.sin(angles)))
    np.testing.assert_allclose(ranges, expected, rtol=1e-12)
    # Facing +x the ray hits the east wall (row 1 of the outline), facing +y the north wall.
    _, idx = ray_cast(SQUARE, (0.0, 0.0), np.array([0.0, math.pi / 2]), 20.0)
    assert idx.tolist() == [1, 2]
    assert np.all(index >= 0)


def test_off_centre_origin():
    ranges, _ = ray_cast(SQUARE, (2.0, -1.0), np.array([0.0, math.pi / 2, math.pi, -math.pi / 2, math.atan2(6, 3)]), 20.0)
    np.testing.assert_allclose(ranges, [3.0, 6.0, 7.0, 4.0, math.hypot(3, 6)], rtol=1e-12)


def test_circle_distances_lie_between_inscribed_and_circumscribed_radius():
    sides, radius = 64, 3.0
    segments = polygon_segments(circle_polygon((1.0, 2.0), radius, sides))
    ranges, _ = ray_cast(segments, (1.0, 2.0), np.linspace(0, 2 * math.pi, 1000, endpoint=False), 10.0)
    assert np.all(ranges <= radius + 1e-12)
    assert np.all(ranges >= radius * math.cos(math.pi / sides) - 1e-12)


def test_beyond_max_range_is_inf_and_minus_one():
    ranges, index = ray_cast(SQUARE, (0.0, 0.0), np.array([0.0, math.pi / 4]), 6.0)
    assert ranges[0] == pytest.approx(5.0)
    assert ranges[1] == math.inf and index[1] == -1  # the corner is 7.07 m away


def test_no_segments_and_rays_leaving_a_wall():
    ranges, index = ray_cast(np.zeros((0, 4)), (0.0, 0.0), np.array([0.0]), 10.0)
    assert ranges[0] == math.inf and index[0] == -1
    # Standing on the east wall and looking back into the room: the wall itself is not a hit.
    ranges, _ = ray_cast(SQUARE, (5.0, 0.0), np.array([math.pi]), 20.0)
    assert ranges[0] == pytest.approx(10.0)


def test_chunked_cast_equals_direct_minimum():
    rng = np.random.default_rng(0)
    segments = rng.uniform(-10, 10, size=(300, 4))
    angles = rng.uniform(-math.pi, math.pi, size=3000)  # more rays than one chunk holds
    ranges, index = ray_cast(segments, (0.3, -0.2), angles, 50.0)
    direct = ray_hits(segments, (0.3, -0.2), angles)
    np.testing.assert_allclose(ranges, direct.min(axis=1))
    hit = np.isfinite(ranges)
    np.testing.assert_array_equal(index[hit], direct.argmin(axis=1)[hit])


def test_points_in_concave_polygon():
    ell = np.array([[0, 0], [4, 0], [4, 1], [1, 1], [1, 4], [0, 4]], dtype=float)
    points = np.array([[0.5, 0.5], [3.5, 0.5], [0.5, 3.5], [2, 2], [3.5, 3.5], [-1, 0.5], [5, 0.5]])
    assert points_in_polygon(points, ell).tolist() == [True, True, True, False, False, False, False]


def test_compose_places_a_mounted_sensor():
    np.testing.assert_allclose(compose((1.0, 2.0, math.pi / 2), (0.5, 0.0, 0.1)), [1.0, 2.5, math.pi / 2 + 0.1])
