"""The /mechanism channel of the MCAP logs against Foxglove's official foxglove.SceneUpdate schema.

The schema comes from Foxglove's own package on PyPI (foxglove-schemas-protobuf, in the `test` extra;
no network): its message descriptors are the definitions Foxglove's JSON schemas are generated from.
A JSON message is valid when, recursively, it has exactly the schema's fields (Foxglove's JSON
schemas require every field), each with its JSON type: time and duration as {sec, nsec}, enums as
integers, repeated fields as arrays.
"""

from __future__ import annotations

import json

import pytest

# the test extra installs these (pip install -e .[test]); a missing package fails, it is never skipped
from foxglove_schemas_protobuf import SceneUpdate_pb2 as scene_pb2  # noqa: E402
from google.protobuf.descriptor import FieldDescriptor as F  # noqa: E402  (installed with the schemas)
from mcap.reader import make_reader

from pm3rrr.study.definitions.study import load_study
from pm3rrr.study.output.mcaplog import SCENE_UPDATE_SCHEMA, write_mcap
from pm3rrr.study.run import engine

NUMBER = (F.TYPE_DOUBLE, F.TYPE_FLOAT)
INTEGER = (F.TYPE_INT32, F.TYPE_INT64, F.TYPE_SINT32, F.TYPE_SINT64, F.TYPE_SFIXED32, F.TYPE_SFIXED64)
UNSIGNED = (F.TYPE_UINT32, F.TYPE_UINT64, F.TYPE_FIXED32, F.TYPE_FIXED64)
TIME_TYPES = ("google.protobuf.Timestamp", "google.protobuf.Duration")


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def schema_errors(value, descriptor, path: str = "") -> list[str]:
    """Where ``value`` (decoded JSON) breaks the message ``descriptor`` (empty: valid)."""
    if descriptor.full_name in TIME_TYPES:
        ok = (
            isinstance(value, dict)
            and set(value) == {"sec", "nsec"}
            and _is_int(value["sec"])
            and _is_int(value["nsec"])
            and 0 <= value["nsec"] < 1_000_000_000
        )
        return [] if ok else [f"{path}: {descriptor.full_name} must be {{sec, nsec}} integers, got {value!r}"]
    if not isinstance(value, dict):
        return [f"{path}: {descriptor.full_name} must be an object, got {type(value).__name__}"]
    fields = {f.name: f for f in descriptor.fields}
    errors = [f"{path}.{k}: not a field of {descriptor.full_name}" for k in value if k not in fields]
    errors += [f"{path}.{k}: required field of {descriptor.full_name} is missing" for k in fields if k not in value]
    for name, field in fields.items():
        if name not in value:
            continue
        items = value[name]
        where = f"{path}.{name}"
        if field.is_repeated:
            if not isinstance(items, list):
                errors.append(f"{where}: must be an array")
                continue
            for k, item in enumerate(items):
                errors += _field_errors(item, field, f"{where}[{k}]")
        else:
            errors += _field_errors(items, field, where)
    return errors


def _field_errors(v, field, where: str) -> list[str]:
    t = field.type
    if t == F.TYPE_MESSAGE:
        return schema_errors(v, field.message_type, where)
    if t == F.TYPE_ENUM:
        ok = _is_int(v) and v in {e.number for e in field.enum_type.values}
    elif t in NUMBER:
        ok = isinstance(v, (int, float)) and not isinstance(v, bool)
    elif t in INTEGER:
        ok = _is_int(v)
    elif t in UNSIGNED:
        ok = _is_int(v) and v >= 0
    elif t == F.TYPE_BOOL:
        ok = isinstance(v, bool)
    elif t in (F.TYPE_STRING, F.TYPE_BYTES):  # bytes: base64 text in JSON
        ok = isinstance(v, str)
    else:
        ok = False
    return [] if ok else [f"{where}: {v!r} is not a valid {field.name} ({field.type})"]


@pytest.fixture(scope="module")
def mcap_file(tmp_path_factory):
    """The MCAP of a short bs run of the paper study (0.02 s move, 0.03 s)."""
    study = load_study("configs/paper.yaml")
    study = study.model_copy(
        update={
            "trajectory": study.trajectory.model_copy(update={"duration_s": 0.02}),
            "simulation": study.simulation.model_copy(update={"t_stop_s": 0.03}),
        }
    )
    run = engine.run_variant(study, study.controller("bs"))
    assert run.status == "ok", run.error
    path = tmp_path_factory.mktemp("mcap") / "bs.mcap"
    write_mcap(path, run.timeseries, study.plant.derived())
    return path, len(run.timeseries)


