"""`rwm play --record` writes a scene that Foxglove reads: every message of its Foxglove
channels decodes with Foxglove's own schemas (PyPI foxglove-schemas-protobuf), field by
field, and the transforms move the robot."""

import json
import os
import subprocess

from google.protobuf.descriptor import FieldDescriptor
from mcap.reader import make_reader

from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

SCHEMAS = {"foxglove.FrameTransforms": FrameTransforms, "foxglove.SceneUpdate": SceneUpdate}
# Foxglove's JSON form of these two well-known types is {sec, nsec}.
TIME_TYPES = {"google.protobuf.Timestamp", "google.protobuf.Duration"}


def check(value, descriptor, path):
    """Fails unless `value` (parsed JSON) fits message `descriptor`: known fields only, of
    the right kind, recursively."""
    assert isinstance(value, dict), f"{path}: expected an object, got {value!r}"
    if descriptor.full_name in TIME_TYPES:
        assert set(value) == {"sec", "nsec"}, f"{path}: {value}"
        assert all(isinstance(v, int) and v >= 0 for v in value.values()), f"{path}: {value}"
        assert value["nsec"] < 1_000_000_000, f"{path}: {value}"
        return
    for name, v in value.items():
        field = descriptor.fields_by_name.get(name)
        assert field is not None, f"{path}.{name} is not a field of {descriptor.full_name}"
        # protobuf 6 has is_repeated; older releases only the label.
        repeated = field.is_repeated if hasattr(field, "is_repeated") else field.label == FieldDescriptor.LABEL_REPEATED
        items = v if repeated else [v]
        if repeated:
            assert isinstance(v, list), f"{path}.{name}: expected a list"
        for i, item in enumerate(items):
            where = f"{path}.{name}[{i}]" if repeated else f"{path}.{name}"
            if field.type == FieldDescriptor.TYPE_MESSAGE:
                check(item, field.message_type, where)
            elif field.type == FieldDescriptor.TYPE_STRING:
                assert isinstance(item, str), f"{where}: {item!r}"
            elif field.type == FieldDescriptor.TYPE_BOOL:
                assert isinstance(item, bool), f"{where}: {item!r}"
            elif field.type == FieldDescriptor.TYPE_DOUBLE or field.type == FieldDescriptor.TYPE_FLOAT:
                assert isinstance(item, (int, float)) and not isinstance(item, bool), f"{where}: {item!r}"
            else:
                assert isinstance(item, (int, str)), f"{where}: {item!r}"


def test_a_play_recording_decodes_with_foxglove_schemas(rwm_bin, tmp_path):
    policy = tmp_path / "policy"
    subprocess.run(
        [rwm_bin, "train-model-free", "--robot", "anymal", "--iterations", "1", "--envs", "4", "--save", str(policy)],
        check=True,
        capture_output=True,
    )
    played = tmp_path / "played"
    out = subprocess.run(
        [rwm_bin, "play", "--robot", "anymal", "--episodes", "2", "--seed", "3", "--policy", str(policy),
         "--record", str(played), "--scene-env", "1"],
        check=True,
        capture_output=True,
        text=True,
    )
    score = json.loads(out.stdout.strip().splitlines()[-1])["evaluation"]["score"]
    assert score == score, "the evaluation printed a score"
    with open(os.path.join(played, "scene.mcap"), "rb") as f:
        reader = make_reader(f)
        counts, positions = {}, []
        for schema, channel, message in reader.iter_messages():
            assert channel.message_encoding == "json"
            value = json.loads(message.data)
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if schema.name in SCHEMAS:
                assert schema.encoding == "jsonschema"
                check(value, SCHEMAS[schema.name].DESCRIPTOR, channel.topic)
            if channel.topic == "/tf":
                base = next(t for t in value["transforms"] if t["child_frame_id"] == "base")
                positions.append(base["translation"])
                assert len(value["transforms"]) > 10, "every link of the quadruped"
    steps = counts["/tf"]
    assert steps >= 100, counts
    assert counts["/robot"] >= 1 and counts["/reward"] == steps and counts["/velocity/arrows"] >= 1, counts
    # The base moved (it falls, walks or settles; it is not frozen at its start).
    first, last = positions[0], positions[-1]
    assert max(abs(first[k] - last[k]) for k in "xyz") > 1e-3, (first, last)
