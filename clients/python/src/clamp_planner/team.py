"""What `PlannerClient.plan_followers` plans for: a team's belief and the planner's options."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from clamp_planner.options import HorizonObjective, LinkModel, Method, Model, Policy, Role, TieBreak


@dataclass(frozen=True)
class Polygon:
    """A simple polygon (m), either orientation: vertex i joins vertex i + 1, the last the first."""

    vertices: Sequence[ArrayLike]


@dataclass(frozen=True)
class Workspace:
    """The map: followers' moves stay inside `boundary` (None: unbounded) and meet no
    obstacle; under LinkModel.LINE_OF_SIGHT obstacles also block links."""

    boundary: Polygon | None = None
    obstacles: Sequence[Polygon] = ()


@dataclass(frozen=True)
class Robot:
    """A robot: its position mean (m), motion noise Q (m^2) and, for a leader, its own move (m)."""

    id: str
    role: Role | str
    mean: ArrayLike
    motion_noise: ArrayLike = ((0.04, 0.0), (0.0, 0.04))
    control: ArrayLike = (0.0, 0.0)
    # A follower's own candidate moves (m), replacing `Team.follower_actions`; None: those.
    actions: Sequence[ArrayLike] | None = None
    # This robot's range (m); a link's range is the smaller of its two ends'. None: `Team.range`.
    range: float | None = None
    # A leader's own move at each step of `Team.horizon` (m), one 2-vector per step, replacing
    # `control`; None or empty: `control` at every step. Its length is checked by the server
    # (one entry per step; 1 for a horizon of 0 or 1). Ignored for followers.
    controls: Sequence[ArrayLike] | None = None


@dataclass(frozen=True)
class Anchor:
    """A node with known position (m)."""

    id: str
    position: ArrayLike


@dataclass(frozen=True)
class Team:
    """A team's joint belief and the planning request's options.

    `covariance` is the joint covariance of the robot positions, (2n, 2n) in `robots` order
    (x0, y0, x1, y1, ...). Its size is checked by the server, not here, so that a mismatch
    comes back as the server's INVALID_ARGUMENT. Fields left at None / 0 take the server's
    documented defaults (see `proto/clamp/v1/planner.proto`).
    """

    robots: Sequence[Robot]
    covariance: ArrayLike
    range: float
    anchors: Sequence[Anchor] = ()
    model: Model | str = Model.RELATIVE_POSITION
    # 2x2 noise of eq. (22); None means the server's 0.01 I.
    relative_position_noise: ArrayLike | None = None
    # Variance of eq. (23)'s scalar noise; None means the server's 0.01.
    range_noise_variance: float | None = None
    # Candidate displacements per follower; None means North, South, East, West and Stay with 1 m steps.
    follower_actions: Sequence[ArrayLike] | None = None
    method: Method | str = Method.EXACT
    policy: Policy | str = Policy.EXPECTED_COST
    series_degree: int = 0
    monte_carlo_samples: int = 0
    seed: int = 0
    epsilon: float | None = None
    delta: float | None = None
    # The chosen action's interval is final once its width is at most this fraction of its
    # lower bound, in [0, 1); None: the server's 0.01. 0 refines to `delta` alone.
    interval_tolerance: float | None = None
    state_budget: int = 0
    action_budget: int = 0
    assume_independent: bool = False
    tie_break: TieBreak | str = TieBreak.FIRST
    # Planning-time budget in seconds: the server answers its best plan so far when it runs
    # out (PlanDiagnostics.budget_exhausted). None: no budget.
    planning_time: float | None = None
    # The map (None: the unbounded plane) and when a link exists.
    workspace: Workspace | None = None
    link_model: LinkModel | str = LinkModel.DISK
    # Steps looked ahead (receding horizon, expectimax over link states): the followers' first
    # move minimising the expected leaders' trace after `horizon` steps. 0 or 1: the one-step
    # planner (eq. 20). An integer >= 0; above the server's max_horizon (default 4) or with
    # more joint actions than `action_budget` it is the server's RESOURCE_EXHAUSTED.
    horizon: int = 1
    # Link states of a step before the last with a probability below this are not expanded
    # (the interval stays rigorous but widens), in [0, 1). None: the server's default, 0
    # (exact) for a horizon of 2, 1e-3 for 3 and 1e-2 for 4 and more.
    horizon_prune_probability: float | None = None
    # What the look-ahead minimises: the expected leaders' trace after the last step (the
    # default), or the expected sum of the traces after each step (re-planning every step, a
    # final-step cost alone lets the planner put off its gains). Ignored for a horizon of 0 or 1.
    horizon_objective: HorizonObjective | str = HorizonObjective.FINAL_TRACE

    def covariance_matrix(self) -> np.ndarray:
        return np.asarray(self.covariance, dtype=float)
