"""The JSON Schema of a study file (`pm3rrr schema`, configs/study.schema.json), made from the typed
study definitions (:mod:`.study`) so the loader and the schema cannot drift apart."""

from __future__ import annotations

from .study import FAST_ONLY_GAINS, FAST_ONLY_SETTINGS, PLANT_FIELDS, PLANT_RECORDS, Study

SCHEMA_DIALECT = "https://json-schema.org/draft/2020-12/schema"
SCHEMA_ID = "urn:pm3rrr:study-schema"
_SIGNS = {"enum": [-1, 1]}


def _plant_property(prop: dict, name: str) -> dict:
    """A plant parameter: a plain value or its bounded record (value, source, note)."""
    described = {k: prop.pop(k) for k in ("title", "description", "default") if k in prop}
    return {"anyOf": [prop, {"$ref": f"#/$defs/{name}_record"}], **described}


def _kind_rules() -> dict:
    """JSON Schema form of :meth:`ControllerSpec._settings_apply_to_kind`."""
    return {
        "if": {"properties": {"kind": {"const": "bs"}}, "required": ["kind"]},
        "then": {
            "properties": {
                **{s: False for s in FAST_ONLY_SETTINGS},
                "gains": {"properties": {g: False for g in FAST_ONLY_GAINS}},
            }
        },
    }


def study_json_schema() -> dict:
    """JSON Schema (2020-12) of a study file, for editors and validators.

    It rejects what the loader rejects field by field: types, shapes, bounds and
    unknown keys, also inside ``{value, source, note}`` records and ``model_mismatch``,
    and the fast-control settings on ``kind: bs``. Rules between fields (t_stop_s
    covers the move, the output step divides it, the limits, reachable poses,
    known comparison names) and finite numbers are checked by the loader only.
    """
    schema = Study.model_json_schema()
    defs = schema["$defs"]
    for name, record in PLANT_RECORDS.items():
        defs[f"{name}_record"] = record.model_json_schema()
    defs["working_mode_record"]["properties"]["value"]["prefixItems"] = [_SIGNS] * 3
    props = defs["PlantParameters"]["properties"]
    props["working_mode"]["prefixItems"] = [_SIGNS] * 3
    for name in PLANT_FIELDS:
        props[name] = _plant_property(props[name], name)
    mismatch = defs["PlantMismatch"]["properties"]["working_mode"]["anyOf"][0]
    mismatch["prefixItems"] = [_SIGNS] * 3
    defs["ControllerSpec"]["allOf"] = [_kind_rules()]
    return {"$schema": SCHEMA_DIALECT, "$id": SCHEMA_ID, **schema}
