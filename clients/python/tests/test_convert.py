"""numpy/dataclass -> proto conversion: field paths, shapes, optional fields."""

import math

import numpy as np
import pytest

from clamp_planner import Anchor, HorizonObjective, Method, Model, Policy, Robot, Role, Team, TieBreak
from clamp_planner import convert
from clamp_planner._proto.clamp.v1 import planner_pb2 as pb


def _team(**overrides):
    fields = dict(
        robots=[
            Robot("r1", Role.LEADER, (0.0, 3.0), control=(0.6, 0.8)),
            Robot("r2", "follower", np.array([3.0, 5.0]), motion_noise=np.diag([0.1, 0.2])),
        ],
        anchors=[Anchor("A", (0.0, 0.0))],
        covariance=np.arange(16.0).reshape(4, 4),
        range=5.0,
    )
    fields.update(overrides)
    return Team(**fields)


def test_plan_request_sends_the_covariance_row_major_and_roles():
    request = convert.plan_request(_team())
    assert list(request.covariance) == list(np.arange(16.0))
    assert [r.role for r in request.robots] == [pb.ROLE_LEADER, pb.ROLE_FOLLOWER]
    assert (request.robots[0].control.x, request.robots[0].control.y) == (0.6, 0.8)
    assert (request.robots[1].motion_noise.xx, request.robots[1].motion_noise.yy) == (0.1, 0.2)
    assert request.anchors[0].id == "A"
    assert request.range == 5.0


def test_plan_request_leaves_unset_optionals_absent():
    request = convert.plan_request(_team())
    assert not request.HasField("epsilon")
    assert not request.HasField("delta")
    assert not request.HasField("interval_tolerance")
    assert not request.HasField("relative_position_noise")
    assert request.range_noise_variance == 0.0
    assert len(request.follower_actions) == 0


def test_plan_request_maps_every_option():
    request = convert.plan_request(
        _team(
            model=Model.RANGE,
            policy="mean-distance",
            method=Method.MONTE_CARLO,
            tie_break=TieBreak.RANDOM,
            epsilon=0.0,
            delta=1e-3,
            interval_tolerance=0.0,
            relative_position_noise=np.eye(2) * 0.02,
            range_noise_variance=0.05,
            follower_actions=[(0.5, 0.0), (0.0, 0.0)],
            seed=7,
            state_budget=10,
            action_budget=20,
            series_degree=80,
            monte_carlo_samples=500,
            assume_independent=True,
        )
    )
    assert request.measurement_model == pb.MEASUREMENT_MODEL_RANGE
    assert request.policy == pb.PLANNING_POLICY_MEAN_DISTANCE
    assert request.prediction_method == pb.PREDICTION_METHOD_MONTE_CARLO
    assert request.tie_break == pb.TIE_BREAK_RANDOM
    # epsilon = 0 is a real value, distinct from "absent".
    assert request.HasField("epsilon") and request.epsilon == 0.0
    assert request.delta == 1e-3
    assert request.HasField("interval_tolerance") and request.interval_tolerance == 0.0
    assert request.relative_position_noise.xx == 0.02
    assert request.range_noise_variance == 0.05
    assert [(a.x, a.y) for a in request.follower_actions] == [(0.5, 0.0), (0.0, 0.0)]
    assert (request.seed, request.state_budget, request.action_budget) == (7, 10, 20)
    assert (request.series_degree, request.monte_carlo_samples, request.assume_independent) == (80, 500, True)


def test_nan_and_wrong_sizes_are_left_for_the_server():
    request = convert.plan_request(_team(covariance=np.eye(6), robots=[Robot("r1", "leader", (math.nan, 0.0))]))
    assert math.isnan(request.robots[0].mean.x)
    assert len(request.covariance) == 36


def test_unknown_enum_spelling_is_a_value_error():
    with pytest.raises(ValueError):
        convert.plan_request(_team(policy="greedy"))


def test_asymmetric_2x2_covariance_is_refused_locally():
    with pytest.raises(ValueError, match="symmetric"):
        convert.cov2([[1.0, 0.1], [0.2, 1.0]])


def test_connectivity_request_broadcasts_single_values_over_links():
    request = convert.connectivity_request(
        mean_a=[[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]],
        mean_b=(5.0, 0.0),
        covariance_a=np.eye(2) * 0.1,
        covariance_b=None,
        control_a=None,
        control_b=(-1.0, 0.0),
        motion_noise_a=np.eye(2) * 0.04,
        motion_noise_b=None,
        range=[4.0, 4.5, 5.0],
        cross_covariance=None,
        method="paper",
        degree=150,
        samples=0,
        seed=3,
    )
    assert len(request.links) == 3
    assert [l.a.mean.x for l in request.links] == [0.0, 1.0, 2.0]
    assert all(l.b.control.x == -1.0 and l.b.covariance.xx == 0.0 for l in request.links)
    assert [l.range for l in request.links] == [4.0, 4.5, 5.0]
    assert all(not l.HasField("cross_covariance") for l in request.links)
    assert request.method == pb.PREDICTION_METHOD_PAPER
    assert (request.series_degree, request.seed) == (150, 3)


