"""The client's EKF against independent formulas: the information form (eq. 5) and finite differences."""

import numpy as np

from clamp_planner.ekf import Observation, TeamEkf


def _spd(rng, n):
    a = rng.normal(size=(n, n))
    return a @ a.T + 0.1 * np.eye(n)


def _info_form(p, h, r):
    """Eq. (5): P+ = (P^-1 + H^T R^-1 H)^-1."""
    return np.linalg.inv(np.linalg.inv(p) + h.T @ np.linalg.inv(r) @ h)


def test_predict_moves_means_and_adds_motion_noise_blocks():
    ekf = TeamEkf(np.zeros(4), np.eye(4))
    ekf.predict([1.0, 2.0, -1.0, 0.0], [np.diag([0.1, 0.2]), np.diag([0.3, 0.4])])
    np.testing.assert_allclose(ekf.mean, [1.0, 2.0, -1.0, 0.0])
    np.testing.assert_allclose(ekf.covariance, np.diag([1.1, 1.2, 1.3, 1.4]))


def test_relative_position_update_matches_the_information_form():
    rng = np.random.default_rng(1)
    p = _spd(rng, 6)
    x = rng.normal(size=6)
    anchor = np.array([0.5, -1.0])
    r = np.array([[0.02, 0.005], [0.005, 0.03]])
    z1 = np.array([0.3, 0.7])  # r0 - anchor
    z2 = np.array([-1.0, 0.2])  # r0 - r2
    ekf = TeamEkf(x, p)
    used = ekf.update(
        [Observation(0, None, z1, anchor=anchor), Observation(0, 2, z2)], "relative-position", relative_position_noise=r
    )
    assert used == 2
    h = np.zeros((4, 6))
    h[0:2, 0:2] = np.eye(2)
    h[2:4, 0:2] = np.eye(2)
    h[2:4, 4:6] = -np.eye(2)
    big_r = np.kron(np.eye(2), r)
    posterior = _info_form(p, h, big_r)
    # Linear model z = H x + c: the posterior mean in information form.
    c = np.concatenate([-anchor, np.zeros(2)])
    z = np.concatenate([z1, z2])
    mean = posterior @ (np.linalg.solve(p, x) + h.T @ np.linalg.solve(big_r, z - c))
    np.testing.assert_allclose(ekf.covariance, posterior, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(ekf.mean, mean, rtol=1e-9, atol=1e-12)


def test_range_update_uses_the_finite_difference_jacobian():
    rng = np.random.default_rng(2)
    p = _spd(rng, 4)
    x = np.array([1.0, 2.0, 4.0, -1.0])
    variance = 0.01
    ekf = TeamEkf(x, p)
    ekf.update([Observation(0, 1, np.array([4.0]))], "range", range_noise_variance=variance)

    def distance(state):
        return np.linalg.norm(state[0:2] - state[2:4])

    step = 1e-6
    h = np.array([[(distance(x + step * e) - distance(x - step * e)) / (2 * step) for e in np.eye(4)]])
    posterior = _info_form(p, h, np.array([[variance]]))
    np.testing.assert_allclose(ekf.covariance, posterior, rtol=1e-6, atol=1e-9)
    gain = p @ h.T / (h @ p @ h.T + variance)
    np.testing.assert_allclose(ekf.mean, x + (gain * (4.0 - distance(x))).ravel(), rtol=1e-6, atol=1e-9)


def test_range_observation_at_zero_predicted_distance_is_skipped():
    ekf = TeamEkf(np.zeros(4), np.eye(4))
    assert ekf.update([Observation(0, 1, np.array([0.1]))], "range") == 0
    np.testing.assert_array_equal(ekf.covariance, np.eye(4))


def test_joseph_form_stays_symmetric_psd_when_badly_conditioned():
    ekf = TeamEkf(np.zeros(4), np.diag([1e6, 1e6, 1e-6, 1e-6]))
    ekf.update([Observation(0, 1, np.array([0.0, 0.0]))], "relative-position", relative_position_noise=np.eye(2) * 1e-8)
    np.testing.assert_array_equal(ekf.covariance, ekf.covariance.T)
    assert np.linalg.eigvalsh(ekf.covariance).min() > -1e-12
