"""Integration: both RPCs, every error path, the deadline and the CLAMP-LF demo against the real server."""

from __future__ import annotations

import dataclasses
import itertools
import math
import subprocess
import sys

import grpc
import numpy as np
import pytest

from clamp_planner import SERVICE_NAME, Anchor, Method, PlannerError, Robot, Team
from clamp_planner.loop import ClampLoop
from clamp_planner.world import Layout
from teams import Q, table_one_team

ACTIONS = [np.array(a, dtype=float) for a in ((0, 1), (0, -1), (1, 0), (-1, 0), (0, 0))]
R = 0.01 * np.eye(2)


def _ncx2_cdf_df2(y: float, noncentrality: float) -> float:
    """P(chi'^2_2(nc) <= y) as a Poisson mixture of central chi^2_{2+2j} (independent reference)."""
    half_nc, half_y = noncentrality / 2.0, y / 2.0
    total = 0.0
    for j in range(400):
        weight = math.exp(-half_nc + j * math.log(half_nc) - math.lgamma(j + 1)) if half_nc > 0 else float(j == 0)
        # central chi^2 with 2(j+1) degrees of freedom: 1 - e^{-y/2} sum_{i<=j} (y/2)^i / i!
        tail = math.exp(-half_y) * sum(math.exp(i * math.log(half_y) - math.lgamma(i + 1)) for i in range(j + 1)) if half_y > 0 else 1.0
        total += weight * (1.0 - tail)
    return total


# --- health -------------------------------------------------------------------------------


def test_health_reports_serving_for_server_and_service(client):
    assert client.health() == "SERVING"
    assert client.health(SERVICE_NAME) == "SERVING"


# --- PredictConnectivity --------------------------------------------------------------------


def test_exact_prediction_matches_the_noncentral_chi_square(client):
    # Isotropic difference: |d|^2 / s^2 ~ chi'^2_2(|mu|^2 / s^2), an independent closed form.
    mean_b = np.array([[4.0, 0.0], [3.0, 3.0], [0.5, -0.2]])
    s2 = 0.1 + 0.2 + 0.04 + 0.06  # Sigma_a + Sigma_b + Q_a + Q_b, all isotropic
    result = client.predict_connectivity(
        mean_a=(0.0, 0.0), covariance_a=0.1 * np.eye(2), motion_noise_a=0.04 * np.eye(2),
        mean_b=mean_b, covariance_b=0.2 * np.eye(2), motion_noise_b=0.06 * np.eye(2),
        control_b=(0.5, 0.0), range=[4.0, 4.5, 1.0], method=Method.EXACT,
    )
    moved = mean_b + [0.5, 0.0]
    expected = [_ncx2_cdf_df2(r * r / s2, float(m @ m) / s2) for m, r in zip(moved, [4.0, 4.5, 1.0])]
    np.testing.assert_allclose(result.probabilities, expected, atol=1e-8)
    np.testing.assert_allclose(result.mean_distances, np.linalg.norm(moved, axis=1), rtol=1e-12)
    assert result.probabilities.dtype == np.float64 and len(result) == 3


def test_exact_prediction_with_cross_covariance_matches_numpy_monte_carlo(client):
    sa, sb = np.array([[0.3, 0.1], [0.1, 0.2]]), np.array([[0.25, -0.05], [-0.05, 0.4]])
    cross = np.array([[0.12, 0.02], [0.0, 0.1]])
    result = client.predict_connectivity(
        mean_a=(0.0, 0.0), covariance_a=sa, mean_b=(3.0, 1.0), covariance_b=sb,
        cross_covariance=cross, range=3.2, method="exact",
    )
    # Var(a - b) = Sa + Sb - C - C^T.
    rng = np.random.default_rng(0)
    n = 400_000
    d = rng.multivariate_normal([-3.0, -1.0], sa + sb - cross - cross.T, size=n)
    p = float(np.mean(np.einsum("ij,ij->i", d, d) <= 3.2**2))
    assert abs(result.probabilities[0] - p) < 4 * math.sqrt(p * (1 - p) / n)
    independent = client.predict_connectivity(
        mean_a=(0.0, 0.0), covariance_a=sa, mean_b=(3.0, 1.0), covariance_b=sb, range=3.2
    )
    assert abs(independent.probabilities[0] - result.probabilities[0]) > 0.01


