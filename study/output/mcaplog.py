"""MCAP logs of one run in Foxglove's conventions (JSON messages with a JSON Schema, ns log times).

Channels: one per signal group of :data:`~pm3rrr.study.run.columns.GROUPS` (topic
``/<group>``), and ``/mechanism``, a ``foxglove.SceneUpdate`` that draws the
bent active links, the passive links and the platform so the 3D panel animates
the manipulator.  Each log has a Metadata record (study, version, variant), and
:func:`foxglove_layout` is the layout shipped beside the logs.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import orjson
import pandas as pd

from pm3rrr.study.model.parameters import DerivedPlant
from pm3rrr.study.run import columns as C

_TIME = {
    "type": "object",
    "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
    "required": ["sec", "nsec"],
}
_VEC3 = {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}, "required": list("xyz")}
_QUAT = {"type": "object", "properties": {k: {"type": "number"} for k in "xyzw"}, "required": list("xyzw")}
_COLOR = {"type": "object", "properties": {k: {"type": "number"} for k in "rgba"}, "required": list("rgba")}
_POSE = {
    "type": "object",
    "properties": {"position": _VEC3, "orientation": _QUAT},
    "required": ["position", "orientation"],
}

#: primitive lists of a foxglove.SceneEntity that we leave empty (Foxglove's schema requires them all)
_EMPTY_PRIMITIVES = ("arrows", "cubes", "cylinders", "triangles", "texts", "models")
_LIST = {"type": "array"}

#: foxglove.SceneUpdate: every field of Foxglove's schema is present and required (as in Foxglove's own
#: JSON schemas); the primitives we draw (lines, spheres) are spelled out, the others are empty lists
SCENE_UPDATE_SCHEMA = {
    "title": "foxglove.SceneUpdate",
    "type": "object",
    "properties": {
        "deletions": {"type": "array"},
        "entities": {
            "type": "array",
            "items": {
                "type": "object",
                "properties": {
                    "timestamp": _TIME,
                    "frame_id": {"type": "string"},
                    "id": {"type": "string"},
                    "lifetime": {
                        "type": "object",
                        "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
                    },
                    "frame_locked": {"type": "boolean"},
                    "metadata": {
                        "type": "array",
                        "items": {
                            "type": "object",
                            "properties": {"key": {"type": "string"}, "value": {"type": "string"}},
                            "required": ["key", "value"],
                        },
                    },
                    **{name: _LIST for name in _EMPTY_PRIMITIVES},
                    "lines": {
                        "type": "array",
                        "items": {
                            "type": "object",
                            "properties": {
                                "type": {"type": "integer", "enum": [0, 1, 2]},
                                "pose": _POSE,
                                "thickness": {"type": "number"},
                                "scale_invariant": {"type": "boolean"},
                                "points": {"type": "array", "items": _VEC3},
                                "color": _COLOR,
                                "colors": {"type": "array"},
                                "indices": {"type": "array"},
                            },
                            "required": ["type", "pose", "thickness", "scale_invariant", "points", "color"],
                        },
                    },
                    "spheres": {
                        "type": "array",
                        "items": {
                            "type": "object",
                            "properties": {"pose": _POSE, "size": _VEC3, "color": _COLOR},
                            "required": ["pose", "size", "color"],
                        },
                    },
                },
                "required": [
                    "timestamp",
                    "frame_id",
                    "id",
                    "lifetime",
                    "frame_locked",
                    "metadata",
                    "arrows",
                    "cubes",
                    "spheres",
                    "cylinders",
                    "lines",
                    "triangles",
                    "texts",
                    "models",
                ],
            },
        },
    },
    "required": ["deletions", "entities"],
}


def group_schema(group: str) -> dict:
    cols = {**C.GROUPS, C.BOARD_GROUP: C.BOARD_COLUMNS}[group]
    props = {"timestamp": _TIME, "variant": {"type": "string"}}
    props.update({c: {"type": ["number", "null"], "description": f"unit: {C.unit_of(c)}"} for c in cols})
    return {
        "title": f"pm3rrr.{group}",
        "type": "object",
        "properties": props,
        "required": ["timestamp", "variant", *cols],
        "additionalProperties": False,
    }


#: points drawn along each bent active link
LINK_POINTS = 12
_IDENTITY = {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}
_LINK_COLOR = {"r": 0.85, "g": 0.33, "b": 0.1, "a": 1.0}
_PASSIVE_COLOR = {"r": 0.3, "g": 0.3, "b": 0.3, "a": 1.0}
_PLATFORM_COLOR = {"r": 0.1, "g": 0.4, "b": 0.8, "a": 1.0}
_REF_SIZE = {"x": 0.006, "y": 0.006, "z": 0.006}
_REF_COLOR = {"r": 0.1, "g": 0.7, "b": 0.2, "a": 0.8}
_NO_LIFETIME = {"sec": 0, "nsec": 0}
_EMPTY: dict[str, list] = {name: [] for name in _EMPTY_PRIMITIVES}


def stamps(t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Foxglove times of times ``t_s`` [s], rounded to the nanosecond: (sec, nsec), int64 arrays."""
    return np.divmod(np.rint(np.asarray(t_s, float) * 1e9).astype(np.int64), 1_000_000_000)


