"""A zenoh session to one rwm cluster: its keys, its spec, who is alive, live metrics.

On loopback a cluster speaks plain TCP (`tcp/HOST:PORT`) and takes only sessions that prove
its launch's secret, which `rwm launch` writes for this user only (see `find_secret`). Off loopback (`rwm launch --tls`)
every link is mutual TLS over QUIC (`quic/HOST:PORT`): the client presents a certificate
signed by the cluster's CA and checks that the router's certificate is signed by it too and
names the address dialed (see docs/security.md and protocol/PROTOCOL.md, "Transport").
"""

import json
import os
import re
import threading
import time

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


class Credentials:
    """One process's TLS credentials: the cluster CA's certificate (`ca`), which the router's
    certificate must be signed by, and this process's certificate and private key (`cert`,
    `key`), signed by the same CA. Paths to PEM files."""

    def __init__(self, ca, cert, key):
        # Absolute, so that a later chdir cannot change which files zenoh reads.
        self.ca, self.cert, self.key = (os.path.abspath(os.fspath(p)) for p in (ca, cert, key))

    @classmethod
    def in_dir(cls, folder):
        """The `ca.pem`, `cert.pem` and `key.pem` of a folder that `rwm credentials issue`
        wrote (what the Rust processes' `--credentials` takes)."""
        folder = os.fspath(folder)
        return cls(os.path.join(folder, "ca.pem"), os.path.join(folder, "cert.pem"), os.path.join(folder, "key.pem"))

    def check(self):
        """Raises FileNotFoundError naming the first file that is missing, and how to make it."""
        for what, path in (("CA certificate", self.ca), ("certificate", self.cert), ("private key", self.key)):
            if not os.path.isfile(path):
                raise FileNotFoundError(
                    f"the TLS {what} {path} is missing: pass the folder that "
                    "`rwm credentials issue --dir CA_DIR --role actor --id ID` printed (it holds ca.pem, cert.pem, key.pem)"
                )
        return self

    def __repr__(self):
        return f"Credentials(ca={self.ca!r}, cert={self.cert!r}, key={self.key!r})"


def _as_credentials(credentials):
    """None, a Credentials, or a folder path as `rwm credentials issue` writes it."""
    if credentials is None or isinstance(credentials, Credentials):
        return credentials
    return Credentials.in_dir(credentials)


def tls_settings(credentials):
    """The zenoh configuration keys (path -> JSON5 value) for mutual TLS with `credentials`,
    the same as the Rust processes set (protocol/src/session.rs, `NetConfig::to_zenoh`)."""
    path = json.dumps
    return {
        # The router's certificate must be signed by the cluster CA (not the system's roots).
        "transport/link/tls/root_ca_certificate": path(credentials.ca),
        # Mutual: the router takes only peers whose certificate the cluster CA signed, and its
        # access control gives this session the rights of the certificate's <role>/<id>.
        "transport/link/tls/enable_mtls": "true",
        "transport/link/tls/connect_certificate": path(credentials.cert),
        "transport/link/tls/connect_private_key": path(credentials.key),
        # A client never listens; set as the Rust side does, so both configurations read alike.
        "transport/link/tls/listen_certificate": path(credentials.cert),
        "transport/link/tls/listen_private_key": path(credentials.key),
        # zenoh's default, which the Rust client relies on: the router's certificate must name
        # the host dialed (`rwm launch --tls-host`), so a certificate the CA signed for another
        # machine cannot stand in for the cluster's router. Written out so it cannot drift.
        "transport/link/tls/verify_name_on_connect": "true",
    }


SECRET_USER = "rwm"


def secrets_dir():
    """Where `rwm launch` writes its secret: `$RWM_CACHE/secrets`, else
    `$XDG_CACHE_HOME/rwm/secrets`, else `~/.cache/rwm/secrets` (protocol/src/secret.rs)."""
    cache = os.environ.get("RWM_CACHE")
    if not cache:
        base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
        cache = os.path.join(base, "rwm")
    return os.path.join(cache, "secrets")


def read_secret(path):
    """The secret in a secret file, naming the file when it holds none."""
    with open(path) as f:
        secret = f.read().strip()
    if not secret or ":" in secret or "\n" in secret:
        raise ValueError(f"the secret file {path} does not hold one secret (hex digits on one line)")
    return secret


