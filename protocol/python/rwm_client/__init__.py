"""rwm_client: attach robots written in Python to an rwm cluster, run its policy in numpy,
watch its metrics and read its MCAP recordings. The protocol is protocol/PROTOCOL.md."""

from . import spec, wire
from .policy import Policy, PolicyError, read_safetensors

__all__ = ["spec", "wire", "Policy", "PolicyError", "read_safetensors"]