# --- messages encoded whole columns at a time ------------------------------------------------------------
# A message is described once, as the dict it is (:func:`_group_message`, :func:`_scene_message`); built
# with a numbered slot in the place of each value and encoded by orjson, it gives the message's JSON cut
# at its slots.  The values' texts come from one orjson call per column block (orjson writes a float the
# same way inside a list as inside an object: shortest round trip, NaN and inf as null), and the messages
# are the pieces with each row's texts between them: the bytes orjson writes for each message's dict.
_SLOT = re.compile(rb'"@(\d+)@"')


def _slot(k: int) -> str:
    return f"@{k}@"


def _template(message: dict) -> tuple[list[bytes], list[int]]:
    """The JSON of ``message`` (values :func:`_slot` k) cut at its slots: (pieces, the slot of each cut)."""
    parts = _SLOT.split(orjson.dumps(message))
    return parts[0::2], [int(k) for k in parts[1::2]]


def _texts(values) -> list[bytes]:
    """Each value's JSON text as orjson writes it in a message."""
    flat = orjson.dumps(list(values))
    return flat[1:-1].split(b",") if len(flat) > 2 else []


def _fill(pieces: list[bytes], slots: list[int], columns: list[list[bytes]]) -> list[bytes]:
    """One message per row: the pieces with the row's texts (``columns[k]``: slot k's texts, one per
    row) in their slots, by one bytes formatting per message."""
    template = b"%b".join(piece.replace(b"%", b"%%") for piece in pieces)
    return [template % row for row in zip(*(columns[k] for k in slots))]


def _text_columns(columns: list) -> list[list[bytes]]:
    """Each column's values as JSON texts (numbers; a column of bytes is taken as encoded)."""
    return [column if column and isinstance(column[0], bytes) else _texts(column) for column in columns]


def _group_message(stamp: dict, variant: str, cols: list[str], values: list) -> dict:
    """One sample of a signal group: its time, the variant and each column's value."""
    return {"timestamp": stamp, "variant": variant, **dict(zip(cols, values))}


def group_messages(frame: pd.DataFrame, variant: str, times: tuple[np.ndarray, np.ndarray]) -> dict[str, list[bytes]]:
    """Group -> its JSON messages, one per row of ``frame`` (a time series); NaN and inf become null
    (orjson's rule, which the schemas' ``["number", "null"]`` allows)."""
    sec, nsec = (t.tolist() for t in times)
    out = {}
    for group, cols in C.groups_of(frame.columns).items():
        stamp = {"sec": _slot(0), "nsec": _slot(1)}
        pieces, slots = _template(_group_message(stamp, variant, cols, [_slot(k + 2) for k in range(len(cols))]))
        values = frame[cols].to_numpy(dtype=float)  # plain floats: orjson's fast path
        out[group] = _fill(pieces, slots, _text_columns([sec, nsec, *values.T.tolist()]))
    return out


def _rotate(cos: np.ndarray, sin: np.ndarray, x, y) -> tuple[np.ndarray, np.ndarray]:
    """(x, y) turned by the angles whose cosines and sines are given (broadcasting)."""
    return cos * x - sin * y, sin * x + cos * y


