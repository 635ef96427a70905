#!/usr/bin/env python3
"""Generate (or check) the Python stubs of ``proto/clamp/v1/planner.proto``.

The proto at the repository root is the single source; the generated modules are committed
under ``src/clamp_planner/_proto/clamp/v1/`` so that ``pip install ./clients/python`` needs no
code generator. ``tests/test_stubs_current.py`` runs ``check()`` so stale stubs fail the suite.

    python tools/gen_proto.py          # regenerate
    python tools/gen_proto.py --check  # exit 1 if the committed stubs differ

Needs the pinned generators of the ``[gen]``/``[test]`` extras (grpcio-tools, mypy-protobuf):
the output depends on their versions.
"""

from __future__ import annotations

import argparse
import difflib
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

CLIENT_ROOT = Path(__file__).resolve().parent.parent
REPO_ROOT = CLIENT_ROOT.parent.parent
PROTO_ROOT = REPO_ROOT / "proto"
PROTO_FILE = "clamp/v1/planner.proto"
PACKAGE_DIR = CLIENT_ROOT / "src" / "clamp_planner" / "_proto"
GENERATED = (
    "clamp/v1/planner_pb2.py",
    "clamp/v1/planner_pb2.pyi",
    "clamp/v1/planner_pb2_grpc.py",
    "clamp/v1/planner_pb2_grpc.pyi",
)
# protoc writes `from clamp.v1 import planner_pb2` (the proto's own path, -I proto). We keep
# that path for the descriptor (so the file name in the descriptor pool stays
# "clamp/v1/planner.proto", as on the server) and rewrite only the Python import.
_IMPORT = re.compile(r"^(\s*)(from|import) clamp\.v1(\b)", re.MULTILINE)


def _generate(out: Path) -> None:
    bin_dir = Path(sys.executable).parent
    command = [
        sys.executable,
        "-m",
        "grpc_tools.protoc",
        f"-I{PROTO_ROOT}",
        f"--python_out={out}",
        f"--grpc_python_out={out}",
        f"--plugin=protoc-gen-mypy={shutil.which('protoc-gen-mypy', path=str(bin_dir)) or 'protoc-gen-mypy'}",
        f"--plugin=protoc-gen-mypy_grpc={shutil.which('protoc-gen-mypy_grpc', path=str(bin_dir)) or 'protoc-gen-mypy_grpc'}",
        f"--mypy_out={out}",
        f"--mypy_grpc_out={out}",
        PROTO_FILE,
    ]
    subprocess.run(command, check=True)
    for name in GENERATED:
        path = out / name
        text = _IMPORT.sub(r"\1\2 clamp_planner._proto.clamp.v1\3", path.read_text())
        path.write_text(text)


def render() -> dict[str, str]:
    """The generated files' text, keyed by path relative to the `_proto` package."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        _generate(out)
        return {name: (out / name).read_text() for name in GENERATED}


def check() -> list[str]:
    """Names of committed stubs that differ from what the proto generates now, with diffs."""
    problems = []
    for name, fresh in render().items():
        path = PACKAGE_DIR / name
        current = path.read_text() if path.exists() else ""
        if current != fresh:
            diff = "".join(
                difflib.unified_diff(
                    current.splitlines(True), fresh.splitlines(True), f"committed/{name}", f"generated/{name}", n=1
                )
            )
            problems.append(f"{name} is stale:\n{diff[:4000]}")
    return problems


def write() -> None:
    for name, text in render().items():
        path = PACKAGE_DIR / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    for package in (PACKAGE_DIR, PACKAGE_DIR / "clamp", PACKAGE_DIR / "clamp" / "v1"):
        init = package / "__init__.py"
        if not init.exists():
            init.write_text('"""Generated from proto/clamp/v1/planner.proto by tools/gen_proto.py."""\n')


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="fail if the committed stubs are stale")
    args = parser.parse_args()
    if args.check:
        problems = check()
        for problem in problems:
            print(problem, file=sys.stderr)
        return 1 if problems else 0
    write()
    return 0


if __name__ == "__main__":
    sys.exit(main())
