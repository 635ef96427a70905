"""`python -m clamp_planner.demo`: the CLAMP-LF loop against a running clamp-planner server.

    python -m clamp_planner.demo --target 127.0.0.1:50051 --steps 20 --policy expected-cost \
        --model relative-position --seed 1 --plot clamp.png
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

import numpy as np

from clamp_planner.client import PlannerClient
from clamp_planner.errors import PlannerError
from clamp_planner.loop import ClampLoop, StepRecord, command_label
from clamp_planner.options import Method, Model, Policy
from clamp_planner.world import Layout


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m clamp_planner.demo", description=__doc__.splitlines()[0])
    parser.add_argument("--target", default="127.0.0.1:50051", help="server HOST:PORT")
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--policy", choices=[p.value for p in Policy], default=Policy.EXPECTED_COST.value)
    parser.add_argument("--model", choices=[m.value for m in Model], default=Model.RELATIVE_POSITION.value)
    parser.add_argument("--method", choices=[m.value for m in Method], default=Method.EXACT.value)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--timeout", type=float, default=30.0, help="deadline per call (s)")
    parser.add_argument("--plot", metavar="PNG", help="save trajectories and the leader's uncertainty")
    return parser


def format_step(record: StepRecord) -> str:
    commands = " ".join(f"{rid}:{command_label(u)}" for rid, u in record.commands.items())
    links = ",".join(record.links) or "-"
    return (
        f"step {record.step:3d}  leader trace(P) {record.leader_trace:.4f}  "
        f"(planned {record.expected_cost:.4f})  links {len(record.links)} [{links}]  {commands}"
    )


def plot(records: Sequence[StepRecord], layout: Layout, path: str, title: str) -> None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as error:  # the [plot] extra
        raise SystemExit("--plot needs matplotlib: pip install 'clamp-planner-client[plot]'") from error
    starts = np.array([r.start for r in layout.robots])
    truth = np.concatenate([starts[None], np.array([r.true_positions for r in records])])
    estimates = np.concatenate([starts[None], np.array([r.estimates for r in records])])
    fig, (ax, ay) = plt.subplots(1, 2, figsize=(11, 5))
    for i, setup in enumerate(layout.robots):
        (line,) = ax.plot(truth[:, i, 0], truth[:, i, 1], "-o", ms=3, label=f"{setup.id} ({setup.role.value}) true")
        ax.plot(estimates[:, i, 0], estimates[:, i, 1], "--", color=line.get_color(), label=f"{setup.id} estimate")
    for name, (x, y) in layout.anchors:
        ax.plot([x], [y], "k^", ms=9)
        ax.annotate(name, (x, y), textcoords="offset points", xytext=(5, 5))
    ax.plot(*layout.leader_goal, "r*", ms=12, label="leader goal")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(fontsize=7)
    ax.set_title("trajectories")
    steps = [r.step for r in records]
    ay.plot(steps, [r.leader_trace for r in records], "-o", ms=3, label="leader trace(P) after update")
    ay.plot(steps, [r.expected_cost for r in records], "x", label="planner's expected cost")
    ay.set_xlabel("step")
    ay.set_ylabel("m$^2$")
    ay.legend(fontsize=8)
    ay.set_title("leader uncertainty")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    layout = Layout()
    with PlannerClient(args.target, timeout=args.timeout) as client:
        loop = ClampLoop(
            layout=layout,
            plan=client.plan_followers,
            policy=args.policy,
            model=args.model,
            method=args.method,
            seed=args.seed,
        )
        print(
            f"CLAMP-LF: {args.steps} steps, policy {args.policy}, model {args.model}, "
            f"method {args.method}, seed {args.seed}, target {args.target}"
        )
        try:
            records = loop.run(args.steps, on_step=lambda r: print(format_step(r), flush=True))
        except PlannerError as error:
            print(f"error: {error}", file=sys.stderr)
            return 1
    if records:
        print(f"final leader trace(P) {records[-1].leader_trace:.4f} m^2")
    if args.plot:
        plot(records, layout, args.plot, f"CLAMP-LF ({args.policy}, {args.model}, seed {args.seed})")
        print(f"plot saved to {args.plot}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
