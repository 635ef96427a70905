"""The demo CLI's newcomer-facing behaviour, without a server: the matplotlib check, the action
labels it prints and the plot's step axis."""

from __future__ import annotations

import sys

import numpy as np
import pytest

from clamp_planner import demo
from clamp_planner.loop import ClampLoop, StepRecord, command_label
from clamp_planner.results import FollowerCommand, Plan, PlanDiagnostics
from clamp_planner.world import Layout

GRID = {"north": (0, 1), "south": (0, -1), "east": (1, 0), "west": (-1, 0), "stay": (0, 0)}


def _plan_stay(team):
    followers = [r for r in team.robots if str(getattr(r.role, "value", r.role)) == "follower"]
    return Plan(
        commands=tuple(FollowerCommand(r.id, np.zeros(2)) for r in followers),
        diagnostics=PlanDiagnostics(0.0, 0.0, 0.0, True, True, 0, 0, 1, ()),
    )


@pytest.fixture
def no_matplotlib(monkeypatch):
    """`import matplotlib` (and its submodules) raises ImportError, as after a plain `pip install`."""
    for name in [m for m in sys.modules if m == "matplotlib" or m.startswith("matplotlib.")]:
        monkeypatch.delitem(sys.modules, name)
    for name in ("matplotlib", "matplotlib.pyplot", "matplotlib.ticker"):
        monkeypatch.setitem(sys.modules, name, None)


@pytest.fixture
def no_connection(monkeypatch):
    """Fails the test if the demo tries to reach a server."""

    def connect(*args, **kwargs):
        raise AssertionError(f"the demo connected ({args}, {kwargs}) before checking for matplotlib")

    monkeypatch.setattr(demo, "PlannerClient", connect)


# --- 1. --plot without matplotlib -----------------------------------------------------------


def test_plot_without_matplotlib_exits_before_connecting(no_matplotlib, no_connection, tmp_path, capsys):
    png = tmp_path / "out.png"
    with pytest.raises(SystemExit) as exited:
        demo.main(["--target", "127.0.0.1:1", "--steps", "20", "--plot", str(png)])
    assert exited.value.code == 2  # argparse's usage error
    out, err = capsys.readouterr()
    assert out == ""  # not even the run's header: nothing ran
    assert "pip install './clients/python[plot]'" in err
    assert "pip install matplotlib" in err
    assert "clamp-planner-client[plot]" not in err  # the distribution is on no index
    assert not png.exists()


def test_install_hint_names_this_checkout():
    assert demo.PLOT_INSTALL_HINT.startswith("--plot needs matplotlib")
    assert "pip install './clients/python[plot]' (or pip install matplotlib)" in demo.PLOT_INSTALL_HINT


def test_matplotlib_missing_is_none_when_installed():
    pytest.importorskip("matplotlib")
    assert demo.matplotlib_missing() is None


def test_without_plot_matplotlib_is_not_needed(no_matplotlib, monkeypatch):
    reached = []

    def connect(*args, **kwargs):
        reached.append(args)
        raise RuntimeError("stop here")

    monkeypatch.setattr(demo, "PlannerClient", connect)
    with pytest.raises(RuntimeError, match="stop here"):
        demo.main(["--target", "127.0.0.1:1"])
    assert reached == [("127.0.0.1:1",)]


def test_plot_function_gives_the_same_hint(no_matplotlib, tmp_path):
    records = ClampLoop(Layout(), _plan_stay, seed=0).run(1)
    with pytest.raises(SystemExit, match=r"pip install './clients/python\[plot\]'"):
        demo.plot(records, Layout(), str(tmp_path / "x.png"), "t")


# --- 2. action labels -----------------------------------------------------------------------


def test_south_and_stay_have_distinct_unambiguous_labels():
    south, stay = command_label(np.array([0.0, -1.0])), command_label(np.array([0.0, 0.0]))
    assert (south, stay) == ("South", "Stay")
    # Neither is a prefix of the other (the old labels were "S" and "Stay").
    assert not stay.startswith(south) and not south.startswith(stay)


def test_every_grid_action_is_spelled_out():
    labels = {name: command_label(np.array(u, dtype=float)) for name, u in GRID.items()}
    assert {name: label.lower() for name, label in labels.items()} == {name: name for name in GRID}
    assert len(set(labels.values())) == len(GRID)
    # -0.0 and float noise from the wire still label as the grid action.
    assert command_label(np.array([-0.0, -1.0 + 1e-12])) == labels["south"]


def test_printed_step_uses_the_spelled_out_labels():
    record = StepRecord(
        step=1,
        true_positions=np.zeros((3, 2)),
        estimates=np.zeros((3, 2)),
        leader_trace=0.01,
        links=("r1-A",),
        commands={"r2": np.array([0.0, -1.0]), "r3": np.array([0.0, 0.0])},
        expected_cost=0.01,
    )
    line = demo.format_step(record)
    assert line.endswith("r2:South r3:Stay")
    assert "r2:S " not in line


# --- 3. integer step ticks ------------------------------------------------------------------


@pytest.mark.parametrize("steps", [1, 2, 3, 7])
def test_step_axis_has_integer_ticks(steps):
    pytest.importorskip("matplotlib")
    import matplotlib.pyplot as plt

    records = ClampLoop(Layout(), _plan_stay, seed=0).run(steps)
    fig = demo.figure(records, Layout(), "t")
    try:
        step_axes = [ax for ax in fig.axes if ax.get_xlabel() == "step"]
        assert step_axes
        for ax in step_axes:
            fig.canvas.draw()
            low, high = ax.get_xlim()
            ticks = [t for t in ax.get_xticks() if low <= t <= high]
            assert ticks, ax.get_xlim()
            assert all(float(t).is_integer() for t in ticks), ticks
            labels = [t.get_text() for t in ax.get_xticklabels() if t.get_text()]
            assert not any("." in text for text in labels), labels
    finally:
        plt.close(fig)


def test_plot_writes_a_png(tmp_path):
    pytest.importorskip("matplotlib")
    png = tmp_path / "clamp.png"
    demo.plot(ClampLoop(Layout(), _plan_stay, seed=0).run(2), Layout(), str(png), "t")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
