"""The CLAMP-LF loop: true world, the client's EKF, and the planner service each step.

Each step k:
 1. the leader picks its move toward its goal from its own estimate;
 2. the followers' moves come from `plan` (the service's PlanFollowers) given the current belief;
 3. the world moves (eq. 21) and the EKF predicts;
 4. links whose true distance is within rho are measured (eq. 22/23) and the EKF updates.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from clamp_planner.ekf import TeamEkf
from clamp_planner.options import Method, Model, Policy
from clamp_planner.results import Plan
from clamp_planner.team import Anchor, Robot, Team
from clamp_planner.world import Layout, World, leader_control

# The paper's follower actions, spelled out: a one-letter "S" for South next to "Stay" read as
# the same action in the demo's output.
_LABELS = {
    (0.0, 1.0): "North",
    (0.0, -1.0): "South",
    (1.0, 0.0): "East",
    (-1.0, 0.0): "West",
    (0.0, 0.0): "Stay",
}


@dataclass(frozen=True)
class StepRecord:
    step: int
    true_positions: np.ndarray  # (n, 2) after the move
    estimates: np.ndarray  # (n, 2) after the update
    leader_trace: float  # trace of the leaders' posterior covariance blocks (m^2)
    links: tuple[str, ...]  # links measured this step, e.g. "r1-A"
    commands: dict[str, np.ndarray]
    expected_cost: float  # the planner's prediction of leader_trace


def command_label(control: np.ndarray) -> str:
    """North, South, East, West or Stay for the 1 m grid actions, else "(dx,dy)" in metres."""
    key = (round(float(control[0]), 9) + 0.0, round(float(control[1]), 9) + 0.0)
    return _LABELS.get(key, f"({control[0]:.2f},{control[1]:.2f})")


@dataclass
class ClampLoop:
    layout: Layout
    plan: Callable[[Team], Plan]
    policy: Policy | str = Policy.EXPECTED_COST
    model: Model | str = Model.RELATIVE_POSITION
    method: Method | str = Method.EXACT
    seed: int = 0

    def __post_init__(self) -> None:
        self.world = World(self.layout, np.random.default_rng(self.seed))
        n = len(self.layout.robots)
        self.ekf = TeamEkf(self.world.positions.reshape(-1), self.layout.initial_covariance * np.eye(2 * n))
        self.step_index = 0

    def team(self, leader_controls: dict[int, np.ndarray]) -> Team:
        """The current belief as a planning request."""
        robots = [
            Robot(
                id=setup.id,
                role=setup.role,
                mean=self.ekf.position(i),
                motion_noise=self.layout.motion_noise,
                control=leader_controls.get(i, np.zeros(2)),
            )
            for i, setup in enumerate(self.layout.robots)
        ]
        return Team(
            robots=robots,
            anchors=[Anchor(name, position) for name, position in self.layout.anchors],
            covariance=self.ekf.covariance,
            range=self.layout.range,
            model=self.model,
            relative_position_noise=self.layout.relative_position_noise,
            range_noise_variance=self.layout.range_noise_variance,
            method=self.method,
            policy=self.policy,
            seed=self.seed,
        )

    def leader_trace(self) -> float:
        return float(sum(np.trace(self.ekf.block(i)) for i in self.layout.leader_indices()))

    def step(self) -> StepRecord:
        self.step_index += 1
        leaders = {
            i: leader_control(self.ekf.position(i), self.layout.leader_goal, self.layout.leader_speed)
            for i in self.layout.leader_indices()
        }
        plan = self.plan(self.team(leaders))
        commands = plan.controls()
        controls = np.zeros((len(self.layout.robots), 2))
        for i, setup in enumerate(self.layout.robots):
            if i in leaders:
                controls[i] = leaders[i]
            elif setup.id in commands:
                controls[i] = commands[setup.id]
            else:
                raise ValueError(f"the plan has no command for follower {setup.id}")
        self.world.move(controls)
        self.ekf.predict(controls.reshape(-1), [self.layout.motion_noise] * len(self.layout.robots))
        observations, links = self.world.observe(self.model)
        self.ekf.update(
            observations,
            self.model,
            relative_position_noise=self.layout.relative_position_noise,
            range_noise_variance=self.layout.range_noise_variance,
        )
        return StepRecord(
            step=self.step_index,
            true_positions=self.world.positions.copy(),
            estimates=self.ekf.mean.reshape(-1, 2).copy(),
            leader_trace=self.leader_trace(),
            links=tuple(links),
            commands=commands,
            expected_cost=plan.diagnostics.expected_cost,
        )

    def run(self, steps: int, on_step: Callable[[StepRecord], None] | None = None) -> list[StepRecord]:
        records = []
        for _ in range(steps):
            record = self.step()
            if on_step is not None:
                on_step(record)
            records.append(record)
        return records
