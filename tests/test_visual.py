"""Pictures (issue 17): the drawn mechanism, animation frames and figures are checked
against the data they show, read back from the matplotlib artists and the raster."""
import re
import sys
import textwrap

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from PIL import Image  # noqa: E402

from lambda_exu import plotting  # noqa: E402
from lambda_exu.cli import main  # noqa: E402
from lambda_exu.controllers.closed_loop import run_closed_loop  # noqa: E402
from lambda_exu.models import kinematics  # noqa: E402
from lambda_exu.visual import mechanism as mech  # noqa: E402
from lambda_exu.visual.geometry import mechanism_frames  # noqa: E402

# rigid feedforward (algebraic, instant) on the flexible plant bends the link most
T_END = 2.0  # line-0.5 and its 0.5 s evaluation tail (the metrics need it)


@pytest.fixture(scope="module")
def run():
    return run_closed_loop(case=4, trajectory="line-0.5", t_end=T_END)


@pytest.fixture(scope="module")
def record(run):
    return mech.RunRecord.from_run(run)


def test_deformed_axis_reproduces_the_recorded_joints(params, run):
    r = run.result
    fr = mechanism_frames(params, r.t, r.s, r.E, r.q_modal)
    # J is not an input: it comes from the mode shapes on the link axis and the frame
    # angle fixed by E; the markers are section means as well, so only round-off
    # separates them (1e-12 m against bending of millimetres)
    assert np.abs(fr.J - r.J).max() < 1e-12
    assert np.abs(fr.axis[:, 0] - fr.P1).max() < 1e-15
    assert np.abs(fr.P1[:, 0] - (params.rails.center1 - r.s[:, 0])).max() < 1e-15
    # the bending is real: a straight link through P1 and E misses J by millimetres
    rigid = mechanism_frames(params, r.t, r.s, r.E, None)
    assert np.abs(rigid.J - r.J).max() > 1e-3


