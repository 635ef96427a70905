"""Python client for the clamp-planner gRPC service.

`PlannerClient` wraps both RPCs (`predict_connectivity`, `plan_followers`) with numpy in and
out; `clamp_planner.ekf`, `clamp_planner.world` and `clamp_planner.loop` are an independent
numpy implementation of the paper's CLAMP-LF simulation (Section V.B) that calls the service
each step; `python -m clamp_planner.demo` runs it.
"""

from clamp_planner.client import SERVICE_NAME, PlannerClient, tls_credentials
from clamp_planner.errors import PlannerError
from clamp_planner.options import HorizonObjective, LinkModel, Method, Model, Policy, Regulation, Role, TieBreak
from clamp_planner.results import Connectivity, FollowerCommand, Plan, PlanDiagnostics, PlannedLink
from clamp_planner.team import Anchor, Polygon, Robot, Team, Workspace

__all__ = [
    "SERVICE_NAME",
    "Anchor",
    "Connectivity",
    "FollowerCommand",
    "HorizonObjective",
    "LinkModel",
    "Method",
    "Model",
    "Plan",
    "PlanDiagnostics",
    "PlannedLink",
    "Polygon",
    "PlannerClient",
    "PlannerError",
    "Policy",
    "Regulation",
    "Robot",
    "Role",
    "Team",
    "TieBreak",
    "Workspace",
    "tls_credentials",
]
