"""analysis.md's section on the board: the sampled-data loop's z-plane poles, equivalent s-plane
poles and lowest stable rates (data from :func:`~pm3rrr.study.run.analysis.sampled_analysis`), the
time-domain rate margins beside them when a margin sweep of the sample rate is given; and its
figures (the z-plane, the spectral radius against the rate)."""

from __future__ import annotations

import io
import math

import numpy as np
import pandas as pd

from .figurestyle import new_figure, variant_color
from .tables import markdown_table

RATE_FIELD = "implementation.sample_rate_hz"


def png_bytes(fig) -> bytes:
    """A matplotlib figure as PNG (110 dpi, the analysis figures' resolution)."""
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110)
    return buffer.getvalue()


def _g(value, digits: int = 4) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "–"
    return f"{value:.{digits}g}"


def _hz(value) -> str:
    if value is None:
        return "–"
    if value >= 1e6:
        return f"{value / 1e6:.4g} MHz"
    return f"{value / 1e3:.4g} kHz" if value >= 1e3 else f"{value:.4g} Hz"


def _modes(point: dict) -> str:
    return ", ".join(f"{m['frequency_hz']:.1f} Hz ζ {m['damping_ratio']:.3f}" for m in point["elastic_modes"])


def _intervals(scan: dict, top_hz: float) -> str:
    parts = []
    for low, high in scan["stable_intervals_hz"]:
        parts.append(f"{_hz(low)} – {_hz(high)}" if high < top_hz * (1 - 1e-9) else f"above {_hz(low)}")
    return "; ".join(parts) or "none"


def time_domain_rate_margin(margins: pd.DataFrame | None, variant: str) -> str:
    """The margin sweep's rate margin of ``variant`` as text ("" without a sweep of the rate)."""
    if margins is None or margins.attrs.get("field") != RATE_FIELD:
        return ""
    rows = margins[margins["variant"] == variant]
    if rows.empty:
        return "not in the sweep"
    m = rows.iloc[0]
    if m["status"] in ("bracketed", "not_converged"):
        return f"holds at {_hz(m['margin'])}, fails at {_hz(m['fails_at'])} [{m['criterion']}]"
    return f"{m['status']} [{m['criterion']}]"


def sampled_section(data: dict, margins: pd.DataFrame | None) -> list[str]:
    """The lines of analysis.md's board section."""
    sampled = data["sampled"]
    rate, top = sampled["sample_rate_hz"], sampled["rate_range_hz"][1]
    low = sampled["rate_range_hz"][0]
    lines = [
        f"## On the board: the sampled-data loop at {_hz(rate)}",
        "",
        "The loop linearized exactly as the board runs it, from just before one sample instant to just before "
        "the next: the board's update differentiated (the samples, the velocity filter, the law on the observer's "
        "estimate, the delay, the observer's step), then the plant, the anti-alias filters and the drives' "
        "current loop over one period with the torque held (an exact block exponential). The eigenvalues z of "
        "that map are the loop's poles in the z-plane (stable: |z| < 1); s = ln z / T is each one's equivalent "
        f"s-plane pole. Left out: {sampled['left_out']}. At rest at the home and the final pose.",
        "",
        "The eigenvalue margin is the lowest rate at which the linearized sampled loop is asymptotically stable: "
        "a property of the loop near rest. The time-domain margin of a margin sweep (`pm3rrr sweep "
        "configs/margin_rate.yaml`) is the lowest rate at which a whole run stays within a tolerance of the "
        "continuous run: closeness, not stability. A loop can be stable and far from its continuous self, or "
        "close over one move and unstable (a slow growth the move is too short to show).",
        "",
    ]
    rows = []
    for name, v in sampled["variants"].items():
        home, final = v["home"], v["final"]
        rows.append(
            [
                name,
                v["discretization"],
                f"{home['spectral_radius']:.6f}",
                f"{final['spectral_radius']:.6f}",
                "stable" if home["stable"] and final["stable"] else "**unstable**",
                _g(home["growth_rate_1_s"]),
                _modes(home),
            ]
        )
    lines += [
        markdown_table(
            [
                "variant",
                "observer",
                "max |z| home",
                "max |z| final",
                f"at {_hz(rate)}",
                "slowest decay [1/s]",
                "elastic modes at home (equivalent s-plane)",
            ],
            rows,
        ),
        "",
        "Slowest decay: ln(max |z|) / T, the growth rate of the least damped mode (> 0: it grows).",
        "",
        f"### The lowest stable sample rate (eigenvalues; {_hz(low)} – {_hz(top)}, "
        f"{sampled['rates_per_decade']} rates a decade, each crossing bisected to 0.1 %)",
        "",
    ]
    rows = []
    for name, v in sampled["variants"].items():
        for method, scan in v["lowest_stable_rate"].items():
            own = method == v["discretization"]
            row = [
                name,
                method + (" (its own)" if own and method != "–" else ""),
                _hz(scan["lowest_stable_hz"]) if scan["lowest_stable_hz"] else f"unstable at {_hz(top)}",
                _intervals(scan, top),
                _hz(v["lowest_stable_rate_final"]["lowest_stable_hz"]) if own else "",
            ]
            if margins is not None and margins.attrs.get("field") == RATE_FIELD:
                row.append(time_domain_rate_margin(margins, name) if own else "")
            rows.append(row)
    columns = ["variant", "observer", "lowest stable rate (home)", "stable over", "final pose"]
    if margins is not None and margins.attrs.get("field") == RATE_FIELD:
        columns.append("time-domain margin (criterion)")
    lines += [markdown_table(columns, rows), ""]
    rows = []
    for name, v in sampled["variants"].items():
        for p in v["home"]["poles"]:
            rows.append(
                [
                    name,
                    p["group"],
                    f"{p['z_real']:.6f}",
                    f"{p['z_imag']:.6f}",
                    f"{p['magnitude']:.6f}",
                    _g(p["s_real_1_s"]),
                    _g(p["s_imag_1_s"]),
                    _g(p["frequency_hz"]),
                    f"{p['damping_ratio']:.3f}",
                ]
            )
    lines += [
        f"### z-plane poles at the home pose, at {_hz(rate)}",
        "",
        markdown_table(
            ["variant", "group", "Re z", "Im z", "|z|", "Re s [1/s]", "Im s [1/s]", "|s|/2π [Hz]", "ζ"], rows
        ),
        "",
    ]
    return lines


