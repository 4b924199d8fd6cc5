"""The rwm wire messages (protocol/proto/rwm.proto) in plain Python: encode and decode.

Messages are dicts keyed by the .proto field names. Repeated numeric fields decode to
numpy arrays (float32, float64, uint32, uint64, bool); a nested message decodes to a dict
when it is on the wire and to None when it is absent. Encoding follows proto3 exactly as
the Rust side (prost) does it, because the spec digest is a hash of those bytes: fields in
field-number order, scalars equal to their default left out, repeated numbers packed, a
nested message written whenever it is not None (even when empty).

No protobuf library is needed: a robot's computer runs this with numpy alone.
"""

import struct

import numpy as np

PROTOCOL_VERSION = 1

U32, U64, BOOL, DOUBLE, FLOAT, STRING, BYTES, MESSAGE = range(8)

# (number, name, kind, repeated, message type) per message, as in rwm.proto.
_FIELD = {
    "VectorField": [(1, "name", STRING), (2, "offset", U32), (3, "size", U32), (4, "unit", STRING)],
    "VectorLayout": [(1, "fields", MESSAGE, True, "VectorField"), (2, "dim", U32)],
    "RobotSpec": [
        (1, "protocol_version", U32),
        (2, "actor_id", STRING),
        (3, "robot", STRING),
        (4, "task", STRING),
        (5, "urdf_digest", STRING),
        (6, "dt", DOUBLE),
        (7, "substeps", U32),
        (8, "observation", MESSAGE, False, "VectorLayout"),
        (9, "action", MESSAGE, False, "VectorLayout"),
        (10, "privileged", MESSAGE, False, "VectorLayout"),
        (11, "policy_observation", MESSAGE, False, "VectorLayout"),
        (12, "num_envs", U32),
        (13, "episode_steps", U32),
        (14, "contact_indices", U32, True),
        (15, "command", MESSAGE, False, "VectorLayout"),
    ],
    "TransitionBatch": [
        (1, "protocol_version", U32),
        (2, "actor_id", STRING),
        (3, "seq", U64),
        (4, "spec_digest", STRING),
        (5, "policy_version", U64),
        (6, "count", U32),
        (7, "sent_unix_ns", U64),
        (8, "env", U32, True),
        (9, "episode", U64, True),
        (10, "step", U32, True),
        (11, "obs", FLOAT, True),
        (12, "action", FLOAT, True),
        (13, "reward", FLOAT, True),
        (14, "next_obs", FLOAT, True),
        (15, "next_privileged", FLOAT, True),
        (16, "terminated", BOOL, True),
        (17, "truncated", BOOL, True),
        (18, "command", FLOAT, True),
        (19, "epoch", U64),
        (20, "acked", U64),
        (21, "resent", BOOL),
    ],
    "Weights": [
        (1, "protocol_version", U32),
        (2, "kind", STRING),
        (3, "version", U64),
        (4, "spec_digest", STRING),
        (5, "architecture_json", STRING),
        (6, "safetensors", BYTES),
    ],
}
SCHEMAS = {
    name: [(f[0], f[1], f[2], f[3] if len(f) > 3 else False, f[4] if len(f) > 4 else None) for f in fields]
    for name, fields in _FIELD.items()
}

_NUMPY = {U32: np.uint32, U64: np.uint64, BOOL: np.bool_, DOUBLE: np.float64, FLOAT: np.float32}
_DEFAULT = {U32: 0, U64: 0, BOOL: False, DOUBLE: 0.0, FLOAT: 0.0, STRING: "", BYTES: b""}


class WireError(ValueError):
    """Bytes that are not the message they were read as."""


def _varint(value, out):
    value = int(value)
    if value < 0:
        raise WireError(f"a varint cannot hold the negative value {value}")
    while True:
        byte = value & 0x7F
        value >>= 7
        if value:
            out.append(byte | 0x80)
        else:
            out.append(byte)
            return


def _tag(number, wire_type, out):
    _varint((number << 3) | wire_type, out)


def _len_delimited(number, payload, out):
    _tag(number, 2, out)
    _varint(len(payload), out)
    out += payload


