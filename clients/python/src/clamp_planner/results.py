"""What the client returns: numpy arrays and small frozen dataclasses."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from clamp_planner.options import Regulation


@dataclass(frozen=True)
class Connectivity:
    """The answer to `predict_connectivity`, one entry per queried link, in order."""

    # P(connected) in [0, 1], shape (k,).
    probabilities: np.ndarray
    # Distance between the predicted means (m), shape (k,).
    mean_distances: np.ndarray
    # For PAPER: which regulation of Algorithm 1 decided the value; None otherwise.
    regulations: tuple[Regulation | None, ...]
    # For PAPER and SERIES: the series value before clamping; None when the server sent none.
    raw_series: tuple[float | None, ...]

    def __len__(self) -> int:
        return int(self.probabilities.shape[0])


@dataclass(frozen=True)
class FollowerCommand:
    robot_id: str
    # Planned displacement (m), shape (2,).
    control: np.ndarray
    # How many of the follower's candidate moves were feasible in the workspace.
    feasible_actions: int = 0


@dataclass(frozen=True)
class PlannedLink:
    node_a: str
    node_b: str
    probability: float
    mean_distance: float


@dataclass(frozen=True)
class PlanDiagnostics:
    """How the planner reached its answer (the response's fields besides the commands)."""

    # Expected trace of the leaders' posterior covariance (eqs. 19-20), m^2.
    expected_cost: float
    # A rigorous interval containing the exact expected cost.
    expected_cost_lower: float
    expected_cost_upper: float
    cost_exact: bool
    actions_exhaustive: bool
    states_evaluated: int
    actions_evaluated: int
    tied_actions: int
    links: tuple[PlannedLink, ...]
    # The request's planning_time ran out: the best plan found so far, its interval rigorous.
    budget_exhausted: bool = False
    # Steps looked ahead: 1 for the one-step planner (0 from a server that predates the
    # horizon and so ignored it). Above 1 the cost fields are the expected leaders' trace after
    # that many steps, and states/actions_evaluated count the work of every step.
    horizon: int = 1
    # Beliefs whose joint actions were evaluated in the look-ahead (1 for the one-step planner).
    nodes_expanded: int = 1
    # Joint actions of the look-ahead skipped because their lower bound exceeded a better one's
    # upper bound.
    actions_pruned: int = 0


@dataclass(frozen=True)
class Plan:
    """The followers' next move: one command per follower, in request order."""

    commands: tuple[FollowerCommand, ...]
    diagnostics: PlanDiagnostics

    def controls(self) -> dict[str, np.ndarray]:
        """Follower id -> displacement (m)."""
        return {command.robot_id: command.control for command in self.commands}
