"""MCAP logs of one run in Foxglove's conventions (JSON messages with a JSON Schema, ns log times).

Channels: one per signal group of :data:`~pm3rrr.study.columns.GROUPS` (topic
``/<group>``), and ``/mechanism``, a ``foxglove.SceneUpdate`` that draws the
bent active links, the passive links and the platform so the 3D panel animates
the manipulator.
"""
from __future__ import annotations

import json
import math
import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import pandas as pd
from mcap.writer import Writer

from . import columns as C
from .parameters import DerivedPlant

_TIME = {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
         "required": ["sec", "nsec"]}
_VEC3 = {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}, "required": list("xyz")}
_QUAT = {"type": "object", "properties": {k: {"type": "number"} for k in "xyzw"}, "required": list("xyzw")}
_COLOR = {"type": "object", "properties": {k: {"type": "number"} for k in "rgba"}, "required": list("rgba")}
_POSE = {"type": "object", "properties": {"position": _VEC3, "orientation": _QUAT},
         "required": ["position", "orientation"]}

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
        "entities": {"type": "array", "items": {
            "type": "object",
            "properties": {
                "timestamp": _TIME, "frame_id": {"type": "string"}, "id": {"type": "string"},
                "lifetime": {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}},
                "frame_locked": {"type": "boolean"},
                "metadata": {"type": "array", "items": {
                    "type": "object", "properties": {"key": {"type": "string"}, "value": {"type": "string"}},
                    "required": ["key", "value"]}},
                **{name: _LIST for name in _EMPTY_PRIMITIVES},
                "lines": {"type": "array", "items": {
                    "type": "object",
                    "properties": {"type": {"type": "integer", "enum": [0, 1, 2]}, "pose": _POSE,
                                   "thickness": {"type": "number"}, "scale_invariant": {"type": "boolean"},
                                   "points": {"type": "array", "items": _VEC3}, "color": _COLOR,
                                   "colors": {"type": "array"}, "indices": {"type": "array"}},
                    "required": ["type", "pose", "thickness", "scale_invariant", "points", "color"]}},
                "spheres": {"type": "array", "items": {
                    "type": "object", "properties": {"pose": _POSE, "size": _VEC3, "color": _COLOR},
                    "required": ["pose", "size", "color"]}},
            },
            "required": ["timestamp", "frame_id", "id", "lifetime", "frame_locked", "metadata", "arrows", "cubes",
                         "spheres", "cylinders", "lines", "triangles", "texts", "models"]}},
    },
    "required": ["deletions", "entities"],
}


def group_schema(group: str) -> dict:
    cols = C.GROUPS[group]
    props = {"timestamp": _TIME, "variant": {"type": "string"}}
    props.update({c: {"type": ["number", "null"], "description": f"unit: {C.unit_of(c)}"} for c in cols})
    return {"title": f"pm3rrr.{group}", "type": "object", "properties": props,
            "required": ["timestamp", "variant", *cols], "additionalProperties": False}


def _stamp(t: float) -> dict:
    ns = int(round(t * 1e9))
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _pt(xy) -> dict:
    return {"x": float(xy[0]), "y": float(xy[1]), "z": 0.0}


_IDENTITY = {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}


def _line(points, color, thickness=0.004) -> dict:
    return {"type": 0, "pose": _IDENTITY, "thickness": thickness, "scale_invariant": False,
            "points": [_pt(p) for p in points], "color": color, "colors": [], "indices": []}