def mechanism_geometry(d: DerivedPlant, frame: pd.DataFrame) -> dict[str, np.ndarray]:
    """The drawn manipulator at every row of ``frame`` [m]: ``links`` (n, 3, LINK_POINTS, 2), the bent
    active links from base to elbow; ``joints`` (n, 3, 2), the platform joints; ``ref`` (n, 2)."""
    x, y, phi = (frame[c].to_numpy(float)[:, None] for c in C.pose_columns("pose"))
    plat = np.asarray(d.platform_joints_m, float)
    jx, jy = _rotate(np.cos(phi), np.sin(phi), plat[None, :, 0], plat[None, :, 1])
    s = np.linspace(0.0, d.l1_m, LINK_POINTS)
    psi = s**2 * (3 * d.l1_m - s) / (6 * d.l1_m)  # the assumed mode shape, root curvature 1
    th = frame[[f"theta{i}_rad" for i in C.LEGS]].to_numpy(float)[:, :, None]
    w = psi * frame[[f"curvature{i}_per_m" for i in C.LEGS]].to_numpy(float)[:, :, None]
    lx, ly = _rotate(np.cos(th), np.sin(th), s, w)
    base = np.asarray(d.base_joints_m, float)
    return {
        "links": np.stack([base[None, :, None, 0] + lx, base[None, :, None, 1] + ly], axis=-1),
        "joints": np.stack([x + jx, y + jy], axis=-1),
        "ref": frame[C.pose_columns("ref")[:2]].to_numpy(float),
    }


def _points(xy: list) -> list[dict]:
    return [{"x": px, "y": py, "z": 0.0} for px, py in xy]


def _line(points: list, color: dict, thickness: float = 0.004) -> dict:
    return {
        "type": 0,
        "pose": _IDENTITY,
        "thickness": thickness,
        "scale_invariant": False,
        "points": _points(points),
        "color": color,
        "colors": [],
        "indices": [],
    }


def _scene_message(stamp: dict, t_text, links: list, joints: list, ref: list) -> dict:
    """One foxglove.SceneUpdate: the bent active links (3 x LINK_POINTS points), the passive links from
    each elbow to its platform joint, the platform's triangle and the reference point [m]."""
    lines = []
    for shape, joint in zip(links, joints):
        lines.append(_line(shape, _LINK_COLOR, 0.006))
        lines.append(_line([shape[-1], joint], _PASSIVE_COLOR))
    lines.append(_line(joints + joints[:1], _PLATFORM_COLOR, 0.005))
    sphere = {
        "pose": {"position": {"x": ref[0], "y": ref[1], "z": 0.0}, "orientation": _IDENTITY["orientation"]},
        "size": _REF_SIZE,
        "color": _REF_COLOR,
    }
    entity = {
        "timestamp": stamp,
        "frame_id": "world",
        "id": "mechanism",
        "lifetime": _NO_LIFETIME,
        "frame_locked": False,
        "metadata": [{"key": "t_s", "value": t_text}],
        "lines": lines,
        "spheres": [sphere],
        **_EMPTY,
    }
    return {"deletions": [], "entities": [entity]}


def scene_messages(d: DerivedPlant, frame: pd.DataFrame, times: tuple[np.ndarray, np.ndarray]) -> list[bytes]:
    """One foxglove.SceneUpdate (JSON) per row of ``frame`` drawing the manipulator (units: m)."""
    geometry = mechanism_geometry(d, frame)
    n = len(frame)
    numbers = np.concatenate(
        [geometry["links"].reshape(n, -1), geometry["joints"].reshape(n, -1), geometry["ref"].reshape(n, -1)], axis=1
    )
    k = iter(range(3 + numbers.shape[1]))
    stamp, t_text = {"sec": _slot(next(k)), "nsec": _slot(next(k))}, _slot(next(k))
    links = [[[_slot(next(k)), _slot(next(k))] for _ in range(LINK_POINTS)] for _ in C.LEGS]
    joints = [[_slot(next(k)), _slot(next(k))] for _ in C.LEGS]
    ref = [_slot(next(k)), _slot(next(k))]
    pieces, slots = _template(_scene_message(stamp, t_text, links, joints, ref))
    labels = [orjson.dumps(f"{t:.6f}") for t in frame["t_s"].tolist()]
    return _fill(pieces, slots, _text_columns([times[0].tolist(), times[1].tolist(), labels, *numbers.T.tolist()]))


#: the Metadata record of every log (Foxglove's metadata panel shows it)
METADATA_NAME = "pm3rrr"
#: the layout shipped beside the logs: File > Import layout in Foxglove, then open a .mcap
LAYOUT_FILE = "foxglove_layout.json"