def test_every_method_answers_in_unit_interval_with_its_details(client):
    kwargs = dict(mean_a=(0.0, 0.0), covariance_a=0.2 * np.eye(2), mean_b=np.array([[4.0, 0.0], [9.0, 0.0]]), range=4.5)
    for method in Method:
        result = client.predict_connectivity(method=method, samples=2000, seed=3, **kwargs)
        assert np.all((result.probabilities >= 0) & (result.probabilities <= 1)), method
    paper = client.predict_connectivity(method="paper", degree=150, **kwargs)
    assert all(r is not None for r in paper.regulations)
    # 9 m apart with range 4.5: far below the 3-sigma area, Algorithm 1 line 8.
    assert paper.regulations[1].value == "three-delta-low" and paper.probabilities[1] == 0.0
    series = client.predict_connectivity(method="series", **kwargs)
    assert series.raw_series[0] is not None and all(r is None for r in series.regulations)
    mean = client.predict_connectivity(method="mean-distance", **kwargs)
    np.testing.assert_array_equal(mean.probabilities, [1.0, 0.0])
    mc1 = client.predict_connectivity(method="monte-carlo", samples=500, seed=9, **kwargs)
    mc2 = client.predict_connectivity(method="monte-carlo", samples=500, seed=9, **kwargs)
    np.testing.assert_array_equal(mc1.probabilities, mc2.probabilities)


def test_columnar_form_answers_like_the_nested_form(client):
    rng = np.random.default_rng(4)
    k = 300
    kwargs = dict(
        mean_a=rng.uniform(-5, 5, size=(k, 2)), covariance_a=0.2 * np.eye(2), control_a=(0.5, -0.5),
        motion_noise_a=0.04 * np.eye(2), mean_b=rng.uniform(-5, 5, size=(k, 2)),
        covariance_b=np.array([[0.3, 0.1], [0.1, 0.2]]), cross_covariance=0.01 * np.eye(2),
        range=rng.uniform(2, 8, size=k),
    )
    for method in ("exact", "paper", "monte-carlo", "mean-distance"):
        nested = client.predict_connectivity(method=method, samples=300, seed=5, **kwargs)
        columns = client.predict_connectivity(method=method, samples=300, seed=5, columnar=True, **kwargs)
        np.testing.assert_array_equal(columns.probabilities, nested.probabilities)
        np.testing.assert_array_equal(columns.mean_distances, nested.mean_distances)
        assert columns.regulations == nested.regulations, method
        assert all(r is None for r in columns.raw_series)


def test_bad_columnar_input_is_invalid_argument_naming_the_column(client):
    with pytest.raises(PlannerError) as caught:
        client.predict_connectivity(
            mean_a=(0.0, 0.0), mean_b=[(1.0, 0.0), (2.0, 0.0)], covariance_b=[[0.1, 0.5], [0.5, 0.1]],
            range=2.0, columnar=True,
        )
    assert caught.value.code is grpc.StatusCode.INVALID_ARGUMENT
    assert "link_columns.b_covariance[0]" in caught.value.details
    with pytest.raises(PlannerError) as caught:
        client.predict_connectivity(mean_a=(0.0, math.nan), mean_b=(1.0, 0.0), range=2.0, columnar=True)
    assert "link_columns.a_mean_y[0]" in caught.value.details


def test_nan_mean_is_invalid_argument_with_the_field_path(client):
    with pytest.raises(PlannerError) as caught:
        client.predict_connectivity(mean_a=(math.nan, 0.0), mean_b=(1.0, 0.0), range=2.0)
    assert caught.value.code is grpc.StatusCode.INVALID_ARGUMENT
    assert "links[0].a.mean" in caught.value.details


