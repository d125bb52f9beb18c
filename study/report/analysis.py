"""`pm3rrr analyze`: analysis.md, analysis.json and the figures of the linear analysis (docs/analysis.md).

The data come from :func:`~pm3rrr.study.run.analysis.analyze_study`; this module writes them (atomic
writes), draws the figures (poles, frequency responses, loci) and the tables, with the
time-domain margins of a margin sweep's folder beside the linear ones when one is given.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import orjson
import pandas as pd

from pm3rrr.study.output.files import atomic_write_bytes
from pm3rrr.study.output.outdir import ResultsError

from .figurestyle import new_figure, variant_color
from .sampledreport import RATE_FIELD, fig_rate_scan, fig_zplane, png_bytes, sampled_section
from .tables import markdown_table

ANALYSIS_FILES = ("analysis.md", "analysis.json")
FIGURES = (
    "analysis_poles",
    "analysis_frequency_response",
    "analysis_stiffness_locus",
    "analysis_eps1_locus",
    "analysis_zplane",
    "analysis_sampled_rate",
)


def _g(value, digits: int = 4) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "–"
    return f"{value:.{digits}g}"


def read_margins(directory: Path | str) -> pd.DataFrame:
    """margins.parquet of a margin sweep's folder (`pm3rrr sweep` of a ``margin`` section)."""
    path = Path(directory) / "margins.parquet"
    fix = (
        "Fix: give --margins the folder of a margin sweep "
        "(`pm3rrr sweep configs/margin_epsilon.yaml` writes results/margin_epsilon/)"
    )
    if not path.is_file():
        raise ResultsError(f"{path}: not found. {fix}")
    try:
        table = pd.read_parquet(path)
    except Exception as exc:  # pyarrow's errors (ArrowInvalid, OSError) for a file that is no parquet
        raise ResultsError(f"{path}: not a parquet file ({type(exc).__name__}: {exc}). {fix}") from None
    table.attrs["field"] = margin_field(Path(directory))
    return table


