"""The simulated world (Table I) and the loop's bookkeeping, without a server."""

import itertools

import numpy as np
import pytest

from clamp_planner.loop import ClampLoop, command_label
from clamp_planner.results import FollowerCommand, Plan, PlanDiagnostics
from clamp_planner.world import Layout, World, leader_control


def _plan_stay(team):
    followers = [r for r in team.robots if str(getattr(r.role, "value", r.role)) == "follower"]
    return Plan(
        commands=tuple(FollowerCommand(r.id, np.zeros(2)) for r in followers),
        diagnostics=PlanDiagnostics(0.0, 0.0, 0.0, True, True, 0, 0, 1, ()),
    )


def test_layout_reproduces_table_one_distances():
    layout = Layout()
    nodes = {name: np.array(p) for name, p in layout.anchors}
    nodes.update({r.id: np.array(r.start) for r in layout.robots})
    table = {("A", "r1"): 3.0, ("A", "r2"): 5.83, ("A", "r3"): 4.47, ("r1", "r2"): 3.61, ("r1", "r3"): 4.12, ("r2", "r3"): 3.16}
    for (a, b), expected in table.items():
        assert np.linalg.norm(nodes[a] - nodes[b]) == pytest.approx(expected, abs=0.005)


def test_only_links_within_true_range_are_measured():
    world = World(Layout(), np.random.default_rng(0))
    _, links = world.observe("relative-position")
    # A-r2 is 5.83 m > rho = 5 m (Table I); the other five are in range.
    assert sorted(links) == sorted(["r1-A", "r1-r2", "r1-r3", "r2-r3", "r3-A"])


def test_leader_heads_straight_for_the_goal_one_metre_a_step():
    u = leader_control((0.0, 3.0), (20.0, 20.0), 1.0)
    assert np.linalg.norm(u) == pytest.approx(1.0)
    np.testing.assert_allclose(u / np.linalg.norm(u), np.array([20.0, 17.0]) / np.hypot(20.0, 17.0))
    np.testing.assert_allclose(leader_control((19.5, 20.0), (20.0, 20.0), 1.0), [0.5, 0.0])


def test_command_labels_name_the_paper_actions():
    labels = [command_label(np.array(a)) for a in ([0, 1], [0, -1], [1, 0], [-1, 0], [0, 0])]
    assert labels == ["North", "South", "East", "West", "Stay"]
    assert command_label(np.array([0.5, 0.5])) == "(0.50,0.50)"


def test_loop_is_deterministic_given_the_seed():
    a = ClampLoop(Layout(), _plan_stay, seed=5).run(5)
    b = ClampLoop(Layout(), _plan_stay, seed=5).run(5)
    c = ClampLoop(Layout(), _plan_stay, seed=6).run(5)
    np.testing.assert_array_equal(a[-1].true_positions, b[-1].true_positions)
    assert not np.array_equal(a[-1].true_positions, c[-1].true_positions)


def test_loop_refuses_a_plan_missing_a_follower():
    def plan_one(team):
        return Plan(commands=(FollowerCommand("r2", np.zeros(2)),), diagnostics=_plan_stay(team).diagnostics)

    with pytest.raises(ValueError, match="r3"):
        ClampLoop(Layout(), plan_one).step()


def _mean_nees(model, runs, steps):
    nees = []
    for seed in range(runs):
        loop = ClampLoop(Layout(), _plan_stay, model=model, seed=seed)
        loop.run(steps)
        error = loop.world.positions.reshape(-1) - loop.ekf.mean
        nees.append(error @ np.linalg.solve(loop.ekf.covariance, error))
    return float(np.mean(nees))


def test_linear_filter_is_consistent_with_the_simulated_world():
    # Normalised estimation error squared: with the linear model (22) the EKF is the exact
    # Kalman filter, so NEES ~ chi^2_6; the mean of 300 runs is 6 +- 0.2 (1 sigma): allow 4 sigma.
    runs = 300
    assert abs(_mean_nees("relative-position", runs, 8) - 6.0) < 4 * np.sqrt(12 / runs)


def test_range_filter_is_nearly_consistent_over_a_short_run():
    # With ranges (23) and one anchor, rotating the whole team about A is unobservable and the
    # linearised EKF becomes over-confident there (the classic EKF inconsistency): over 8 steps
    # we measured a mean NEES of 6.8 and 9.9 over 20. Bound it at 1.5x the dimension; a wrong
    # Jacobian (eq. 25) sign gives ~2e4.
    assert 6.0 - 0.8 < _mean_nees("range", 300, 8) < 9.0


def test_leader_trace_is_the_leader_block_of_the_belief():
    loop = ClampLoop(Layout(), _plan_stay, seed=1)
    record = loop.step()
    assert record.leader_trace == pytest.approx(np.trace(loop.ekf.covariance[0:2, 0:2]))
    assert record.leader_trace > 0
    # The leader's covariance after predicting alone would be Q (trace 0.08); the update shrinks it.
    assert record.leader_trace < 0.08


def test_links_are_named_robot_first():
    world = World(Layout(), np.random.default_rng(0))
    names = Layout().node_names()
    for (i, j, k) in world.links_in_range():
        assert i in range(3) and (j is None) != (k is None)
    assert names == ["r1", "r2", "r3", "A"]
    assert list(itertools.islice(names, 1)) == ["r1"]
