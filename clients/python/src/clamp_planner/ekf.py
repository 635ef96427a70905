"""The team's EKF over stacked robot positions, kept by the client (the service is stateless).

State: p = [p_1, ..., p_n] (2n), robots in team order; anchors are known and not in the state.
Motion, eq. (21): p_i <- p_i + u_i + w_i, w_i ~ N(0, Q_i), so P <- P + blockdiag(Q_i).
Measurements of a link (i, j), j a robot or an anchor:
  relative position, eq. (22): z = p_i - p_j + v, v ~ N(0, R), H block row eq. (24);
  range, eq. (23): z = |p_i - p_j| + v, v ~ N(0, sigma^2), H block row eq. (25), linearised at
  the predicted means.
All links of a step are stacked into one update. The covariance update uses the Joseph form
(I - K H) P (I - K H)^T + K R K^T, which stays symmetric PSD under rounding.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from clamp_planner.options import Model


@dataclass(frozen=True)
class Observation:
    """One link's measurement: robot `i` against robot `j` or, if `anchor` is set, that anchor."""

    i: int
    j: int | None
    z: np.ndarray
    anchor: np.ndarray | None = None


class TeamEkf:
    def __init__(self, mean: ArrayLike, covariance: ArrayLike) -> None:
        self.mean = np.array(mean, dtype=float).reshape(-1)
        self.covariance = np.array(covariance, dtype=float)
        n2 = self.mean.shape[0]
        if n2 % 2 or self.covariance.shape != (n2, n2):
            raise ValueError(f"need a 2n mean and a (2n, 2n) covariance, got {self.mean.shape}, {self.covariance.shape}")

    @property
    def robot_count(self) -> int:
        return self.mean.shape[0] // 2

    def position(self, i: int) -> np.ndarray:
        return self.mean[2 * i : 2 * i + 2].copy()

    def block(self, i: int) -> np.ndarray:
        return self.covariance[2 * i : 2 * i + 2, 2 * i : 2 * i + 2].copy()

    def predict(self, controls: ArrayLike, motion_noises: Sequence[ArrayLike]) -> None:
        """Eq. (21) in expectation: means move by their controls, covariance grows by Q_i."""
        u = np.asarray(controls, dtype=float).reshape(-1)
        if u.shape != self.mean.shape or len(motion_noises) != self.robot_count:
            raise ValueError("one control and one motion noise per robot")
        self.mean = self.mean + u
        for i, q in enumerate(motion_noises):
            self.covariance[2 * i : 2 * i + 2, 2 * i : 2 * i + 2] += np.asarray(q, dtype=float)

    def update(
        self,
        observations: Sequence[Observation],
        model: Model | str,
        *,
        relative_position_noise: ArrayLike = ((0.01, 0.0), (0.0, 0.01)),
        range_noise_variance: float = 0.01,
    ) -> int:
        """One stacked EKF update with every observation; returns how many were used.

        A range observation whose predicted distance is ~0 is skipped: eq. (25)'s Jacobian is
        undefined there.
        """
        model = Model(model)
        n2 = self.mean.shape[0]
        rows: list[np.ndarray] = []
        residuals: list[np.ndarray] = []
        noises: list[np.ndarray] = []
        for obs in observations:
            other = obs.anchor if obs.j is None else self.position(obs.j)
            if other is None:
                raise ValueError("an observation needs a robot j or an anchor position")
            delta = self.position(obs.i) - other
            if model is Model.RELATIVE_POSITION:
                h = np.zeros((2, n2))
                h[:, 2 * obs.i : 2 * obs.i + 2] = np.eye(2)
                if obs.j is not None:
                    h[:, 2 * obs.j : 2 * obs.j + 2] = -np.eye(2)
                rows.append(h)
                residuals.append(np.asarray(obs.z, dtype=float).reshape(2) - delta)
                noises.append(np.asarray(relative_position_noise, dtype=float))
            else:
                distance = float(np.hypot(*delta))
                if distance < 1e-9:
                    continue
                h = np.zeros((1, n2))
                h[0, 2 * obs.i : 2 * obs.i + 2] = delta / distance
                if obs.j is not None:
                    h[0, 2 * obs.j : 2 * obs.j + 2] = -delta / distance
                rows.append(h)
                residuals.append(np.asarray(obs.z, dtype=float).reshape(1) - distance)
                noises.append(np.array([[float(range_noise_variance)]]))
        if not rows:
            return 0
        h = np.vstack(rows)
        r = _block_diag(noises)
        innovation = np.concatenate(residuals)
        p = self.covariance
        s = h @ p @ h.T + r
        # K = P H^T S^-1, via a solve with the symmetric S rather than an explicit inverse.
        gain = np.linalg.solve(s, h @ p).T
        self.mean = self.mean + gain @ innovation
        i_kh = np.eye(n2) - gain @ h
        joseph = i_kh @ p @ i_kh.T + gain @ r @ gain.T
        self.covariance = 0.5 * (joseph + joseph.T)
        return len(rows)


def _block_diag(blocks: Sequence[np.ndarray]) -> np.ndarray:
    size = sum(b.shape[0] for b in blocks)
    out = np.zeros((size, size))
    at = 0
    for b in blocks:
        k = b.shape[0]
        out[at : at + k, at : at + k] = b
        at += k
    return out