def test_non_positive_range_is_invalid_argument(client):
    with pytest.raises(PlannerError) as caught:
        client.predict_connectivity(mean_a=(0.0, 0.0), mean_b=(1.0, 0.0), range=[1.0, -1.0])
    assert caught.value.code is grpc.StatusCode.INVALID_ARGUMENT
    assert "links[1].range" in caught.value.details


# --- PlanFollowers --------------------------------------------------------------------------


def _leader_cost(p_pred: np.ndarray, links: list[tuple[int, int | None]], leaders: list[int]) -> float:
    """trace of the leaders' posterior blocks after relative-position measurements (eq. 5, 19, 24)."""
    n2 = p_pred.shape[0]
    info = np.linalg.inv(p_pred)
    for i, j in links:
        h = np.zeros((2, n2))
        h[:, 2 * i : 2 * i + 2] = np.eye(2)
        if j is not None:
            h[:, 2 * j : 2 * j + 2] = -np.eye(2)
        info += h.T @ np.linalg.solve(R, h)
    post = np.linalg.inv(info)
    return float(sum(np.trace(post[2 * i : 2 * i + 2, 2 * i : 2 * i + 2]) for i in leaders))


def _expected_cost(client, team: Team, follower_moves: dict[int, np.ndarray]) -> float:
    """Eqs. (18)-(20) recomputed in numpy, link probabilities from PredictConnectivity (EXACT)."""
    means = np.array([np.asarray(r.mean, float) for r in team.robots])
    controls = np.array([np.asarray(r.control, float) for r in team.robots])
    for i, u in follower_moves.items():
        controls[i] = u
    p = np.asarray(team.covariance, float)
    n = len(team.robots)
    pairs: list[tuple[int, int | None, np.ndarray | None]] = [(i, None, np.asarray(a.position, float)) for i in range(n) for a in team.anchors]
    pairs += [(i, j, None) for i, j in itertools.combinations(range(n), 2)]
    block = lambda i, j: p[2 * i : 2 * i + 2, 2 * j : 2 * j + 2]  # noqa: E731
    probabilities = client.predict_connectivity(
        mean_a=[means[i] for i, _, _ in pairs],
        covariance_a=[block(i, i) for i, _, _ in pairs],
        control_a=[controls[i] for i, _, _ in pairs],
        motion_noise_a=[Q for _ in pairs],
        mean_b=[means[j] if j is not None else a for _, j, a in pairs],
        covariance_b=[block(j, j) if j is not None else np.zeros((2, 2)) for _, j, _ in pairs],
        control_b=[controls[j] if j is not None else np.zeros(2) for _, j, _ in pairs],
        motion_noise_b=[Q if j is not None else np.zeros((2, 2)) for _, j, _ in pairs],
        cross_covariance=[block(i, j) if j is not None else np.zeros((2, 2)) for i, j, _ in pairs],
        range=team.range,
    ).probabilities
    p_pred = p + np.kron(np.eye(n), Q)
    leaders = [i for i, r in enumerate(team.robots) if str(getattr(r.role, "value", r.role)) == "leader"]
    total = 0.0
    for state in itertools.product((0, 1), repeat=len(pairs)):
        weight = math.prod(pr if s else 1.0 - pr for s, pr in zip(state, probabilities))
        if weight > 0:
            total += weight * _leader_cost(p_pred, [(i, j) for s, (i, j, _) in zip(state, pairs) if s], leaders)
    return total


