"""Reading a run's MCAP files: every actor's spec and transition batches, decoded.

Each transition batch is read once. A batch is identified by (actor_id, epoch, seq)
(protocol/PROTOCOL.md, "Actors"), and a recording can hold one twice: a recorder that is
killed, or holds on a full disk, after it wrote a batch but before it confirmed it leaves
that batch in its file, and the actor resends it to the next file or recorder. Like rwm's
own reader (`read_dataset`, protocol/src/log/reader.rs) `read` keeps the first copy in
reading order (files in name order, the messages of each file in the order they were
written) and drops the others.

Such a file is often unfinished (no summary, no footer). It is read, as rwm's reader reads
it, up to its last complete chunk.
"""

import glob
import os
import struct
import warnings

from mcap.exceptions import EndOfFile, RecordLengthLimitExceeded
from mcap.reader import NonSeekingReader

from . import wire


class TruncatedRecording(UserWarning):
    """A file ends early (its recorder was killed, or its disk filled): read up to its last complete chunk."""


def files(path):
    """The .mcap files at `path` (a file, or a folder searched recursively), in name order."""
    if os.path.isfile(path):
        return [path]
    return sorted(glob.glob(os.path.join(path, "**", "*.mcap"), recursive=True))


def batch_key(batch):
    """What identifies a batch across files and recorders: (actor_id, epoch, seq)."""
    return (batch["actor_id"], batch["epoch"], batch["seq"])


def messages(name):
    """(schema, channel, message) of the MCAP file `name`, in the order written.

    Read front to back rather than through the summary at the end, so that an unfinished
    file reads too: up to its last complete record, with a TruncatedRecording warning.
    """
    with open(name, "rb") as f:
        try:
            yield from NonSeekingReader(f).iter_messages(log_time_order=False)
        except (EndOfFile, struct.error, RecordLengthLimitExceeded) as e:
            # A record cut off by the end of the file (struct.error: inside its fixed fields),
            # or the chunk a killed recorder was writing: its length is still the writer's
            # placeholder (2^64 - 1), patched only when the chunk ends.
            warnings.warn(
                f"{name} ends early ({type(e).__name__}: {e}): read up to its last complete chunk",
                TruncatedRecording,
                stacklevel=2,
            )


def read(path, keep_repeats=False):
    """(specs by topic, batches) of every file at `path`; batches as decoded dicts in reading
    order (files in name order, each file in written order), each with its `log_time_ns`.

    A batch found more than once (same actor_id, epoch and seq) is returned once, as its
    first copy; `keep_repeats=True` returns every copy (to see what was recorded twice).
    """
    specs, batches, seen = {}, [], set()
    for name in files(path):
        for schema, channel, message in messages(name):
            if schema is None:
                continue
            if schema.name == "rwm.v1.RobotSpec":
                specs[channel.topic] = wire.decode("RobotSpec", message.data)
            elif schema.name == "rwm.v1.TransitionBatch":
                b = wire.decode("TransitionBatch", message.data)
                key = batch_key(b)
                if key in seen and not keep_repeats:
                    continue
                seen.add(key)
                b["log_time_ns"] = message.log_time
                batches.append(b)
    return specs, batches
