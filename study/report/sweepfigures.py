"""The figures of a sweep folder: metrics against a field, heat maps over two fields, and a random
sweep's distributions (box plots and empirical distribution functions per variant)."""

from __future__ import annotations

import io

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .sweeptables import (  # noqa: E402
    ECDF_METRICS,
    HEADLINE,
    SweepResults,
    column_of,
    display,
    metric_label,
    present_pairs,
    reductions,
)
from .tables import fmt  # noqa: E402


def _png(fig) -> bytes:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    return buffer.getvalue()


def fig_metric_vs_field(res: SweepResults) -> bytes:
    """Headline metrics against the (first) field, one line per variant; IM's reductions below."""
    field = res.fields[0]
    fig, axes = plt.subplots(2, len(HEADLINE), figsize=(3.2 * len(HEADLINE), 5.6), squeeze=False)
    for k, h in enumerate(HEADLINE):
        wide = res.wide(*h).sort_values(field)
        scale, _ = display(*h)
        for v in res.variants:
            if v in wide:
                axes[0, k].plot(wide[field], wide[v] * scale, marker="o", ms=3, label=v)
        axes[0, k].set_title(metric_label(*h), fontsize=9)
        for better, baseline in present_pairs(res):
            axes[1, k].plot(
                wide[field], reductions(wide, better, baseline), marker="o", ms=3, label=f"{better} vs {baseline}"
            )
        axes[1, k].axhline(0.0, color="k", lw=0.6)
        axes[1, k].set_xlabel(field, fontsize=9)
        axes[1, k].set_title(f"{h[0]} {h[1]} {h[2]}: reduction [%]", fontsize=9)
    for ax in axes.ravel():
        ax.tick_params(labelsize=8)
    axes[0, 0].legend(fontsize=8)
    axes[1, 0].legend(fontsize=8)
    fig.suptitle(f"{res.manifest['study']}: metrics against {field}")
    fig.tight_layout()
    return _png(fig)


def fig_heatmaps(res: SweepResults) -> bytes:
    fx, fy = res.fields[:2]
    pairs = present_pairs(res)
    fig, axes = plt.subplots(len(pairs), len(HEADLINE), figsize=(3.2 * len(HEADLINE), 3.0 * len(pairs)), squeeze=False)
    for k, h in enumerate(HEADLINE):
        wide = res.wide(*h)
        for j, (better, baseline) in enumerate(pairs):
            grid = wide.assign(r=reductions(wide, better, baseline)).pivot_table(index=fy, columns=fx, values="r")
            ax = axes[j, k]
            image = ax.imshow(grid.to_numpy(), origin="lower", aspect="auto", cmap="RdBu", vmin=-100, vmax=100)
            ax.set_xticks(range(len(grid.columns)), [fmt(c) for c in grid.columns], fontsize=8, rotation=45)
            ax.set_yticks(range(len(grid.index)), [fmt(c) for c in grid.index], fontsize=8)
            ax.set_title(f"{h[0]} {h[1]} {h[2]}: {better} vs {baseline} [%]", fontsize=9)
            ax.set_xlabel(fx, fontsize=8)
            ax.set_ylabel(fy, fontsize=8)
            fig.colorbar(image, ax=ax)
    fig.tight_layout()
    return _png(fig)


def fig_distributions(res: SweepResults) -> bytes:
    fig, axes = plt.subplots(1, len(HEADLINE), figsize=(3.2 * len(HEADLINE), 3.4), squeeze=False)
    ok = res.ok()
    for k, h in enumerate(HEADLINE):
        scale, _ = display(*h)
        data = [ok[ok["variant"] == v][column_of(*h)].dropna().to_numpy() * scale for v in res.variants]
        axes[0, k].boxplot(data, showfliers=True)
        axes[0, k].set_xticks(range(1, len(res.variants) + 1), res.variants, fontsize=8)
        axes[0, k].tick_params(labelsize=8)
        axes[0, k].set_title(metric_label(*h), fontsize=9)
    fig.suptitle(f"{res.manifest['study']}: distributions over {ok['point'].nunique()} samples")
    fig.tight_layout()
    return _png(fig)


def fig_ecdfs(res: SweepResults) -> bytes:
    """The empirical distribution function of t_M and v_m (eq. 72, translation) per variant over the
    samples: the fraction of plants at or below each value."""
    ok = res.ok()
    fig, axes = plt.subplots(1, len(ECDF_METRICS), figsize=(4.6 * len(ECDF_METRICS), 3.6), squeeze=False)
    for ax, h in zip(axes[0], ECDF_METRICS):
        scale, unit = display(*h)
        for v in res.variants:
            values = np.sort(ok.loc[ok["variant"] == v, column_of(*h)].dropna().to_numpy() * scale)
            if values.size:
                ax.step(values, np.arange(1, values.size + 1) / values.size, where="post", label=v)
        ax.set_xlabel(f"{metric_label(*h)} [{unit}]", fontsize=9)
        ax.set_ylabel("fraction of plants at or below", fontsize=9)
        ax.grid(True, alpha=0.3)
        ax.tick_params(labelsize=8)
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(f"{res.manifest['study']}: distribution over {ok['point'].nunique()} samples")
    fig.tight_layout()
    return _png(fig)


def sweep_figures(res: SweepResults) -> dict[str, bytes]:
    if res.ok().empty:
        return {}
    if res.kind == "random":
        return {"distributions": fig_distributions(res), "ecdfs": fig_ecdfs(res)}
    if res.kind == "grid" and len(res.fields) == 1:
        return {"metrics_vs_field": fig_metric_vs_field(res)}
    if res.kind == "grid" and len(res.fields) >= 2 and present_pairs(res):
        return {"metrics_vs_field": fig_metric_vs_field(res), "heatmaps": fig_heatmaps(res)}
    return {}