def encode(message_type, message):
    """The proto3 bytes of `message` (a dict) as message type `message_type`."""
    out = bytearray()
    for number, name, kind, repeated, sub in SCHEMAS[message_type]:
        value = message.get(name)
        if value is None:
            continue
        if kind == MESSAGE:
            for item in value if repeated else [value]:
                _len_delimited(number, encode(sub, item), out)
        elif repeated:
            if len(value) == 0:
                continue
            if kind == FLOAT:
                payload = np.ascontiguousarray(value, dtype="<f4").tobytes()
            elif kind == DOUBLE:
                payload = np.ascontiguousarray(value, dtype="<f8").tobytes()
            elif kind == BOOL:
                payload = np.asarray(value, dtype=bool).astype(np.uint8).tobytes()
            else:
                buf = bytearray()
                for v in np.asarray(value).tolist():
                    _varint(v, buf)
                payload = bytes(buf)
            _len_delimited(number, payload, out)
        else:
            if value == _DEFAULT[kind]:
                continue
            if kind in (U32, U64, BOOL):
                _tag(number, 0, out)
                _varint(int(value), out)
            elif kind == DOUBLE:
                _tag(number, 1, out)
                out += struct.pack("<d", value)
            elif kind == FLOAT:
                _tag(number, 5, out)
                out += struct.pack("<f", value)
            elif kind == STRING:
                _len_delimited(number, value.encode("utf-8"), out)
            else:
                _len_delimited(number, bytes(value), out)
    return bytes(out)


def _read_varint(data, pos):
    result, shift = 0, 0
    while True:
        if pos >= len(data):
            raise WireError("the message ends inside a varint")
        byte = data[pos]
        pos += 1
        result |= (byte & 0x7F) << shift
        if not byte & 0x80:
            return result, pos
        shift += 7
        if shift > 63:
            raise WireError("a varint is longer than 10 bytes")


def _packed_varints(payload):
    values, pos = [], 0
    while pos < len(payload):
        v, pos = _read_varint(payload, pos)
        values.append(v)
    return values


def decode(message_type, data):
    """The dict of `data` (proto3 bytes) read as `message_type`; unknown fields are skipped.

    Every field of the schema is in the result: absent scalars at their default, absent
    repeated fields empty, absent nested messages None.
    """
    data = memoryview(bytes(data))
    fields = {f[0]: f for f in SCHEMAS[message_type]}
    msg, lists = {}, {}
    for number, name, kind, repeated, _sub in SCHEMAS[message_type]:
        if repeated:
            lists[name] = []
        else:
            msg[name] = None if kind == MESSAGE else _DEFAULT[kind]
    pos = 0
    while pos < len(data):
        key, pos = _read_varint(data, pos)
        number, wire_type = key >> 3, key & 7
        if wire_type == 0:
            raw, pos = _read_varint(data, pos)
        elif wire_type == 1:
            raw, pos = bytes(data[pos : pos + 8]), pos + 8
        elif wire_type == 5:
            raw, pos = bytes(data[pos : pos + 4]), pos + 4
        elif wire_type == 2:
            n, pos = _read_varint(data, pos)
            raw, pos = bytes(data[pos : pos + n]), pos + n
        else:
            raise WireError(f"{message_type}: wire type {wire_type} of field {number} is not proto3")
        if pos > len(data):
            raise WireError(f"{message_type}: field {number} runs past the end of the message")
        field = fields.get(number)
        if field is None:
            continue
        _, name, kind, repeated, sub = field
        if kind == MESSAGE:
            if wire_type != 2:
                raise WireError(f"{message_type}.{name} is a message but has wire type {wire_type}")
            value = decode(sub, raw)
            if repeated:
                lists[name].append(value)
            else:
                msg[name] = value
            continue
        if wire_type == 2 and kind in (STRING, BYTES):
            value = raw.decode("utf-8") if kind == STRING else raw
            msg[name] = value
            continue
        if wire_type == 2:  # packed
            if kind == FLOAT:
                values = np.frombuffer(raw, dtype="<f4")
            elif kind == DOUBLE:
                values = np.frombuffer(raw, dtype="<f8")
            else:
                values = _packed_varints(raw)
        elif wire_type == 0:
            values = [raw]
        elif wire_type == 1:
            values = [struct.unpack("<d", raw)[0]]
        else:
            values = [struct.unpack("<f", raw)[0]]
        if repeated:
            lists[name].append(np.asarray(values, dtype=_NUMPY[kind]))
        else:
            msg[name] = _NUMPY[kind](values[-1]).item()
    for number, name, kind, repeated, _sub in SCHEMAS[message_type]:
        if not repeated:
            continue
        parts = lists[name]
        if kind == MESSAGE:
            msg[name] = parts
        else:
            msg[name] = np.concatenate(parts) if parts else np.zeros(0, dtype=_NUMPY[kind])
    return msg


def decode_checked(message_type, data):
    """`decode`, refusing a protocol version other than this client's."""
    msg = decode(message_type, data)
    if msg.get("protocol_version") != PROTOCOL_VERSION:
        raise WireError(
            f"{message_type} has protocol version {msg.get('protocol_version')}, this client speaks {PROTOCOL_VERSION}"
        )
    return msg
