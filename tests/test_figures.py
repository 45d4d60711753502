"""Figures: every figure command drawn from a small run and from small catalogs, each checked for
overlapping text and for blank panels; undecided runs; where figures are written; their --help.

``readable(fig)`` is the check: after ``fig.canvas.draw()`` no two visible text artists (suptitle,
titles, axis labels, tick labels, legend texts and titles, texts and annotations) overlap by more
than a pixel, and every panel (colour bars aside) has drawn pixels in its interior once its texts
and legends are hidden. The figure functions are run with their ``save`` wrapped so that each
figure is kept for the check.
"""

from __future__ import annotations

import itertools
import json
import re
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest

from tiltdem.analysis.run import Run
from tiltdem.cli import _parser, main
from tiltdem.config import RunConfig
from tiltdem.sweeps import Catalog
from tiltdem.sweeps.keys import run_key

SINGLE_RUN = ("fig1", "fig3", "fig4", "energy")
CATALOG = ("fig2", "fig6", "fig7", "fig8", "fig9")


# ---------------------------------------------------------------------- the checks
def _text_artists(fig):
    """(artist, where) for every visible, non-empty text artist of the figure."""
    found, seen = [], set()

    def add(t, where):
        if t is not None and id(t) not in seen and t.get_visible() and t.get_text().strip():
            found.append((t, where))
            seen.add(id(t))

    add(fig._suptitle, "suptitle")
    for t in fig.texts:
        add(t, "figure text")
    for k, ax in enumerate(fig.axes):
        name = f"axes {k} ({ax.get_label() or ax.get_title()!r})"
        for t in (ax.title, ax._left_title, ax._right_title):
            add(t, f"{name} title")
        for axis_name, axis in ax._axis_map.items():
            if not axis.get_visible():
                continue
            add(axis.label, f"{name} {axis_name} label")
            for tick in axis._update_ticks():  # the ticks drawn (within the view)
                add(tick.label1, f"{name} {axis_name} tick")
                add(tick.label2, f"{name} {axis_name} tick")
        for t in ax.texts:
            add(t, f"{name} text")
        legends = [ax.get_legend()]
        for leg in legends:
            if leg is not None and leg.get_visible():
                for t in leg.get_texts():
                    add(t, f"{name} legend")
                add(leg.get_title(), f"{name} legend title")
    for leg in fig.legends:
        for t in leg.get_texts():
            add(t, "figure legend")
        add(leg.get_title(), "figure legend title")
    return found


def overlapping_texts(fig, tol: float = 1.0) -> list[str]:
    """Pairs of text artists whose boxes overlap by more than ``tol`` pixels both ways."""
    fig.canvas.draw()
    texts = _text_artists(fig)
    fig.canvas.draw()  # again: finding the ticks drawn moved the labels of 3-D axes, drawing puts them back
    renderer = fig.canvas.get_renderer()
    boxes = [(t, where, t.get_window_extent(renderer)) for t, where in texts]
    bad = []
    for (t1, w1, b1), (t2, w2, b2) in itertools.combinations(boxes, 2):
        dx = min(b1.x1, b2.x1) - max(b1.x0, b2.x0)
        dy = min(b1.y1, b2.y1) - max(b1.y0, b2.y0)
        if dx > tol and dy > tol:
            bad.append(f"{w1} {t1.get_text()!r} overlaps {w2} {t2.get_text()!r}")
    return bad


def blank_panels(fig, inset: int = 8, min_pixels: int = 40) -> list[str]:
    """Panels (colour bars aside) with fewer than ``min_pixels`` drawn pixels inside their frame
    (``inset`` px in from it: no spines, no ticks), texts and legends hidden."""
    hidden = []
    for ax in fig.axes:
        for a in [*ax.texts, ax.get_legend()]:
            if a is not None and a.get_visible():
                a.set_visible(False)
                hidden.append(a)
    fig.canvas.draw()
    rgb = np.asarray(fig.canvas.buffer_rgba())[:, :, :3].astype(int)
    height = rgb.shape[0]
    bad = []
    for k, ax in enumerate(fig.axes):
        if ax.get_label() == "<colorbar>" or not ax.get_visible():
            continue
        b = ax.get_window_extent()
        x0, x1 = int(b.x0) + inset, int(b.x1) - inset
        y0, y1 = int(height - b.y1) + inset, int(height - b.y0) - inset
        if x1 <= x0 or y1 <= y0:
            continue
        inside = rgb[y0:y1, x0:x1]
        face = np.array(ax.get_facecolor()[:3]) * 255
        drawn = int((np.abs(inside - face).max(axis=2) > 25).sum())
        if drawn < min_pixels:
            bad.append(f"axes {k} ({ax.get_title()!r}): {drawn} drawn pixels")
    for a in hidden:
        a.set_visible(True)
    fig.canvas.draw()
    return bad


