"""Generated from proto/clamp/v1/planner.proto by tools/gen_proto.py."""