def test_plan_is_the_argmin_of_the_expected_cost_recomputed_in_numpy(client):
    team = table_one_team()
    plan = client.plan_followers(team)
    assert [c.robot_id for c in plan.commands] == ["r2", "r3"]
    d = plan.diagnostics
    assert d.expected_cost_lower <= d.expected_cost <= d.expected_cost_upper
    assert d.actions_exhaustive and d.actions_evaluated == 25 and d.tied_actions >= 1
    assert len(d.links) == 6 and all(0.0 <= link.probability <= 1.0 for link in d.links)
    costs = {
        (a, b): _expected_cost(client, team, {1: ACTIONS[a], 2: ACTIONS[b]}) for a in range(5) for b in range(5)
    }
    chosen = tuple(next(k for k, u in enumerate(ACTIONS) if np.array_equal(u, c.control)) for c in plan.commands)
    ours = costs[chosen]
    assert d.expected_cost_lower - 1e-9 <= ours <= d.expected_cost_upper + 1e-9
    assert ours <= min(costs.values()) + 1e-6


def test_mean_distance_policy_plans_too(client):
    plan = client.plan_followers(table_one_team(policy="mean-distance", model="range"))
    assert len(plan.commands) == 2
    assert all(any(np.array_equal(c.control, u) for u in ACTIONS) for c in plan.commands)
    assert all(link.probability in (0.0, 1.0) for link in plan.diagnostics.links)


def test_custom_follower_actions_are_used(client):
    actions = [(0.5, 0.5), (-0.5, 0.0)]
    plan = client.plan_followers(table_one_team(follower_actions=actions))
    for command in plan.commands:
        assert any(np.allclose(command.control, a) for a in actions)


def test_a_two_step_horizon_looks_ahead(client):
    one = client.plan_followers(table_one_team()).diagnostics
    plan = client.plan_followers(table_one_team(horizon=2))
    d = plan.diagnostics
    assert [c.robot_id for c in plan.commands] == ["r2", "r3"]
    assert all(any(np.array_equal(c.control, u) for u in ACTIONS) for c in plan.commands)
    assert d.horizon == 2 and d.nodes_expanded > 1 and d.actions_pruned >= 0
    assert d.expected_cost_lower <= d.expected_cost <= d.expected_cost_upper
    # The leaders' expected trace after two steps, not one.
    assert d.expected_cost != one.expected_cost
    assert (one.horizon, one.nodes_expanded) == (1, 1)
    # The leader's `control` at every step is the same as spelling it out per step.
    leader = table_one_team().robots[0]
    spelled = dataclasses.replace(leader, control=(0.0, 0.0), controls=[leader.control] * 2)
    same = client.plan_followers(table_one_team(horizon=2, robots=[spelled, *table_one_team().robots[1:]]))
    assert same.diagnostics.expected_cost == d.expected_cost
    assert [c.control.tolist() for c in same.commands] == [c.control.tolist() for c in plan.commands]


def test_a_two_step_horizon_can_minimise_the_sum_of_the_traces(client):
    final = client.plan_followers(table_one_team(horizon=2)).diagnostics
    total = client.plan_followers(table_one_team(horizon=2, horizon_objective="sum-of-traces")).diagnostics
    assert total.horizon == 2 and total.nodes_expanded > 1
    assert total.expected_cost_lower <= total.expected_cost <= total.expected_cost_upper
    # The expected traces after steps 1 and 2, summed, exceed the one after step 2 alone.
    assert total.expected_cost != final.expected_cost
    assert total.expected_cost > final.expected_cost
    explicit = client.plan_followers(table_one_team(horizon=2, horizon_objective="final-trace")).diagnostics
    assert explicit.expected_cost == final.expected_cost


@pytest.mark.parametrize("horizon", [0, 1])
def test_horizon_zero_or_one_is_the_one_step_planner(client, horizon):
    d = client.plan_followers(table_one_team(horizon=horizon)).diagnostics
    assert d.horizon == 1 and d.nodes_expanded == 1
    assert d.expected_cost == client.plan_followers(table_one_team()).diagnostics.expected_cost


def test_a_horizon_above_max_horizon_is_resource_exhausted(client):
    with pytest.raises(PlannerError) as caught:
        client.plan_followers(table_one_team(horizon=5))
    assert caught.value.code is grpc.StatusCode.RESOURCE_EXHAUSTED
    assert "max_horizon" in caught.value.details, caught.value.details