def fig_zplane(data: dict) -> bytes:
    """The sampled loop's eigenvalues at the home pose: the unit circle and, below, near z = 1."""
    variants = data["sampled"]["variants"]
    names = list(variants)
    fig, axes = new_figure(
        f"z-plane poles at {data['sampled']['sample_rate_hz']:g} Hz (home pose; below: near z = 1)",
        2,
        len(names),
        (3.0 * len(names), 6.4),
        wspace=0.35,
        hspace=0.35,
    )
    circle = np.exp(1j * np.linspace(0, 2 * np.pi, 7201))
    for k, name in enumerate(names):
        point = variants[name]["home"]
        z = np.array([complex(*e) for e in point["eigenvalues"]])
        slow = [complex(p["z_real"], p["z_imag"]) for p in point["poles"] if p["group"] in ("rigid", "elastic")]
        half = 1.3 * max([abs(v - 1.0) for v in slow] + [1e-3])
        for row, (centre, span) in enumerate(((0.0, 1.1), (1.0 - 0.5 * half, half))):
            ax = axes[row][k]
            ax.plot(circle.real, circle.imag, color="k", lw=0.6)
            ax.scatter(z.real, z.imag, marker="x", s=16, color=variant_color(name))
            ax.set_xlim(centre - span, centre + span)
            ax.set_ylim(-span, span)
            ax.set_aspect("equal")
            ax.set_xlabel("Re z")
        axes[0][k].set_title(f"{name} ({variants[name]['discretization']})", fontsize="medium")
    axes[0][0].set_ylabel("Im z")
    axes[1][0].set_ylabel("Im z")
    return png_bytes(fig)


def fig_rate_scan(data: dict) -> bytes:
    """ln(max |z|) / T, the equivalent s-plane pole's largest real part [1/s], against the sample
    rate, each variant with its own observer discretization (> 0: unstable)."""
    fig, axes = new_figure("sampled loop: ln(max |z|) / T against the rate (home pose)", 1, 1, (6.5, 4.0))
    ax = axes[0][0]
    for name, v in data["sampled"]["variants"].items():
        scan = v["lowest_stable_rate"][v["discretization"]]
        rates = np.asarray(scan["rates_hz"], float)
        growth = np.log(np.maximum(np.asarray(scan["spectral_radius"], float), 1e-300)) * rates
        ax.plot(rates, growth, marker=".", color=variant_color(name), label=name)
        if scan["lowest_stable_hz"]:
            ax.axvline(scan["lowest_stable_hz"], color=variant_color(name), ls=":", lw=1.0)
    ax.axhline(0.0, color="k", lw=0.6)
    ax.axvline(data["sampled"]["sample_rate_hz"], color="0.5", lw=0.8, ls="--")
    ax.set_xscale("log")
    ax.set_yscale("symlog", linthresh=10.0)
    ax.set_xlabel("sample rate [Hz] (dashed: the study's; dotted: the lowest stable rate)")
    ax.set_ylabel("ln(max |z|) / T [1/s]")
    ax.legend(fontsize="small")
    return png_bytes(fig)