def assert_readable(fig) -> None:
    problems = overlapping_texts(fig) + blank_panels(fig)
    assert not problems, "\n".join(problems)


@pytest.fixture
def drawn(monkeypatch):
    """The figures the figure functions save, in order (each also written as usual)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    import tiltdem.figures.runs as runs_figures
    import tiltdem.sweeps.figures as sweep_figures
    from tiltdem.figures import style

    figures = []

    def keep(fig, out, pdf=False):
        written = style.save(fig, out, pdf)
        FigureCanvasAgg(fig)  # closing the figure took its canvas
        figures.append(fig)
        return written

    monkeypatch.setattr(runs_figures, "save", keep)
    monkeypatch.setattr(sweep_figures, "save", keep)
    return figures


def _png_ok(path) -> None:
    import matplotlib.image as mpimg

    img = mpimg.imread(path)
    assert img.ndim == 3 and img.shape[0] > 200 and img.shape[1] > 200
    assert img[..., :3].std() > 0.05


@pytest.mark.unit
def test_the_checks_catch_overlaps_and_blank_panels():
    from tiltdem.figures.style import figure

    fig, (a, b) = figure(1, 2)
    a.plot([0, 1], [0, 1])
    b.plot([0, 1], [1, 0])
    assert overlapping_texts(fig) == [] and blank_panels(fig) == []
    a.set_title("a title\nthat is long enough to run into the next panel's title by far")
    b.set_title("the other title")
    assert any("title" in p for p in overlapping_texts(fig))
    fig2, (c, d) = figure(1, 2)
    c.plot([0, 1], [0, 1])
    d.set(xticks=[], yticks=[])
    d.text(0.5, 0.5, "no runs in the catalog for this panel", transform=d.transAxes, ha="center")
    assert len(blank_panels(fig2)) == 1 and overlapping_texts(fig2) == []


# ---------------------------------------------------------------------- runs


def _with_summary(src: Path, dst: Path, **changes) -> Path:
    """A copy of run folder ``src`` whose summary.json has ``changes`` (a value None deletes the key
    when given as the string "absent")."""
    shutil.copytree(src, dst)
    s = json.loads((dst / "summary.json").read_text())
    for k, v in changes.items():
        if v == "absent":
            s.pop(k, None)
        else:
            s[k] = v
    (dst / "summary.json").write_text(json.dumps(s))
    return dst


@pytest.fixture(scope="module")
def undecided_run(still_run, tmp_path_factory):
    """The still run as today's summary has it: stopped by max_extractions before any avalanche."""
    return _with_summary(still_run, tmp_path_factory.mktemp("u") / "undecided", regime=None,
                         stopped_by="max_extractions", r_m=0.31, n_at_r_m=2, N_out_at_r_m=27)


@pytest.fixture(scope="module")
def old_none_run(still_run, tmp_path_factory):
    """The still run as a tiltdem without stopped_by wrote it: regime "none"."""
    return _with_summary(still_run, tmp_path_factory.mktemp("o") / "old", regime="none", stopped_by="absent",
                         n_at_r_m="absent", N_out_at_r_m="absent")


@pytest.mark.parametrize("command", SINGLE_RUN)
def test_single_run_figures_are_readable(avalanche_run, tmp_path, drawn, command):
    out = tmp_path / f"{command}.png"
    assert main([command, str(avalanche_run), "--out", str(out)]) == 0
    _png_ok(out)
    assert len(drawn) == 1
    assert_readable(drawn[0])


@pytest.mark.parametrize("which", ["undecided_run", "old_none_run"])
@pytest.mark.parametrize("command", ["fig1", "fig3", "energy"])
def test_runs_without_avalanche(request, which, command, tmp_path, drawn):
    run = request.getfixturevalue(which)
    assert main([command, str(run), "--out", str(tmp_path / "f.png")]) == 0
    fig = drawn[0]
    assert_readable(fig)
    words = " ".join(t.get_text() for t, _ in _text_artists(fig))
    if which == "undecided_run":
        assert "undecided" in words and "no avalanche in" not in words
        assert "largest migration r_m = 0.31 at n = 2" in words  # r_m > 0.2
        assert "max_extractions" in words
    else:
        assert "no avalanche in 2 extractions" in words and "undecided" not in words
        assert "largest migration" not in words  # r_m = 0
    if command == "energy":
        assert len(fig.axes) == 1  # no collapse panel without an avalanche


