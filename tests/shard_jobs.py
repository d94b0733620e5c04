"""Jobs for shard processes that the tests send; torch-free, so importing them adds nothing to a child."""

import sys


def loaded_modules(index, shard, on_step, should_stop):
    """The names of the modules the shard's process has imported."""
    return sorted(sys.modules)
