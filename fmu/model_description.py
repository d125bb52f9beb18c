"""modelDescription.xml, sources/buildDescription.xml and sources/CMakeLists.txt of an FMU.

Variables are written in value-reference order, so the 1-based ModelStructure index of value
reference ``vr`` is ``vr + 1``.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET

import casadi as ca

from pm3rrr.study.systems.units import RATE_OF, UNITS, check_unit

from .definition import FmuDefinition, Variable
from .structure import dependencies, provides_directional_derivative

LOG_CATEGORIES = {
    "logStatusError": "errors (always reported)",
    "logAll": "instantiation and other information",
    "logSubsteps": "every internal Radau IIA sub-step of Co-Simulation (only when named: many lines)",
}


def _fmt(value: float) -> str:
    return repr(float(value))


def unit_attribute(unit: str) -> str:
    """The unit written for a variable: every variable has one, ``1`` where dimensionless."""
    return check_unit(unit or "1")


def _real(parent: ET.Element, unit: str = "", **attrs: str) -> ET.Element:
    return ET.SubElement(parent, "Real", {"unit": unit_attribute(unit), **attrs})


def _scalar(parent: ET.Element, var: Variable, vr: int, **attrs: str) -> ET.Element:
    return ET.SubElement(
        parent, "ScalarVariable", {"name": var.name, "valueReference": str(vr), "description": var.description, **attrs}
    )


def _bounds(var: Variable) -> dict[str, str]:
    out = {}
    if var.minimum > -float("inf"):
        out["min"] = _fmt(var.minimum)
    if var.maximum < float("inf"):
        out["max"] = _fmt(var.maximum)
    return out


def _used_units(defn: FmuDefinition) -> list[str]:
    units = {
        unit_attribute(v.unit) for v in defn.all_parameters() + defn.inputs + defn.outputs + defn.states + defn.memory
    }
    units |= {RATE_OF[unit_attribute(v.unit)] for v in defn.states}
    return sorted(units)


def _interface(root: ET.Element, tag: str, defn: FmuDefinition, sources: list[str], **attrs: str) -> None:
    common = {
        "modelIdentifier": defn.identifier,
        "canGetAndSetFMUstate": "true",
        "canSerializeFMUstate": "true",
        "canNotUseMemoryManagementFunctions": "false",
        "canBeInstantiatedOnlyOncePerProcess": "false",
        "providesDirectionalDerivative": str(provides_directional_derivative(defn)).lower(),
        "needsExecutionTool": "false",
    }
    element = ET.SubElement(root, tag, {**common, **attrs})
    files = ET.SubElement(element, "SourceFiles")
    for name in sources:
        ET.SubElement(files, "File", {"name": name})


def _unknown(parent: ET.Element, index: int, depends_on: list[int], kinds: list[str] | None = None) -> None:
    """An Unknown with its dependencies (an empty list: it depends on none of the knowns) and, if
    given, their kinds (``dependenciesKind``)."""
    attrs = {"index": str(index), "dependencies": " ".join(str(i) for i in depends_on)}
    if kinds is not None:
        attrs["dependenciesKind"] = " ".join(kinds)
    ET.SubElement(parent, "Unknown", attrs)


def model_description(defn: FmuDefinition, guid: str, sources: list[str]) -> str:
    """The modelDescription.xml text."""
    lay = defn.layout()
    root = ET.Element(
        "fmiModelDescription",
        {
            "fmiVersion": "2.0",
            "modelName": defn.model_name,
            "guid": guid,
            "description": defn.description,
            "generationTool": f"pm3rrr (CasADi {ca.__version__} code generation)",
            "variableNamingConvention": "structured",
            "numberOfEventIndicators": "0",
        },
    )
    _interface(root, "ModelExchange", defn, sources, completedIntegratorStepNotNeeded="false")
    _interface(
        root,
        "CoSimulation",
        defn,
        sources,
        canHandleVariableCommunicationStepSize="true",
        canInterpolateInputs="true",
        maxOutputDerivativeOrder=str(int(defn.has_output_derivatives)),
        canRunAsynchronuously="false",
    )
    units = ET.SubElement(root, "UnitDefinitions")
    for name in _used_units(defn):
        base, factor = UNITS[name]
        unit = ET.SubElement(units, "Unit", {"name": name})
        attrs = {k: str(v) for k, v in base.items()}
        if factor != 1.0:
            attrs["factor"] = _fmt(factor)
        ET.SubElement(unit, "BaseUnit", attrs)
    logs = ET.SubElement(root, "LogCategories")
    for name, text in LOG_CATEGORIES.items():
        ET.SubElement(logs, "Category", {"name": name, "description": text})
    ET.SubElement(
        root,
        "DefaultExperiment",
        {
            "startTime": "0.0",
            "stopTime": _fmt(defn.stop_time_s),
            "tolerance": _fmt(defn.tolerance),
            "stepSize": _fmt(defn.step_size_s),
        },
    )
    variables = ET.SubElement(root, "ModelVariables")
    for k, var in enumerate(defn.all_parameters()):
        el = _scalar(
            variables,
            var,
            lay["parameters"] + k,
            causality="parameter",
            variability="tunable" if var.tunable else "fixed",
            initial="exact",
        )
        _real(el, var.unit, start=_fmt(var.start if var.start is not None else 0.0), **_bounds(var))
    for k, var in enumerate(defn.inputs):
        _real(
            _scalar(variables, var, lay["inputs"] + k, causality="input", variability="continuous"),
            var.unit,
            start=_fmt(var.start or 0.0),
        )
    for k, var in enumerate(defn.outputs):
        _real(
            _scalar(
                variables, var, lay["outputs"] + k, causality="output", variability="continuous", initial="calculated"
            ),
            var.unit,
        )
    for k, var in enumerate(defn.states):
        _real(
            _scalar(
                variables, var, lay["states"] + k, causality="local", variability="continuous", initial="calculated"
            ),
            var.unit,
            nominal=_fmt(var.nominal),
        )
    for k, var in enumerate(defn.states):
        der = Variable(f"der({var.name})", f"time derivative of {var.name}")
        _real(
            _scalar(
                variables,
                der,
                lay["derivatives"] + k,
                causality="local",
                variability="continuous",
                initial="calculated",
            ),
            RATE_OF[unit_attribute(var.unit)],
            derivative=str(lay["states"] + k + 1),
        )
    for k, var in enumerate(defn.memory):
        _real(
            _scalar(variables, var, lay["memory"] + k, causality="local", variability="discrete", initial="calculated"),
            var.unit,
        )
    deps = dependencies(defn)
    structure = ET.SubElement(root, "ModelStructure")
    outputs = ET.SubElement(structure, "Outputs")
    for k in range(len(defn.outputs)):
        _unknown(outputs, lay["outputs"] + k + 1, deps.outputs[k], deps.output_kinds[k] if deps.output_kinds else None)
    if defn.states:  # (a board has none: the schema wants no empty element)
        derivatives = ET.SubElement(structure, "Derivatives")
        for k in range(len(defn.states)):
            _unknown(derivatives, lay["derivatives"] + k + 1, deps.derivatives[k])
    initial = ET.SubElement(structure, "InitialUnknowns")
    for index in sorted(deps.initial):
        _unknown(initial, index, deps.initial[index])
    ET.indent(root)
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


def build_description(defn: FmuDefinition, sources: list[str]) -> str:
    """sources/buildDescription.xml (FMI 2.0.4 / 3.0 schema, as read by fmpy and other importers)."""
    root = ET.Element("fmiBuildDescription", {"fmiVersion": "3.0"})
    config = ET.SubElement(root, "BuildConfiguration", {"modelIdentifier": defn.identifier})
    files = ET.SubElement(config, "SourceFileSet", {"language": "C99"})
    for name in sources:
        ET.SubElement(files, "SourceFile", {"name": name})
    ET.SubElement(config, "Library", {"name": "m", "external": "true", "description": "C math library"})
    ET.indent(root)
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


def cmake_lists(defn: FmuDefinition, sources: list[str]) -> str:
    """sources/CMakeLists.txt: builds <id> as a shared library into ../binaries/<platform>/."""
    files = " ".join(sources)
    return f"""# Builds the FMU binary from these sources on any platform:
#   cmake -S sources -B build && cmake --build build --config Release
# (run in the unzipped FMU; the library lands in binaries/<platform>/)
cmake_minimum_required(VERSION 3.10)
project({defn.identifier} C)
set(CMAKE_C_STANDARD 99)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()
if(WIN32)
  set(FMI_PLATFORM win)
elseif(APPLE)
  set(FMI_PLATFORM darwin)
else()
  set(FMI_PLATFORM linux)
endif()
if(CMAKE_SIZEOF_VOID_P EQUAL 8)
  set(FMI_PLATFORM ${{FMI_PLATFORM}}64)
else()
  set(FMI_PLATFORM ${{FMI_PLATFORM}}32)
endif()
add_library({defn.identifier} SHARED {files})
target_include_directories({defn.identifier} PRIVATE ${{CMAKE_CURRENT_SOURCE_DIR}})
set_target_properties({defn.identifier} PROPERTIES PREFIX "" C_VISIBILITY_PRESET hidden)
# only the FMI functions are exported: the model code's export macro stays empty (on Windows the FMI
# headers mark the FMI functions __declspec(dllexport), so the linker exports nothing else)
target_compile_definitions({defn.identifier} PRIVATE PM3RRR_EXPORT=)
if(MINGW)
  target_compile_definitions({defn.identifier} PRIVATE __USE_MINGW_ANSI_STDIO=1)
endif()
if(NOT WIN32)
  target_link_libraries({defn.identifier} m)
endif()
set(OUT ${{CMAKE_CURRENT_SOURCE_DIR}}/../binaries/${{FMI_PLATFORM}})
set_target_properties({defn.identifier} PROPERTIES LIBRARY_OUTPUT_DIRECTORY ${{OUT}} RUNTIME_OUTPUT_DIRECTORY ${{OUT}})
foreach(CONFIG_TYPE ${{CMAKE_CONFIGURATION_TYPES}})
  string(TOUPPER ${{CONFIG_TYPE}} C)
  set_target_properties({defn.identifier} PROPERTIES LIBRARY_OUTPUT_DIRECTORY_${{C}} ${{OUT}}
    RUNTIME_OUTPUT_DIRECTORY_${{C}} ${{OUT}})
endforeach()
"""
