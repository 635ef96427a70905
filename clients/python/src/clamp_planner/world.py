"""The simulated true world of the paper's CLAMP-LF study (Section V.B, Table I).

Layout (Table I): anchor A = (0, 0); robots r1 = (0, 3), r2 = (3, 5), r3 = (4, 2). The pairwise
distances are Table I's (3, 5.83, 4.47, 3.61, 4.12, 3.16 m). r1 is the leader; its task is a goal
in the opposite diagonal corner of a 20 m x 20 m field, (20, 20), which it heads for straight at
1 m per step. r2 and r3 are followers. Q_i = diag(0.04, 0.04) (Section V.A), rho = 5 m.

Truth moves by eq. (21) with w_i ~ N(0, Q_i). A link (i, j) is measured, by eq. (22) or (23),
only while its TRUE distance is within rho (eq. 3).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from clamp_planner.ekf import Observation
from clamp_planner.options import Model, Role


@dataclass(frozen=True)
class RobotSetup:
    id: str
    role: Role
    start: tuple[float, float]


@dataclass(frozen=True)
class Layout:
    robots: tuple[RobotSetup, ...] = (
        RobotSetup("r1", Role.LEADER, (0.0, 3.0)),
        RobotSetup("r2", Role.FOLLOWER, (3.0, 5.0)),
        RobotSetup("r3", Role.FOLLOWER, (4.0, 2.0)),
    )
    anchors: tuple[tuple[str, tuple[float, float]], ...] = (("A", (0.0, 0.0)),)
    leader_goal: tuple[float, float] = (20.0, 20.0)
    leader_speed: float = 1.0
    motion_noise: tuple[tuple[float, float], tuple[float, float]] = ((0.04, 0.0), (0.0, 0.04))
    range: float = 5.0
    relative_position_noise: tuple[tuple[float, float], tuple[float, float]] = ((0.01, 0.0), (0.0, 0.01))
    range_noise_variance: float = 0.01
    # The robots know their initial positions (Section II.A): the belief starts exact.
    initial_covariance: float = 0.0

    def leader_indices(self) -> list[int]:
        return [i for i, r in enumerate(self.robots) if r.role is Role.LEADER]

    def node_names(self) -> list[str]:
        return [r.id for r in self.robots] + [name for name, _ in self.anchors]


@dataclass
class World:
    """True robot positions and the noise that corrupts motion and measurements."""

    layout: Layout
    rng: np.random.Generator
    positions: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.positions = np.array([r.start for r in self.layout.robots], dtype=float)

    @property
    def anchor_positions(self) -> np.ndarray:
        return np.array([p for _, p in self.layout.anchors], dtype=float).reshape(-1, 2)

    def move(self, controls: ArrayLike) -> None:
        """Eq. (21): p_i <- p_i + u_i + w_i."""
        u = np.asarray(controls, dtype=float).reshape(self.positions.shape)
        q = np.asarray(self.layout.motion_noise, dtype=float)
        noise = self.rng.multivariate_normal(np.zeros(2), q, size=len(self.positions))
        self.positions = self.positions + u + noise

    def links_in_range(self) -> list[tuple[int, int | None, int | None]]:
        """(robot i, robot j or None, anchor k or None) for every link with true distance <= rho."""
        links: list[tuple[int, int | None, int | None]] = []
        n = len(self.positions)
        for i in range(n):
            for k, anchor in enumerate(self.anchor_positions):
                if np.linalg.norm(self.positions[i] - anchor) <= self.layout.range:
                    links.append((i, None, k))
            for j in range(i + 1, n):
                if np.linalg.norm(self.positions[i] - self.positions[j]) <= self.layout.range:
                    links.append((i, j, None))
        return links

    def observe(self, model: Model | str) -> tuple[list[Observation], list[str]]:
        """Noisy measurements of every link in range, eq. (22) or (23), and the links' names."""
        model = Model(model)
        names = self.layout.node_names()
        n = len(self.positions)
        observations: list[Observation] = []
        present: list[str] = []
        r = np.asarray(self.layout.relative_position_noise, dtype=float)
        for i, j, k in self.links_in_range():
            other = self.positions[j] if j is not None else self.anchor_positions[k or 0]
            delta = self.positions[i] - other
            if model is Model.RELATIVE_POSITION:
                z = delta + self.rng.multivariate_normal(np.zeros(2), r)
            else:
                z = np.array([np.linalg.norm(delta) + self.rng.normal(0.0, np.sqrt(self.layout.range_noise_variance))])
            anchor = None if k is None else self.anchor_positions[k]
            observations.append(Observation(i=i, j=j, z=z, anchor=anchor))
            present.append(f"{names[i]}-{names[j] if j is not None else names[n + (k or 0)]}")
        return observations, present


def leader_control(estimate: ArrayLike, goal: Sequence[float], speed: float) -> np.ndarray:
    """Straight toward the goal from the leader's own estimate, at most `speed` metres."""
    to_goal = np.asarray(goal, dtype=float) - np.asarray(estimate, dtype=float)
    distance = float(np.linalg.norm(to_goal))
    step = to_goal if distance <= speed else to_goal * (speed / distance)
    return np.asarray(step, dtype=float)
