"""`pm3rrr codegen`: the firmware module of a board controller (docs/codegen.md).

The module is written by the command, compiled by real compilers with the issue's flags (the
host's gcc, the Cortex-M cross-compiler) and called through ctypes; its ARM Linux build runs under
qemu-user on the readings of a real board run.  A test that needs a tool that is absent here is
skipped, saying which.
"""

from __future__ import annotations

import ctypes
import math
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from pm3rrr.cli.main import app
from pm3rrr.fmu.firmware import emulation, sil
from pm3rrr.fmu.firmware.definition import firmware_definition
from pm3rrr.fmu.firmware.export import WrittenModule, write_firmware
from pm3rrr.fmu.firmware.toolchain import (
    ARM_LINUX_COMPILER,
    CORTEX_M_COMPILER,
    EXACT,
    QEMU_ARM,
    STRICT_WARNINGS,
    compile_object,
    cortex_m_figures,
    link,
    missing_reason,
)
from pm3rrr.fmu.firmware.verify import GENERIC_LIBM
from pm3rrr.study.control.board import board_system
from pm3rrr.study.definitions.study import load_study, load_yaml
from pm3rrr.study.run.batch import compile_study

pytestmark = [
    pytest.mark.gcc,
    pytest.mark.skipif(shutil.which("gcc") is None, reason="needs the system C compiler (gcc)"),
]
STUDY = "configs/digital.yaml"
#: what the module may call: <math.h> only
MATH = {"sin", "cos", "tan", "asin", "acos", "atan", "atan2", "sqrt", "exp", "log", "pow", "floor", "ceil"}
MATH |= {"fabs", "fmin", "fmax", "fmod", "hypot", "sinh", "cosh", "tanh", "copysign", "erf", "log1p", "expm1"}
MATH |= {"sincos"}  # gcc joins sin and cos of one angle into libm's sincos where the libm has it (glibc)
MATH |= {f + "f" for f in MATH}


@pytest.fixture(scope="session")
def digital():
    return load_study(STUDY)


@pytest.fixture(scope="session")
def build_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.getbasetemp() / "firmware-build"


@pytest.fixture(scope="session")
def bs_modules(digital, tmp_path_factory) -> dict[str, WrittenModule]:
    out = tmp_path_factory.mktemp("codegen")
    return {real: write_firmware(digital, ["bs"], out / real, real, STUDY)[0] for real in ("double", "float")}


@pytest.fixture(scope="session")
def bs_library(bs_modules, build_dir) -> dict[str, ctypes.CDLL]:
    """Each bs module as a shared library (the issue's flags), for ctypes."""
    libraries = {}
    for real, module in bs_modules.items():
        flags = (*STRICT_WARNINGS, *EXACT, "-O2", "-fPIC")
        header = tuple(module.folder.glob("*.h"))
        objects = [compile_object("gcc", flags, src, build_dir / f"ctypes-{real}", header) for src in module.sources()]
        for obj in objects:
            assert obj.warnings == "", obj.warnings
        path = link("gcc", ("-shared",), [o.path for o in objects], build_dir / f"ctypes-{real}" / "bs.so")
        libraries[real] = ctypes.CDLL(str(path))
    return libraries


def test_codegen_writes_each_variants_module_and_says_where(tmp_path):
    result = CliRunner().invoke(
        app, ["codegen", STUDY, "--variant", "bs", "--variant", "im_4k", "--out", str(tmp_path)]
    )
    assert result.exit_code == 0, result.output
    for name in ("bs", "im_4k"):
        files = sorted(p.name for p in (tmp_path / name).iterdir())
        assert files == ["README.md", f"{name}_controller.c", f"{name}_controller.h", f"{name}_params.c"]
        assert f"wrote {tmp_path / name}/" in result.output.replace("\n", "")
    readme = (tmp_path / "im_4k" / "README.md").read_text()
    for field in ("`encoder_counts[3]`", "`adc_codes[3]`", "`command[3]`", "`motor_command[3]`", "`gain_c1`"):
        assert field in readme
    assert "| N.m |" in readme and "| 1/m |" in readme  # units of the outputs
    assert not (tmp_path / "sp").exists()


@pytest.mark.parametrize(
    "change, args, message",
    [
        (lambda d: d.pop("implementation"), [], "implementation: section"),
        (lambda d: d["implementation"].update(velocity={"estimate": "ideal"}), [], "velocity.estimate"),
        (lambda d: d["implementation"]["encoder"].pop("counts_per_rev"), [], "encoder.counts_per_rev"),
        (lambda d: [d["implementation"]["gauges"].pop(k) for k in ("adc_bits", "full_scale_per_m")], [], "adc_bits"),
        (lambda d: d["controllers"][2].update(observer=False), ["--variant", "im"], "observer: false"),
        (lambda d: None, ["--variant", "nope"], "--variant 'nope'"),
        (lambda d: None, ["--real", "half"], "--real 'half'"),
    ],
)
def test_a_study_the_firmware_cannot_run_exits_2_naming_the_field_and_writes_nothing(tmp_path, change, args, message):
    data = load_yaml(STUDY)
    change(data)
    study_file = tmp_path / "study.yaml"
    study_file.write_text(yaml.safe_dump(data))
    out = tmp_path / "out"
    result = CliRunner().invoke(app, ["codegen", str(study_file), "--out", str(out), *args])
    assert result.exit_code == 2, result.output
    text = " ".join(result.output.split())
    assert message in text and ("Fix" in text or "use double or float" in text), text
    assert not out.exists()