def test_a_look_ahead_over_the_action_budget_is_resource_exhausted(client):
    # The paper team has 5 x 5 = 25 joint actions; every step of a look-ahead is exhaustive.
    with pytest.raises(PlannerError) as caught:
        client.plan_followers(table_one_team(horizon=2, action_budget=24))
    assert caught.value.code is grpc.StatusCode.RESOURCE_EXHAUSTED
    assert caught.value.details.startswith("horizon: 25 exceeds the limit action_budget = 24"), caught.value.details


@pytest.mark.parametrize("horizon,steps", [(2, 3), (3, 2), (1, 2)])
def test_a_leaders_controls_of_the_wrong_length_are_invalid_argument(client, horizon, steps):
    leader = dataclasses.replace(table_one_team().robots[0], controls=[(0.6, 0.8)] * steps)
    team = table_one_team(horizon=horizon, robots=[leader, *table_one_team().robots[1:]])
    with pytest.raises(PlannerError) as caught:
        client.plan_followers(team)
    assert caught.value.code is grpc.StatusCode.INVALID_ARGUMENT
    assert "robots[0].controls" in caught.value.details, caught.value.details


def test_a_horizon_prune_probability_outside_the_unit_interval_is_invalid_argument(client):
    with pytest.raises(PlannerError) as caught:
        client.plan_followers(table_one_team(horizon=2, horizon_prune_probability=1.0))
    assert caught.value.code is grpc.StatusCode.INVALID_ARGUMENT
    assert "horizon_prune_probability" in caught.value.details, caught.value.details


def test_a_wall_confines_a_follower_and_blocks_a_link(client):
    from clamp_planner import LinkModel, Polygon, Workspace

    def box(x0: float, y0: float, x1: float, y1: float) -> Polygon:
        return Polygon([(x0, y0), (x1, y0), (x1, y1), (x0, y1)])

    # Walls north, east and west of r2 (3, 5); one between the anchor and r1.
    walls = [box(2.0, 5.5, 4.0, 5.7), box(3.5, 4.2, 3.7, 5.5), box(2.3, 4.2, 2.5, 5.5), box(-2.0, 1.4, 2.0, 1.6)]
    plan = client.plan_followers(
        table_one_team(workspace=Workspace(obstacles=walls), link_model=LinkModel.LINE_OF_SIGHT)
    )
    r2 = plan.controls()["r2"]
    assert any(np.array_equal(r2, u) for u in (np.array([0.0, -1.0]), np.zeros(2)))
    assert [c.feasible_actions for c in plan.commands] == [2, 5]
    blocked = [l for l in plan.diagnostics.links if (l.node_a, l.node_b) == ("r1", "A")]
    assert blocked[0].probability < 1e-3
    # The same link predicted alone, with and without the wall.
    link = dict(mean_a=(0.0, 3.0), covariance_a=0.3 * np.eye(2), control_a=(0.6, 0.8), motion_noise_a=Q, mean_b=(0.0, 0.0), range=5.0)
    sight = client.predict_connectivity(**link, workspace=Workspace(obstacles=walls[3:]), link_model="line-of-sight")
    disk = client.predict_connectivity(**link)
    assert sight.probabilities[0] < 1e-3 < 0.9 < disk.probabilities[0]


def test_a_self_intersecting_obstacle_is_invalid_argument_naming_it(client):
    from clamp_planner import Polygon, Workspace

    bow_tie = Polygon([(6.0, 6.0), (7.0, 7.0), (7.0, 6.0), (6.0, 7.0)])
    with pytest.raises(PlannerError) as caught:
        client.plan_followers(table_one_team(workspace=Workspace(obstacles=[bow_tie])))
    assert caught.value.code is grpc.StatusCode.INVALID_ARGUMENT
    assert caught.value.details == "workspace.obstacles[0]: not simple: edges 0 and 2 intersect"