def test_outcome_and_largest_migration_fall_back_to_the_table(avalanche_run, tmp_path):
    from tiltdem.figures.runs import largest_migration, outcome_text, regime_of

    old = _with_summary(avalanche_run, tmp_path / "old", n_at_r_m="absent")
    run = Run(old)
    r = run.table["r"].to_numpy()
    assert largest_migration(run) == (pytest.approx(r.max()), int(np.argmax(r)))
    assert regime_of(run) == "triggered" and outcome_text(run) == f"avalanche at n_c = {run.n_c}"


def test_fig4_frames_are_equally_spaced_and_timed(avalanche_run, tmp_path, drawn):
    assert main(["fig4", str(avalanche_run), "--out", str(tmp_path / "f.png")]) == 0
    fig = drawn[0]
    times = [float(re.search(r"= (-?[\d.]+) s", ax.get_title()).group(1)) for ax in fig.axes if ax.get_title()]
    assert len(times) >= 3
    steps = np.diff(times)
    assert steps.min() > 0 and steps.max() - steps.min() < 0.011
    assert "apart" in fig._suptitle.get_text() and "t_s" in fig._suptitle.get_text()


def test_fig3_leaves_out_states_without_spheres_and_draws_a_scale(avalanche_run, tmp_path, drawn):
    from tiltdem.figures.runs import default_fig3_numbers

    bare = tmp_path / "bare"
    shutil.copytree(avalanche_run, bare)
    with h5py.File(bare / "run.h5", "a") as h5:  # no collapse frames: at n_c the snapshot, everything gone
        del h5["frames"]
    run = Run(bare)
    assert len(run.state_at(run.n_c).id) == 0
    assert run.n_c not in default_fig3_numbers(run) and default_fig3_numbers(run)[0] == 0
    assert main(["fig3", str(bare), "--out", str(tmp_path / "a.png")]) == 0
    assert_readable(drawn[0])
    words = [t.get_text() for t, _ in _text_artists(drawn[0])]
    assert "downhill" in words and any(re.fullmatch(r"\d+ d", w) for w in words)
    # asked for explicitly, the empty state is drawn and says so
    assert main(["fig3", str(bare), "--n", "0", str(run.n_c), "--out", str(tmp_path / "b.png")]) == 0
    assert "no sphere left" in [t.get_text() for t, _ in _text_artists(drawn[1])]


def test_fig5(avalanche_run, still_run, undecided_run, tmp_path, drawn):
    out = tmp_path / "fig5.png"
    assert main(["fig5", str(avalanche_run), str(still_run), str(undecided_run), "--out", str(out), "--pdf"]) == 0
    _png_ok(out)
    assert out.with_suffix(".pdf").read_bytes()[:4] == b"%PDF"
    fig = drawn[0]
    assert_readable(fig)
    ax_a, ax_b = fig.axes[:2]
    assert "star" in ax_a.get_title() and "star" not in ax_b.get_title()
    ticks = [t.get_text() for t in ax_a.get_xticklabels() if t.get_text()]
    assert all(re.fullmatch(r"−?\d+", t) for t in ticks), ticks
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert any("θ = 26°" in t and "n_c = 6" in t for t in labels)
    assert any("undecided" in t for t in labels)
    # the still and the undecided run have the same N0 and z_0: one model curve, labelled
    assert sum(t.startswith("eq. 5") for t in labels) == 2


def test_movie_frame_is_readable(avalanche_run):
    from tiltdem.figures.movie import MovieFigure

    run = Run(avalanche_run)
    states = run.states()
    for colour in ("z", "E"):
        movie = MovieFigure(run, states, colour, width_px=480)
        movie.show(states[0])
        assert_readable(movie.fig)
        assert movie.show(states[-1]).shape == (movie.size[1], movie.size[0], 3)
        assert overlapping_texts(movie.fig) == []
        movie.close()


# ---------------------------------------------------------------------- catalogs
def _outcome(regime, n0, rng):
    z0 = 5.2 + 0.05 * rng.standard_normal()
    if regime == "triggered":
        n_c = int(60 + 10 * rng.standard_normal())
        return dict(z0=z0, n_c=n_c, n_s=n_c - 2, z_c=4.3 + 0.1 * rng.standard_normal(), r_m=0.95, regime=regime,
                    n_extractions=n_c)
    if regime == "instant":
        return dict(z0=z0, n_c=0, n_s=0, z_c=5.24, r_m=0.99, regime=regime, n_extractions=0)
    if regime == "none":
        return dict(z0=z0, n_c=None, n_s=None, z_c=None, r_m=0.1, regime=regime, n_extractions=n0)
    return dict(z0=z0, n_c=None, n_s=None, z_c=None, r_m=0.35, regime=None, n_extractions=5,
                stopped_by="max_extractions", n_at_r_m=4, N_out_at_r_m=30)


