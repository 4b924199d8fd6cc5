"""A loopback cluster takes only sessions that prove its launch's secret.

`rwm launch` without TLS writes a fresh secret for this user only; the Python client finds it
by the port and joins, while a session without it, or with another, is refused, so it can put
nothing on the cluster (no policy either).
"""

import json
import os
import stat
import subprocess

import pytest
import zenoh
from conftest import free_port, stop, wait

from rwm_client.cluster import Cluster, find_secret, secrets_dir


def bare_session(endpoint, secret=None):
    """A zenoh client session written out by hand, with `secret` or none, trying for 4 s."""
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/timeout_ms", json.dumps({"client": 4000, "peer": -1, "router": -1}))
    conf.insert_json5("connect/exit_on_failure", json.dumps({"client": True, "peer": False, "router": False}))
    if secret is not None:
        conf.insert_json5("transport/auth/usrpwd/user", '"rwm"')
        conf.insert_json5("transport/auth/usrpwd/password", json.dumps(secret))
    return zenoh.open(conf)


def test_only_sessions_with_the_launchs_secret_join(rwm_bin, tmp_path):
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    log_file = open(tmp_path / "launch.log", "w")
    launcher = subprocess.Popen(
        [rwm_bin, "launch", "--actors", "1", "--ingest-only", "--imaginers", "0", "--listen", endpoint,
         "--duration", "120", "--run-dir", str(tmp_path / "run")],
        stdout=log_file, stderr=subprocess.STDOUT,
    )
    try:
        with Cluster(endpoint) as c:
            wait("the launched actor", lambda: "actor-0" in c.alive("actor"), 60, launcher)
            secret = find_secret(endpoint)
            assert secret is not None and len(secret) == 64
            mode = os.stat(os.path.join(secrets_dir(), f"tcp-{port}")).st_mode
            assert stat.S_IMODE(mode) & 0o077 == 0, f"the secret file is readable by others: {oct(mode)}"

            with pytest.raises(Exception):
                bare_session(endpoint)  # no secret
            with pytest.raises(Exception):
                bare_session(endpoint, "0" * 64)  # another secret
            bare_session(endpoint, secret).close()  # the control: the same session with it joins

            wrong = tmp_path / "wrong"
            wrong.write_text("f" * 64)
            with pytest.raises(ConnectionError, match="could not reach the cluster"):
                Cluster(endpoint, timeout_s=4.0, secret_file=str(wrong))
    finally:
        stop(launcher)
    assert find_secret(endpoint) is None, "the secret outlived its launch"