def test_nan_robot_mean_is_invalid_argument_with_the_field_path(client):
    team = table_one_team()
    robots = list(team.robots)
    robots[0] = Robot("r1", "leader", (math.nan, 3.0), motion_noise=Q)
    with pytest.raises(PlannerError) as caught:
        client.plan_followers(table_one_team(robots=robots))
    assert caught.value.code is grpc.StatusCode.INVALID_ARGUMENT
    assert "robots[0].mean" in caught.value.details


def test_wrong_covariance_size_is_invalid_argument(client):
    with pytest.raises(PlannerError) as caught:
        client.plan_followers(table_one_team(covariance=np.eye(4)))
    assert caught.value.code is grpc.StatusCode.INVALID_ARGUMENT
    assert "covariance" in caught.value.details


def test_team_without_follower_is_invalid_argument(client):
    team = table_one_team(
        robots=[Robot("r1", "leader", (0.0, 3.0), motion_noise=Q)], covariance=0.1 * np.eye(2)
    )
    with pytest.raises(PlannerError) as caught:
        client.plan_followers(team)
    assert caught.value.code is grpc.StatusCode.INVALID_ARGUMENT
    assert "follower" in caught.value.details.lower()


def test_duplicate_ids_are_invalid_argument(client):
    with pytest.raises(PlannerError) as caught:
        client.plan_followers(table_one_team(anchors=[Anchor("r2", (0.0, 0.0))]))
    assert caught.value.code is grpc.StatusCode.INVALID_ARGUMENT
    assert "r2" in caught.value.details


def test_deadline_on_a_heavy_plan_is_the_servers_deadline_exceeded(client):
    followers = [Robot(f"f{i}", "follower", (float(i), 1.0), motion_noise=Q) for i in range(5)]
    team = table_one_team(
        robots=[Robot("r1", "leader", (0.0, 3.0), motion_noise=Q)] + followers,
        covariance=0.1 * np.eye(12),
        method="monte-carlo",
        monte_carlo_samples=200_000,
    )
    # 1 s: the server answers 100 ms before the client's own timer would (docs/service.md),
    # so the status and message are the server's, not grpc's local "Deadline Exceeded".
    with pytest.raises(PlannerError) as caught:
        client.plan_followers(team, timeout=1.0)
    assert caught.value.code is grpc.StatusCode.DEADLINE_EXCEEDED
    assert caught.value.details.startswith("deadline exceeded after"), caught.value.details
    # The server is still responsive afterwards (the abandoned work does not block it).
    assert client.health(timeout=5.0) == "SERVING"


# --- the CLAMP-LF loop ----------------------------------------------------------------------


@pytest.mark.parametrize("policy", ["expected-cost", "mean-distance"])
def test_twenty_step_loop_runs_for_each_policy(client, policy):
    records = ClampLoop(Layout(), client.plan_followers, policy=policy, seed=1).run(20)
    assert [r.step for r in records] == list(range(1, 21))
    for r in records:
        assert set(r.commands) == {"r2", "r3"}
        assert all(any(np.array_equal(u, a) for a in ACTIONS) for u in r.commands.values())
        assert math.isfinite(r.leader_trace) and r.leader_trace > 0
        assert math.isfinite(r.expected_cost)
    # The leader moved ~1 m a step toward (20, 20).
    assert np.linalg.norm(records[-1].true_positions[0] - [0.0, 3.0]) > 15


@pytest.mark.parametrize("policy,model", [("expected-cost", "relative-position"), ("mean-distance", "range")])
def test_demo_cli_prints_each_step_and_saves_a_plot(server_target, tmp_path, policy, model):
    png = tmp_path / "clamp.png"
    result = subprocess.run(
        [sys.executable, "-m", "clamp_planner.demo", "--target", server_target, "--steps", "20",
         "--policy", policy, "--model", model, "--seed", "2", "--plot", str(png)],
        capture_output=True, text=True, timeout=300,
    )
    assert result.returncode == 0, result.stderr
    steps = [line for line in result.stdout.splitlines() if line.startswith("step")]
    assert len(steps) == 20 and "r2:" in steps[0] and "leader trace(P)" in steps[0]
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