def test_connectivity_request_cross_covariance_keeps_both_off_diagonals():
    request = convert.connectivity_request(
        mean_a=(0.0, 0.0), mean_b=(1.0, 0.0), covariance_a=None, covariance_b=None, control_a=None,
        control_b=None, motion_noise_a=None, motion_noise_b=None, range=2.0,
        cross_covariance=[[0.1, 0.2], [0.3, 0.4]], method=Method.EXACT, degree=0, samples=0, seed=0,
    )
    c = request.links[0].cross_covariance
    assert (c.xx, c.xy, c.yx, c.yy) == (0.1, 0.2, 0.3, 0.4)


def test_connectivity_request_rejects_mismatched_link_counts():
    with pytest.raises(ValueError, match="entries for 3 links"):
        convert.connectivity_request(
            mean_a=np.zeros((3, 2)), mean_b=np.zeros((2, 2)), covariance_a=None, covariance_b=None,
            control_a=None, control_b=None, motion_noise_a=None, motion_noise_b=None, range=1.0,
            cross_covariance=None, method="exact", degree=0, samples=0, seed=0,
        )


def test_responses_become_numpy_and_dataclasses():
    response = pb.PredictConnectivityResponse(
        links=[
            pb.LinkPrediction(probability=0.25, mean_distance=4.0, regulation=pb.REGULATION_SALTATION, raw_series=-0.5),
            pb.LinkPrediction(probability=1.0, mean_distance=1.0),
        ]
    )
    result = convert.connectivity_from_proto(response)
    np.testing.assert_array_equal(result.probabilities, [0.25, 1.0])
    np.testing.assert_array_equal(result.mean_distances, [4.0, 1.0])
    assert result.raw_series == (-0.5, None)
    assert result.regulations[0].value == "saltation" and result.regulations[1] is None

    plan = convert.plan_from_proto(
        pb.PlanFollowersResponse(
            commands=[pb.FollowerCommand(robot_id="r2", control=pb.Vec2(x=0.0, y=1.0))],
            expected_cost=0.1, expected_cost_lower=0.09, expected_cost_upper=0.11, cost_exact=True,
            actions_exhaustive=True, states_evaluated=64, actions_evaluated=25, tied_actions=1,
            links=[pb.PlannedLink(node_a="r1", node_b="A", probability=0.9, mean_distance=3.0)],
        )
    )
    np.testing.assert_array_equal(plan.controls()["r2"], [0.0, 1.0])
    assert plan.diagnostics.states_evaluated == 64
    assert plan.diagnostics.links[0].node_b == "A"
    assert Policy("expected-cost") is Policy.EXPECTED_COST


def test_planning_time_is_sent_as_a_duration_and_absent_by_default():
    assert not convert.plan_request(_team()).HasField("planning_time")
    request = convert.plan_request(_team(planning_time=0.05))
    assert (request.planning_time.seconds, request.planning_time.nanos) == (0, 50_000_000)
    request = convert.plan_request(_team(planning_time=2.5))
    assert (request.planning_time.seconds, request.planning_time.nanos) == (2, 500_000_000)
    for bad in (-1.0, math.inf, math.nan):
        with pytest.raises(ValueError, match="planning_time"):
            convert.plan_request(_team(planning_time=bad))


def test_budget_exhausted_comes_back_in_the_diagnostics():
    response = pb.PlanFollowersResponse(expected_cost=0.1, budget_exhausted=True)
    assert convert.plan_from_proto(response).diagnostics.budget_exhausted
    assert not convert.plan_from_proto(pb.PlanFollowersResponse()).diagnostics.budget_exhausted


def test_plan_request_carries_the_workspace_link_model_and_robots_own_actions_and_range():
    from clamp_planner import LinkModel, Polygon, Workspace

    team = _team(
        robots=[
            Robot("r1", Role.LEADER, (0.0, 3.0), range=4.0),
            Robot("r2", "follower", (3.0, 5.0), actions=[(0.5, 0.0), (0.0, 0.0)]),
        ],
        workspace=Workspace(
            boundary=Polygon([(-1, -1), (9, -1), (9, 9), (-1, 9)]),
            obstacles=[Polygon(np.array([[1.0, 1.0], [2.0, 1.0], [1.5, 2.0]]))],
        ),
        link_model=LinkModel.LINE_OF_SIGHT,
    )
    request = convert.plan_request(team)
    assert request.link_model == pb.LINK_MODEL_LINE_OF_SIGHT
    assert [(v.x, v.y) for v in request.workspace.boundary.vertices][2] == (9.0, 9.0)
    assert len(request.workspace.obstacles) == 1
    assert [(v.x, v.y) for v in request.workspace.obstacles[0].vertices][2] == (1.5, 2.0)
    assert request.robots[0].HasField("range") and request.robots[0].range == 4.0
    assert not request.robots[1].HasField("range")
    assert [(a.x, a.y) for a in request.robots[1].actions] == [(0.5, 0.0), (0.0, 0.0)]
    # Absent: no workspace on the wire, DISK.
    plain = convert.plan_request(_team())
    assert not plain.HasField("workspace")
    assert plain.link_model == pb.LINK_MODEL_DISK