def find_secret(connect):
    """The secret of the launch listening on `connect`'s port on this machine (the file
    `<secrets_dir>/<proto>-<port>`), or None when there is none this user may read."""
    proto, _, rest = connect.partition("/")
    port = rest.rpartition(":")[2]
    try:
        return read_secret(os.path.join(secrets_dir(), f"{proto}-{port}"))
    except (OSError, ValueError):
        return None


def secret_settings(secret):
    """The zenoh configuration keys for proving `secret` (zenoh's user/password handshake)."""
    return {"transport/auth/usrpwd/user": json.dumps(SECRET_USER), "transport/auth/usrpwd/password": json.dumps(secret)}


def check_endpoint(connect, credentials):
    """Refuses a TLS endpoint without credentials and credentials on a plain endpoint, as
    the Rust processes do (`NetConfig::validate`), naming the fix."""
    tls = connect.startswith("quic/")
    if tls and credentials is None:
        raise ValueError(
            f"endpoint {connect!r} is TLS but no credentials were given: pass credentials=DIR, the folder "
            "`rwm credentials issue --dir CA_DIR --role actor --id ID` wrote (issue it before `rwm launch --tls --tls-dir CA_DIR`)"
        )
    if not tls and credentials is not None:
        raise ValueError(f"endpoint {connect!r} is not TLS but credentials were given: use quic/HOST:PORT")


class Cluster:
    """A client session to the cluster whose router listens at `connect` (e.g. tcp/127.0.0.1:7447),
    retrying for `timeout_s` seconds while it is not up yet.

    A cluster started with `rwm launch --tls` listens on `quic/HOST:PORT`; pass `credentials`,
    the folder `rwm credentials issue` printed (or a Credentials), to join it with mutual TLS.
    One started without TLS takes only sessions with its launch's secret: found on this machine
    for the launching user, or given as `secret_file` (the file the launcher names).
    """

    def __init__(self, connect="tcp/127.0.0.1:7447", cluster="default", timeout_s=30.0, credentials=None, secret_file=None):
        self.keys = Keys(cluster)
        self.name = cluster
        self.credentials = _as_credentials(credentials)
        check_endpoint(connect, self.credentials)
        if self.credentials is not None:
            self.credentials.check()
        given = read_secret(secret_file) if secret_file is not None else None
        # Without TLS the secret is looked up again at each short try, so that a launch still
        # writing it is joined soon after, and every other try goes without one, so that a file
        # left by a killed launch does not keep it from a router that asks for none (as rwm's
        # own clients do, protocol/src/session.rs `open`).
        find = self.credentials is None and given is None
        self.connect = connect
        deadline = time.monotonic() + timeout_s
        attempt = 0
        while True:
            left = max(deadline - time.monotonic(), 0.1)
            round_s = min(2.0, left) if find else left
            secret = (find_secret(connect) if attempt % 2 == 0 else None) if find else given
            attempt += 1
            try:
                self.session = zenoh.open(self._config(connect, round_s, secret))
                break
            except Exception as e:  # zenoh raises its own ZError
                if find and time.monotonic() + 0.1 < deadline:
                    continue
                raise ConnectionError(f"could not reach the cluster at {connect}: {self._hint(secret)} ({e})") from e

    def _config(self, connect, timeout_s, secret):
        conf = zenoh.Config()
        conf.insert_json5("mode", '"client"')
        conf.insert_json5("connect/endpoints", json.dumps([connect]))
        conf.insert_json5("scouting/multicast/enabled", "false")
        # Keep retrying a router that is still starting, as rwm's own clients do.
        conf.insert_json5("connect/timeout_ms", json.dumps({"client": int(timeout_s * 1000), "peer": -1, "router": -1}))
        conf.insert_json5("connect/exit_on_failure", json.dumps({"client": True, "peer": False, "router": False}))
        if self.credentials is not None:
            for key, value in tls_settings(self.credentials).items():
                conf.insert_json5(key, value)
        elif secret is not None:
            for key, value in secret_settings(secret).items():
                conf.insert_json5(key, value)
        return conf

    def _hint(self, secret):
        hint = "is `rwm launch` (or a router) running there?"
        if self.credentials is not None:
            # A failed TLS handshake looks like a timeout to the client: name every cause.
            hint += (
                " With TLS also check that the credentials come from the cluster's CA folder (`--tls-dir`),"
                " and that the launcher's certificate names the host dialed (`rwm launch --tls-host HOST`)"
            )
        elif secret is None:
            hint += (
                " A cluster `rwm launch` started takes only sessions with its secret: from another user or"
                " machine pass secret_file= (the file the launcher names)"
            )
        return hint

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
