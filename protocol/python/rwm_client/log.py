"""Reading a run's MCAP files: every actor's spec and transition batches, decoded."""

import glob
import os

from mcap.reader import make_reader

from . import wire


def files(path):
    """The .mcap files at `path` (a file, or a folder searched recursively), in name order."""
    if os.path.isfile(path):
        return [path]
    return sorted(glob.glob(os.path.join(path, "**", "*.mcap"), recursive=True))


def read(path):
    """(specs by topic, batches) of every file at `path`; batches as decoded dicts, in log order."""
    specs, batches = {}, []
    for name in files(path):
        with open(name, "rb") as f:
            for schema, channel, message in make_reader(f).iter_messages():
                if schema.name == "rwm.v1.RobotSpec":
                    specs[channel.topic] = wire.decode("RobotSpec", message.data)
                elif schema.name == "rwm.v1.TransitionBatch":
                    b = wire.decode("TransitionBatch", message.data)
                    b["log_time_ns"] = message.log_time
                    batches.append(b)
    return specs, batches
