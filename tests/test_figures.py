"""Figures of a results directory: files, axes, labels, series and colours (matplotlib objects, not pixels)."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from matplotlib.colors import to_hex
from matplotlib.container import BarContainer
from matplotlib.patches import Patch
from synthetic_results import VARIANTS, reported_results, write_synthetic_results
from typer.testing import CliRunner

from pm3rrr.cli.main import app
from pm3rrr.study.output.outdir import ResultsError
from pm3rrr.study.output.read import load_results
from pm3rrr.study.report import drawing
from pm3rrr.study.report.drawing import write_figures
from pm3rrr.study.report.figures import FIGURES, make_figures
from pm3rrr.study.report.figurestyle import PALETTE, variant_color

pytestmark = [pytest.mark.slow]


@pytest.fixture(scope="module")
def results_dir(tmp_path_factory):
    return reported_results(tmp_path_factory)


@pytest.fixture(scope="module")
def results(results_dir):
    return load_results(results_dir, tables=("timeseries", "metrics"))


@pytest.fixture(scope="module")
def figures(results):
    return make_figures(results)


def data_lines(ax):
    """Lines that carry data (not the t_d marker or legend proxies)."""
    return [line for line in ax.get_lines() if not line.get_label().startswith("_")]


def labels(ax):
    return sorted(line.get_label() for line in data_lines(ax))


# --- files ---------------------------------------------------------------------------------------------------


def test_every_figure_is_written_as_png(results_dir):
    out = results_dir / "figures"
    for name in FIGURES:
        png = (out / f"{name}.png").read_bytes()
        assert png.startswith(b"\x89PNG\r\n\x1a\n") and len(png) > 10_000, name
    # atomic writes leave no temporary files behind; SVG only on request
    assert sorted(p.name for p in out.iterdir()) == sorted(f"{n}.png" for n in FIGURES)


def test_write_figures_returns_the_paths_and_is_repeatable(tmp_path, monkeypatch):
    from pm3rrr.study.report import figures as module

    monkeypatch.setattr(module, "FIGURES", {"platform_path": module.fig_platform_path})  # one figure: fast
    directory = write_synthetic_results(tmp_path / "s", n_samples=41)
    first = write_figures(directory, svg=True)
    assert first == [directory / "figures" / "platform_path.png", directory / "figures" / "platform_path.svg"]
    svg = first[1].read_text()
    assert "<svg" in svg and svg.rstrip().endswith("</svg>") and len(svg) > 10_000
    second = write_figures(directory, svg=True, workers=1)  # drawn here, not in a forked process
    assert second == first and all(p.stat().st_size > 0 for p in first)
    assert first[1].read_text() == svg  # no dates, fixed ids: the same results give the same file
    assert write_figures(directory) == first[:1] and not first[1].exists()  # no stale SVG beside a new PNG


# --- the paper's Figures 4 and 6 -----------------------------------------------------------------------------


@pytest.mark.parametrize("name, prefix", [("fig4_elastic_displacement", "elastic"), ("fig6_tracking_error", "error")])
def test_time_figures_show_each_direction_in_display_units(figures, results, name, prefix):
    fig = figures[name]
    axes = fig.axes
    assert len(axes) == 3
    units = ["[mm]", "[mm]", "[rad]"]
    directions = ["x", "y", "rotation"]
    for ax, unit, direction in zip(axes, units, directions):
        assert ax.get_xlabel() == "t [s]"
        assert ax.get_ylabel().endswith(unit) and direction in ax.get_ylabel()
        assert labels(ax) == sorted(VARIANTS)
    frame = results.timeseries[results.timeseries["variant"] == "im"]
    line = next(line for line in data_lines(axes[0]) if line.get_label() == "im")
    np.testing.assert_allclose(line.get_ydata(), frame[f"{prefix}_x_m"].to_numpy() * 1e3)  # m -> mm
    line = next(line for line in data_lines(axes[2]) if line.get_label() == "bs")
    np.testing.assert_allclose(
        line.get_ydata(), results.timeseries.loc[results.timeseries["variant"] == "bs", f"{prefix}_phi_rad"].to_numpy()
    )  # rad stays rad
    # the end of the move is marked
    assert any(line.get_label() == "_t_d" and line.get_xdata()[0] == pytest.approx(0.06) for line in axes[0].lines)


@pytest.mark.parametrize(
    "name",
    ["fig4_elastic_displacement", "fig6_tracking_error", "fig5_vibration_summary", "fig7_tracking_summary", "torques"],
)
def test_no_axis_label_runs_into_another_panel(figures, name):
    """Issue 23, item 8: Fig. 2 of the report (fig4) had y labels longer than a panel is high, so they
    overlapped between panels (Fig. 4 nearly)."""
    fig = figures[name]
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    boxes = [ax.yaxis.label.get_window_extent(renderer) for ax in fig.axes if ax.get_ylabel()]
    boxes += [ax.get_window_extent(renderer) for ax in fig.axes]  # nor into another panel's plot area
    labelled = [ax for ax in fig.axes if ax.get_ylabel()]
    for i, ax in enumerate(labelled):
        label = boxes[i]
        for j, other in enumerate(boxes):
            if j != i and j != len(labelled) + fig.axes.index(ax):
                overlap_x = min(label.x1, other.x1) - max(label.x0, other.x0)
                overlap_y = min(label.y1, other.y1) - max(label.y0, other.y0)
                assert overlap_x <= 0 or overlap_y <= 0, (name, ax.get_ylabel())


# --- the paper's Figures 5 and 7: bars read metrics.parquet --------------------------------------------------


@pytest.mark.parametrize(
    "name, signal, metrics_shown",
    [
        ("fig5_vibration_summary", "elastic", ["max_abs", "mean", "residual_max"]),
        ("fig7_tracking_summary", "tracking", ["max_abs", "mean", "end_value", "residual_max"]),
    ],
)
def test_summary_bars_equal_metrics_parquet(figures, results_dir, name, signal, metrics_shown):
    """One axes per unit (translations in mm, rotations in rad), a group of bars per metric and direction."""
    table = pd.read_parquet(results_dir / "metrics.parquet")
    fig = figures[name]
    assert len(fig.axes) == 2
    panels = [
        ("[mm]", 1e3, [(m, d) for m in metrics_shown for d in (("translation",) if m == "mean" else ("x", "y"))]),
        ("[rad]", 1.0, [(m, d) for m in metrics_shown for d in (("rotation",) if m == "mean" else ("phi",))]),
    ]
    for ax, (unit, factor, groups) in zip(fig.axes, panels, strict=True):
        assert ax.get_ylabel().endswith(unit)
        shown = [t.get_text() for t in ax.get_xticklabels()]
        assert shown == [{"phi": "rotation φ"}.get(d, d) for _, d in groups]  # each group says its direction
        headings = [t.get_text() for t in ax.get_xticklabels(minor=True)]
        assert len(headings) == len(metrics_shown) and headings[0].startswith("max |·|")  # and its metric
        assert "[0.06, 0.1] s" in headings[-1]  # the residual's window
        bars = [c for c in ax.containers if isinstance(c, BarContainer)]
        assert sorted(c.get_label() for c in bars) == sorted(VARIANTS)
        for container in bars:
            for patch, (metric, direction) in zip(container.patches, groups, strict=True):
                sel = table[
                    (table.variant == container.get_label())
                    & (table.signal == signal)
                    & (table.metric == metric)
                    & (table.direction == direction)
                ]
                assert patch.get_height() == pytest.approx(abs(sel["value"].iloc[0]) * factor, rel=1e-12)
    # im beats bs in the synthetic data: the bars must show it (a transposition would not)
    ax = fig.axes[0]
    heights = {c.get_label(): c.patches[0].get_height() for c in ax.containers}
    assert heights["im"] < heights["bs"]


# --- beyond the paper ----------------------------------------------------------------------------------------


def test_torque_figure_has_every_part_per_motor(figures):
    fig = figures["torques"]
    assert len(fig.axes) == 12
    titles = [ax.get_title() for ax in fig.axes[:4]]
    assert [t.split(" ")[0] for t in titles] == ["τ", "τ0", "ε²τ2", "τf"]
    for k, ax in enumerate(fig.axes):
        motor = k // 4 + 1
        assert ax.get_ylabel().endswith(f"motor {motor} [N·m]") and ax.get_xlabel() == "t [s]"
        assert labels(ax) == sorted(VARIANTS)


def test_curvatures_against_manifold_values(figures, results):
    fig = figures["curvatures"]
    assert len(fig.axes) == 3
    for leg, ax in enumerate(fig.axes, start=1):
        assert ax.get_ylabel() == f"curvature m{leg} [1/m]"
        # bs has no manifold (NaN): no dashed line for it
        assert labels(ax) == sorted(list(VARIANTS) + [f"{v} manifold" for v in VARIANTS if v != "bs"])
        for line in data_lines(ax):
            assert (line.get_linestyle() == "--") == line.get_label().endswith("manifold")
    frame = results.timeseries[results.timeseries["variant"] == "sp"]
    line = next(line for line in data_lines(fig.axes[1]) if line.get_label() == "sp manifold")
    np.testing.assert_allclose(line.get_ydata(), frame["manifold_curvature2_per_m"].to_numpy())


def test_observer_estimates_against_true_values(figures, results):
    fig = figures["observer"]
    assert len(fig.axes) == 6
    observed = [v for v in VARIANTS if v != "bs"]  # bs has no observer
    for ax in fig.axes:
        assert labels(ax) == sorted([f"{v} true" for v in observed] + [f"{v} estimate" for v in observed])
        assert ax.get_ylabel().startswith("X_f") and ax.get_xlabel() == "t [s]"
    line = next(line for line in data_lines(fig.axes[3]) if line.get_label() == "im estimate")  # X_f2, leg 2
    assert line.get_linestyle() == "--"
    np.testing.assert_allclose(
        line.get_ydata(), results.timeseries.loc[results.timeseries["variant"] == "im", "xf2_hat2"].to_numpy()
    )


def test_platform_path_in_mm_with_reference(figures, results):
    whole, settling = figures["platform_path"].axes
    frame = results.timeseries[results.timeseries["variant"] == "bs"]
    for ax in (whole, settling):
        assert ax.get_xlabel() == "x [mm]" and ax.get_ylabel() == "y [mm]"
        assert labels(ax) == sorted(list(VARIANTS) + ["reference"])
        ref = next(line for line in data_lines(ax) if line.get_label() == "reference")
        assert to_hex(ref.get_color()) == "#000000"
    ref = next(line for line in data_lines(whole) if line.get_label() == "reference")
    np.testing.assert_allclose(ref.get_xdata(), frame["ref_x_m"].to_numpy() * 1e3)
    assert ref.get_xdata()[-1] - ref.get_xdata()[0] == pytest.approx(30.0)  # A0 = 30 mm
    # the right panel shows only the settling, t >= t_d
    im = next(line for line in data_lines(settling) if line.get_label() == "im")
    after = results.timeseries[(results.timeseries["variant"] == "im") & (results.timeseries["t_s"] >= 0.06)]
    np.testing.assert_allclose(im.get_ydata(), after["pose_y_m"].to_numpy() * 1e3)


def test_every_figure_has_a_title_and_a_legend_naming_the_variants(figures, results):
    expected = {"observer": ["sp", "im", "im_nc"], "key_findings": ["im", "im_nc"], "steps_at_t_d": ["im", "im_nc"]}
    for name, fig in figures.items():
        title = fig.get_suptitle()
        assert title and not title.lower().startswith(results.study), name  # not "synthetic: ..." ("from the paper")
        assert title[0].isupper() or not title[0].isascii(), name  # a sentence (or a symbol such as ε²τ2)
        (legend,) = fig.legends
        texts = [t.get_text() for t in legend.get_texts()]
        shown = [v for v in VARIANTS if any(t.startswith(f"{v}: ") for t in texts)]
        assert shown == expected.get(name, list(VARIANTS)), name
        ours = [t for t in texts if "our addition" in t]
        assert len(ours) == 1 and ours[0].startswith("im_nc: "), name


# --- few artists: matplotlib's cost is per artist, most of it in the ticks ----------------------------------


def test_value_axes_have_few_ticks_and_time_axes_share_one_locator(figures):
    from matplotlib.ticker import FixedLocator

    from pm3rrr.study.report.figurestyle import TICK_BINS

    for name, fig in figures.items():
        fig.canvas.draw()
        for ax in fig.axes:
            for axis, bins in ((ax.xaxis, TICK_BINS["x"]), (ax.yaxis, TICK_BINS["y"])):
                if isinstance(axis.get_major_locator(), FixedLocator):
                    continue  # categories: one tick per group of bars or claim
                low, high = sorted(axis.get_view_interval())
                span = high - low
                shown = [t for t in axis.get_majorticklocs() if low - 1e-9 * span <= t <= high + 1e-9 * span]
                assert 2 <= len(shown) <= bins + 2, (name, axis.axis_name, shown)  # multiples of 1, 2, 2.5 or 5
    for name in ("torques", "observer", "curvatures", "fig4_elastic_displacement"):
        locators = {id(ax.xaxis.get_major_locator()) for ax in figures[name].axes}
        assert len(locators) == 1, name  # one time axis: ticks computed once, labels on the bottom row only
        labelled = [ax for ax in figures[name].axes if any(t.get_visible() for t in ax.get_xticklabels())]
        assert labelled and all(ax.get_subplotspec().is_last_row() for ax in labelled), name


# --- one colour per variant ----------------------------------------------------------------------------------


def test_one_colour_per_variant_across_every_figure(figures):
    seen: dict[str, set[str]] = {v: set() for v in VARIANTS}
    for fig in figures.values():
        for ax in fig.axes:
            for line in data_lines(ax):
                variant = line.get_label().split(" ")[0]
                if variant in seen:
                    seen[variant].add(to_hex(line.get_color()))
            for container in ax.containers:
                if container.get_label() == "paper":
                    continue  # the paper's bars in the key figure are grey
                seen[container.get_label()].update(to_hex(p.get_facecolor()) for p in container.patches)
        for text, handle in zip(fig.legends[0].get_texts(), fig.legends[0].legend_handles):
            variant = text.get_text().split(":")[0]
            if variant in seen:
                colour = handle.get_facecolor() if isinstance(handle, Patch) else handle.get_color()
                seen[variant].add(to_hex(colour))
    assert {v: sorted(c) for v, c in seen.items()} == {v: [PALETTE[v].lower()] for v in VARIANTS}
    assert len({PALETTE[v] for v in VARIANTS}) == len(VARIANTS)


def test_unknown_variants_get_a_stable_colour_outside_the_palette():
    assert variant_color("im_mismatch") == variant_color("im_mismatch")
    assert variant_color("im_mismatch") not in PALETTE.values()


# --- failed variants and bad input ---------------------------------------------------------------------------


def test_a_failed_variant_is_left_out(tmp_path):
    directory = write_synthetic_results(tmp_path / "f", n_samples=41, failed=("im_nc",))
    figs = make_figures(load_results(directory, tables=("timeseries", "metrics")))
    assert labels(figs["fig4_elastic_displacement"].axes[0]) == ["bs", "im", "sp"]
    assert sorted(c.get_label() for c in figs["fig5_vibration_summary"].axes[0].containers) == ["bs", "im", "sp"]


def test_missing_directory_names_it_and_the_fix(tmp_path):
    with pytest.raises(ResultsError, match=r"nowhere: no such results directory; run `pm3rrr run") as info:
        write_figures(tmp_path / "nowhere")
    assert isinstance(info.value, ValueError)


@pytest.mark.parametrize(
    "damage, message",
    [
        (lambda d: (d / "metrics.parquet").unlink(), r"metrics\.parquet: missing; run `pm3rrr run"),
        (lambda d: (d / "manifest.json").write_text("{not json"), r"manifest\.json: not valid JSON"),
        (
            lambda d: (d / "manifest.json").write_text(json.dumps({"study": "s", "variants": {"bs": {}}})),
            r"manifest\.json: missing keys t_d_s, t_stop_s",
        ),
        (
            lambda d: (
                pd.read_parquet(d / "timeseries.parquet")
                .drop(columns=["eps2_tau2_1_nm"])
                .to_parquet(d / "timeseries.parquet")
            ),
            r"timeseries\.parquet: missing columns eps2_tau2_1_nm",
        ),
        (lambda d: (d / "timeseries.parquet").write_bytes(b"PAR1 broken"), r"timeseries\.parquet: not a readable"),
    ],
)
def test_damaged_results_name_the_file(tmp_path, damage, message):
    directory = write_synthetic_results(tmp_path / "d", n_samples=21)
    damage(directory)
    with pytest.raises(ResultsError, match=message):
        write_figures(directory)
    assert not (directory / "figures").exists()


def test_cli_plot_exits_2_with_the_message(tmp_path):
    result = CliRunner().invoke(app, ["plot", str(tmp_path / "absent")])
    assert result.exit_code == 2
    assert "absent: no such results directory" in " ".join(result.output.split())  # rich wraps lines


# --- our additions never hide the reproduction; bars carry their values; the steps at t_d -------------------


@pytest.mark.parametrize("name, panel", [("fig4_elastic_displacement", 0), ("torques", 2)])  # torques: eps^2 tau2
def test_im_nc_is_dashed_and_beneath_im(figures, name, panel):
    lines = {line.get_label(): line for line in data_lines(figures[name].axes[panel])}
    im, im_nc = lines["im"], lines["im_nc"]
    assert im.get_linestyle() == "-" and im_nc.get_linestyle() != "-"
    assert im.get_zorder() > im_nc.get_zorder()


@pytest.mark.parametrize("name", ["fig5_vibration_summary", "fig7_tracking_summary", "key_findings"])
def test_bars_carry_value_labels(figures, name):
    for ax in figures[name].axes:
        bars = [p for c in ax.containers for p in c.patches]
        values = [t.get_text() for t in ax.texts]
        assert bars and len(values) == len(bars), name


def test_summary_bar_labels_are_the_bar_heights(figures):
    ax = figures["fig5_vibration_summary"].axes[0]
    heights = [f"{p.get_height():.3g}" for c in ax.containers for p in c.patches]
    assert [t.get_text() for t in ax.texts] == heights


def test_key_figure_shows_ours_beside_the_papers_reductions(figures, results):
    from pm3rrr.study.report.figures import key_claims

    ax = figures["key_findings"].axes[0]
    claims = key_claims(results)[::-1]
    bars = {c.get_label(): c for c in ax.containers}
    assert set(bars) == {"paper", "im", "im_nc"}
    assert [p.get_width() for p in bars["paper"].patches] == pytest.approx([c["paper"] for c in claims])
    low, high = -200.0, 100.0
    assert [p.get_width() for p in bars["im"].patches] == pytest.approx([min(max(c["im"], low), high) for c in claims])


def test_observer_figure_says_bs_has_no_observer(figures):
    assert "bs: no observer, not drawn" in figures["observer"].get_suptitle()


def test_steps_at_t_d_are_measured_on_the_sample_after_t_d(tmp_path):
    from pm3rrr.study.report.figures import steps_at_t_d

    directory = write_synthetic_results(tmp_path / "s", n_samples=201)  # 0.5 ms grid, t_d = 0.06 s at sample 120
    frame = pd.read_parquet(directory / "timeseries.parquet")
    after = (frame["variant"] == "im") & (frame["sample"] > 120)
    frame.loc[after, "tauf_2_nm"] += 0.25  # a step of 0.25 N m on motor 2 just after t_d
    frame.to_parquet(directory / "timeseries.parquet", index=False)
    steps = {r["variant"]: r for r in steps_at_t_d(load_results(directory, tables=("timeseries", "metrics")))}
    assert steps["im"]["motor"] == 2 and steps["im"]["tauf_step_nm"] == pytest.approx(0.25, abs=0.01)
    assert abs(steps["sp"]["tauf_step_nm"]) < 0.05 and "bs" not in steps


def test_figures_drawn_in_parallel_processes_equal_those_drawn_here(tmp_path, monkeypatch):
    from pm3rrr.study.report import figures as module

    monkeypatch.setattr(
        module, "FIGURES", {"platform_path": module.fig_platform_path, "steps_at_t_d": module.fig_steps_at_t_d}
    )
    directory = write_synthetic_results(tmp_path / "p", n_samples=41)
    done = []
    parallel = {p.name: p.read_bytes() for p in write_figures(directory, workers=2, progress=done.append)}
    assert sorted(done) == ["platform_path", "steps_at_t_d"]  # progress per figure, from the parent
    here = {p.name: p.read_bytes() for p in write_figures(directory, workers=1)}
    assert parallel == here and len(here) == 2


@pytest.mark.parametrize("cpus, busy, workers", [(2, 0.0, 2), (2, 1.0, 1), (4, 1.4, 3), (8, 0.0, 4), (4, 9.0, 1)])
def test_figures_are_drawn_by_as_many_processes_as_cpus_are_idle_now(monkeypatch, cpus, busy, workers):
    monkeypatch.setattr(drawing, "usable_cpus", lambda: cpus)
    monkeypatch.setattr(drawing, "_busy_cpus", lambda: busy)
    assert drawing.figure_workers() == workers  # at most MAX_FIGURE_WORKERS = 4, at least this process


def test_the_drawing_process_draws_a_share_itself_and_forks_one_helper_per_further_process(tmp_path, monkeypatch):
    """Each figure's file says which process drew it: here and one helper (``pm3rrr report``); the started
    process and one helper it forked (``pm3rrr run``), never this process."""
    import os

    from pm3rrr.study.report import figures as module

    monkeypatch.setattr(module, "FIGURES", dict.fromkeys(["torques", "key_findings", "observer", "curvatures"]))
    monkeypatch.setattr(module, "render_figure", lambda results, name, formats: {"png": str(os.getpid()).encode()})
    assert [sorted(s) for s in drawing._shares(list(module.FIGURES), 2)] == [
        ["curvatures", "torques"],  # costs 6 + 2 against 4 + 3: the costliest first, each to the lighter share
        ["key_findings", "observer"],
    ]
    directory = write_synthetic_results(tmp_path / "w", n_samples=21)
    drawn_by = {p.stem: int(p.read_bytes()) for p in write_figures(directory, workers=2)}
    assert drawn_by["torques"] == os.getpid() and len(set(drawn_by.values())) == 2
    assert {p.stem: int(p.read_bytes()) for p in write_figures(directory, workers=1)} == dict.fromkeys(
        drawn_by, os.getpid()
    )
    with drawing.drawing_processes() as pool:
        started = pool.submit(os.getpid).result()
        drawn_by = {p.stem: int(p.read_bytes()) for p in write_figures(directory, workers=2, pool=pool)}
    assert drawn_by["torques"] == started and len(set(drawn_by.values())) == 2 and os.getpid() not in drawn_by.values()


def test_processes_started_before_the_results_draw_them_and_read_a_rewritten_folder_again(tmp_path, monkeypatch):
    from pm3rrr.study.report import figures as module

    monkeypatch.setattr(
        module, "FIGURES", {"platform_path": module.fig_platform_path, "steps_at_t_d": module.fig_steps_at_t_d}
    )
    with drawing.drawing_processes() as pool:

        def not_here(*args):
            raise AssertionError("drawn in this process, not in the started ones")

        monkeypatch.setattr(module, "render_figure", not_here)  # the started processes keep the real one
        directory = write_synthetic_results(tmp_path / "early", n_samples=41)  # after the processes started
        done = []
        early = {  # drawn by the started process and a helper it forks
            p.name: p.read_bytes() for p in write_figures(directory, progress=done.append, pool=pool, workers=2)
        }
        assert sorted(done) == ["platform_path", "steps_at_t_d"]
        write_synthetic_results(directory, n_samples=61)  # a new run in the same folder
        again = {p.name: p.read_bytes() for p in write_figures(directory, pool=pool)}
    monkeypatch.undo()
    monkeypatch.setattr(
        module, "FIGURES", {"platform_path": module.fig_platform_path, "steps_at_t_d": module.fig_steps_at_t_d}
    )
    here = {p.name: p.read_bytes() for p in write_figures(directory, workers=1)}
    assert again == here and again != early and len(here) == 2
