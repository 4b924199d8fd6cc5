"""Shared helpers: the rwm binary, free loopback ports."""

import os
import socket
import sys

import pytest

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.abspath(os.path.join(HERE, "..", "..", ".."))
sys.path.insert(0, os.path.join(HERE, ".."))
sys.path.insert(0, os.path.join(HERE, "..", "examples"))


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