def test_the_module_compiles_without_a_warning_and_calls_nothing_but_math(bs_modules, build_dir):
    for real, module in bs_modules.items():
        header = tuple(module.folder.glob("*.h"))
        flags = (*STRICT_WARNINGS, *EXACT, "-O2")
        for src in module.sources():
            obj = compile_object("gcc", flags, src, build_dir / f"strict-{real}", header)
            assert obj.warnings == "", obj.warnings
            symbols = subprocess.run(["nm", "-u", str(obj.path)], capture_output=True, text=True, check=True).stdout
            needed = {w for w in symbols.split() if w != "U"} - {"bs_default_params"}
            assert needed <= MATH, needed - MATH
            defined = subprocess.run(["nm", str(obj.path)], capture_output=True, text=True, check=True).stdout
            # no global or static mutable data: code (T/t) and read-only constants (r), no data or bss
            kinds = {line.split()[-2] for line in defined.splitlines() if len(line.split()) == 3}
            assert kinds <= {"T", "t", "r", "R"}, kinds


def _struct(real: str, n: int):
    return ctypes.c_double * n if real == "double" else ctypes.c_float * n


def test_the_default_parameters_are_the_boards_values_bit_for_bit(digital, bs_modules, bs_library):
    bound = board_system(digital, digital.controller("bs"))
    values = dict(zip(bound.system.parameter_names, bound.values))
    for real, module in bs_modules.items():
        defn = module.definition
        params = _struct(real, defn.n_parameters)()
        bs_library[real].bs_default_params(ctypes.byref(params))
        want = np.array([values[s.name] for f in defn.parameters for s in f.signals])
        got = np.array(params[:])
        expected = want if real == "double" else want.astype(np.float32).astype(float)
        np.testing.assert_array_equal(got, expected)


class _Module:
    """A bs module called through ctypes: init, set_params and step on raw readings."""

    def __init__(self, lib, defn):
        self.lib, self.defn = lib, defn
        real = ctypes.c_double if defn.real == "double" else ctypes.c_float
        work = 4096
        self.state = (ctypes.c_byte * (8 * (defn.n_memory + defn.n_parameters + work) + 16))()
        self.params = (real * defn.n_parameters)()
        self.out = (real * defn.n_outputs)()
        self.memory = ctypes.cast(self.state, ctypes.POINTER(real))
        lib.bs_default_params(ctypes.byref(self.params))
        lib.bs_step.restype = ctypes.c_uint32

    def init(self) -> int:
        return self.lib.bs_init(ctypes.byref(self.state), ctypes.byref(self.params))

    def step(self, k: int, counts, codes) -> int:
        record = (ctypes.c_int32 * 7)(k, *counts, *codes)  # uint32 index, then the int32 readings
        return self.lib.bs_step(ctypes.byref(self.state), ctypes.byref(record), ctypes.byref(self.out))

    def value(self, name: str) -> np.ndarray:
        k = self.defn.output_offset(name)
        return np.array(self.out[k : k + 3])


def _offset(defn, name: str) -> int:
    position = [f.name for f in defn.parameters].index(name)
    return sum(f.size for f in defn.parameters[:position])


def test_bad_parameters_are_refused_by_position_and_step_then_commands_zero(bs_modules, bs_library, bs_readings):
    m = _Module(bs_library["double"], bs_modules["double"].definition)
    assert m.init() == 0
    k, counts, codes = bs_readings[0, 0], bs_readings[0, 1:4], bs_readings[0, 4:]
    assert m.step(k, counts, codes) == 0x10  # FIRST, nothing else
    position = [f.name for f in m.defn.parameters].index("board_velocity_estimate")
    m.params[_offset(m.defn, "board_velocity_estimate")] = 0.0  # ideal: not on a firmware
    assert m.init() == position + 1
    m.out[0] = 7.0
    assert m.step(k, counts, codes) == 0x20  # NOT_READY
    assert np.all(m.value("command") == 0.0)


def test_a_non_finite_value_gives_zero_torque_and_a_restart_as_at_the_first_instant(
    bs_modules, bs_library, bs_readings
):
    m = _Module(bs_library["double"], bs_modules["double"].definition)
    m.params[_offset(m.defn, "epsilon_sq_scale")] = 0.0  # inside its bounds, but eps = 0: X_f1 = m / 0
    assert m.init() == 0
    for k in range(3):
        status = m.step(bs_readings[k, 0], bs_readings[k, 1:4], bs_readings[k, 4:])
        assert status == 0x08 | 0x10  # caught, and every instant starts again as a first one
        assert np.all(m.value("command") == 0.0) and np.all(m.value("motor_command") == 0.0)
        assert np.all(np.array(m.memory[: m.defn.n_memory]) == 0.0)