def make_catalog(folder: Path, points, seed: int = 0) -> Path:
    """A sweep catalog of done runs without running them: ``points`` is a list of (RunConfig fields,
    regime), regime None for an undecided run; the summaries are made up around the paper's values."""
    rng = np.random.default_rng(seed)
    with Catalog(folder) as cat:
        for values, regime in points:
            cfg = RunConfig.build(**values)
            cat.add([cfg])
            summary = {"N0": cfg.n0, "z_settle": 5.25, "N_out0": 0, "steps": 1, "sim_time": 1.0, "wall_time": 1.0,
                       "version": "test", "config_hash": cfg.config_hash(), **_outcome(regime, cfg.n0, rng)}
            cat.mark_done(run_key(cfg), summary, folder / "runs" / run_key(cfg))
    return folder


def _phase_points(undecided=True):
    points = []
    for scale in (1, 2):
        for theta in (14.0, 20.0, 26.0, 32.0):
            for seed in (1, 2):
                regime = "none" if theta < 18 else "triggered" if theta < 30 else "instant"
                points.append((dict(scale=scale, theta=theta, seed=seed),
                               None if undecided and theta == 20.0 and seed == 2 else regime))
    return points


def _vs_points(name, values, thetas=(20.0, 24.0)):
    return [(dict(scale=3, theta=theta, seed=seed, **{name: v}), "instant" if name == "mu" and v < 0.4 else "triggered")
            for v in values for theta in thetas for seed in (1, 2, 3)]


@pytest.fixture(scope="module")
def catalogs(tmp_path_factory):
    root = tmp_path_factory.mktemp("catalogs")
    return {"phases": make_catalog(root / "phases", _phase_points()),
            "decided": make_catalog(root / "decided", _phase_points(undecided=False)),
            "mu": make_catalog(root / "mu", _vs_points("mu", (0.3, 0.5, 0.7, 1.0))),
            "h": make_catalog(root / "h", _vs_points("fence_height", (0.1, 0.17, 0.3))),
            "kn": make_catalog(root / "kn", _vs_points("kn", (1e3, 1e4, 1e5)))}


@pytest.mark.parametrize("command, which", [("fig2", ["phases"]), ("fig2", ["mu"]), ("fig2", ["phases", "mu"]),
                                            ("fig6", ["phases"]), ("fig7", ["mu"]), ("fig8", ["h"]),
                                            ("fig9", ["kn"])])
@pytest.mark.unit
def test_catalog_figures_are_readable(catalogs, command, which, tmp_path, drawn):
    out = tmp_path / f"{command}.png"
    assert main([command, *[str(catalogs[w]) for w in which], "--out", str(out)]) == 0
    _png_ok(out)
    assert_readable(drawn[0])


@pytest.mark.unit
def test_fig2_draws_the_panels_the_catalog_supports(catalogs, tmp_path, drawn, capsys):
    def titles(which):
        main(["fig2", *[str(catalogs[w]) for w in which], "--out", str(tmp_path / "f.png")])
        return [ax.get_title()[:3] for ax in drawn[-1].axes]

    assert titles(["phases"]) == ["(a)", "(b)"]  # no mu variation: no (c)
    assert titles(["mu"]) == ["(a)", "(b)", "(c)"]
    assert titles(["phases", "mu"]) == ["(a)", "(b)", "(c)"]
    assert main(["fig2", str(catalogs["mu"]), "--mu", "0.4", "--width", "8", "--out", str(tmp_path / "g.png")]) == 2
    err = capsys.readouterr().err
    assert "--mu" in err and "--width" in err


@pytest.mark.unit
def test_undecided_runs_have_their_own_marker_only_when_present(catalogs, tmp_path, drawn):
    def legend_b(which):
        main(["fig2", str(catalogs[which]), "--out", str(tmp_path / "f.png")])
        return [t.get_text() for t in drawn[-1].axes[1].get_legend().get_texts()]

    with_undecided = legend_b("phases")
    assert "triggered avalanche" in with_undecided and "avalanche" not in with_undecided
    assert any(t.startswith("undecided") for t in with_undecided)
    assert not any(t.startswith("undecided") for t in legend_b("decided"))
    # the r_m panel leaves them out and says so; Figure 6 counts them as undecided, not as none
    assert drawn[0].axes[0].get_legend().get_title().get_text() == "left out: 2 undecided"
    main(["fig6", str(catalogs["phases"]), "--out", str(tmp_path / "f6.png")])
    note = drawn[-1].axes[1].get_legend().get_title().get_text()
    assert note == "left out: 4 no avalanche, 2 undecided, 4 instant"


