"""`python -m clamp_planner.demo`: the CLAMP-LF loop against a running clamp-planner server.

    python -m clamp_planner.demo --target 127.0.0.1:50051 --steps 20 --policy expected-cost \
        --model relative-position --seed 1 --plot clamp.png
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from clamp_planner.client import PlannerClient
from clamp_planner.errors import PlannerError
from clamp_planner.loop import ClampLoop, StepRecord, command_label
from clamp_planner.options import Method, Model, Policy
from clamp_planner.world import Layout

if TYPE_CHECKING:
    from matplotlib.figure import Figure

# matplotlib is only in the [plot] extra; the distribution is not on any package index, so say how to
# install it from this checkout (the path is relative to the repository root).
PLOT_INSTALL_HINT = (
    "--plot needs matplotlib, which is not installed. From the root of the clamp-planner checkout run "
    "pip install './clients/python[plot]' (or pip install matplotlib)"
)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m clamp_planner.demo", description=__doc__.splitlines()[0])
    parser.add_argument("--target", default="127.0.0.1:50051", help="server HOST:PORT")
    parser.add_argument("--tls-ca", help="PEM CA that signed the server's certificate (TLS)")
    parser.add_argument("--tls-cert", help="PEM client certificate (mutual TLS, with --tls-key)")
    parser.add_argument("--tls-key", help="PEM key of --tls-cert")
    parser.add_argument("--tls-server-name", help="name the server's certificate carries, if not the target's host")
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--policy", choices=[p.value for p in Policy], default=Policy.EXPECTED_COST.value)
    parser.add_argument("--model", choices=[m.value for m in Model], default=Model.RELATIVE_POSITION.value)
    parser.add_argument("--method", choices=[m.value for m in Method], default=Method.EXACT.value)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--timeout", type=float, default=30.0, help="deadline per call (s)")
    parser.add_argument(
        "--plot",
        metavar="PNG",
        help="save trajectories and the leader's uncertainty (needs matplotlib: the [plot] extra)",
    )
    return parser


def format_step(record: StepRecord) -> str:
    commands = " ".join(f"{rid}:{command_label(u)}" for rid, u in record.commands.items())
    links = ",".join(record.links) or "-"
    return (
        f"step {record.step:3d}  leader trace(P) {record.leader_trace:.4f}  "
        f"(planned {record.expected_cost:.4f})  links {len(record.links)} [{links}]  {commands}"
    )


def matplotlib_missing() -> str | None:
    """None if `--plot` can draw (matplotlib with the Agg backend), else how to install it."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot  # noqa: F401
        import matplotlib.ticker  # noqa: F401
    except ImportError:  # the [plot] extra
        return PLOT_INSTALL_HINT
    return None


def figure(records: Sequence[StepRecord], layout: Layout, title: str) -> Figure:
    """Trajectories (true and estimated) and the leader's uncertainty per step."""
    missing = matplotlib_missing()
    if missing is not None:
        raise SystemExit(missing)
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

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
    # Steps are whole numbers: no "0.5" or "2.0" ticks. min_n_ticks=1 keeps that for a 1-step run,
    # where the default (2) makes the locator fall back to fractional ticks.
    ay.xaxis.set_major_locator(MaxNLocator(integer=True, min_n_ticks=1))
    ay.set_ylabel("m$^2$")
    ay.legend(fontsize=8)
    ay.set_title("leader uncertainty")
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def plot(records: Sequence[StepRecord], layout: Layout, path: str, title: str) -> None:
    fig = figure(records, layout, title)
    import matplotlib.pyplot as plt

    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: Sequence[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    if args.plot:
        # Before any connection or step: finding out after the whole loop has run wastes it.
        missing = matplotlib_missing()
        if missing is not None:
            parser.error(missing)
    layout = Layout()
    if (args.tls_cert is None) != (args.tls_key is None):
        parser.error("--tls-cert and --tls-key go together")
    with PlannerClient(
        args.target,
        timeout=args.timeout,
        tls_ca=args.tls_ca,
        tls_cert=args.tls_cert,
        tls_key=args.tls_key,
        tls_server_name=args.tls_server_name,
    ) as client:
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
