"""`pm3rrr model ...`: facts about the plant of a study."""
from __future__ import annotations

import json
from pathlib import Path

import typer
from rich.table import Table

from pm3rrr.study.modelinfo import model_info

from .common import console, study_or_exit

app = typer.Typer(help="Inspect the plant model of a study.", no_args_is_help=True)


@app.command("info")
def info(
    study_file: Path = typer.Argument(..., help="The study file (YAML), e.g. configs/paper.yaml."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON instead of tables."),
) -> None:
    """Print the derived plant parameters, the home pose and the elastic-mode frequencies.

    Derived: k_s, phi_l, J_h, epsilon and more. Frequencies of the flexible modes linearised at
    the home pose with the motors locked and free [Hz]."""
    study = study_or_exit(study_file)
    info = model_info(study.plant)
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
    console.print(f"home pose: x = {home['x_m'] * 1e3:.3f} mm, y = {home['y_m'] * 1e3:.3f} mm, "
                  f"phi = {home['phi_rad']:.4f} rad; motor angles "
                  + ", ".join(f"{a:.3f}°" for a in info["home_motor_angles_deg"])
                  + f"; condition number {info['home_condition_number']:.3g}")
    modes = Table(title="elastic modes at the home pose [Hz]")
    modes.add_column("motors")
    for k in range(3):
        modes.add_column(f"mode {k + 1}", justify="right")
    modes.add_row("locked", *(f"{f:.2f}" for f in info["frequencies_motors_locked_hz"]))
    modes.add_row("free", *(f"{f:.2f}" for f in info["frequencies_motors_free_hz"]))
    console.print(modes)
