"""The fidelity study: every controller of a study on richer plants than its design model.

A study's ``plants`` list names plant structures (modes per link, foreshortening).  Each becomes a
study of its own (:func:`plant_study`: the same controllers, trajectory and solver, the plant's
structure changed), run and reported like any other into ``<out>/<plant>/`` (its paper-versus-ours
table, its elastic displacement figures).  :func:`write_fidelity_summary` then reads those results
folders and writes ``<out>/fidelity.md`` and ``fidelity.json``: which of the paper's claims hold
on which plant, the controllers' peak elastic displacement per plant, the plant's frequencies, and
one spectrum figure per plant (gauge curvature and torque, with the plant's modes marked) under
``<out>/fidelity_figures/``.  The controllers never change: they keep their one-mode model and
read the gauges (:func:`~pm3rrr.study.model.plant.gauge_readings`) and encoders of the richer plant.
"""

from __future__ import annotations

import io
import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from pm3rrr.study.definitions.study import PlantVariantSpec, Study
from pm3rrr.study.output.execution import RunOutcome
from pm3rrr.study.output.files import atomic_write_bytes
from pm3rrr.study.output.outdir import OutputError, check_output_dir
from pm3rrr.study.output.read import Results, load_results
from pm3rrr.study.run.batch import CompileOutcome
from pm3rrr.study.run.columns import leg_columns, pose_columns

from .figurestyle import variant_color
from .pipeline import RunEvents, run_study_folder
from .render import table_markdown
from .tables import Table, fmt

SUMMARY_MD = "fidelity.md"
SUMMARY_JSON = "fidelity.json"
FIGURES_DIR = "fidelity_figures"
SPECTRUM_MAX_HZ = 3000.0  # above the 1.5 kHz third pair of a four-mode plant, below the output grid's Nyquist


def plant_label(plant: PlantVariantSpec) -> str:
    n = plant.modes_per_link
    return plant.label or (
        f"{n} mode{'s' if n > 1 else ''} per link, foreshortening " + ("on" if plant.foreshortening else "off")
    )


def plant_study(study: Study, plant: PlantVariantSpec) -> Study:
    """``study`` on the plant structure ``plant`` (its own name, no ``plants`` list)."""
    data = study.model_dump(mode="json")
    data["plant"] = {**data["plant"], "modes_per_link": plant.modes_per_link, "foreshortening": plant.foreshortening}
    data.update(
        name=f"{study.name}_{plant.name}",
        plants=[],
        description=f"{study.description.strip()} Plant: {plant_label(plant)}.".strip(),
    )
    return Study.model_validate(data)


@dataclass
class FidelityOutcome:
    """What a fidelity run did: one run outcome per plant run so far, and the summary it wrote."""

    outcomes: dict[str, RunOutcome] = field(default_factory=dict)
    compiled: dict[str, CompileOutcome] = field(default_factory=dict)  # per plant: what its loops' compile did
    summary: Path | None = None

    @property
    def interrupted(self) -> bool:
        return any(o.interrupted for o in self.outcomes.values())


def run_fidelity(
    study: Study,
    out_dir: Path,
    study_file: Path | str = "",
    variants: list[str] | None = None,
    *,
    plants: list[str] | None = None,
    progress: Callable[[str, str, str], None] | None = None,
    report: bool = True,
    workers: int = 1,
) -> FidelityOutcome:
    """Run ``variants`` (default: every controller) on each plant of ``study.plants`` (or the named
    ``plants``), each into ``out_dir/<plant>/`` (checked before anything runs), then write the summary
    of every plant folder there is.

    Each plant runs as `pm3rrr run` runs a study (:func:`~.pipeline.run_study_folder`: its loops compiled on
    first use, then run, written and reported).  ``progress(plant, variant, event)`` as
    :func:`~pm3rrr.study.run.batch.run_study`'s, and ``(plant, loop, "compiling ...")`` before a loop is
    compiled; ``workers``: the processes running a plant's interpreted variants side by side.  An interruption
    keeps what finished (each plant folder is written as ``pm3rrr run`` writes one) and stops."""
    wanted = list(dict.fromkeys(variants or [c.name for c in study.controllers]))
    chosen = [p for p in study.plants if plants is None or p.name in plants]
    for i, plant in enumerate(study.plants):
        if plant.name == FIGURES_DIR:  # the summary's figures would land among the plant's results
            raise OutputError(
                f"{study_file}: plants.{i}.name: '{FIGURES_DIR}' is the folder of the fidelity "
                f"summary's figures in {out_dir}. Fix: give the plant another name"
            )
    folders = {p.name: check_output_dir(Path(out_dir) / p.name, wanted) for p in chosen}
    result = FidelityOutcome()
    for plant in chosen:

        def tick(name: str, event: str, plant: str = plant.name) -> None:
            if progress:
                progress(plant, name, event)

        def compiling(loop: str, tick=tick) -> None:
            tick(loop, "compiling (gcc -O1, first use)")

        events = RunEvents(compiling=compiling, progress=tick)
        done = run_study_folder(
            plant_study(study, plant),
            folders[plant.name],
            study_file,
            wanted,
            report=report,
            workers=workers,
            events=events,
        )
        result.outcomes[plant.name], result.compiled[plant.name] = done.run, done.compile
        if done.run.interrupted:
            break
    if any(o.written for o in result.outcomes.values()):
        result.summary = write_fidelity_summary(study, Path(out_dir))
    return result