def test_frame_shows_the_run_at_its_time(record, run):
    fig, drawing = mech._figure(record, "auto", True, (8.6, 5.0))
    idx = mech.frame_indices(record.t, fps=25)
    assert np.allclose(np.diff(record.t[idx]), 0.04, atol=1e-3)  # 25 frames/s, 1 ms grid
    for k in idx[[5, len(idx) // 2, -1]]:
        drawing.update(int(k))
        assert np.allclose(np.ravel(drawing.E.get_data()), run.result.E[k], atol=0, rtol=0)
        assert np.allclose(np.ravel(drawing.J.get_data()), run.result.J[k], atol=1e-12)
        for patch, P in zip(drawing.movers, (drawing.frames.P1[k], drawing.frames.P2[k])):
            x, y = patch.get_xy()
            assert (x + patch.get_width() / 2, y + patch.get_height() / 2) == \
                pytest.approx(tuple(P), abs=1e-12)
        trace = np.column_stack(drawing.trace.get_data())
        assert np.array_equal(trace, run.result.E[:k + 1])
        text = drawing.text.get_text()
        assert f"t = {run.t[k]:6.3f} s" in text
        assert f"|E - E_d| = {run.e[k] * 1e3:7.3f} mm" in text
        assert drawing.cursor.get_xdata()[0] == run.t[k]
    plt.close(fig)


def test_rendered_raster_has_E_where_the_data_puts_it(record):
    fig, drawing = mech._figure(record, "auto", False, (8.6, 5.0))
    fig.set_dpi(80)
    idx = mech.frame_indices(record.t, fps=25, t_range=(1.1, 1.6))
    frames = list(mech._render_frames(fig, drawing, idx))
    red = np.array(matplotlib.colors.to_rgb("tab:red")) * 255
    for rgb, k in zip(frames, idx):
        px, py = drawing.ax.transData.transform(record.E[k])
        row, col = rgb.shape[0] - py, px
        # the E marker (7 pt = 7.8 px at 80 dpi) is on top: a ring of radius 2 px
        # around the data position has the marker colour in every direction (the
        # link and the trace reach E from one side each); antialiasing: 40 counts
        for ang in np.linspace(0, 2 * np.pi, 8, endpoint=False):
            i, j = int(round(row + 2 * np.sin(ang))), int(round(col + 2 * np.cos(ang)))
            assert np.abs(rgb[i, j].astype(float) - red).max() < 40, (k, ang, rgb[i, j])
    plt.close(fig)


def test_magnification_acts_on_the_bending_only(record):
    fig, axs = plt.subplots(1, 2)
    d1 = mech.MechanismDrawing(record, axs[0], 1.0)
    d50 = mech.MechanismDrawing(record, axs[1], 50.0)
    k = record.t.size - 1
    for d in (d1, d50):
        d.update(k)
    for name in ("E", "J", "short_link"):
        assert np.array_equal(np.asarray(getattr(d1, name).get_data()),
                              np.asarray(getattr(d50, name).get_data())), name
    assert [m.get_xy() for m in d1.movers] == [m.get_xy() for m in d50.movers]
    axis1 = np.column_stack(d1.long_link.get_data())
    axis50 = np.column_stack(d50.long_link.get_data())
    assert np.abs(axis1 - d1.frames.axis[k]).max() < 1e-15  # factor 1: the true axis
    fr, a = d1.frames, record.params.long_link.joint_position
    knots = np.array([0.0, a, fr.x[-1]])
    chord = np.column_stack([np.interp(fr.x, knots, [fr.P1[k, c], fr.J[k, c], fr.E[k, c]])
                             for c in range(2)])
    dev1, dev50 = axis1 - chord, axis50 - chord
    assert np.abs(dev1).max() > 1e-4  # there is bending to magnify
    assert np.allclose(dev50, 50 * dev1, rtol=0, atol=1e-12)
    # the magnified axis still passes through J and E
    ia = int(np.argmin(np.abs(fr.x - a)))
    assert np.allclose(axis50[ia], fr.J[k], atol=1e-12)
    assert np.allclose(axis50[-1], record.E[k], atol=1e-12)
    assert "x50" in d50.long_link.get_label()
    plt.close(fig)


def test_gif_from_run_folder_and_run_animate(tmp_path, run):
    run.save(tmp_path / "run", plots=False)
    gif = tmp_path / "cli.gif"
    assert main(["animate", "--run", str(tmp_path / "run"), "--out", str(gif),
                 "--fps", "10"]) == 0
    with Image.open(gif) as im:
        assert im.n_frames == mech.frame_indices(run.t, fps=10).size
    out = run.animate(tmp_path / "short.gif", t_range=(1.0, 1.2), fps=25)
    with Image.open(out) as im:
        assert im.n_frames == 6  # 1.00, 1.04, ... 1.20 s
        first = np.asarray(im.convert("RGB"))
        im.seek(5)
        last = np.asarray(im.convert("RGB"))
    assert np.any(first != last)  # the mechanism moved


def test_mp4_without_ffmpeg_and_bad_names_are_clear_errors(monkeypatch, tmp_path, run):
    monkeypatch.setattr(mech.animation.FFMpegWriter, "isAvailable",
                        classmethod(lambda cls: False))
    with pytest.raises(mech.AnimationError, match="MP4 needs ffmpeg on the PATH"):
        mech.animate_run(run, tmp_path / "a.mp4")
    with pytest.raises(ValueError, match="must end in .gif or .mp4"):
        mech.animate_run(run, tmp_path / "a.avi")
    with pytest.raises(ValueError, match="outside the run"):
        mech.snapshot(run, 99.0)
    with pytest.raises(ValueError, match=r"^t = '1.2' must be a number \[s\], not str$"):
        mech.snapshot(run, "1.2")  # numpy's UFuncTypeError before
    drawing = mech.snapshot(run, 1.2)  # without a path: a drawing that saves itself
    with Image.open(drawing.savefig(tmp_path / "still.png", dpi=50)) as im:
        assert im.size[0] > 100
    plt.close(drawing.figure)
    assert main(["animate", "--run", str(tmp_path / "none")]) == 2


def test_mp4_frames_reach_ffmpeg_as_raw_rgb(monkeypatch, tmp_path, record):
    # a stand-in ffmpeg (none on the test machine) that records what it is given
    fake = tmp_path / "ffmpeg"
    fake.write_text(f"#!{sys.executable}\n" + textwrap.dedent("""\
        import sys
        a = sys.argv
        n = len(sys.stdin.buffer.read())
        open(a[-1], "w").write(f"{a[a.index('-s') + 1]} {a[a.index('-r') + 1]} {n}")
        """))
    fake.chmod(0o755)
    monkeypatch.setitem(matplotlib.rcParams, "animation.ffmpeg_path", str(fake))
    out = mech.animate_run(record, tmp_path / "a.mp4", t_range=(1.0, 1.2), fps=25)
    size, fps, n = out.read_text().split()
    w, h = map(int, size.split("x"))
    assert float(fps) == 25
    assert int(n) == 6 * w * h * 3  # 6 frames of rgb24, nothing else on the pipe


def test_headline_figure_magnifies_the_deviation_only(run):
    runs = {"case 4": run}
    fig = plotting.plot_headline(runs, "title", None, window=(1.0, 1.5))
    ax_path, ax_err = fig.axes
    m = float(re.search(r"magnified x([0-9.e+]+)", ax_path.get_title()).group(1))
    assert m > 1
    lines = {ln.get_label(): np.column_stack(ln.get_data()) for ln in ax_path.lines}
    assert np.array_equal(lines["desired path"], run.E_desired)
    assert np.allclose(lines["case 4"], run.E_desired + m * (run.result.E - run.E_desired),
                       atol=1e-15)
    err = {ln.get_label(): ln.get_ydata() for ln in ax_err.lines}
    shown = run.e * 1e3 >= 1e-3
    assert np.allclose(err["case 4"][shown], run.e[shown] * 1e3)
    assert ax_err.get_yscale() == "log"
    plt.close(fig)


def _overlaps_axes(fig, legend) -> bool:
    fig.canvas.draw()
    box = legend.get_window_extent()
    return any(box.overlaps(ax.get_window_extent()) for ax in fig.axes)


def test_reproduction_figures_say_what_they_show():
    rows = [{"trajectory": t, "case": c, "e_rms": 1e-3 * c, "e_rms_std": 1e-4,
             "e_max": 2e-3 * c, "e_max_std": 2e-4} for t in ("line-0.5", "ellipse-2")
            for c in (1, 4)]
    cap = plotting.error_bar_caption(3)
    fig = plotting.plot_bars(rows, "case", None, "Fig. 4: test", cap,
                             {1: "case 1", 4: "case 4"})
    assert fig._suptitle.get_text().startswith("Fig. 4")
    assert any("standard deviation over the seeds" in t.get_text() for t in fig.texts)
    for ax in fig.axes:
        assert "[mm]" in ax.get_ylabel()
        # error bars drawn with the rows' std
        caps = [c for c in ax.containers if hasattr(c, "errorbar") and c.errorbar]
        assert caps
    assert not _overlaps_axes(fig, fig.legends[0])
    plt.close(fig)
    cc_rows = [{"trajectory": "line-0.5", "load": 0.4, "curvature": cc, "e_rms": 1e-3,
                "e_max": 2e-3} for cc in ("off", "p", "lqr")]
    fig = plotting.plot_curvature_bars(cc_rows, None, plotting.error_bar_caption(1))
    names = [t.get_text() for t in fig.legends[0].get_texts()]
    assert names == ["curvature control off", "curvature P", "curvature LQR"]
    plt.close(fig)
    sums = np.linspace(0, 0.4, 5)
    fig = plotting.plot_frequencies_over_stroke(sums, np.full((5, 2), 4.86), 0.42, None,
                                                free=np.full((5, 2), 5.0))
    ax = fig.axes[0]
    assert {ln.get_label() for ln in ax.lines} >= {"f1, movers locked", "f1, movers free"}
    assert any("rigid triangle" in t.get_text() for t in fig.texts)
    assert not _overlaps_axes(fig, ax.get_legend())
    plt.close(fig)


def test_workspace_map_against_the_inverse_kinematics(params):
    from lambda_exu.models.linear import linearize
    from lambda_exu.visual.workspace import plot_workspace, workspace_map

    wmap = workspace_map(params, nx=40, ny=30, n_freq=4)
    rng = np.random.default_rng(0)
    d_rev = kinematics.toggle_distance(params)
    for i, j in zip(rng.integers(0, 30, 60), rng.integers(0, 40, 60)):
        E = (wmap.x[j], wmap.y[i])
        try:
            pose = kinematics.inverse(params, E)
            inside = bool(kinematics.mover_distance(params, pose.s1 + pose.s2) > d_rev)
        except kinematics.KinematicsError:
            inside = False
        assert wmap.reachable[i, j] == inside, E
    assert 0.2 < wmap.reachable.mean() < 0.8
    # f1 at the reference pose against a direct free-mover linearisation; 4 poses
    # linearly interpolated over a curve from 6.9 to 4.9 Hz: within 3 %
    pose = kinematics.inverse(params, (-0.6, -0.5))
    f_direct = linearize(params, float(pose.s1), float(pose.s2), movers="free") \
        .frequencies(3)[2]
    i = int(np.argmin(np.abs(wmap.y + 0.5)))
    j = int(np.argmin(np.abs(wmap.x + 0.6)))
    assert wmap.f1[i, j] == pytest.approx(f_direct, rel=0.03)
    # said: a point beyond the axes shows no cross
    with pytest.warns(UserWarning, match=r"^mine: 1 of 2 points outside the workspace "
                                         r"\(crossed in the figure within its axes\), the first "
                                         r"\(0, -0.3\) m$"):
        fig = plot_workspace(params, None, {"mine": np.array([[-0.6, -0.5], [0.0, -0.3]])},
                             wmap=wmap)
    ax = fig.axes[0]
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert "mine: outside the workspace" in labels
    out = next(ln for ln in ax.lines if ln.get_label() == "mine: outside the workspace")
    assert np.array_equal(np.column_stack(out.get_data()), [[0.0, -0.3]])
    plt.close(fig)


def test_run_plot_titles_say_what_was_run():
    from lambda_exu.plotting import run_title

    meta = {"case": 1, "trajectory": "line-2", "plant_difference": {"x": [1, 2]},
            "settings": {"load": 0.2, "curvature": "off", "feedback": "ee",
                         "measure": "camera", "seed": 1}}
    assert run_title(meta) == ("case 1, line-2, load 0.2 kg, feedback ee, camera seed 1, "
                               "plant != model")
    plain = {"case": 4, "trajectory": "line-0.5", "plant_difference": {},
             "settings": {"load": 0.0, "curvature": "p", "measure": "ideal"}}
    assert run_title(plain) == "case 4, line-0.5, curvature p"


def test_run_plot_mover_errors_in_um_or_mm(monkeypatch, tmp_path):
    """The cascade's errors read in um; beyond 1 mm (corrections move the movers off
    the feedforward) in mm, the label saying which."""
    from types import SimpleNamespace

    figs = []
    monkeypatch.setattr(plotting, "plot_paths", lambda *a, **k: None)
    monkeypatch.setattr(plotting, "_save",
                        lambda fig, path, tight=True: figs.append(fig) or path)
    t = np.linspace(0.0, 1.0, 11)
    meta = {"case": 1, "trajectory": "line-0.5", "settings": {}}
    for peak, unit, shown in ((50e-6, "um", 50.0), (6e-3, "mm", 6.0)):
        me = np.zeros((11, 2))
        me[5, 1] = peak
        run = SimpleNamespace(result=SimpleNamespace(t=t), e=np.zeros(11),
                              mover_error=me, meta=meta, estimate=None,
                              settings=SimpleNamespace(measure="ideal"))
        plotting.plot_run(run, tmp_path)
        ax = figs[-1].axes[0]
        assert ax.get_ylabel() == f"s - s_ff [{unit}]"
        assert ax.lines[1].get_ydata().max() == pytest.approx(shown)
    for fig in figs:
        plt.close(fig)


def test_run_plot_writes_pngs_or_returns_the_figures(run, tmp_path):
    """With a folder the three PNGs and their paths; without, the open figures and
    nothing written (a notebook's use)."""
    paths = run.plot(tmp_path / "run")
    assert [p.name for p in paths] == ["path.png", "error.png", "mover_error.png"]
    assert all(p.stat().st_size > 1000 for p in paths)
    figs = run.plot()
    try:
        assert all(isinstance(f, plt.Figure) for f in figs) and len(figs) == 3
        assert figs[1].axes[0].get_ylabel() == "|E - E_d| [mm], ideal"
    finally:
        for f in figs:
            plt.close(f)
    assert sorted(p.name for p in tmp_path.rglob("*")) == sorted(["run", *(p.name for p in paths)])


def test_a_run_with_the_estimator_plots_its_estimate(tmp_path):
    """feedback "observe" (or "ee"): a fourth PNG, the estimate's error against the
    filter's 3-sigma bound, the NEES against its consistent mean 2 and the learnt load
    mass against the true one; the error figure names the measurement."""
    run = run_closed_loop(case=1, trajectory="line-0.5", t_end=2.1, load=0.2,
                          feedback="observe", measure="camera")
    paths = run.plot(tmp_path)
    assert [p.name for p in paths][-1] == "estimate.png" and len(paths) == 4
    figs = run.plot()
    try:
        assert figs[1].axes[0].get_ylabel() == "|E - E_d| [mm], camera"
        err, nees, mass = figs[3].axes
        est = run.estimate
        np.testing.assert_allclose(err.lines[0].get_ydata(),
                                   np.maximum(est.error(run.t, run.result.E), 1e-9) * 1e6)
        bound = 3e6 * np.sqrt(np.linalg.eigvalsh(est.P_E)[:, -1])
        np.testing.assert_allclose(err.lines[1].get_ydata(), bound)
        assert nees.lines[1].get_ydata()[0] == 2.0
        assert mass.lines[1].get_ydata()[0] == 0.2
        np.testing.assert_array_equal(mass.lines[0].get_ydata(), est.mass)
    finally:
        for f in figs:
            plt.close(f)


@pytest.mark.parametrize("lim", [(0.98, 1.32), (9.5, 19.0), (0.062, 0.108), (0.05, 20.0)])
def test_a_log_axis_labels_a_narrow_range(lim):
    """1, 2 and 5 of each decade left one label on 0.98-1.32 (a one-configuration
    robustness panel) and on 0.062-0.108; a wide range keeps them."""
    from lambda_exu.plotting import log_axis

    fig, ax = plt.subplots()
    ax.plot([0, 1], lim)
    log_axis(ax)
    ax.set_ylim(*lim)
    fig.canvas.draw()
    shown = [v for v in ax.get_yticks() if lim[0] <= v <= lim[1]]
    assert len(shown) >= 3, shown
    if lim == (0.05, 20.0):
        assert shown == pytest.approx([0.05, 0.1, 0.2, 0.5, 1, 2, 5, 10, 20])
    plt.close(fig)
