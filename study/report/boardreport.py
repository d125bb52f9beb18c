"""The report's section "On a controller board", for results of a study with ``implementation:``.

It says what the board is (rate, delay, sensors, drives, the observer's discretization per variant),
tabulates the board's metrics beside the paper's headline numbers per variant, and shows the figure
of what the board reads and applies (:func:`~.figures.fig_board`).
"""

from __future__ import annotations

from pm3rrr.study.output.metrics import HF_CUTOFF_HZ, metric_lookup, metric_value
from pm3rrr.study.output.read import Results

from .figures import is_board
from .tables import Table, fmt

#: the board table's columns: (heading, signal, metric, direction, scale to the shown unit)
BOARD_COLUMNS = (
    ("t_M [mm]", "tracking", "mean", "translation", 1e3),
    ("v_m [mm]", "elastic", "mean", "translation", 1e3),
    ("max |e_x| [mm]", "tracking", "max_abs", "x", 1e3),
    ("max |v_x| [mm]", "elastic", "max_abs", "x", 1e3),
    (f"τ above {HF_CUTOFF_HZ:g} Hz, RMS [N m]", "torque", "hf_rms", "motors", 1.0),
    ("time at the limit, worst motor [%]", "torque", "saturated_fraction", None, 100.0),
    ("X̂f2 − X_f2, RMS", "observer", "estimation_rms", "xf2", 1.0),
)


def board_definition(results: Results) -> dict | None:
    """The study's ``implementation:`` section as recorded in the manifest (None: no board)."""
    definition = results.manifest.get("study_definition") or {}
    board = definition.get("implementation")
    return board if isinstance(board, dict) and is_board(results) else None


def board_sentence(results: Results) -> str:
    """The board in words, from the recorded study."""
    board = board_definition(results)
    assert board is not None, "a board sentence needs a board"
    enc, vel, gauge, act = board["encoder"], board["velocity"], board["gauges"], board["actuators"]
    parts = [
        f"The controllers run at {board['sample_rate_hz']:g} Hz (T = {1e6 / board['sample_rate_hz']:.4g} µs), "
        + ("the torque computed at k applied at k + 1" if board["delay_samples"] else "the torque applied at once")
        + " and held between the instants",
        "encoders " + (f"of {enc['counts_per_rev']} counts per motor revolution" if enc["counts_per_rev"] else "exact"),
        {
            "ideal": "the joint rate sampled from the plant",
            "difference": "the joint rate by backward difference of the encoder",
            "filtered": f"the joint rate by backward difference, low-passed at {vel.get('cutoff_hz') or 0:g} Hz",
        }[vel["estimate"]],
        f"gauges with {gauge['noise_rms_per_m']:g} 1/m RMS of noise and {gauge['bias_per_m']:g} 1/m of bias"
        + (
            f", a {gauge['adc_bits']}-bit ADC over ±{gauge['full_scale_per_m']:g} 1/m"
            if gauge["adc_bits"] is not None
            else ", no ADC quantization"
        )
        + (f", a {gauge['anti_alias_hz']:g} Hz anti-alias filter" if gauge["anti_alias_hz"] else ""),
        (f"the torque limited to {act['torque_limit_nm']:g} N m" if act["torque_limit_nm"] else "no torque limit")
        + (f", a {act['current_loop_hz']:g} Hz current loop" if act["current_loop_hz"] else ", ideal drives"),
        f"the observer advanced by {board['observer_discretization']} unless a variant says otherwise "
        f"(noise seed {board['noise_seed']})",
    ]
    return "; ".join(parts) + "."


def board_table(results: Results) -> Table:
    """Per variant, the paper's headline numbers and the board's metrics."""
    lookup = metric_lookup(results.metrics)
    definitions = {c["name"]: c for c in (results.manifest.get("study_definition") or {}).get("controllers", [])}
    board = board_definition(results) or {}
    rows = []
    for v in results.ok_variants():
        cells = [v, definitions.get(v, {}).get("observer_discretization") or board.get("observer_discretization", "")]
        for _, signal, metric, direction, scale in BOARD_COLUMNS:
            if direction is None:  # the worst motor
                value = max(metric_value(lookup, v, signal, metric, f"motor{i}") for i in (1, 2, 3))
            else:
                value = metric_value(lookup, v, signal, metric, direction)
            cells.append(fmt(value * scale))
        if definitions.get(v, {}).get("kind") == "bs":
            cells[1] = "none"
        rows.append(cells)
    return Table(
        "board",
        "On the board: the paper's headline numbers and what sampling, sensors and drives add",
        ["variant", "observer", *[c[0] for c in BOARD_COLUMNS]],
        rows,
        f"t_M, v_m: the means of eq. 72 over the move; the torque's content above {HF_CUTOFF_HZ:g} Hz is a "
        "zero-phase high-pass of the applied torque on the output grid; the time at the limit counts the output "
        "samples at which the law asks for more than the limit; the observer error compares the estimate the law "
        "used with the truth at the same instant (docs/metrics.md).",
    )


def board_blocks(results: Results, figure_names: list[str]) -> list[tuple[str, object]]:
    """The section's blocks (as :func:`~.report.report_blocks` makes them); none without a board."""
    if board_definition(results) is None:
        return []
    blocks: list[tuple[str, object]] = [
        ("h2", "On a controller board"),
        ("p", board_sentence(results)),
        ("table", board_table(results)),
    ]
    if "board" in figure_names:
        blocks.append(("figure", "board"))
    return blocks