def test_a_misshapen_vertex_is_named_by_its_path():
    from clamp_planner import Polygon, Workspace

    team = _team(workspace=Workspace(obstacles=[Polygon([(0, 0), (1, 2, 3), (1, 1)])]))
    with pytest.raises(ValueError, match=r"workspace\.obstacles\[0\]\.vertices\[1\]"):
        convert.plan_request(team)


def test_horizon_defaults_to_one_step_and_leaves_pruning_absent():
    request = convert.plan_request(_team())
    assert request.horizon == 1
    assert not request.HasField("horizon_prune_probability")
    assert request.horizon_objective == pb.HORIZON_OBJECTIVE_FINAL_TRACE
    assert all(len(r.controls) == 0 for r in request.robots)


def test_horizon_pruning_and_a_leaders_controls_are_sent():
    steps = [(0.6, 0.8), (1.0, 0.0), (0.0, -1.0)]
    team = _team(
        robots=[
            Robot("r1", Role.LEADER, (0.0, 3.0), control=(9.0, 9.0), controls=steps),
            Robot("r2", "follower", (3.0, 5.0), controls=np.zeros((0, 2))),
        ],
        horizon=np.int64(3),
        horizon_prune_probability=0.0,
    )
    request = convert.plan_request(team)
    assert request.horizon == 3
    # 0 is a real value (exact), distinct from "absent" (the server's default for the horizon).
    assert request.HasField("horizon_prune_probability") and request.horizon_prune_probability == 0.0
    assert [(u.x, u.y) for u in request.robots[0].controls] == steps
    assert (request.robots[0].control.x, request.robots[0].control.y) == (9.0, 9.0)
    assert len(request.robots[1].controls) == 0
    # A numpy array of per-step moves works as a sequence too.
    arrays = _team(robots=[Robot("r1", "leader", (0.0, 3.0), controls=np.array(steps))], horizon=0)
    request = convert.plan_request(arrays)
    assert request.horizon == 0 and len(request.robots[0].controls) == 3


def test_controls_lengths_are_left_for_the_server_but_shapes_are_checked():
    # Two steps for a horizon of 3: the proto carries it, the server names the field.
    team = _team(robots=[Robot("r1", "leader", (0.0, 3.0), controls=[(1.0, 0.0)] * 2)], horizon=3)
    assert len(convert.plan_request(team).robots[0].controls) == 2
    bad = _team(robots=[Robot("r1", "leader", (0.0, 3.0), controls=[(1.0, 0.0), (1.0, 0.0, 0.0)])])
    with pytest.raises(ValueError, match=r"robots\[0\]\.controls\[1\]"):
        convert.plan_request(bad)


@pytest.mark.parametrize(
    "objective,expected",
    [
        (HorizonObjective.FINAL_TRACE, pb.HORIZON_OBJECTIVE_FINAL_TRACE),
        (HorizonObjective.SUM_OF_TRACES, pb.HORIZON_OBJECTIVE_SUM_OF_TRACES),
        ("sum-of-traces", pb.HORIZON_OBJECTIVE_SUM_OF_TRACES),
    ],
)
def test_horizon_objective_is_sent(objective, expected):
    assert convert.plan_request(_team(horizon=2, horizon_objective=objective)).horizon_objective == expected


def test_an_unknown_horizon_objective_is_a_value_error():
    with pytest.raises(ValueError):
        convert.plan_request(_team(horizon=2, horizon_objective="sum_of_traces"))


@pytest.mark.parametrize("bad", [-1, 1.5, 2.0, "2", True, None, 2**32])
def test_horizon_must_be_an_integer_at_least_zero(bad):
    with pytest.raises(ValueError, match="horizon must be an integer >= 0"):
        convert.plan_request(_team(horizon=bad))


def test_look_ahead_diagnostics_are_read():
    response = pb.PlanFollowersResponse(expected_cost=0.1, horizon=3, nodes_expanded=57, actions_pruned=12)
    d = convert.plan_from_proto(response).diagnostics
    assert (d.horizon, d.nodes_expanded, d.actions_pruned) == (3, 57, 12)
    # A server that predates the horizon sends none of them.
    old = convert.plan_from_proto(pb.PlanFollowersResponse()).diagnostics
    assert (old.horizon, old.nodes_expanded, old.actions_pruned) == (0, 0, 0)
