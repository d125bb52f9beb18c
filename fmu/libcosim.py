"""Run the FMUs in a second importer: DNV's libcosim (``libcosimpy`` from PyPI), fixed-step master.

libcosim does its own initialisation (it reads outputs before it sets inputs, then iterates), holds
every connected signal over a step (zero-order hold) and steps all slaves with one step size.  The
samples are read with a last-value observer after every step, so the table starts at the first
communication point after t = 0.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from pm3rrr.study.control.closedloop import loop_output_ports

from .cosim import PLANT_RECORD, Fmu, pair_columns, to_timeseries

NANO = 1_000_000_000


class LibcosimError(RuntimeError):
    """libcosim refused the system or a step (its log says why)."""


def available() -> bool:
    try:
        import libcosimpy  # noqa: F401
    except ImportError:
        return False
    return True


@dataclass
class LibcosimRun:
    times: np.ndarray
    values: dict[str, pd.DataFrame]  # instance name -> sampled variables (columns: variable names)


def run_system(
    fmus: dict[str, Path],
    connections: list[tuple[str, str, str, str]],
    record: dict[str, list[str]],
    step_s: float,
    t_stop: float,
) -> LibcosimRun:
    """Simulate the FMUs ``fmus`` (instance name -> path) coupled by ``connections`` (from instance,
    output, to instance, input) on [0, t_stop] at ``step_s``; returns the ``record``ed variables."""
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave

    log_output_level(CosimLogLevel.ERROR)
    step_ns = int(round(step_s * NANO))
    execution = CosimExecution.from_step_size(step_size=step_ns)
    refs, index = {}, {}
    for name, path in fmus.items():
        refs[name] = Fmu.open(path).refs
        slave = CosimLocalSlave(fmu_path=str(Path(path).resolve()), instance_name=name)
        index[name] = execution.add_local_slave(local_slave=slave)
        if index[name] < 0:
            raise LibcosimError(f"libcosim could not load {path}")
    for src, out, dst, inp in connections:
        if execution.connect_real_variables(index[src], refs[src][out], index[dst], refs[dst][inp]) < 0:
            raise LibcosimError(f"libcosim could not connect {src}.{out} -> {dst}.{inp}")
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer=observer)
    n = int(round(t_stop / step_s))
    rows: dict[str, list] = {name: [] for name in record}
    times = []
    for k in range(1, n + 1):
        if not execution.step():
            raise LibcosimError(
                f"libcosim: step {k} (t = {(k - 1) * step_s:.6g} s) failed; status {execution.status()}"
            )
        times.append(k * step_s)
        for name, variables in record.items():
            rows[name].append(observer.last_real_values(index[name], [refs[name][v] for v in variables]))
    execution.stop()
    return LibcosimRun(np.array(times), {name: pd.DataFrame(rows[name], columns=record[name]) for name in record})


# --- the project's systems ---------------------------------------------------------------------
def plant_controller(
    plant_path: Path, controller_path: Path, variant: str, step_s: float, t_stop: float
) -> pd.DataFrame:
    """Plant + controller FMUs in libcosim: the study's time-series table (samples after t = 0)."""
    controller = Fmu.open(controller_path)
    link = controller.wiring()
    connections = [("plant", out, "controller", inp) for out, inp in link.sensor_pairs if inp in controller.inputs]
    connections += [("controller", out, "plant", inp) for out, inp in link.torque_pairs]
    run = run_system(
        {"plant": plant_path, "controller": controller_path},
        connections,
        {"plant": PLANT_RECORD, "controller": link.controller_record},
        step_s,
        t_stop,
    )
    raw = pd.concat([run.values["plant"], run.values["controller"]], axis=1)
    raw.columns = pair_columns(link)
    return to_timeseries(raw, run.times, variant)


def closed_loop(path: Path, variant: str, step_s: float, t_stop: float) -> pd.DataFrame:
    """A closed-loop FMU alone in libcosim: the study's time-series table (samples after t = 0)."""
    record = [name for port in loop_output_ports().values() for name in port.signal_names]
    run = run_system({"loop": path}, [], {"loop": record}, step_s, t_stop)
    return to_timeseries(run.values["loop"], run.times, variant)
