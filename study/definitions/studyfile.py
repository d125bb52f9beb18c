"""Reading a study file safely: size limit, UTF-8, duplicate keys, alias expansion, finite numbers.

:func:`read_study_data` turns a path into plain YAML data or raises
:class:`StudyFileError` whose message names the file, the place and the fix.
Two limits guard against hostile files before anything is validated (both are
documented in ``docs/limits.md`` and overridable through the environment):

* ``PM3RRR_MAX_STUDY_FILE_BYTES`` (default 1 MB): the size of the file;
* ``PM3RRR_MAX_STUDY_VALUES`` (default 100,000): the number of values after YAML
  aliases are expanded (a 1 KB "alias bomb" expands to billions).
"""

from __future__ import annotations

import math
import os
import re
import reprlib
from pathlib import Path
from typing import Any

import yaml

MAX_STUDY_FILE_BYTES = 1_000_000
MAX_STUDY_VALUES = 100_000
ENV_MAX_BYTES = "PM3RRR_MAX_STUDY_FILE_BYTES"
ENV_MAX_VALUES = "PM3RRR_MAX_STUDY_VALUES"

_SHORT = reprlib.Repr()
_SHORT.maxlevel, _SHORT.maxlist, _SHORT.maxtuple, _SHORT.maxdict = 2, 4, 4, 4
_SHORT.maxstring, _SHORT.maxother = 60, 60


class StudyFileError(ValueError):
    """A study file that cannot be read; the message names the file, the place and the fix."""


def short_repr(value: Any) -> str:
    """A repr of at most about 80 characters, whatever the size or nesting of ``value``."""
    return _SHORT.repr(value)


def limit_from_env(name: str, default: int) -> int:
    """An integer limit from the environment variable ``name`` (default if unset)."""
    text = os.environ.get(name, "").strip()
    if not text:
        return default
    try:
        value = int(float(text))
    except (ValueError, OverflowError):  # "abc", "nan"; "inf" (no integer is infinite)
        raise StudyFileError(
            f"environment variable {name}={text!r} is not a finite number. "
            f"Fix: set it to a whole number (default {default}) or unset it"
        ) from None
    if value <= 0:
        raise StudyFileError(f"environment variable {name}={text!r} must be positive. Fix: unset it or raise it")
    return value


class _StrictLoader(yaml.SafeLoader):
    """SafeLoader that rejects a key given twice in one mapping (merge keys ``<<`` may be overridden)."""


def _construct_mapping(loader: _StrictLoader, node: yaml.MappingNode, deep: bool = False) -> dict:
    seen: dict[Any, yaml.Node] = {}
    for key_node, _ in node.value:
        if key_node.tag == "tag:yaml.org,2002:merge":
            continue
        key = loader.construct_object(key_node, deep=True)
        try:
            first = seen.setdefault(key, key_node)
        except TypeError:  # unhashable key; the base constructor reports it
            continue
        if first is not key_node:
            raise yaml.constructor.ConstructorError(
                "while constructing a mapping",
                node.start_mark,
                f"found the key {short_repr(key)} twice (first on line {first.start_mark.line + 1}); "
                "a repeated key would silently replace the first",
                key_node.start_mark,
            )
    return yaml.SafeLoader.construct_mapping(loader, node, deep)


_StrictLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping)
# YAML 1.1 (PyYAML) reads 1e-6 as the string "1e-6"; YAML 1.2 and every user read a number. Numbers are
# strict (a string is not a number, study/model/record.py), so an exponent without a dot is a float here.
_StrictLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float", re.compile(r"^[-+]?[0-9][0-9_]*[eE][-+]?[0-9]+$"), list("-+0123456789")
)


def _read_text(path: Path) -> str:
    if path.is_dir():
        raise StudyFileError(
            f"{path}: is a folder, not a study file. Fix: give the path of a study YAML, e.g. configs/paper.yaml"
        )
    if path.exists() and not path.is_file():
        raise StudyFileError(
            f"{path}: not a regular file (a device, a pipe or a socket), so not a study file. "
            "Fix: give the path of a study YAML, e.g. configs/paper.yaml"
        )
    if not path.is_file():
        raise StudyFileError(f"{path}: no such file. Fix: give the path of a study YAML, e.g. configs/paper.yaml")
    limit = limit_from_env(ENV_MAX_BYTES, MAX_STUDY_FILE_BYTES)
    try:
        with path.open("rb") as fh:
            data = fh.read(limit + 1)
    except OSError as exc:
        raise StudyFileError(f"{path}: cannot be read ({exc.strerror}). Fix: check the file's permissions") from None
    if len(data) > limit:
        raise StudyFileError(
            f"{path}: larger than the study file limit of {limit} bytes. Fix: a study file is a "
            f"few KB; check the path, or raise the limit with {ENV_MAX_BYTES}=<bytes>"
        )
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise StudyFileError(
            f"{path}: not UTF-8 text (byte 0x{data[exc.start]:02x} at offset {exc.start}). "
            "Fix: save the study file as UTF-8 text"
        ) from None


def _location(path: list) -> str:
    return ".".join(str(p) for p in path) or "(top level)"


def check_values(data: Any, path: Path, max_values: int) -> None:
    """Walk the expanded data: at most ``max_values`` values, every number finite."""
    budget = [max_values]
    stack: list[tuple[list, Any]] = [([], data)]
    while stack:
        where, value = stack.pop()
        budget[0] -= 1
        if budget[0] < 0:
            raise StudyFileError(
                f"{path}: expands to more than {max_values} values (YAML aliases or anchors "
                f"repeated?). Fix: write the study without nested aliases, or raise the limit "
                f"with {ENV_MAX_VALUES}=<count>"
            )
        if isinstance(value, float) and not math.isfinite(value):
            raise StudyFileError(
                f"{path}: {_location(where)}: {value} is not a finite number. Fix: write a finite number"
            )
        if isinstance(value, dict):
            stack.extend((where + [k], v) for k, v in value.items())
        elif isinstance(value, (list, tuple)):
            stack.extend((where + [i], v) for i, v in enumerate(value))


def read_study_data(path: Path | str) -> Any:
    """The YAML data of a study file, checked against the limits above; raises :class:`StudyFileError`."""
    path = Path(path)
    text = _read_text(path)
    try:
        data = yaml.load(text, Loader=_StrictLoader)  # noqa: S506 - a SafeLoader subclass
    except yaml.YAMLError as exc:
        raise StudyFileError(f"{path}: not valid YAML: {exc}. Fix: correct the YAML at the line shown") from None
    except RecursionError:
        raise StudyFileError(f"{path}: nested too deeply. Fix: a study file needs only a few levels") from None
    check_values(data, path, limit_from_env(ENV_MAX_VALUES, MAX_STUDY_VALUES))
    return data