def test_the_module_is_the_boards_controller_on_the_readings_of_a_run(bs_modules, bs_library, bs_readings):
    """The double module's step, instant after instant on a run's readings, against its SX function
    (the board's controller_step) evaluated by CasADi's interpreter: equal to rounding."""
    m = _Module(bs_library["double"], bs_modules["double"].definition)
    assert m.init() == 0
    fn, p = m.defn.function, m.defn.parameter_vector()
    memory = np.zeros(m.defn.n_memory)
    for k, *readings in bs_readings[:60]:
        m.step(k, readings[:3], readings[3:])
        want_memory, want_y = (np.array(v).ravel() for v in fn(k, readings[:3], readings[3:], memory, p))
        np.testing.assert_allclose(np.array(m.out[:]), want_y, rtol=1e-13, atol=1e-13 * np.abs(want_y).max())
        np.testing.assert_allclose(np.array(m.memory[: m.defn.n_memory]), want_memory, rtol=1e-13, atol=1e-15)
        memory = want_memory


@pytest.mark.slow
@pytest.mark.skipif(bool(missing_reason(CORTEX_M_COMPILER)), reason=missing_reason(CORTEX_M_COMPILER) or "")
def test_the_cortex_m_build_has_no_static_data_a_bounded_stack_and_no_warning(bs_modules, build_dir):
    for real, module in bs_modules.items():
        fig = cortex_m_figures("bs", real, module.sources(), build_dir / "cortex-m", module.state_bytes())
        assert fig.warnings == "" and fig.unbounded == []
        assert fig.data_bytes == 0 and fig.bss_bytes == 0  # nothing static: the caller's state only
        assert set(fig.undefined) <= MATH, fig.undefined
        assert 20_000 < fig.text_bytes < 200_000
        # the deepest path goes through step (with the law inlined or not) to a chunk of the law
        chunks = max(v for k, v in fig.frames.items() if k.startswith("bs_law_chunk"))
        assert fig.stack_bytes >= fig.frames["bs_step"] + fig.frames.get("bs_law", 0) + chunks
        assert fig.stack_bytes < 4096


@pytest.fixture(scope="session")
def bs_readings(digital, bs_modules):
    """The readings of the engine's bs board run at every instant (the recorded sequence)."""
    compile_study(digital, ["bs"])
    run = sil.engine_run(digital, digital.controller("bs"))
    return emulation.recorded_inputs(run.frame, digital, bs_modules["double"].definition)


def test_the_recorded_sequence_holds_every_instant_of_the_run(digital, bs_readings):
    board = digital.implementation
    assert len(bs_readings) == board.samples_in(digital.simulation.t_stop_s)
    np.testing.assert_array_equal(bs_readings[:, 0], np.arange(len(bs_readings)))
    assert np.all(np.abs(bs_readings[:, 4:]) < 2**23)  # 24-bit codes


ARM = missing_reason(ARM_LINUX_COMPILER, QEMU_ARM)


@pytest.mark.slow
@pytest.mark.skipif(bool(ARM), reason=ARM or "")
def test_the_arm_build_under_qemu_gives_the_host_builds_outputs_to_the_last_bit(bs_modules, bs_readings, build_dir):
    for real, module in bs_modules.items():
        arm = emulation.run_sequence(module, bs_readings, build_dir / "emulation", "arm")
        host = emulation.run_sequence(module, bs_readings, build_dir / "emulation", "host", env=GENERIC_LIBM)
        differ, largest = emulation.bit_differences(arm, host)
        assert differ == 0, (real, differ, largest)
        assert np.all(np.isfinite(arm.outputs)) and np.all(arm.status & np.uint32(0xFFFFFFE8) == 0)
        if real == "double":  # glibc's default FMA variants of sin, cos, ... differ from ARM's in the last bits
            default = emulation.run_sequence(module, bs_readings, build_dir / "emulation", "host")
            assert emulation.bit_differences(arm, default)[1] < 1e-11


def test_the_float_module_is_single_precision_throughout(digital, bs_modules):
    text = (bs_modules["float"].folder / "bs_controller.c").read_text()
    assert "typedef float bs_real;" in (bs_modules["float"].folder / "bs_controller.h").read_text()
    law = text[text.index("bs_law_chunk0(const bs_real** arg, bs_real** res, bs_real* w) {") :]
    assert "sin(" not in law and "sqrt(" not in law and "sinf(" in law and "sqrtf(" in law
    defn = firmware_definition(digital, digital.controller("bs"), "float")
    assert math.isclose(float(np.float32(defn.parameter_vector()[0])), defn.parameter_vector()[0], rel_tol=1e-7)
