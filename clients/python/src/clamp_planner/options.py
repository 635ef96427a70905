"""The service's enums as Python enums; each value is the spelling used on the demo's CLI."""

from __future__ import annotations

import enum

from clamp_planner._proto.clamp.v1 import planner_pb2 as pb


class Method(str, enum.Enum):
    """How link probabilities are computed (`PredictionMethod`)."""

    EXACT = "exact"
    PAPER = "paper"
    SERIES = "series"
    MONTE_CARLO = "monte-carlo"
    MEAN_DISTANCE = "mean-distance"

    def to_proto(self) -> pb.PredictionMethod.ValueType:
        return _METHOD[self]


class Policy(str, enum.Enum):
    """Which policy chooses the followers' joint action (`PlanningPolicy`)."""

    EXPECTED_COST = "expected-cost"
    MEAN_DISTANCE = "mean-distance"

    def to_proto(self) -> pb.PlanningPolicy.ValueType:
        return _POLICY[self]


class Model(str, enum.Enum):
    """Measurement model (`MeasurementModel`): eq. (22) or eq. (23)."""

    RELATIVE_POSITION = "relative-position"
    RANGE = "range"

    def to_proto(self) -> pb.MeasurementModel.ValueType:
        return _MODEL[self]


class TieBreak(str, enum.Enum):
    FIRST = "first"
    RANDOM = "random"

    def to_proto(self) -> pb.TieBreak.ValueType:
        return _TIE_BREAK[self]


class LinkModel(str, enum.Enum):
    """When a link exists (`LinkModel`): within range, or within range and in line of sight."""

    DISK = "disk"
    LINE_OF_SIGHT = "line-of-sight"

    def to_proto(self) -> pb.LinkModel.ValueType:
        return _LINK_MODEL[self]


class HorizonObjective(str, enum.Enum):
    """What a look-ahead (`Team.horizon` > 1) minimises (`HorizonObjective`): the expected
    leaders' trace after the last step, or the expected sum of the traces after each step."""

    FINAL_TRACE = "final-trace"
    SUM_OF_TRACES = "sum-of-traces"

    def to_proto(self) -> pb.HorizonObjective.ValueType:
        return _HORIZON_OBJECTIVE[self]


class Role(str, enum.Enum):
    LEADER = "leader"
    FOLLOWER = "follower"

    def to_proto(self) -> pb.Role.ValueType:
        return _ROLE[self]


class Regulation(str, enum.Enum):
    """Which regulation of the paper's Algorithm 1 decided a PAPER prediction."""

    NONE = "none"
    THREE_DELTA_LOW = "three-delta-low"
    THREE_DELTA_HIGH = "three-delta-high"
    SALTATION = "saltation"

    @staticmethod
    def from_proto(value: pb.Regulation.ValueType) -> Regulation | None:
        """None for REGULATION_UNSPECIFIED (not a PAPER prediction)."""
        return _REGULATION_FROM_PROTO.get(value)


_METHOD = {
    Method.EXACT: pb.PREDICTION_METHOD_EXACT,
    Method.PAPER: pb.PREDICTION_METHOD_PAPER,
    Method.SERIES: pb.PREDICTION_METHOD_SERIES,
    Method.MONTE_CARLO: pb.PREDICTION_METHOD_MONTE_CARLO,
    Method.MEAN_DISTANCE: pb.PREDICTION_METHOD_MEAN_DISTANCE,
}
_POLICY = {
    Policy.EXPECTED_COST: pb.PLANNING_POLICY_EXPECTED_COST,
    Policy.MEAN_DISTANCE: pb.PLANNING_POLICY_MEAN_DISTANCE,
}
_MODEL = {
    Model.RELATIVE_POSITION: pb.MEASUREMENT_MODEL_RELATIVE_POSITION,
    Model.RANGE: pb.MEASUREMENT_MODEL_RANGE,
}
_TIE_BREAK = {TieBreak.FIRST: pb.TIE_BREAK_FIRST, TieBreak.RANDOM: pb.TIE_BREAK_RANDOM}
_LINK_MODEL = {
    LinkModel.DISK: pb.LINK_MODEL_DISK,
    LinkModel.LINE_OF_SIGHT: pb.LINK_MODEL_LINE_OF_SIGHT,
}
_HORIZON_OBJECTIVE = {
    HorizonObjective.FINAL_TRACE: pb.HORIZON_OBJECTIVE_FINAL_TRACE,
    HorizonObjective.SUM_OF_TRACES: pb.HORIZON_OBJECTIVE_SUM_OF_TRACES,
}
_ROLE = {Role.LEADER: pb.ROLE_LEADER, Role.FOLLOWER: pb.ROLE_FOLLOWER}
_REGULATION_FROM_PROTO = {
    pb.REGULATION_NONE: Regulation.NONE,
    pb.REGULATION_THREE_DELTA_LOW: Regulation.THREE_DELTA_LOW,
    pb.REGULATION_THREE_DELTA_HIGH: Regulation.THREE_DELTA_HIGH,
    pb.REGULATION_SALTATION: Regulation.SALTATION,
}
