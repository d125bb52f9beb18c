"""`pm3rrr model ...`: facts about the plant of a study."""

from __future__ import annotations

import json
from pathlib import Path

import typer
from rich.table import Table

from pm3rrr.study.model.modes import MAX_MODES_PER_LINK

from .common import console, study_or_exit

app = typer.Typer(help="Inspect the plant model of a study.", no_args_is_help=True)


@app.command("info")
def info(
    study_file: Path = typer.Argument(..., help="The study file (YAML), e.g. configs/paper.yaml."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON instead of tables."),
    modes_per_link: int = typer.Option(
        None,
        "--modes-per-link",
        min=1,
        max=MAX_MODES_PER_LINK,
        help="Assumed modes per active link (default: the study's plant.modes_per_link).",
    ),
    foreshortening: bool = typer.Option(
        None,
        "--foreshortening/--no-foreshortening",
        help="The links' foreshortening (default: the study's plant.foreshortening).",
    ),
) -> None:
    """Print the derived plant parameters, the home pose and the elastic-mode frequencies.

    Derived: k_s, phi_l, J_h, epsilon and more. Frequencies of the flexible modes linearised at
    the home pose with the motors locked and free [Hz], three per assumed mode; and one active
    link alone, clamped, against the Euler-Bernoulli beam."""
    from pm3rrr.study.model.modelinfo import model_info  # CasADi: only when asked

    study = study_or_exit(study_file)
    changes = {
        k: v for k, v in (("modes_per_link", modes_per_link), ("foreshortening", foreshortening)) if v is not None
    }
    info = model_info(study.plant.scaled(**changes) if changes else study.plant)
    if as_json:
        console.print_json(json.dumps(info))
        return
    table = Table(title=f"derived plant parameters ({study_file})")
    table.add_column("quantity")
    table.add_column("value", justify="right")
    for key, value in info["derived"].items():
        table.add_row(key, f"{value:.6g}")
    console.print(table)
    src = Table(title="parameter sources (assumed = not published in the paper)")
    src.add_column("parameter")
    src.add_column("source")
    for key, value in info["sources"].items():
        src.add_row(key, value)
    console.print(src)
    home = info["home_pose"]
    console.print(
        f"home pose: x = {home['x_m'] * 1e3:.3f} mm, y = {home['y_m'] * 1e3:.3f} mm, "
        f"phi = {home['phi_rad']:.4f} rad; motor angles "
        + ", ".join(f"{a:.3f}°" for a in info["home_motor_angles_deg"])
        + f"; condition number {info['home_condition_number']:.3g}"
    )
    modes = Table(title=f"elastic modes at the home pose [Hz] ({info['structure']['description']})")
    modes.add_column("motors")
    for k in range(len(info["frequencies_motors_locked_hz"])):
        modes.add_column(f"mode {k + 1}", justify="right")
    modes.add_row("locked", *(f"{f:.2f}" for f in info["frequencies_motors_locked_hz"]))
    modes.add_row("free", *(f"{f:.2f}" for f in info["frequencies_motors_free_hz"]))
    console.print(modes)
    link = Table(title="one active link alone, clamped, free tip [Hz]")
    link.add_column("model")
    for k in range(len(info["clamped_link_hz"]["ritz"])):
        link.add_column(f"mode {k + 1}", justify="right")
    link.add_row("assumed modes (Rayleigh-Ritz)", *(f"{f:.2f}" for f in info["clamped_link_hz"]["ritz"]))
    link.add_row("Euler-Bernoulli beam", *(f"{f:.2f}" for f in info["clamped_link_hz"]["euler_bernoulli"]))
    console.print(link)
