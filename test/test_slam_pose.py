"""SE(2) helpers: single poses (worked out in plain floats) agree with stacks (numpy)."""

from __future__ import annotations

import numpy as np

from s2l_slam.slam.pose import between, compose, compose_covariance, inverse, rotated_covariance, transform_points

RNG = np.random.default_rng(5)
A = RNG.normal(size=(200, 3)) * (5.0, 5.0, 4.0)
B = RNG.normal(size=(200, 3)) * (5.0, 5.0, 4.0)


def test_single_poses_give_what_the_stacked_form_gives():
    for f in (compose, between):
        stacked = f(A, B)
        assert np.array_equal(np.array([f(a, b) for a, b in zip(A, B)]), stacked)
    assert np.array_equal(np.array([inverse(a) for a in A]), inverse(A))
    assert np.all((inverse(A)[:, 2] >= -np.pi) & (inverse(A)[:, 2] < np.pi))


def test_compose_and_between_undo_each_other():
    np.testing.assert_allclose(between(A, compose(A, B))[:, :2], B[:, :2], atol=1e-9)
    np.testing.assert_allclose(np.cos(between(A, compose(A, B))[:, 2] - B[:, 2]), 1.0)
    np.testing.assert_allclose(compose(A[0], inverse(A[0])), 0.0, atol=1e-12)


def test_points_transform_by_one_pose_or_by_one_pose_each():
    points = RNG.normal(size=(200, 2))
    one_each = transform_points(A, points)
    np.testing.assert_allclose(one_each, np.array([transform_points(a, p[None])[0] for a, p in zip(A, points)]), atol=1e-12)
    np.testing.assert_allclose(transform_points(A[0], points), compose(A[0], np.c_[points, np.zeros(200)])[:, :2], atol=1e-12)


def test_compose_covariance_is_the_first_order_spread_of_composed_poses():
    # numerical Jacobians of compose(a, b) in a (parent frame) and in b (a's frame)
    rng = np.random.default_rng(3)
    a, b = np.array([1.0, -2.0, 2.0]), np.array([3.0, 1.5, -0.4])
    cov_a, cov_b = (m @ m.T for m in rng.normal(0.0, 0.1, (2, 3, 3)))
    eps = 1e-6
    jac_a = np.column_stack([(compose(a + e, b) - compose(a - e, b)) / (2 * eps) for e in np.eye(3) * eps])
    jac_b = np.column_stack([(compose(a, b + e) - compose(a, b - e)) / (2 * eps) for e in np.eye(3) * eps])
    np.testing.assert_allclose(compose_covariance(a, cov_a, b, cov_b), jac_a @ cov_a @ jac_a.T + jac_b @ cov_b @ jac_b.T,
                               atol=1e-8)
    # a covariance in a frame turned by theta, in the parent frame, and back
    np.testing.assert_allclose(rotated_covariance(rotated_covariance(cov_b, 0.7), -0.7), cov_b, atol=1e-15)
    np.testing.assert_allclose(rotated_covariance(np.diag([4.0, 1.0, 0.5]), np.pi / 2), np.diag([1.0, 4.0, 0.5]), atol=1e-15)