def foxglove_layout() -> dict:
    """A Foxglove layout: the 3D panel on ``/mechanism`` (frame ``world``, seen from above) beside
    two plots, the elastic displacement and the tracking error (x, y [m]; phi [rad])."""

    def plot(title: str, group: str, prefix: str) -> dict:
        return {
            "title": title,
            "paths": [
                {"value": f"/{group}.{c}", "enabled": True, "timestampMethod": "receiveTime", "label": c}
                for c in C.pose_columns(prefix)
            ],
            "showXAxisLabels": True,
            "showYAxisLabels": True,
            "showLegend": True,
            "legendDisplay": "floating",
            "isSynced": True,
            "xAxisVal": "timestamp",
            "sidebarDimension": 240,
        }

    return {
        "configById": {
            "3D!mechanism": {
                "cameraState": {
                    "distance": 0.8,
                    "perspective": False,
                    "phi": 0,
                    "thetaOffset": 0,
                    "target": [0.1875, 0.108, 0],
                    "targetOffset": [0, 0, 0],
                    "targetOrientation": [0, 0, 0, 1],
                    "fovy": 45,
                    "near": 0.01,
                    "far": 100,
                },
                "followMode": "follow-none",
                "followTf": "world",
                "scene": {},
                "transforms": {},
                "topics": {"/mechanism": {"visible": True}},
                "layers": {},
                "publish": {"type": "point"},
                "imageMode": {},
            },
            "Plot!elastic": plot("elastic displacement p - eta [m, rad]", "elastic_displacement", "elastic"),
            "Plot!tracking": plot("tracking error p - X_d [m, rad]", "tracking_error", "error"),
        },
        "globalVariables": {},
        "userNodes": {},
        "playbackConfig": {"speed": 0.1},
        "layout": {
            "direction": "row",
            "first": "3D!mechanism",
            "second": {
                "direction": "column",
                "first": "Plot!elastic",
                "second": "Plot!tracking",
                "splitPercentage": 50,
            },
            "splitPercentage": 45,
        },
    }


def write_mcap(path: Path, frame: pd.DataFrame, derived: DerivedPlant, metadata: dict[str, str] | None = None) -> None:
    """Write one run's time series as an MCAP file at ``path`` (overwritten).

    Every message is encoded first (whole columns at a time), then handed to Foxglove's MCAP writer
    (``foxglove-sdk``, in Rust: a tenth of the CPU of the pure-Python writer per message) in time order:
    per sample the groups of :data:`~pm3rrr.study.run.columns.GROUPS`, then ``/mechanism``; log and
    publish time are the sample's exact time key ``t_ns`` [ns].  A Metadata record
    :data:`METADATA_NAME` holds ``metadata`` (strings: the study, the version, ...) and the variant."""
    import foxglove
    from foxglove.mcap import MCAPWriteOptions

    variant = str(frame["variant"].iloc[0])
    times = stamps(frame["t_s"].to_numpy(float))
    messages = [*group_messages(frame, variant, times).values(), scene_messages(derived, frame, times)]
    log_times = frame["t_ns"].to_numpy(np.int64).tolist()
    context = foxglove.Context()  # this file's channels only
    options = MCAPWriteOptions(profile="", compression_threads=0)  # compressed here, not in threads of its own
    writer = foxglove.open_mcap(path, allow_overwrite=True, context=context, writer_options=options)
    channels: list = []
    try:
        writer.write_metadata(METADATA_NAME, {**{k: str(v) for k, v in (metadata or {}).items()}, "variant": variant})
        schemas = [(f"/{group}", f"pm3rrr.{group}", group_schema(group)) for group in C.groups_of(frame.columns)] + [
            ("/mechanism", "foxglove.SceneUpdate", SCENE_UPDATE_SCHEMA)
        ]
        channels += [
            foxglove.Channel(
                topic,
                schema=foxglove.Schema(name=name, encoding="jsonschema", data=orjson.dumps(schema)),
                message_encoding="json",
                context=context,
            )
            for topic, name, schema in schemas
        ]
        logs = [channel.log for channel in channels]  # about 11k calls: bound once
        for ns, sample in zip(log_times, zip(*messages)):
            for log, data in zip(logs, sample):
                log(data, log_time=ns)
    finally:
        writer.close()
        for channel in channels:
            channel.close()


def write_mcaps(
    runs: list[tuple[Path, pd.DataFrame]], derived: DerivedPlant, metadata: dict[str, str] | None = None
) -> None:
    """:func:`write_mcap` for each (path, time series), one after the other (a log costs about 0.05 CPU-s:
    less than a process to write it in)."""
    for path, frame in runs:
        write_mcap(path, frame, derived, metadata)
