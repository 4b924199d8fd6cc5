"""Shared helpers: the rwm binary, free loopback ports, waiting on a condition, and MCAP
files laid out as rwm's recorder writes them."""

import os
import signal
import socket
import sys
import time

import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.abspath(os.path.join(HERE, "..", "..", ".."))
sys.path.insert(0, os.path.join(HERE, ".."))
sys.path.insert(0, os.path.join(HERE, "..", "examples"))

from rwm_client import wire  # noqa: E402  (after the path above: the package under test)


@pytest.fixture(scope="session")
def rwm_bin():
    """The rwm binary: $RWM_BIN, or the workspace's release build (scripts/test.sh builds it)."""
    path = os.environ.get("RWM_BIN") or os.path.join(ROOT, "target", "release", "rwm")
    if not os.access(path, os.X_OK):
        pytest.fail(f"no rwm binary at {path}: build it (cargo build --release) or set RWM_BIN")
    return path


def free_port():
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def free_udp_port():
    """A free UDP port on 127.0.0.1: QUIC, the link of `rwm launch --tls`, runs over UDP."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def stop(launcher, timeout=120):
    """Stops an `rwm launch` with SIGINT, as Ctrl-C does, killing it if it outlives `timeout` s."""
    launcher.send_signal(signal.SIGINT)
    try:
        launcher.wait(timeout=timeout)
    finally:
        if launcher.poll() is None:
            launcher.kill()


def wait(what, predicate, timeout, proc=None):
    """predicate()'s first truthy value within `timeout` s; fails naming `what`, early if `proc` exits."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        value = predicate()
        if value:
            return value
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"the cluster exited ({proc.returncode}) while waiting for {what}")
        time.sleep(0.2)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


# How the recorder lays out an MCAP file (protocol/src/log/writer.rs), as a real recording
# holds it: header profile "rwm"; one schema per message type, named rwm.v1.<message>,
# encoding protobuf, its data the FileDescriptorSet of rwm.proto; one channel per zenoh key,
# message encoding protobuf, no metadata; zstd chunks. A batch's MCAP sequence is its seq,
# its publish time its sent_unix_ns, its log time its arrival; a spec's publish time is its
# log time. test_tls checks a real recording against recording_layout's view of this.
RECORDER_LAYOUT = (
    "rwm",
    {("rwm.v1.RobotSpec", "protobuf", "protobuf", ()), ("rwm.v1.TransitionBatch", "protobuf", "protobuf", ())},
    {"zstd"},
    True,
)


def recording_layout(path):
    """(profile, {(schema name, schema encoding, message encoding, channel metadata)},
    chunk compressions, whether every message is stamped as the recorder stamps it) of the
    finished MCAP file `path`: what RECORDER_LAYOUT pins."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        profile = reader.get_header().profile
        kinds, stamped = set(), True
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            kinds.add((schema.name, schema.encoding, channel.message_encoding, tuple(sorted(channel.metadata.items()))))
            if schema.name == "rwm.v1.TransitionBatch":
                b = wire.decode("TransitionBatch", message.data)
                stamped &= message.sequence == b["seq"] % 2**32 and message.publish_time == b["sent_unix_ns"]
            else:
                stamped &= message.publish_time == message.log_time
        compressions = {c.compression for c in reader.get_summary().chunk_indexes}
    return profile, kinds, compressions, stamped


def rwm_file_descriptor_set():
    """The FileDescriptorSet of rwm.proto's messages that rwm_client.wire knows (package
    rwm.v1, proto3): what the recorder puts in its schema records. Readers, rwm's and
    rwm_client's, go by the schema's name; the descriptor lets other MCAP tools decode."""
    from google.protobuf import descriptor_pb2

    F = descriptor_pb2.FieldDescriptorProto
    types = {
        wire.U32: F.TYPE_UINT32, wire.U64: F.TYPE_UINT64, wire.BOOL: F.TYPE_BOOL, wire.DOUBLE: F.TYPE_DOUBLE,
        wire.FLOAT: F.TYPE_FLOAT, wire.STRING: F.TYPE_STRING, wire.BYTES: F.TYPE_BYTES, wire.MESSAGE: F.TYPE_MESSAGE,
    }
    proto = descriptor_pb2.FileDescriptorProto(name="rwm.proto", package="rwm.v1", syntax="proto3")
    for message, fields in wire.SCHEMAS.items():
        m = proto.message_type.add(name=message)
        for number, name, kind, repeated, sub in fields:
            f = m.field.add(name=name, number=number, type=types[kind], label=F.LABEL_REPEATED if repeated else F.LABEL_OPTIONAL)
            if sub is not None:
                f.type_name = f".rwm.v1.{sub}"
    return descriptor_pb2.FileDescriptorSet(file=[proto]).SerializeToString()


class RecorderLikeFile:
    """An MCAP file written with the mcap package as rwm's recorder writes one
    (RECORDER_LAYOUT): `spec` and `batch` take dicts and encode them with rwm_client.wire,
    `flush` ends a chunk as the recorder's --flush-ms does. Left unflushed and unfinished,
    the file is what a killed recorder leaves."""

    def __init__(self, path):
        self._file = open(path, "wb")
        self._writer = Writer(self._file, compression=CompressionType.ZSTD)
        self._writer.start(profile="rwm", library="rwm_client tests")
        descriptor = rwm_file_descriptor_set()
        self._schemas = {m: self._writer.register_schema(f"rwm.v1.{m}", "protobuf", descriptor) for m in ("RobotSpec", "TransitionBatch")}
        self._channels = {}

    def _channel(self, topic, message):
        if topic not in self._channels:
            self._channels[topic] = self._writer.register_channel(topic, "protobuf", self._schemas[message], {})
        return self._channels[topic]

    def spec(self, topic, spec, log_time):
        self._writer.add_message(self._channel(topic, "RobotSpec"), log_time, wire.encode("RobotSpec", spec), log_time, 0)

    def batch(self, topic, batch, log_time):
        data = wire.encode("TransitionBatch", batch)
        self._writer.add_message(self._channel(topic, "TransitionBatch"), log_time, data, batch["sent_unix_ns"], batch["seq"] % 2**32)

    def flush(self):
        """Ends the chunk in progress; returns the file's size after it."""
        self._writer.flush()
        return self._file.tell()

    def finish(self):
        self._writer.finish()
        self._file.close()

    def abandon(self):
        """Closes the file as a killed recorder leaves it: no summary, no footer."""
        self._file.close()
