"""The Python client over mutual TLS (QUIC), against real `rwm launch --tls` clusters.

A Python actor with a certificate from `rwm credentials issue` joins a TLS cluster and every
batch it sends is recorded, byte for byte; without a certificate of the cluster's CA it
cannot join; and, as the Rust client, it refuses a router whose certificate does not name
the address it dialed.
"""

import contextlib
import json
import shutil
import subprocess
import types

import numpy as np
import pytest
import zenoh
from conftest import RECORDER_LAYOUT, free_udp_port, recording_layout, stop, wait

import mujoco_pendulum
from rwm_client import log
from rwm_client import spec as specs
from rwm_client.actor import Actor
from rwm_client.cluster import Cluster, Credentials


def credentials(rwm_bin, *args):
    """`rwm credentials ARGS`; the last line it prints (the folder `issue` wrote)."""
    done = subprocess.run([rwm_bin, "credentials", *map(str, args)], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    return done.stdout.strip().splitlines()[-1]


@contextlib.contextmanager
def tls_cluster(rwm_bin, tmp_path, issue):
    """`rwm launch --tls` (pendulum, an ingest-only learner and a recorder, no actors of its
    own) with its CA in tmp_path/ca, after issuing a certificate for every (role, id) of
    `issue`: the launcher sets access control at start, so later certificates have no
    rights. Yields what a test needs; stops the cluster with SIGINT and checks it exits 0."""
    port = free_udp_port()
    ca = tmp_path / "ca"
    cluster = f"tls-{port}"
    credentials(rwm_bin, "init", "--dir", ca, "--cluster", cluster)
    issued = {(role, ident): credentials(rwm_bin, "issue", "--dir", ca, "--role", role, "--id", ident) for role, ident in issue}
    run_dir = tmp_path / "run"
    log_path = tmp_path / "launch.log"
    with open(log_path, "w") as log_file:
        # A tcp/ endpoint becomes quic/ on the same address under --tls (as tests/tls.rs launches it).
        launcher = subprocess.Popen(
            [rwm_bin, "launch", "--tls", "--tls-dir", str(ca), "--listen", f"tcp/127.0.0.1:{port}", "--cluster", cluster,
             "--actors", "0", "--imaginers", "0", "--ingest-only", "--duration", "180", "--run-dir", str(run_dir)],
            stdout=log_file, stderr=subprocess.STDOUT,
        )
        try:
            yield types.SimpleNamespace(
                endpoint=f"quic/127.0.0.1:{port}", port=port, cluster=cluster, ca=ca, issued=issued, run_dir=run_dir, proc=launcher
            )
        finally:
            stop(launcher)
    assert launcher.returncode == 0, log_path.read_text()[-3000:]


def batch_columns(rng, count, spec):
    """One batch of `count` random but valid pendulum transitions (every value finite)."""
    width = {w: specs.dim(spec, w) for w in ("observation", "action", "privileged")}
    return {
        "env": np.arange(count) % spec["num_envs"],
        "episode": np.zeros(count, np.uint64),
        "step": np.arange(count, dtype=np.uint32),
        "obs": rng.standard_normal((count, width["observation"])).astype(np.float32),
        "action": rng.uniform(-1, 1, (count, width["action"])).astype(np.float32),
        "reward": rng.standard_normal(count).astype(np.float32),
        "next_obs": rng.standard_normal((count, width["observation"])).astype(np.float32),
        "next_privileged": rng.standard_normal((count, width["privileged"])).astype(np.float32),
        "terminated": np.zeros(count, bool),
        "truncated": np.arange(count) == count - 1,
    }


def test_a_python_actor_joins_a_tls_cluster_over_quic_and_every_batch_is_recorded(rwm_bin, tmp_path):
    actor_id = "py-tls"
    rng = np.random.default_rng(7)
    sent = []
    with tls_cluster(rwm_bin, tmp_path, [("actor", actor_id)]) as tls:
        mine = tls.issued[("actor", actor_id)]
        with Cluster(tls.endpoint, tls.cluster, credentials=mine) as c:
            # The learner answers for the cluster's spec over TLS, and the robot fits it.
            theirs = wait("the cluster's spec over TLS", lambda: c.spec(timeout=1.0), 90, tls.proc)
            spec = mujoco_pendulum.pendulum_spec(mujoco_pendulum.URDF, 4)
            assert specs.mismatch(theirs, spec) is None
            actor = Actor(c, actor_id, spec)
            for _ in range(6):
                cols = batch_columns(rng, 40, spec)
                actor.send(**cols)
                sent.append(cols)
            assert actor.confirm(timeout=30), "no recorder confirmed the Python actor's batches over TLS"
            epoch, digest = actor.epoch, actor.digest
            actor.close()

    spec_by_topic, batches = log.read(str(tls.run_dir / "mcap"))
    assert f"rwm/{tls.cluster}/actor/{actor_id}/spec" in spec_by_topic
    ours = [b for b in batches if b["actor_id"] == actor_id]
    assert [b["seq"] for b in ours] == list(range(len(sent))), "a gap or a duplicate"
    for b, cols in zip(ours, sent):
        assert (b["epoch"], b["spec_digest"], b["count"]) == (epoch, digest, 40)
        for name, values in cols.items():
            assert np.array_equal(b[name], np.asarray(values).reshape(-1).astype(b[name].dtype)), f"seq {b['seq']}: {name}"
    # The layout test_log's hand-written files copy is the one this real recorder wrote.
    for name in log.files(str(tls.run_dir / "mcap")):
        assert recording_layout(name) == RECORDER_LAYOUT, name


def bare_session(endpoint, ca_pem, timeout_s=4.0):
    """A zenoh client that trusts the cluster's CA but shows no certificate of its own:
    written out here because Cluster refuses a quic/ endpoint without credentials."""
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/timeout_ms", json.dumps({"client": int(timeout_s * 1000), "peer": -1, "router": -1}))
    conf.insert_json5("connect/exit_on_failure", json.dumps({"client": True, "peer": False, "router": False}))
    conf.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(ca_pem)))
    return zenoh.open(conf)


