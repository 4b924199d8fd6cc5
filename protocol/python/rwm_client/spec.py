"""Robot specs: building the layouts, the spec digest, and the check that a robot fits a cluster.

The digest (what every TransitionBatch and Weights message names in `spec_digest`) is the
SHA-256, in lower-case hex, of the spec's proto3 bytes with `protocol_version` = 0,
`actor_id` = "" and `num_envs` = 0: two actors of one cluster may differ only in those.
"""

import hashlib

from . import wire


def layout(*fields):
    """A VectorLayout from (name, size, unit) triples, offsets in order."""
    out, offset = [], 0
    for name, size, unit in fields:
        out.append({"name": name, "offset": offset, "size": size, "unit": unit})
        offset += size
    return {"fields": out, "dim": offset}


def dim(spec, which):
    """Width of one of the spec's vectors ("observation", "action", ...): 0 when absent."""
    lay = spec.get(which)
    return 0 if lay is None else int(lay.get("dim", 0))


def spec_digest(spec):
    """SHA-256 (hex) of the parts of a spec that must agree across a cluster."""
    canonical = dict(spec, protocol_version=0, actor_id="", num_envs=0)
    return hashlib.sha256(wire.encode("RobotSpec", canonical)).hexdigest()


def urdf_digest(path):
    """SHA-256 (hex) of a URDF file's bytes, as RobotSpec.urdf_digest."""
    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


def mismatch(cluster, actor):
    """The first field in which `actor` differs from the cluster's spec, as a sentence; None if it fits."""
    for name in ("robot", "task", "urdf_digest", "dt", "substeps", "episode_steps"):
        if cluster.get(name) != actor.get(name):
            return f"{name}: the cluster runs {cluster.get(name)!r}, this actor has {actor.get(name)!r}"
    for name in ("observation", "action", "privileged", "policy_observation", "command"):
        c, a = cluster.get(name) or {}, actor.get(name) or {}
        describe = lambda l: [(f["name"], f["size"]) for f in l.get("fields", [])]  # noqa: E731
        if describe(c) != describe(a):
            return f"{name} layout: the cluster runs {describe(c)}, this actor has {describe(a)}"
    if list(cluster.get("contact_indices", [])) != list(actor.get("contact_indices", [])):
        return "contact_indices differ"
    if spec_digest(cluster) != spec_digest(actor):
        return "the specs differ in units or in a field this client does not name"
    return None
