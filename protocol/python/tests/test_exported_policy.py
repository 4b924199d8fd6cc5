"""An exported policy off rwm: its ONNX graph in onnxruntime gives rwm's own actions, and
`rwm run-policy` drives the simulated robot with it behind the watchdog."""

import json
import subprocess

import numpy as np
import onnx
import onnxruntime as ort
import pytest

from rwm_client.policy import Policy

# float32 through a 3 x 128 MLP: onnxruntime's Gemm sums in another order than libtorch and
# numpy, so the difference grows with the output's size (1.3e-5 at |mu| = 9 was seen).
TOLERANCE = 1e-5


def largest_excess(got, want):
    """The largest difference beyond TOLERANCE x (1 + |want|); at most 0 when they agree."""
    return float(np.max(np.abs(got - want) - TOLERANCE * (1 + np.abs(want))))


@pytest.fixture(scope="module")
def exported(rwm_bin, tmp_path_factory):
    """A pendulum policy after one PPO iteration, exported with `rwm export`."""
    root = tmp_path_factory.mktemp("policy")
    trained, out = root / "mf", root / "export"
    subprocess.run(
        [rwm_bin, "train-model-free", "--robot", "pendulum", "--iterations", "1", "--envs", "8", "--save", str(trained)],
        check=True, capture_output=True,
    )
    subprocess.run(
        [rwm_bin, "export", "--policy", str(trained), "--robot", "pendulum", "--out", str(out)],
        check=True, capture_output=True, text=True,
    )
    return out


def test_onnxruntime_gives_the_actions_of_rwm_and_of_numpy(exported):
    model = onnx.load(str(exported / "policy.onnx"))
    onnx.checker.check_model(model, full_check=True)
    meta = json.loads((exported / "policy.json").read_text())
    props = {p.key: p.value for p in model.metadata_props}
    assert (props["robot"], props["task"], props["spec_digest"]) == (meta["robot"], meta["task"], meta["spec_digest"])

    session = ort.InferenceSession(str(exported / "policy.onnx"), providers=["CPUExecutionProvider"])
    assert [i.name for i in session.get_inputs()] == ["obs"]
    assert [o.name for o in session.get_outputs()] == ["mu", "action"]

    # The self-test rows (rwm's libtorch actions, two of them far outside the normalizer's
    # range), then random observations for numpy alone, one row and a batch.
    obs = np.asarray(meta["self_test"]["observations"], np.float32)
    want = np.asarray(meta["self_test"]["actions"], np.float32)
    mu, action = session.run(None, {"obs": obs})
    assert mu.shape == want.shape
    assert largest_excess(mu, want) <= 0, np.max(np.abs(mu - want))
    np.testing.assert_array_equal(action, np.clip(mu, -1, 1))

    policy = Policy.load(str(exported))
    rng = np.random.default_rng(0)
    for rows in (1, 257):
        x = (rng.standard_normal((rows, policy.obs_dim)) * 3).astype(np.float32)
        (mu,) = session.run(["mu"], {"obs": x})
        want = policy.mean_action(x)
        assert largest_excess(mu, want) <= 0, np.max(np.abs(mu - want))


def test_run_policy_holds_the_default_pose_under_injected_faults_and_reports_latency(rwm_bin, exported):
    done = subprocess.run(
        [rwm_bin, "run-policy", "--policy", str(exported), "--robot", "pendulum", "--steps", "120",
         "--recover-steps", "5", "--inject", "lost_link@20+3", "--inject", "non_finite_action@60",
         "--inject", "non_finite_observation@90"],
        check=True, capture_output=True, text=True, timeout=60,
    )
    summary = json.loads(done.stdout.strip().splitlines()[-1])
    assert summary["steps"] == 120 and summary["connect"] == "sim"
    faults = summary["faults"]
    # A loaded machine may add late steps of its own; the injected ones are always there.
    assert faults["lost_link"] >= 3 and faults["non_finite_action"] >= 1 and faults["non_finite_observation"] >= 1, faults
    assert faults["recoveries"] >= 3 and faults["held_steps"] >= 3 * 5, faults
    for part in ("step", "forward"):
        latency = summary["latency_ms"][part]
        assert 0 < latency["p50"] <= latency["p99"] <= latency["max"], summary["latency_ms"]
    assert "holding the default pose" in done.stderr and "p99" in done.stderr