@pytest.mark.unit
def test_fig7_sets_the_theta_of_one_mu_apart(catalogs, tmp_path, drawn):
    main(["fig7", str(catalogs["mu"]), "--out", str(tmp_path / "f.png")])
    for ax in drawn[0].axes[:2]:
        xs = [c.lines[0].get_xdata() for c in ax.containers]
        assert len(xs) == 2
        assert np.all(np.abs(xs[0] - xs[1]) > 0.005) and np.all(np.abs(xs[0] - xs[1]) < 0.05)


# ---------------------------------------------------------------------- where figures go, and --help
def test_single_run_figures_go_to_the_run_folder(avalanche_run, still_run, tmp_path, capsys):
    run = tmp_path / "run"
    shutil.copytree(avalanche_run, run)
    for command in SINGLE_RUN:
        assert main([command, str(run)]) == 0
        assert (run / "figures" / f"{command}.png").exists()
    assert main(["fig5", str(run), str(still_run)]) == 0
    assert (run / "figures" / "fig5.png").exists() and not (still_run / "figures" / "fig5.png").exists()
    assert main(["movie", str(run), "--quiet", "--width", "160"]) == 0
    assert (run / "figures" / "movie_z.mp4").exists()
    assert main(["fig1", str(run), "--out", str(tmp_path / "elsewhere" / "f1.png")]) == 0
    assert (tmp_path / "elsewhere" / "f1.png").exists()


@pytest.mark.unit
def test_catalog_figures_go_to_the_sweep_folder(catalogs, tmp_path):
    folder = tmp_path / "sweep"
    shutil.copytree(catalogs["mu"], folder)
    for command in CATALOG:
        assert main([command, str(folder)]) == 0
        assert (folder / "figures" / f"{command}.png").exists()
    shutil.rmtree(folder / "figures")
    assert main(["fig7", str(folder / "catalog.sqlite"), str(catalogs["h"])]) == 0  # the first folder's
    assert (folder / "figures" / "fig7.png").exists() and not (catalogs["h"] / "figures").exists()
    assert main(["fig7", str(folder), "--out", str(tmp_path / "x.png")]) == 0
    assert (tmp_path / "x.png").exists()


def _subparsers():
    parser = _parser()
    (action,) = [a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction"]
    return action.choices


@pytest.mark.parametrize("command", [*SINGLE_RUN, "fig5", "movie", *CATALOG])
@pytest.mark.unit
def test_figure_help_is_complete_and_true(command, capsys):
    p = _subparsers()[command]
    assert p.description and len(p.description) > 20
    for action in p._actions:
        assert action.help, f"{command} {action.dest}: no help"
        if action.default not in (None, False) and action.dest != "help":
            assert "default" in action.help, f"{command} {action.dest}: default {action.default!r} not in help"
    with pytest.raises(SystemExit):
        main([command, "--help"])
    text = " ".join(capsys.readouterr().out.split())
    name = "movie_COLOUR.mp4" if command == "movie" else f"{command}.png"
    where = {"fig5": "FIRST_RUN/figures", **{c: "FOLDER/figures" for c in CATALOG}}.get(command, "RUN/figures")
    assert f"{where}/{name}" in text


@pytest.mark.unit
def test_tiltdem_leaves_the_matplotlib_backend_alone(tmp_path):
    """Importing the figure code and drawing a figure choose no backend (it set Agg at import, which
    broke a notebook's inline plots): the figures are Figure objects on their own Agg canvas."""
    import os
    import subprocess
    import sys

    code = ("import matplotlib; import tiltdem.figures.runs, tiltdem.figures.movie, tiltdem.sweeps.figures, tiltdem.cli\n"
            "from tiltdem.figures.style import figure, save\n"
            "fig, ax = figure(1, 2); ax[0].plot([0, 1]); save(fig, 'x.png')\n"
            "print(matplotlib.rcParams._get_backend_or_none())")
    env = {k: v for k, v in os.environ.items() if k != "MPLBACKEND"}
    import tiltdem

    env["PYTHONPATH"] = os.pathsep.join([str(Path(tiltdem.__file__).parents[1]), env.get("PYTHONPATH", "")])
    out = subprocess.run([sys.executable, "-c", code.replace("'x.png'", repr(str(tmp_path / "x.png")))],
                         capture_output=True, text=True, env=env, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == "None"
