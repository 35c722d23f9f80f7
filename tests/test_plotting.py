"""Figures of a run (issue 16): frames read from frames.h5 or from the VTU series, one tank box
for every pressure-map panel with a count of the splash it cannot show, colour bars as tall as
the panels, the front's legend off the data, the negative-pressure panels' labels apart."""

import shutil

import numpy as np
import pytest

from mpsflow import Simulation, load_case
from mpsflow.errors import CaseError
from mpsflow.particles import DUMMY, FLUID, WALL
from mpsflow.plotting import (count_outside, draw_pressure, front_curve, front_figure,
                              outside_note, plot_run, pressure_maps_figure, read_frames,
                              tank_limits)

# The cheapest dam break that still moves: 5 x 10 fluid particles, 100 steps.
TINY = {"particles.spacing": 0.05, "time.end_time": 0.1, "output.figure_times": [0.02, 0.1]}
FIGURES = ("pressure_t0.020.png", "pressure_t0.100.png", "pressure_maps.png", "front.png",
           "front_comparison.csv", "diagnostics.png")


def _run(out, **output):
    case = load_case("dam-break", {**TINY, **{f"output.{k}": v for k, v in output.items()}})
    Simulation(case, output_dir=out, progress=False, force=True).run()
    return out


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The same tiny dam break twice: with frames.h5 (and VTU), and with VTU frames only."""
    base = tmp_path_factory.mktemp("plotting")
    both = _run(base / "both", hdf5=True, vtu=True)
    vtu_only = _run(base / "vtu-only", hdf5=False, vtu=True)
    return both, vtu_only


def test_a_run_without_hdf5_gets_its_figures(runs):
    _, vtu_only = runs
    assert not (vtu_only / "frames.h5").exists()
    # The simulation may or may not draw them at the end of the run; plot_run must.
    written = plot_run(vtu_only)
    for name in FIGURES:
        assert (vtu_only / name).is_file(), name
    assert {p.name for p in written} >= set(FIGURES) - {"front_comparison.csv"}


def test_vtu_frames_equal_the_hdf5_frames(runs, tmp_path):
    both, _ = runs
    h5 = read_frames(both)
    # The same run without its HDF5 output: only the VTU series is left to read.
    copy = tmp_path / "copy"
    shutil.copytree(both, copy, ignore=shutil.ignore_patterns("frames.h5", "*.h5"))
    vtu = read_frames(copy)
    assert (h5.source, vtu.source) == ("frames.h5", "frames.pvd")
    assert vtu.dim == h5.dim == 2 and vtu.spacing == h5.spacing == 0.05
    assert h5.times.size == 6  # t = 0, 0.02, ..., 0.1
    np.testing.assert_array_equal(vtu.times, h5.times)
    np.testing.assert_array_equal(vtu.kind, h5.kind)
    for k in range(h5.times.size):
        for a, b in zip(vtu.read(k), h5.read(k)):
            np.testing.assert_array_equal(a, b)


def test_front_from_vtu_run_equals_front_from_hdf5_run(runs):
    both, vtu_only = runs
    plot_run(both)
    plot_run(vtu_only)
    (T1, Z1), (T2, Z2) = front_curve(both), front_curve(vtu_only)
    np.testing.assert_array_equal(T1, T2)
    np.testing.assert_array_equal(Z1, Z2)
    assert Z1[-1] > Z1[0]  # the front moved
    assert ((both / "front_comparison.csv").read_text()
            == (vtu_only / "front_comparison.csv").read_text())


def test_a_run_without_frames_is_refused(runs, tmp_path):
    both, _ = runs
    for name in ("case.toml", "diagnostics.csv"):
        shutil.copy(both / name, tmp_path / name)
    with pytest.raises(CaseError, match="frames.h5 and frames.pvd"):
        plot_run(tmp_path)


def test_every_panel_shows_the_tank_and_the_colour_bar_matches_them(runs):
    both, _ = runs
    frames = read_frames(both)
    first = frames.read(0)[0]
    solid = (frames.kind == WALL) | (frames.kind == DUMMY)
    tank = np.array([first[solid].min(axis=0), first[solid].max(axis=0)])
    limits = tank_limits(first, frames.kind, frames.spacing)
    np.testing.assert_allclose(limits, tank + [[-0.05, -0.05], [0.05, 0.05]])
    chosen = [(t, float(frames.times[k]), *frames.read(k)) for t, k in ((0.0, 0), (0.1, 5))]
    # The last frame with splash far above the tank: the limits must not follow it.
    pos = chosen[1][2].copy()
    fluid = np.flatnonzero(frames.kind == FLUID)
    pos[fluid[:2], 1] = 5.0
    chosen[1] = (*chosen[1][:2], pos, chosen[1][3])
    fig, axes = pressure_maps_figure(chosen, frames.kind, frames.spacing, 1000.0, limits)
    for ax in axes:
        assert ax.get_xlim() == pytest.approx(tuple(limits[:, 0]))
        assert ax.get_ylim() == pytest.approx(tuple(limits[:, 1]))
    notes = [[t.get_text() for t in ax.texts] for ax in axes]
    assert notes == [[], ["2 fluid particles above the frame"]]
    bar = fig.axes[-1].get_position()
    panel = axes[0].get_position()
    assert bar.height == pytest.approx(panel.height)
    assert bar.y0 == pytest.approx(panel.y0)
    assert bar.x0 > max(ax.get_position().x1 for ax in axes)


def test_splash_counts():
    limits = np.array([[0.0, 0.0], [1.0, 0.6]])
    pos = np.array([[0.5, 0.3], [0.5, 0.7], [0.2, 0.9], [1.2, 0.3], [-0.1, 0.1], [0.5, -0.2]])
    counts = count_outside(pos, limits)
    assert counts == {"above": 2, "beside": 2, "below": 1}
    assert outside_note(counts) == "5 fluid particles outside the frame: 2 above, 2 beside, 1 below"
    assert outside_note({"above": 1, "beside": 0, "below": 0}) == "1 fluid particle above the frame"
    assert outside_note({"above": 0, "beside": 0, "below": 0}) == ""


def test_draw_pressure_defaults_to_the_frames_walls():
    import matplotlib.pyplot as plt

    pos = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 0.5], [0.5, 0.2], [0.5, 2.0]])
    kind = np.array([WALL, WALL, DUMMY, FLUID, FLUID])
    fig, ax = plt.subplots()
    draw_pressure(ax, pos, kind, np.array([0.0, 0.0, 0.0, 10.0, -1.0]), 0.1)
    assert ax.get_xlim() == pytest.approx((-0.1, 1.1))
    assert ax.get_ylim() == pytest.approx((-0.1, 0.6))
    assert [t.get_text() for t in ax.texts] == ["1 fluid particle above the frame"]
    plt.close(fig)


def test_front_legend_covers_no_data():
    import matplotlib.pyplot as plt

    T = np.linspace(0.0, 4.0, 50)
    fig, ax = front_figure(T, 1.0 + 0.8 * T)
    fig.canvas.draw()
    legend = ax.get_legend().get_window_extent()
    axes_box = ax.get_window_extent()
    assert legend.y1 <= axes_box.y0  # below the axes, not over the points
    plt.close(fig)


def _overlap(a, b) -> bool:
    return a.x0 < b.x1 and b.x0 < a.x1 and a.y0 < b.y1 and b.y0 < a.y1


def test_negative_pressure_panels_labels_do_not_collide(tmp_path):
    """plot_study's pressure-against-n*/n0 figure on a coarse grid (dL = 0.025 m, 3 radii):
    no panel's labels run into its neighbour, no two x tick labels touch."""
    import matplotlib.pyplot as plt

    from mpsflow.studies.negative_pressure import number_density_figure, plan_study

    cases = plan_study(tmp_path, spacings=[0.025], dts=[0.01], dt_spacing=0.025)["re-all"]
    assert len(cases) == 3
    for c in cases:
        Simulation(c.case, output_dir=c.directory, progress=False, force=True).run()
    fig = number_density_figure(cases)
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    panels = [ax for ax in fig.axes if ax.get_label() != "<colorbar>"][:3]
    boxes = [ax.get_tightbbox(renderer) for ax in panels]
    for left, right in zip(boxes, boxes[1:]):
        assert not _overlap(left, right)
    for ax in panels:
        labels = [t.get_window_extent(renderer) for t in ax.get_xticklabels()
                  if t.get_text() and t.get_visible()]
        labels = [b for b in labels if axes_contains_x(ax, b)]
        assert 2 <= len(labels) <= 5
        for a, b in zip(labels, labels[1:]):
            assert not _overlap(a, b)
    plt.close(fig)


def axes_contains_x(ax, box) -> bool:
    """A tick label drawn under the axes (matplotlib keeps out-of-range ticks invisible)."""
    frame = ax.get_window_extent()
    centre = 0.5 * (box.x0 + box.x1)
    return frame.x0 - 1 <= centre <= frame.x1 + 1