def mechanism_scene(d: DerivedPlant, t: float, row) -> dict:
    """A SceneUpdate drawing the manipulator at one sample (units: m)."""
    pose = np.array([row[c] for c in C.pose_columns("pose")])
    ref = np.array([row[c] for c in C.pose_columns("ref")])
    rot = np.array([[np.cos(pose[2]), -np.sin(pose[2])], [np.sin(pose[2]), np.cos(pose[2])]])
    joints = [pose[:2] + rot @ np.asarray(c) for c in d.platform_joints_m]
    s = np.linspace(0.0, d.l1_m, 12)
    psi = s**2 * (3 * d.l1_m - s) / (6 * d.l1_m)
    lines = []
    for i in range(3):
        th, m = row[f"theta{i + 1}_rad"], row[f"curvature{i + 1}_per_m"]
        link_rot = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
        shape = np.asarray(d.base_joints_m[i]) + (link_rot @ np.vstack([s, psi * m])).T
        lines.append(_line(shape, {"r": 0.85, "g": 0.33, "b": 0.1, "a": 1.0}, 0.006))
        lines.append(_line([shape[-1], joints[i]], {"r": 0.3, "g": 0.3, "b": 0.3, "a": 1.0}))
    lines.append(_line(joints + [joints[0]], {"r": 0.1, "g": 0.4, "b": 0.8, "a": 1.0}, 0.005))
    sphere = {"pose": {"position": _pt(ref[:2]), "orientation": _IDENTITY["orientation"]},
              "size": {"x": 0.006, "y": 0.006, "z": 0.006}, "color": {"r": 0.1, "g": 0.7, "b": 0.2, "a": 0.8}}
    entity = {"timestamp": _stamp(t), "frame_id": "world", "id": "mechanism",
              "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": False,
              "metadata": [{"key": "t_s", "value": f"{t:.6f}"}], "lines": lines, "spheres": [sphere],
              **{name: [] for name in _EMPTY_PRIMITIVES}}
    return {"deletions": [], "entities": [entity]}


def _clean(v: float) -> float | None:
    return v if math.isfinite(v) else None


def write_mcap(path: Path, frame: pd.DataFrame, derived: DerivedPlant) -> None:
    """Write one run's time series as an MCAP file at ``path`` (overwritten)."""
    with open(path, "wb") as stream:
        writer = Writer(stream)
        writer.start(profile="", library="pm3rrr")
        channels = {}
        for group in C.GROUPS:
            sid = writer.register_schema(name=f"pm3rrr.{group}", encoding="jsonschema",
                                         data=json.dumps(group_schema(group)).encode())
            channels[group] = writer.register_channel(topic=f"/{group}", message_encoding="json", schema_id=sid)
        sid = writer.register_schema(name="foxglove.SceneUpdate", encoding="jsonschema",
                                     data=json.dumps(SCENE_UPDATE_SCHEMA).encode())
        scene = writer.register_channel(topic="/mechanism", message_encoding="json", schema_id=sid)
        variant = str(frame["variant"].iloc[0])
        numeric = frame.drop(columns=["variant"])
        names = list(numeric.columns)
        for values in numeric.to_numpy(dtype=float):
            row = dict(zip(names, values.tolist()))  # plain floats: much faster than pandas rows
            t = row["t_s"]
            ns = int(row["t_ns"])  # the exact time key of the time series: log time = t_ns
            for group, cols in C.GROUPS.items():
                msg = {"timestamp": _stamp(t), "variant": variant, **{c: _clean(row[c]) for c in cols}}
                writer.add_message(channel_id=channels[group], log_time=ns, publish_time=ns,
                                   data=json.dumps(msg).encode())
            writer.add_message(channel_id=scene, log_time=ns, publish_time=ns,
                               data=json.dumps(mechanism_scene(derived, t, row)).encode())
        writer.finish()


def write_mcaps(runs: list[tuple[Path, pd.DataFrame]], derived: DerivedPlant, workers: int | None = None) -> None:
    """:func:`write_mcap` for each (path, time series), side by side in forked processes (the
    encoding is pure Python, so threads would not help); one after the other where fork is missing."""
    workers = min(len(runs), workers or os.cpu_count() or 1)
    if workers < 2 or "fork" not in multiprocessing.get_all_start_methods():
        for path, frame in runs:
            write_mcap(path, frame, derived)
        return
    with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("fork")) as pool:
        for done in [pool.submit(write_mcap, path, frame, derived) for path, frame in runs]:
            done.result()