def test_the_validator_catches_what_the_issue_found():
    """The entity of before (no metadata, arrows, cubes ...) fails; a wrong type fails too."""
    desc = scene_pb2.SceneUpdate.DESCRIPTOR
    old = {
        "deletions": [],
        "entities": [
            {
                "timestamp": {"sec": 0, "nsec": 0},
                "frame_id": "world",
                "id": "m",
                "lifetime": {"sec": 0, "nsec": 0},
                "frame_locked": False,
                "lines": [],
                "spheres": [],
            }
        ],
    }
    missing = schema_errors(old, desc)
    for name in ("metadata", "arrows", "cubes", "cylinders", "triangles", "texts", "models"):
        assert any(f".entities[0].{name}: required" in e for e in missing), name
    bad_time = {"deletions": [], "entities": [{**old["entities"][0], "timestamp": 1.5}]}
    assert any("Timestamp" in e for e in schema_errors(bad_time, desc))


def test_every_mechanism_message_of_a_run_is_a_valid_foxglove_scene_update(mcap_file):
    path, n_samples = mcap_file
    desc = scene_pb2.SceneUpdate.DESCRIPTOR
    count = 0
    with open(path, "rb") as f:
        for schema, _channel, message in make_reader(f).iter_messages(topics=["/mechanism"]):
            assert schema.name == "foxglove.SceneUpdate" and schema.encoding == "jsonschema"
            payload = json.loads(message.data)
            errors = schema_errors(payload, desc)
            assert not errors, errors[:5]
            assert payload["entities"][0]["lines"] and payload["entities"][0]["spheres"]  # it draws something
            count += 1
    assert count == n_samples > 100


def test_the_written_json_schema_requires_every_foxglove_field():
    """The jsonschema stored in the MCAP names exactly Foxglove's fields, all required."""
    update = scene_pb2.SceneUpdate.DESCRIPTOR
    entity = update.fields_by_name["entities"].message_type
    assert set(SCENE_UPDATE_SCHEMA["required"]) == {f.name for f in update.fields}
    written = SCENE_UPDATE_SCHEMA["properties"]["entities"]["items"]
    assert set(written["required"]) == set(written["properties"]) == {f.name for f in entity.fields}


def test_logs_written_together_equal_those_written_one_by_one(tmp_path):
    from pm3rrr.study.output.mcaplog import write_mcaps

    study = load_study("configs/paper.yaml")
    run = engine.run_variant(study, study.controller("bs"))
    frames = [(tmp_path / f"{k}.mcap", run.timeseries) for k in range(2)]
    write_mcaps(frames, study.plant.derived())
    write_mcap(tmp_path / "alone.mcap", run.timeseries, study.plant.derived())
    alone = (tmp_path / "alone.mcap").read_bytes()
    assert all(path.read_bytes() == alone for path, _ in frames)


# --- the logs written whole columns at a time against the per-sample encoding they replaced ---------------


