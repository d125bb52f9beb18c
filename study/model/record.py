"""Strict numbers in study files: the one rule every typed section of a study follows.

pydantic's lax mode reads a YAML ``true`` as 1, the string ``"nan"`` as NaN and ``"1e9"`` as a
number.  A study file is a contract, so :class:`StudyRecord`, the base of every typed record of a
study (plant, trajectory, simulation, limits, controllers and gains, implementation, sweep, tune),
checks each given field whose type admits a number before pydantic converts anything:

* a boolean is not a number (``sample_rate_hz: true`` is refused, not a 1 Hz board);
* a string is not a number (``"0.5"`` is refused with the fix "write it without quotes");
* a number is finite (``"nan"``, ``"inf"`` and a NaN or infinity from code are refused as
  non-finite, whatever their spelling);
* and the other way round, a number or a string is not a boolean (``observer: 1``).

The check walks tuples, lists and mappings of numbers (``start: [0.1, true, 0]``,
``objectives: [{metric: "nan"}]``); nested records check themselves.  A field whose type admits a
string as well (a name, ``kind: im``) is left to pydantic.
"""

from __future__ import annotations

import math
import types
import typing
from typing import Any

from pydantic import BaseModel, ConfigDict, model_validator
from pydantic_core import PydanticCustomError

#: the pydantic error type of this rule (its context names the field inside the record)
STRICT_NUMBER = "strict_number"
#: the spellings of NaN and infinity a float parser accepts (``float("nan")``, YAML's ``.nan``)
_NON_FINITE = {"nan", "inf", "infinity", ".nan", ".inf"}


def _leaves(annotation: Any) -> list[Any]:
    """The alternatives of ``annotation``: unions flattened, ``Annotated`` metadata dropped."""
    origin = typing.get_origin(annotation)
    if origin is typing.Annotated:
        return _leaves(typing.get_args(annotation)[0])
    if origin in (typing.Union, types.UnionType):
        return [leaf for arg in typing.get_args(annotation) for leaf in _leaves(arg)]
    return [annotation]


def _kinds(annotation: Any) -> set[str]:
    """What ``annotation`` admits at its top level: number, bool, str, other."""
    kinds: set[str] = set()
    for leaf in _leaves(annotation):
        if typing.get_origin(leaf) is typing.Literal:
            for value in typing.get_args(leaf):
                kinds.add("bool" if isinstance(value, bool) else "str" if isinstance(value, str) else "number")
        elif leaf is bool:
            kinds.add("bool")
        elif leaf in (int, float):
            kinds.add("number")
        elif leaf is str or leaf is Any:
            kinds.update(("str", "bool"))
        else:
            kinds.add("other")
    return kinds


def _items(annotation: Any, value: Any) -> list[tuple[Any, Any, Any]]:
    """(key, item annotation, item) for each entry of a tuple, list or mapping ``value`` that
    ``annotation`` types, so the rule reaches numbers inside containers."""
    out: list[tuple[Any, Any, Any]] = []
    for leaf in _leaves(annotation):
        origin, args = typing.get_origin(leaf), typing.get_args(leaf)
        if isinstance(value, (list, tuple)) and origin in (tuple, list) and args:
            if origin is tuple and not (len(args) == 2 and args[1] is Ellipsis):
                out += [(i, args[i], item) for i, item in enumerate(value) if i < len(args)]
            else:
                out += [(i, args[0], item) for i, item in enumerate(value)]
            return out
        if isinstance(value, dict) and origin is dict and len(args) == 2:
            return [(key, args[1], item) for key, item in value.items()]
    return out


def number_problem(annotation: Any, value: Any) -> tuple[list, str, str] | None:
    """Why ``value`` is not acceptable where ``annotation`` expects a number, as (place inside the
    value, problem, fix), or None."""
    kinds = _kinds(annotation)
    if "number" in kinds:
        if isinstance(value, bool) and "bool" not in kinds:
            word = "true" if value else "false"
            return [], f"{word} is a boolean, not a number", "write a number (a boolean is not 1 or 0 here)"
        if isinstance(value, str) and "str" not in kinds:
            if value.strip().lower().lstrip("+-") in _NON_FINITE:
                return [], f"{value!r} is not a finite number", "write a finite number"
            return [], f"{value!r} is a string, not a number", "write the number without quotes"
        if isinstance(value, float) and not math.isfinite(value):
            return [], f"{value} is not a finite number", "write a finite number"
    elif "bool" in kinds and not kinds & {"str", "other"} and not isinstance(value, bool):
        if isinstance(value, (int, float, str)):  # lax mode would read 1, 0.0, "yes" as booleans
            return [], f"{value!r} is not a boolean", "write true or false"
    for key, item_annotation, item in _items(annotation, value):
        problem = number_problem(item_annotation, item)
        if problem:
            return [key, *problem[0]], problem[1], problem[2]
    return None


class StudyRecord(BaseModel):
    """A typed record of a study file: unknown keys refused, numbers strict (see the module)."""

    model_config = ConfigDict(extra="forbid")

    @model_validator(mode="before")
    @classmethod
    def _strict_numbers(cls, data: Any) -> Any:
        if not isinstance(data, dict):
            return data
        for name, field in cls.model_fields.items():
            if name not in data:
                continue
            problem = number_problem(field.annotation, data[name])
            if problem:
                place, what, fix = problem
                where = ".".join(str(p) for p in (name, *place))
                # the loader prefixes the record's place to ``field`` (study.py: _format_error)
                raise PydanticCustomError(
                    STRICT_NUMBER, "{problem}. Fix: {fix}", {"field": where, "problem": what, "fix": fix}
                )
        return data
