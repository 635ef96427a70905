"""The committed stubs are exactly what the proto generates: the proto stays the single source."""

import importlib.util
import sys
from pathlib import Path

TOOLS = Path(__file__).resolve().parent.parent / "tools" / "gen_proto.py"


def _gen_proto():
    spec = importlib.util.spec_from_file_location("gen_proto", TOOLS)
    module = importlib.util.module_from_spec(spec)
    sys.modules["gen_proto"] = module
    spec.loader.exec_module(module)
    return module


def test_committed_stubs_match_the_proto():
    problems = _gen_proto().check()
    assert not problems, "stubs are stale; run `python clients/python/tools/gen_proto.py`:\n" + "\n".join(problems)


def test_generated_modules_import_from_the_package():
    from clamp_planner._proto.clamp.v1 import planner_pb2, planner_pb2_grpc

    # The descriptor keeps the proto's own path, as the server registers it.
    assert planner_pb2.DESCRIPTOR.name == "clamp/v1/planner.proto"
    assert planner_pb2.DESCRIPTOR.services_by_name["PlannerService"].full_name == "clamp.v1.PlannerService"
    assert hasattr(planner_pb2_grpc, "PlannerServiceStub")