def _reference_messages(frame, derived) -> list[tuple[str, int, dict]]:
    """(topic, log time [ns], message) of every sample as the per-sample writer encoded them (before
    the columns were encoded at once): the groups in their order, then the scene; non-finite as null."""
    import numpy as np

    from pm3rrr.study.run import columns as C

    def clean(v):
        return v if np.isfinite(v) else None

    def point(xy):
        return {"x": float(xy[0]), "y": float(xy[1]), "z": 0.0}

    identity = {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}

    def line(points, color, thickness=0.004):
        return {
            "type": 0,
            "pose": identity,
            "thickness": thickness,
            "scale_invariant": False,
            "points": [point(p) for p in points],
            "color": color,
            "colors": [],
            "indices": [],
        }

    out = []
    for row in frame.drop(columns=["variant"]).to_dict("records"):
        t, ns = row["t_s"], int(row["t_ns"])
        stamp = {"sec": int(round(t * 1e9)) // 10**9, "nsec": int(round(t * 1e9)) % 10**9}
        for group, cols in C.GROUPS.items():
            out.append(
                (
                    f"/{group}",
                    ns,
                    {"timestamp": stamp, "variant": frame["variant"].iloc[0], **{c: clean(row[c]) for c in cols}},
                )
            )
        x, y, phi = (row[c] for c in C.pose_columns("pose"))
        rot = np.array([[np.cos(phi), -np.sin(phi)], [np.sin(phi), np.cos(phi)]])
        joints = [np.array([x, y]) + rot @ np.asarray(c) for c in derived.platform_joints_m]
        s = np.linspace(0.0, derived.l1_m, 12)
        psi = s**2 * (3 * derived.l1_m - s) / (6 * derived.l1_m)
        lines = []
        for i in range(3):
            th, m = row[f"theta{i + 1}_rad"], row[f"curvature{i + 1}_per_m"]
            link_rot = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
            shape = np.asarray(derived.base_joints_m[i]) + (link_rot @ np.vstack([s, psi * m])).T
            lines += [
                line(shape, {"r": 0.85, "g": 0.33, "b": 0.1, "a": 1.0}, 0.006),
                line([shape[-1], joints[i]], {"r": 0.3, "g": 0.3, "b": 0.3, "a": 1.0}),
            ]
        lines.append(line(joints + [joints[0]], {"r": 0.1, "g": 0.4, "b": 0.8, "a": 1.0}, 0.005))
        sphere = {
            "pose": {"position": point([row["ref_x_m"], row["ref_y_m"]]), "orientation": identity["orientation"]},
            "size": {"x": 0.006, "y": 0.006, "z": 0.006},
            "color": {"r": 0.1, "g": 0.7, "b": 0.2, "a": 0.8},
        }
        entity = {
            "timestamp": stamp,
            "frame_id": "world",
            "id": "mechanism",
            "lifetime": {"sec": 0, "nsec": 0},
            "frame_locked": False,
            "metadata": [{"key": "t_s", "value": f"{t:.6f}"}],
            "lines": lines,
            "spheres": [sphere],
            "arrows": [],
            "cubes": [],
            "cylinders": [],
            "triangles": [],
            "texts": [],
            "models": [],
        }
        out.append(("/mechanism", ns, {"deletions": [], "entities": [entity]}))
    return out


def _differences(a, b, where: str = "") -> list[str]:
    """Where two decoded JSON values differ: same keys in the same order, same types, floats to 1e-15
    (a coordinate computed for all samples at once may differ from one computed alone in its last bit)."""
    if isinstance(a, dict) and isinstance(b, dict):
        if list(a) != list(b):
            return [f"{where}: keys {list(a)} != {list(b)}"]
        return [d for k in a for d in _differences(a[k], b[k], f"{where}.{k}")]
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return [f"{where}: {len(a)} items != {len(b)}"]
        return [d for k, (x, y) in enumerate(zip(a, b)) for d in _differences(x, y, f"{where}[{k}]")]
    if type(a) is not type(b):
        return [f"{where}: {a!r} != {b!r}"]
    if isinstance(a, float):
        return [] if abs(a - b) <= 1e-15 else [f"{where}: {a!r} != {b!r}"]
    return [] if a == b else [f"{where}: {a!r} != {b!r}"]


def test_a_log_decodes_to_the_messages_of_the_per_sample_encoding(tmp_path):
    """Every message, in the order written, with its log and publish time; NaN and inf as null."""
    import pandas as pd
    from synthetic_results import write_synthetic_results

    from pm3rrr.study.model.parameters import PlantParameters

    folder = write_synthetic_results(tmp_path / "results", n_samples=41)
    frame = pd.read_parquet(folder / "timeseries.parquet").query("variant == 'bs'").reset_index(drop=True)
    assert frame["xf1_hat1"].isna().all()  # bs has no observer: null in the log
    frame.loc[3, "tau1_nm"] = float("inf")
    derived = PlantParameters().derived()
    write_mcap(tmp_path / "bs.mcap", frame, derived)
    with open(tmp_path / "bs.mcap", "rb") as f:
        written = [
            (channel.topic, message.log_time, message.publish_time, json.loads(message.data))
            for _, channel, message in make_reader(f).iter_messages(log_time_order=False)
        ]
    expected = _reference_messages(frame, derived)
    assert [(topic, ns, ns) for topic, ns, _ in expected] == [w[:3] for w in written]
    errors = [d for (_, _, want), (*_, got) in zip(expected, written) for d in _differences(got, want)]
    assert not errors, errors[:5]
    assert written[3 * 11 + 7][3]["tau1_nm"] is None  # the inf of sample 3 on /torques


def test_every_log_has_a_metadata_record_and_the_layout_is_shipped(tmp_path):
    """Issue 23, item 9: Foxglove's metadata panel was empty; a layout file comes with the results."""
    import json

    import pandas as pd
    from mcap.reader import make_reader
    from synthetic_results import write_synthetic_results

    from pm3rrr.study.model.parameters import PlantParameters
    from pm3rrr.study.output.mcaplog import LAYOUT_FILE, METADATA_NAME, foxglove_layout, write_mcap

    directory = write_synthetic_results(tmp_path / "s", n_samples=21)
    frame = pd.read_parquet(directory / "timeseries.parquet")
    frame = frame[frame["variant"] == "im"]
    path = tmp_path / "im.mcap"
    write_mcap(path, frame, PlantParameters().derived(), {"study": "paper", "pm3rrr_version": "0.1.0"})
    with open(path, "rb") as stream:
        records = list(make_reader(stream).iter_metadata())
    assert [(m.name, m.metadata) for m in records] == [
        (METADATA_NAME, {"study": "paper", "pm3rrr_version": "0.1.0", "variant": "im"})
    ]
    layout = foxglove_layout()
    panels = layout["configById"]
    assert panels["3D!mechanism"]["topics"] == {"/mechanism": {"visible": True}}
    plotted = {p["value"] for key, c in panels.items() if key.startswith("Plot!") for p in c["paths"]}
    with open(path, "rb") as stream:
        first = {}
        for _, channel, message in make_reader(stream).iter_messages():
            first.setdefault(channel.topic, json.loads(message.data))
    for value in plotted:  # every plotted path is a field of a message in the log
        topic, field = value.split(".", 1)
        assert field in first[topic], value
    assert {v.split(".")[0] for v in plotted} == {"/elastic_displacement", "/tracking_error"}
    assert json.loads(json.dumps(layout)) == layout and LAYOUT_FILE.endswith(".json")