def test_without_a_certificate_of_the_clusters_ca_a_python_client_cannot_join(rwm_bin, tmp_path):
    other = tmp_path / "other-ca"
    credentials(rwm_bin, "init", "--dir", other)
    impostor = credentials(rwm_bin, "issue", "--dir", other, "--role", "actor", "--id", "py-tls")
    with tls_cluster(rwm_bin, tmp_path, [("observer", "py-watch")]) as tls:
        ours = tls.issued[("observer", "py-watch")]

        def joins():
            with Cluster(tls.endpoint, tls.cluster, timeout_s=4.0, credentials=ours) as c:
                return "recorder" in c.alive("recorder") and c.spec(timeout=2.0) is not None

        # The cluster is up and lets a certificate of its CA in: so every refusal below is
        # the TLS layer's doing, not an absent cluster.
        wait("the cluster to take our observer certificate", joins, 90, tls.proc)

        with pytest.raises(ValueError, match="no credentials were given"):
            Cluster(tls.endpoint, tls.cluster)
        with pytest.raises(ConnectionError, match="could not reach"):
            Cluster(f"tcp/127.0.0.1:{tls.port}", tls.cluster, timeout_s=4.0)  # nothing speaks plain TCP there
        with pytest.raises(zenoh.ZError):
            bare_session(tls.endpoint, tls.ca / "ca.pem").close()  # mutual TLS: no certificate, no link
        with pytest.raises(ConnectionError, match="--tls-dir"):
            Cluster(tls.endpoint, tls.cluster, timeout_s=4.0, credentials=impostor)  # another CA signed it

        assert joins(), "after the refusals our own certificate no longer joins"


def router_session(endpoint, ca_pem, folder):
    """A zenoh router in this process, listening on `endpoint` with the certificate in `folder`
    and taking only clients whose certificate `ca_pem` signed (as `rwm launch --tls` does)."""
    creds = Credentials.in_dir(folder)
    conf = zenoh.Config()
    conf.insert_json5("mode", '"router"')
    conf.insert_json5("listen/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(ca_pem)))
    conf.insert_json5("transport/link/tls/enable_mtls", "true")
    conf.insert_json5("transport/link/tls/listen_certificate", json.dumps(creds.cert))
    conf.insert_json5("transport/link/tls/listen_private_key", json.dumps(creds.key))
    return zenoh.open(conf)


def test_a_router_whose_certificate_names_another_host_is_refused(rwm_bin, tmp_path):
    ca = tmp_path / "ca"
    credentials(rwm_bin, "init", "--dir", ca)
    actor = credentials(rwm_bin, "issue", "--dir", ca, "--role", "actor", "--id", "py")
    # Both router certificates are signed by the cluster's CA; only one names 127.0.0.1
    # (the default hosts), the other a machine elsewhere (192.0.2.1, a documentation address).
    here = credentials(rwm_bin, "issue", "--dir", ca, "--role", "launcher", "--id", "here")
    elsewhere = credentials(rwm_bin, "issue", "--dir", ca, "--role", "launcher", "--id", "elsewhere", "--host", "192.0.2.1")
    for folder, named in ((elsewhere, False), (here, True)):
        endpoint = f"quic/127.0.0.1:{free_udp_port()}"
        router = router_session(endpoint, ca / "ca.pem", folder)
        try:
            if named:
                Cluster(endpoint, timeout_s=10.0, credentials=actor).close()
            else:
                with pytest.raises(ConnectionError, match="--tls-host"):
                    Cluster(endpoint, timeout_s=4.0, credentials=actor)
        finally:
            router.close()


def test_credentials_are_checked_before_connecting(rwm_bin, tmp_path):
    ca = tmp_path / "ca"
    credentials(rwm_bin, "init", "--dir", ca)
    folder = credentials(rwm_bin, "issue", "--dir", ca, "--role", "actor", "--id", "py")
    assert sorted(p.name for p in (tmp_path / "ca" / "actor-py").iterdir()) == ["ca.pem", "cert.pem", "key.pem"]
    broken = tmp_path / "no-key"
    shutil.copytree(folder, broken)
    (broken / "key.pem").unlink()
    with pytest.raises(FileNotFoundError, match=r"private key .*key\.pem is missing.*rwm credentials issue"):
        Cluster("quic/127.0.0.1:1", credentials=broken)
    with pytest.raises(FileNotFoundError, match=r"CA certificate .*nowhere.*ca\.pem"):
        Cluster("quic/127.0.0.1:1", credentials=tmp_path / "nowhere")
    with pytest.raises(ValueError, match="use quic/HOST:PORT"):
        Cluster("tcp/127.0.0.1:1", credentials=folder)
