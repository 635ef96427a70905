"""numpy arrays and dataclasses <-> protobuf messages. No I/O here.

Shapes are checked where the proto cannot express a wrong shape (a 2-vector, a symmetric 2x2);
everything the proto can carry (NaN, a covariance of the wrong size, a non-PSD matrix) is sent
as is, so that the server's validation and its message reach the caller.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from clamp_planner._proto.clamp.v1 import planner_pb2 as pb
from clamp_planner.options import HorizonObjective, LinkModel, Method, Model, Policy, Regulation, Role, TieBreak
from clamp_planner.results import Connectivity, FollowerCommand, Plan, PlanDiagnostics, PlannedLink
from clamp_planner.team import Polygon, Robot, Team, Workspace

_ZERO2 = np.zeros(2)
_ZERO22 = np.zeros((2, 2))
_UINT32_MAX = 2**32 - 1


def vec2(value: ArrayLike, what: str = "vector") -> pb.Vec2:
    v = np.asarray(value, dtype=float)
    if v.shape != (2,):
        raise ValueError(f"{what} must have shape (2,), got {v.shape}")
    return pb.Vec2(x=float(v[0]), y=float(v[1]))


def cov2(value: ArrayLike, what: str = "covariance") -> pb.Cov2:
    m = np.asarray(value, dtype=float)
    if m.shape != (2, 2):
        raise ValueError(f"{what} must have shape (2, 2), got {m.shape}")
    # Cov2 holds one off-diagonal value; refuse to drop an asymmetric one silently.
    # (NaN compares unequal to itself: let it through for the server to reject.)
    if not (m[0, 1] == m[1, 0] or np.isnan(m[0, 1]) or np.isnan(m[1, 0])):
        raise ValueError(f"{what} must be symmetric, got off-diagonals {m[0, 1]} and {m[1, 0]}")
    return pb.Cov2(xx=float(m[0, 0]), xy=float(m[0, 1]), yy=float(m[1, 1]))


def mat2(value: ArrayLike, what: str = "matrix") -> pb.Mat2:
    m = np.asarray(value, dtype=float)
    if m.shape != (2, 2):
        raise ValueError(f"{what} must have shape (2, 2), got {m.shape}")
    return pb.Mat2(xx=float(m[0, 0]), xy=float(m[0, 1]), yx=float(m[1, 0]), yy=float(m[1, 1]))


def _per_link(value: ArrayLike | None, default: np.ndarray, count: int | None, what: str) -> np.ndarray:
    """Broadcasts one value (shape `default.shape`) or one per link to (count, *shape)."""
    v = default if value is None else np.asarray(value, dtype=float)
    shape = default.shape
    if v.shape == shape:
        v = v[np.newaxis]
    if v.shape[1:] != shape:
        raise ValueError(f"{what} must have shape {shape} or (k, {', '.join(map(str, shape))}), got {v.shape}")
    if count is not None and v.shape[0] not in (1, count):
        raise ValueError(f"{what} has {v.shape[0]} entries for {count} links")
    return np.asarray(v, dtype=float)


def connectivity_request(
    *,
    mean_a: ArrayLike,
    mean_b: ArrayLike,
    covariance_a: ArrayLike | None,
    covariance_b: ArrayLike | None,
    control_a: ArrayLike | None,
    control_b: ArrayLike | None,
    motion_noise_a: ArrayLike | None,
    motion_noise_b: ArrayLike | None,
    range: ArrayLike,
    cross_covariance: ArrayLike | None,
    method: Method | str,
    degree: int,
    samples: int,
    seed: int,
    columnar: bool = False,
    workspace_: Workspace | None = None,
    link_model: LinkModel | str = LinkModel.DISK,
) -> pb.PredictConnectivityRequest:
    """One LinkQuery per link, or (`columnar`) the links as packed `LinkColumns`; every
    argument is one value for all links or one per link."""
    per_link = {
        "mean_a": _per_link(mean_a, _ZERO2, None, "mean_a"),
        "mean_b": _per_link(mean_b, _ZERO2, None, "mean_b"),
    }
    ranges = np.asarray(range, dtype=float).reshape(-1)
    count = max(len(per_link["mean_a"]), len(per_link["mean_b"]), len(ranges))
    for name, value, default in (
        ("mean_a", mean_a, _ZERO2),
        ("mean_b", mean_b, _ZERO2),
        ("covariance_a", covariance_a, _ZERO22),
        ("covariance_b", covariance_b, _ZERO22),
        ("control_a", control_a, _ZERO2),
        ("control_b", control_b, _ZERO2),
        ("motion_noise_a", motion_noise_a, _ZERO22),
        ("motion_noise_b", motion_noise_b, _ZERO22),
    ):
        per_link[name] = _per_link(value, default, count, name)
    if ranges.shape[0] not in (1, count):
        raise ValueError(f"range has {ranges.shape[0]} entries for {count} links")
    cross = None if cross_covariance is None else _per_link(cross_covariance, _ZERO22, count, "cross_covariance")
    request = pb.PredictConnectivityRequest(
        method=Method(method).to_proto(),
        series_degree=degree,
        monte_carlo_samples=samples,
        seed=seed,
        link_model=LinkModel(link_model).to_proto(),
    )
    if workspace_ is not None:
        request.workspace.CopyFrom(workspace(workspace_))
    if columnar:
        request.link_columns.CopyFrom(_link_columns(per_link, ranges, cross, count))
        return request

    def node(side: str, i: int) -> pb.NodeState:
        def at(name: str) -> np.ndarray:
            values = per_link[f"{name}_{side}"]
            return np.asarray(values[i if len(values) > 1 else 0], dtype=float)

        return pb.NodeState(
            mean=vec2(at("mean"), f"mean_{side}[{i}]"),
            covariance=cov2(at("covariance"), f"covariance_{side}[{i}]"),
            control=vec2(at("control"), f"control_{side}[{i}]"),
            motion_noise=cov2(at("motion_noise"), f"motion_noise_{side}[{i}]"),
        )

    links = []
    for i in np.arange(count):
        query = pb.LinkQuery(a=node("a", int(i)), b=node("b", int(i)), range=float(ranges[i if len(ranges) > 1 else 0]))
        if cross is not None:
            query.cross_covariance.CopyFrom(mat2(cross[i if len(cross) > 1 else 0], f"cross_covariance[{i}]"))
        links.append(query)
    request.links.extend(links)
    return request


def _link_columns(
    per_link: dict[str, np.ndarray], ranges: np.ndarray, cross: np.ndarray | None, count: int
) -> pb.LinkColumns:
    """The links as columns (vectorised: no message per link)."""

    def full(values: np.ndarray) -> np.ndarray:
        return np.broadcast_to(values, (count, *values.shape[1:]))

    columns: dict[str, np.ndarray] = {"range": full(ranges.reshape(-1, 1))[:, 0]}
    for side in ("a", "b"):
        for name in ("mean", "control"):
            v = full(per_link[f"{name}_{side}"])
            columns[f"{side}_{name}_x"], columns[f"{side}_{name}_y"] = v[:, 0], v[:, 1]
        for name in ("covariance", "motion_noise"):
            m = full(per_link[f"{name}_{side}"])
            # As cov2(): one off-diagonal value per matrix, so an asymmetric one is refused
            # rather than dropped (NaN goes through for the server to reject).
            xy, yx = m[:, 0, 1], m[:, 1, 0]
            bad = ~((xy == yx) | np.isnan(xy) | np.isnan(yx))
            if bad.any():
                i = int(np.argmax(bad))
                raise ValueError(f"{name}_{side}[{i}] must be symmetric, got off-diagonals {xy[i]} and {yx[i]}")
            columns[f"{side}_{name}_xx"], columns[f"{side}_{name}_xy"], columns[f"{side}_{name}_yy"] = (
                m[:, 0, 0], xy, m[:, 1, 1],
            )
    if cross is not None:
        c = full(cross)
        for (i, j), suffix in zip(((0, 0), (0, 1), (1, 0), (1, 1)), ("xx", "xy", "yx", "yy")):
            columns[f"cross_covariance_{suffix}"] = c[:, i, j]
    return pb.LinkColumns(**{name: np.asarray(v, dtype=float).tolist() for name, v in columns.items()})


def connectivity_from_proto(response: pb.PredictConnectivityResponse) -> Connectivity:
    if response.HasField("prediction_columns"):
        c = response.prediction_columns
        count = len(c.probability)
        regulations = tuple(Regulation.from_proto(r) for r in c.regulation) if len(c.regulation) else (None,) * count
        return Connectivity(
            probabilities=np.array(c.probability, dtype=float),
            mean_distances=np.array(c.mean_distance, dtype=float),
            regulations=regulations,
            # The columnar answer carries no series values.
            raw_series=(None,) * count,
        )
    links = response.links
    return Connectivity(
        probabilities=np.array([link.probability for link in links], dtype=float),
        mean_distances=np.array([link.mean_distance for link in links], dtype=float),
        regulations=tuple(Regulation.from_proto(link.regulation) for link in links),
        raw_series=tuple(link.raw_series if link.HasField("raw_series") else None for link in links),
    )


def polygon(value: Polygon, what: str) -> pb.Polygon:
    return pb.Polygon(vertices=[vec2(v, f"{what}.vertices[{i}]") for i, v in enumerate(value.vertices)])


def workspace(value: Workspace, what: str = "workspace") -> pb.Workspace:
    message = pb.Workspace(
        obstacles=[polygon(o, f"{what}.obstacles[{i}]") for i, o in enumerate(value.obstacles)]
    )
    if value.boundary is not None:
        message.boundary.CopyFrom(polygon(value.boundary, f"{what}.boundary"))
    return message


def _sequence(values: Sequence[ArrayLike] | None) -> Sequence[ArrayLike]:
    """None as empty; not `values or ()`, which a numpy array of vectors cannot answer."""
    return () if values is None else values


def _horizon(value: int) -> int:
    """`Team.horizon` as the proto's uint32: an integer (numpy's too, not a bool) >= 0."""
    try:
        horizon = operator.index(value)
    except TypeError:
        horizon = None
    if horizon is None or isinstance(value, (bool, np.bool_)) or not 0 <= horizon <= _UINT32_MAX:
        raise ValueError(f"horizon must be an integer >= 0, got {value!r}")
    return horizon


def _robot(i: int, robot: Robot) -> pb.Robot:
    message = pb.Robot(
        id=robot.id,
        role=Role(robot.role).to_proto(),
        mean=vec2(robot.mean, f"robots[{i}].mean"),
        motion_noise=cov2(robot.motion_noise, f"robots[{i}].motion_noise"),
        control=vec2(robot.control, f"robots[{i}].control"),
        actions=[vec2(a, f"robots[{i}].actions[{j}]") for j, a in enumerate(_sequence(robot.actions))],
        # Sent for any role and any length: the server checks them against the horizon.
        controls=[vec2(u, f"robots[{i}].controls[{t}]") for t, u in enumerate(_sequence(robot.controls))],
    )
    if robot.range is not None:
        message.range = float(robot.range)
    return message


def plan_request(team: Team) -> pb.PlanFollowersRequest:
    covariance = team.covariance_matrix()
    if covariance.ndim not in (1, 2):
        raise ValueError(f"covariance must be a (2n, 2n) matrix, got shape {covariance.shape}")
    request = pb.PlanFollowersRequest(
        robots=[_robot(i, robot) for i, robot in enumerate(team.robots)],
        anchors=[
            pb.Anchor(id=anchor.id, position=vec2(anchor.position, f"anchors[{i}].position"))
            for i, anchor in enumerate(team.anchors)
        ],
        # Row-major, as the proto says; the server checks the size against 2n.
        covariance=[float(x) for x in covariance.reshape(-1)],
        range=float(team.range),
        measurement_model=Model(team.model).to_proto(),
        follower_actions=[vec2(a, f"follower_actions[{i}]") for i, a in enumerate(team.follower_actions or ())],
        prediction_method=Method(team.method).to_proto(),
        policy=Policy(team.policy).to_proto(),
        series_degree=team.series_degree,
        monte_carlo_samples=team.monte_carlo_samples,
        seed=team.seed,
        state_budget=team.state_budget,
        action_budget=team.action_budget,
        assume_independent=team.assume_independent,
        tie_break=TieBreak(team.tie_break).to_proto(),
        link_model=LinkModel(team.link_model).to_proto(),
        horizon=_horizon(team.horizon),
        horizon_objective=HorizonObjective(team.horizon_objective).to_proto(),
    )
    if team.workspace is not None:
        request.workspace.CopyFrom(workspace(team.workspace))
    if team.relative_position_noise is not None:
        request.relative_position_noise.CopyFrom(cov2(team.relative_position_noise, "relative_position_noise"))
    if team.range_noise_variance is not None:
        request.range_noise_variance = float(team.range_noise_variance)
    if team.epsilon is not None:
        request.epsilon = float(team.epsilon)
    if team.delta is not None:
        request.delta = float(team.delta)
    if team.interval_tolerance is not None:
        request.interval_tolerance = float(team.interval_tolerance)
    if team.planning_time is not None:
        if not (math.isfinite(team.planning_time) and team.planning_time >= 0):
            raise ValueError(f"planning_time must be a finite number of seconds >= 0, got {team.planning_time}")
        request.planning_time.FromNanoseconds(round(team.planning_time * 1e9))
    if team.horizon_prune_probability is not None:
        # Range [0, 1) is the server's to check (INVALID_ARGUMENT naming the field).
        request.horizon_prune_probability = float(team.horizon_prune_probability)
    return request


def plan_from_proto(response: pb.PlanFollowersResponse) -> Plan:
    return Plan(
        commands=tuple(
            FollowerCommand(
                robot_id=c.robot_id,
                control=np.array([c.control.x, c.control.y], dtype=float),
                feasible_actions=c.feasible_actions,
            )
            for c in response.commands
        ),
        diagnostics=PlanDiagnostics(
            expected_cost=response.expected_cost,
            expected_cost_lower=response.expected_cost_lower,
            expected_cost_upper=response.expected_cost_upper,
            cost_exact=response.cost_exact,
            actions_exhaustive=response.actions_exhaustive,
            states_evaluated=response.states_evaluated,
            actions_evaluated=response.actions_evaluated,
            tied_actions=response.tied_actions,
            budget_exhausted=response.budget_exhausted,
            horizon=response.horizon,
            nodes_expanded=response.nodes_expanded,
            actions_pruned=response.actions_pruned,
            links=tuple(
                PlannedLink(node_a=l.node_a, node_b=l.node_b, probability=l.probability, mean_distance=l.mean_distance)
                for l in response.links
            ),
        ),
    )