# ---------------------------------------------------------------------------------------------
# the summary


def _plant_results(study: Study, out_dir: Path) -> dict[str, Results]:
    """The results folder of each plant that has one (plants whose run wrote nothing are left out)."""
    found = {}
    for plant in study.plants:
        folder = out_dir / plant.name
        if (folder / "manifest.json").is_file():
            found[plant.name] = load_results(folder, tables=("timeseries", "metrics", "paper_comparison"))
    return found


def claims_table(study: Study, results: dict[str, Results]) -> Table:
    """Rows: the paper's claims (the paper-versus-ours rows); columns: the plants; cells: agrees?"""
    plants = [p.name for p in study.plants if p.name in results]
    verdicts = {
        name: {str(r.quantity): r.agrees for r in results[name].paper_comparison.itertuples(index=False)}
        for name in plants
    }
    quantities = list(dict.fromkeys(q for name in plants for q in verdicts[name]))

    def cell(value) -> str:
        return "–" if value is None or (isinstance(value, float) and np.isnan(value)) else fmt(bool(value))

    rows = [[q] + [cell(verdicts[name].get(q)) for name in plants] for q in quantities]
    total = []
    for k in range(len(plants)):
        cells = [row[k + 1] for row in rows]
        open_ = cells.count("–")  # a variant it needs failed or did not run
        total.append(f"{cells.count('yes')} of {len(cells)}" + (f" ({open_} without a verdict)" if open_ else ""))
    rows.append(["claims that hold"] + total)
    return Table(
        "claims",
        "The paper's claims on each plant (does our result agree with the paper's?)",
        ["claim"] + plants,
        rows,
        "A claim holds when the ordering or the direction (lower or higher) is the paper's, as in each plant's "
        "own report.",
    )


def peak_elastic_table(study: Study, results: dict[str, Results]) -> Table:
    """Rows (variant, plant): max |elastic x|, |y| [mm], |phi| [rad] over the move, and over the whole run."""
    rows = []
    for c in study.controllers:
        for plant in study.plants:
            res = results.get(plant.name)
            if res is None or c.name not in res.ok_variants():
                continue
            frame = res.frame(c.name)
            move = frame[frame["t_s"] <= res.t_d + 1e-12]
            peaks = [np.abs(move[col]).max() for col in pose_columns("elastic")]
            whole = [np.abs(frame[col]).max() for col in pose_columns("elastic")]
            rows.append(
                [
                    c.name,
                    plant.name,
                    fmt(peaks[0] * 1e3),
                    fmt(peaks[1] * 1e3),
                    fmt(peaks[2]),
                    fmt(whole[0] * 1e3),
                    fmt(whole[1] * 1e3),
                    fmt(whole[2]),
                ]
            )
    return Table(
        "peak_elastic",
        "Peak elastic displacement p − η per controller and plant",
        [
            "variant",
            "plant",
            "max |x| move [mm]",
            "max |y| move [mm]",
            "max |φ| move [rad]",
            "max |x| run [mm]",
            "max |y| run [mm]",
            "max |φ| run [rad]",
        ],
        rows,
        "Move: [0, t_d]; run: [0, t_stop].",
    )


