"""A zenoh session to one rwm cluster: its keys, its spec, who is alive, live metrics."""

import json
import re
import threading

import zenoh

from . import wire

_CHUNK = re.compile(r"^[A-Za-z0-9_-]{1,64}$")


def check_chunk(what, value):
    """Refuses a name that cannot stand as one chunk of an rwm key (letters, digits, '-', '_')."""
    if not _CHUNK.match(value or ""):
        raise ValueError(f"{what} {value!r} cannot be part of a zenoh key: use 1-64 letters, digits, '-' or '_'")
    return value


class Keys:
    """Every key of one cluster, all under rwm/<cluster>/ (see protocol/PROTOCOL.md)."""

    def __init__(self, cluster):
        self.prefix = f"rwm/{check_chunk('cluster', cluster)}"

    def actor_transitions(self, actor):
        return f"{self.prefix}/actor/{actor}/transitions"

    def actor_spec(self, actor):
        return f"{self.prefix}/actor/{actor}/spec"

    def cluster_spec(self):
        return f"{self.prefix}/cluster/spec"

    def alive(self, role, ident):
        return f"{self.prefix}/alive/{role}/{ident}"

    def alive_of(self, role):
        return f"{self.prefix}/alive/{role}/*"

    def policy_weights(self):
        return f"{self.prefix}/weights/policy"

    def all_recorder_progress(self):
        return f"{self.prefix}/recorder/*/progress"

    def metrics(self, role, ident):
        return f"{self.prefix}/metrics/{role}/{ident}"

    def all_metrics(self):
        return f"{self.prefix}/metrics/**"


class Cluster:
    """A client session to the cluster whose router listens at `connect` (e.g. tcp/127.0.0.1:7447),
    retrying for `timeout_s` seconds while it is not up yet."""

    def __init__(self, connect="tcp/127.0.0.1:7447", cluster="default", timeout_s=30.0):
        self.keys = Keys(cluster)
        self.name = cluster
        conf = zenoh.Config()
        conf.insert_json5("mode", '"client"')
        conf.insert_json5("connect/endpoints", json.dumps([connect]))
        conf.insert_json5("scouting/multicast/enabled", "false")
        # Keep retrying a router that is still starting, as rwm's own clients do.
        conf.insert_json5("connect/timeout_ms", json.dumps({"client": int(timeout_s * 1000), "peer": -1, "router": -1}))
        conf.insert_json5("connect/exit_on_failure", json.dumps({"client": True, "peer": False, "router": False}))
        self.connect = connect
        try:
            self.session = zenoh.open(conf)
        except Exception as e:  # zenoh raises its own ZError
            raise ConnectionError(
                f"could not reach the cluster at {connect}: is `rwm launch` (or a router) running there? ({e})"
            ) from e

    def _get(self, selector, timeout):
        out = []
        for reply in self.session.get(selector, timeout=timeout):
            if reply.ok is not None:
                out.append((str(reply.ok.key_expr), reply.ok.payload.to_bytes()))
        return out

    def spec(self, timeout=2.0):
        """The spec the cluster trains on (answered by its learner), or None."""
        for _key, payload in self._get(self.keys.cluster_spec(), timeout):
            return wire.decode_checked("RobotSpec", payload)
        return None

    def alive(self, role, timeout=1.0):
        """Ids of the processes of `role` ("actor", "learner", "recorder", ...) that are alive."""
        ids = []
        for reply in self.session.liveliness().get(self.keys.alive_of(role), timeout=timeout):
            if reply.ok is not None:
                ids.append(str(reply.ok.key_expr).rsplit("/", 1)[-1])
        return sorted(ids)

    def recorder_progress(self, timeout=1.0):
        """{recorder id: {actor id: batches written (the next expected seq)}}."""
        out = {}
        for key, payload in self._get(self.keys.all_recorder_progress(), timeout):
            out[key.split("/")[-2]] = json.loads(payload)
        return out

    def subscribe_metrics(self, callback):
        """Calls callback(message dict) for every metrics report; keep the returned subscriber."""

        def on_sample(sample):
            try:
                msg = json.loads(sample.payload.to_bytes())
            except ValueError:
                return
            if isinstance(msg, dict) and msg.get("protocol_version") == wire.PROTOCOL_VERSION:
                msg["key"] = str(sample.key_expr)
                callback(msg)

        return self.session.declare_subscriber(self.keys.all_metrics(), on_sample)

    def latest_metrics(self):
        """A live {(role, id): last metrics message} map, updated in the background."""
        board, lock = {}, threading.Lock()

        def keep(msg):
            with lock:
                board[(msg.get("role"), msg.get("id"))] = msg

        board_sub = self.subscribe_metrics(keep)
        return board, board_sub

    def close(self):
        self.session.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