def margin_field(directory: Path) -> str | None:
    """The field a margin sweep's folder bisected (its manifest's ``sweep.margin.field``)."""
    try:
        manifest = orjson.loads((directory / "manifest.json").read_bytes())
        return str(manifest["sweep"]["margin"]["field"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


# --- tables -------------------------------------------------------------------------------------


def locus_summary(locus: dict) -> str:
    """One phrase on a stiffness locus (analysis.json's ``stiffness_locus``, from the study's scale
    down): where it loses stability, that it is stable over all of it, or unstable over all of it
    (before, a loop unstable at every point was summed up as "stable over the locus")."""
    values, reals = locus["values"], locus["max_real_1_s"]
    span = f"stiffness scale {values[0]:.4g} down to {values[-1]:.4g}"
    if all(r >= 0 for r in reals):
        return f"unstable over the whole locus ({span})"
    if locus["crossing"] is not None:
        return f"loses stability at stiffness scale {locus['crossing']:.4g} (ε = {locus['crossing_epsilon']:.4g})"
    if reals[0] >= 0:
        return f"unstable at the study's stiffness scale {values[0]:.4g}, stable at some scales below it"
    return f"stable over the locus ({span})"


def response_peak(frequencies_hz, gains) -> tuple[float, float, str]:
    """The largest gain of a frequency response [its unit], its frequency [Hz] and what it is: a
    peak inside the grid, or the grid's lowest frequency (a static gain that rises to DC, not a
    resonance) or its highest."""
    f, g = np.asarray(frequencies_hz, float), np.asarray(gains, float)
    k = int(np.argmax(g))
    where = (
        "peak" if 0 < k < len(g) - 1 else "the grid's lowest frequency" if k == 0 else "the grid's highest frequency"
    )
    return float(g[k]), float(f[k]), where


def interior_peak(frequencies_hz, gains) -> tuple[float, float] | None:
    """The largest local maximum strictly inside the grid (a resonance), or None."""
    g = np.asarray(gains, float)
    inside = [k for k in range(1, len(g) - 1) if g[k] >= g[k - 1] and g[k] > g[k + 1]]
    if not inside:
        return None
    k = max(inside, key=lambda j: g[j])
    return float(g[k]), float(np.asarray(frequencies_hz, float)[k])


def pole_rows(data: dict) -> list[list[str]]:
    rows = []
    for name, v in data["variants"].items():
        for p in v["poles"]:
            rows.append(
                [
                    name,
                    p["group"],
                    f"{p['real_1_s']:.4g}",
                    f"{p['imag_1_s']:.4g}",
                    f"{p['frequency_hz']:.4g}",
                    f"{p['damping_ratio']:.3f}",
                    f"{p['elastic_share']:.2f}",
                ]
            )
    return rows


def elastic_mode_table(data: dict) -> str:
    """Frequency [Hz] and damping ratio of each elastic mode under each controller."""
    names = list(data["variants"])
    n = max((len(v["elastic_modes"]) for v in data["variants"].values()), default=0)
    rows = []
    for k in range(n):
        row = [f"mode {k + 1}"]
        for name in names:
            modes = data["variants"][name]["elastic_modes"]
            row.append(
                f"{modes[k]['frequency_hz']:.2f} Hz, ζ = {modes[k]['damping_ratio']:.3f}" if k < len(modes) else ""
            )
        rows.append(row)
    return markdown_table(["elastic mode", *names], rows)


def margin_rows(data: dict, margins: pd.DataFrame | None) -> list[list[str]]:
    """Per variant: where the linearized loop loses stability, the paper's test, the time-domain margin."""
    rows = []
    by_variant = {r["variant"]: r for r in margins.to_dict("records")} if margins is not None else {}
    for name, v in data["variants"].items():
        locus, test = v["stiffness_locus"], v["composite_test"]
        linear = _crossing_text(locus)
        if "stiffness_locus_final" in v:
            linear = f"home: {linear}; final pose: {_crossing_text(v['stiffness_locus_final'])}"
        if test["softest_scale_proven"] is not None:
            paper = f"proves stability to scale {_g(test['softest_scale_proven'])} (ε = {_g(test['epsilon_max'])})"
        elif test["gamma"][0] is None:
            paper = "does not apply (the fast block alone is not asymptotically stable)"
        else:
            paper = f"proves nothing (γ = {_g(test['gamma'][0])} at the nominal links; needs γ < 1)"
        row = [name, linear, paper]
        if margins is not None:
            m = by_variant.get(name)
            if m is None:
                row.append("not in the sweep")
            elif m["status"] in ("bracketed", "not_converged"):
                eps = f" (ε = {_g(m['epsilon_max'])})" if not pd.isna(m["epsilon_max"]) else ""
                row.append(f"holds at {_g(m['margin'])}, fails at {_g(m['fails_at'])}{eps} [{m['criterion']}]")
            else:
                row.append(f"{m['status']} [{m['criterion']}]")
        rows.append(row)
    return rows


def _crossing_text(locus: dict) -> str:
    if locus["crossing"] is not None:
        return f"scale {_g(locus['crossing'])} (ε = {_g(locus['crossing_epsilon'])})"
    if locus["unstable_throughout"]:
        return "unstable at the nominal links"
    return f"stable down to scale {_g(locus['values'][-1])}"


def analysis_markdown(data: dict, margins: pd.DataFrame | None = None, figures: dict[str, str] | None = None) -> str:
    home = data["home_pose"]
    on_board = data.get("sampled") is not None
    if margins is not None and margins.attrs.get("field") == RATE_FIELD:
        rate_margins, margins = margins, None  # a margin of the rate goes beside the board's rates
    else:
        rate_margins = None
    lines = [
        f"# Linear analysis: {data['study']}",
        "",
        f"The closed loop of each variant linearized at rest at the home pose (x = {home['x_m'] * 1e3:.3f} mm, "
        f"y = {home['y_m'] * 1e3:.3f} mm, φ = {home['phi_rad']:.4f} rad), the reference held there, from CasADi's "
        "exact Jacobians; input the joint-torque disturbance, outputs the elastic displacement and the tracking "
        f"error. ε = {data['epsilon_nominal']:.4g} at the study's links (stiffness scale "
        f"{data['stiffness_scale_nominal']:g}). How each number is computed: docs/analysis.md.",
        "",
    ]
    if on_board:
        skipped = data.get("without_continuous_form") or []
        left_out = f" ({', '.join(skipped)}: a Kalman observer has no continuous form, so only on the board)"
        lines += [
            "The study has a board (`implementation:`): the sections before **On the board** are of the loop "
            "in continuous time, without the board" + (left_out if skipped else "") + "; the board's own section "
            "follows them.",
            "",
        ]
    lines += [
        "## Elastic modes under each controller",
        "",
        elastic_mode_table(data),
        "",
        "## Stability against the stiffness: linearized, the paper's test (eq. 67–69), time domain",
        "",
    ]
    columns = ["variant", "linearized loop loses stability at", "paper's test (eq. 68, γ < 1)"]
    if margins is not None:
        columns.append("time-domain margin (criterion)")
    lines += [markdown_table(columns, margin_rows(data, margins)), ""]
    lines += ["## Largest real part of the poles [1/s]", ""]
    rows = []
    for name, v in data["variants"].items():
        eps1 = v["eps1_locus"]
        eps1_text = "–"
        if eps1 is not None:
            eps1_text = (
                f"{_g(eps1['crossing'])}"
                if eps1["crossing"] is not None
                else f"stable to {_g(eps1['values'][-1])}"
                if not eps1["unstable_throughout"]
                else "unstable"
            )
        rows.append(
            [name, _g(v["max_real_pole_home_1_s"]), _g(v["max_real_pole_final_1_s"]), eps1_text, str(v["states"])]
        )
    lines += [
        markdown_table(["variant", "home pose", "final pose", "ε1 where a pole crosses", "states"], rows),
        "",
        "## Frequency responses (largest singular value, torque disturbance → x, y)",
        "",
    ]
    rows = []
    for name, v in data["variants"].items():
        fr = v["frequency_response"]
        f = np.asarray(fr["frequencies_hz"])
        cells = [name]
        for key in ("elastic_m_per_nm", "tracking_m_per_nm"):
            gain, at_hz, where = response_peak(f, fr[key])
            text = f"{gain * 1e3:.4g} mm/(N·m) at {at_hz:.3g} Hz"
            if where != "peak":  # an edge of the grid: a static gain (or a roll-up), not a resonance
                text += f" ({where}, no resonance there)"
                resonance = interior_peak(f, fr[key])
                if resonance is not None:
                    text += f"; resonance {resonance[0] * 1e3:.4g} mm/(N·m) at {resonance[1]:.3g} Hz"
            cells.append(text)
        rows.append(cells)
    lines += [markdown_table(["variant", "peak: elastic displacement", "peak: tracking error"], rows), ""]
    along = [
        [
            name,
            f"{a['t_s']:g}",
            _g(a["max_real_pole_1_s"]),
            ", ".join(f"{m['frequency_hz']:.1f} Hz ζ {m['damping_ratio']:.3f}" for m in a["elastic_modes"]),
            _g(a["drift"], 3),
        ]
        for name, v in data["variants"].items()
        for a in v.get("along_trajectory", [])
    ]
    if along:
        lines += [
            "## Along the move (frozen-time linearizations)",
            "",
            markdown_table(
                ["variant", "t [s]", "largest Re(λ) [1/s]", "elastic modes", "|ẋ| [typical sizes / s]"], along
            ),
            "",
        ]
    lines += ["## Closed-loop poles at the home pose", ""]
    lines += [
        markdown_table(
            ["variant", "group", "Re [1/s]", "Im [1/s]", "|λ|/2π [Hz]", "ζ", "elastic share"], pole_rows(data)
        ),
        "",
    ]
    if on_board:
        lines += sampled_section(data, rate_margins)
    if figures:
        lines += ["## Figures", ""] + [f"![{name}]({path})" for name, path in figures.items()] + [""]
    lines.append(f"Computed in {data['cpu_s']:.1f} CPU-s ({data['wall_s']:.1f} s wall).")
    return "\n".join(lines) + "\n"


# --- figures ------------------------------------------------------------------------------------


def _png(fig) -> bytes:
    return png_bytes(fig)


def fig_poles(data: dict) -> bytes:
    """Closed-loop poles per variant (Re on a symmetric log scale; the observer's are far left)."""
    names = list(data["variants"])
    fig, axes = new_figure("closed-loop poles at the home pose", 1, len(names), (3.2 * len(names), 3.6), wspace=0.35)
    markers = {"rigid": "o", "elastic": "s", "observer": "^"}
    for ax, name in zip(axes[0], names):
        for group, marker in markers.items():
            pts = [(p["real_1_s"], p["imag_1_s"]) for p in data["variants"][name]["poles"] if p["group"] == group]
            if pts:
                re, im = np.array(pts).T
                ax.scatter(np.r_[re, re], np.r_[im, -im], marker=marker, s=18, color=variant_color(name), label=group)
        ax.set_xscale("symlog", linthresh=10.0)
        ax.set_yscale("symlog", linthresh=10.0)
        ax.axvline(0.0, color="k", lw=0.6)
        ax.set_title(name, fontsize="medium")
        ax.set_xlabel("Re [1/s]")
    axes[0][0].set_ylabel("Im [1/s]")
    axes[0][0].legend(fontsize="small")
    return _png(fig)


def fig_frequency_response(data: dict) -> bytes:
    fig, axes = new_figure(
        "torque disturbance → platform (largest singular value over x, y)", 1, 2, (10.0, 3.8), wspace=0.3
    )
    for ax, key, title in (
        (axes[0][0], "elastic_m_per_nm", "elastic displacement p − η"),
        (axes[0][1], "tracking_m_per_nm", "tracking error p − X_d"),
    ):
        for name, v in data["variants"].items():
            fr = v["frequency_response"]
            ax.loglog(fr["frequencies_hz"], np.asarray(fr[key]) * 1e3, color=variant_color(name), label=name)
        ax.set_title(title, fontsize="medium")
        ax.set_xlabel("frequency [Hz]")
        ax.set_ylabel("mm / (N·m)")
    axes[0][0].legend(fontsize="small")
    return _png(fig)


def _fig_locus(data: dict, key: str, title: str, xlabel: str, to_x) -> bytes:
    fig, axes = new_figure(title, 1, 1, (6.5, 4.0))
    ax = axes[0][0]
    for name, v in data["variants"].items():
        locus = v[key]
        if locus is None:
            continue
        x = [to_x(value) for value in locus["values"]]
        y = np.asarray(locus["max_real_1_s"], float)
        ax.plot(x, np.sign(y) * np.log10(1 + np.abs(y)), color=variant_color(name), marker=".", label=name)
        if locus["crossing"] is not None:
            ax.axvline(to_x(locus["crossing"]), color=variant_color(name), ls=":", lw=1.0)
    ax.axhline(0.0, color="k", lw=0.6)
    ax.set_xscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel("largest Re(λ): sign · log10(1 + |Re| s)")
    ax.legend(fontsize="small")
    return _png(fig)


def analysis_figures(data: dict) -> dict[str, bytes]:
    eps0, s0 = data["epsilon_nominal"], data["stiffness_scale_nominal"]
    figures: dict[str, bytes] = {}
    if data.get("sampled") is not None:
        figures["analysis_zplane"] = fig_zplane(data)
        figures["analysis_sampled_rate"] = fig_rate_scan(data)
    if not data["variants"]:
        return figures
    figures |= {
        "analysis_poles": fig_poles(data),
        "analysis_frequency_response": fig_frequency_response(data),
        "analysis_stiffness_locus": _fig_locus(
            data,
            "stiffness_locus",
            "largest real part of the poles against ε (dotted: the crossing)",
            "ε (plant, ε² = 1/k_s)",
            lambda s: eps0 * math.sqrt(s0 / s),
        ),
    }
    if any(v["eps1_locus"] is not None for v in data["variants"].values()):
        figures["analysis_eps1_locus"] = _fig_locus(
            data, "eps1_locus", "largest real part of the poles against ε1 (dotted: the crossing)", "ε1", lambda v: v
        )
    return figures


def write_analysis(data: dict, out_dir: Path | str, margins: pd.DataFrame | None = None) -> list[Path]:
    """analysis.json, analysis.md and figures/analysis_*.png in ``out_dir`` (each written atomically)."""
    out_dir = Path(out_dir)
    figures = analysis_figures(data)
    written = [atomic_write_bytes(out_dir / "figures" / f"{name}.png", png) for name, png in figures.items()]
    payload = dict(data)
    if margins is not None:
        payload["time_domain_margins"] = margins.to_dict("records")
    written.append(
        atomic_write_bytes(
            out_dir / "analysis.json", orjson.dumps(payload, option=orjson.OPT_SERIALIZE_NUMPY | orjson.OPT_INDENT_2)
        )
    )
    text = analysis_markdown(data, margins, {name: f"figures/{name}.png" for name in figures})
    written.append(atomic_write_bytes(out_dir / "analysis.md", text.encode()))
    return written