def frequency_table(study: Study, results: dict[str, Results]) -> Table:
    rows = []
    for plant in study.plants:
        info = results[plant.name].manifest.get("model_info", {}) if plant.name in results else {}
        for motors in ("locked", "free"):
            freqs = info.get(f"frequencies_motors_{motors}_hz", [])
            rows.append([plant.name, motors, ", ".join(f"{f:.1f}" for f in freqs) or "–"])
    return Table(
        "frequencies", "Elastic modes of each plant at the home pose [Hz]", ["plant", "motors", "frequencies"], rows
    )


def amplitude_spectrum(times_s: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One-sided amplitude spectrum (Hann window, mean removed) of a uniformly sampled signal:
    frequencies [Hz] and amplitudes [unit of the signal]."""
    values = np.asarray(values, float) - np.mean(values)
    window = np.hanning(len(values))
    spectrum = np.abs(np.fft.rfft(values * window)) * 2.0 / window.sum()
    return np.fft.rfftfreq(len(values), d=float(times_s[1] - times_s[0])), spectrum


def spectrum_figure(plant: PlantVariantSpec, results: Results) -> Figure:
    """Spectra of leg 1's gauge reading and torque for every variant over the whole run, with the
    plant's elastic modes (motors locked: dotted; free: dashed)."""
    fig = Figure(figsize=(10, 6.5))
    FigureCanvasAgg(fig)
    axes = fig.subplots(2, 1, sharex=True)
    fig.suptitle(f"Spectra on the plant {plant.name} ({plant_label(plant)}), whole run [0, {results.t_stop:g}] s")
    signals = (
        (leg_columns("curvature", "per_m")[0], "gauge reading m₁ [1/m]"),
        (leg_columns("tau", "nm")[0], "torque τ₁ [N·m]"),
    )
    info = results.manifest.get("model_info", {})
    for ax, (column, label) in zip(axes, signals):
        for variant in results.ok_variants():
            frame = results.frame(variant)
            freq, amp = amplitude_spectrum(frame["t_s"].to_numpy(), frame[column].to_numpy())
            keep = (freq > 0) & (freq <= SPECTRUM_MAX_HZ)
            ax.semilogy(freq[keep], np.maximum(amp[keep], 1e-16), color=variant_color(variant), lw=1.0, label=variant)
        for motors, style in (("locked", ":"), ("free", "--")):
            for f in info.get(f"frequencies_motors_{motors}_hz", []):
                if f <= SPECTRUM_MAX_HZ:
                    ax.axvline(f, color="0.5", ls=style, lw=0.7)
        ax.set_ylabel(label)
        ax.grid(True, which="major", alpha=0.3)
    axes[1].set_xlabel("frequency [Hz] (grey: the plant's elastic modes, dotted motors locked, dashed free)")
    axes[0].legend(fontsize="small", ncols=4)
    return fig


def _png(fig: Figure) -> bytes:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=100, metadata={"Software": None})
    return buffer.getvalue()


def write_fidelity_summary(study: Study, out_dir: Path) -> Path:
    """Write ``fidelity.md``, ``fidelity.json`` and the spectrum figures from the plants' results folders."""
    results = _plant_results(study, out_dir)
    tables = [claims_table(study, results), peak_elastic_table(study, results), frequency_table(study, results)]
    figures = []
    for plant in study.plants:
        if plant.name in results:
            path = atomic_write_bytes(
                out_dir / FIGURES_DIR / f"spectrum_{plant.name}.png", _png(spectrum_figure(plant, results[plant.name]))
            )
            figures.append((plant, path))
    lines = [
        f"# Fidelity: {study.name} on richer plants",
        "",
        "Every controller keeps its one-mode design model and reads the encoders and the strain gauges of the "
        "plant it runs on. Each plant's own report is in its folder: "
        + ", ".join(f"[{p.name}]({p.name}/report.md) ({plant_label(p)})" for p in study.plants if p.name in results)
        + ".",
        "",
    ]
    lines += [table_markdown(t) for t in tables]
    lines += ["## Spectra", ""]
    lines += [f"![spectrum {p.name}]({FIGURES_DIR}/{path.name})\n" for p, path in figures]
    atomic_write_bytes(
        out_dir / SUMMARY_JSON,
        json.dumps(
            {
                "study": study.name,
                "plants": [p.model_dump() for p in study.plants],
                "tables": {t.key: {"columns": t.columns, "rows": t.rows} for t in tables},
            },
            indent=1,
        ).encode("utf-8"),
    )
    return atomic_write_bytes(out_dir / SUMMARY_MD, "\n".join(lines).encode("utf-8"))
