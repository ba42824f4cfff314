"""Seeds of the random streams: one home for how a run's seed becomes each stream's seed.

The linear formulas are the ones the planar datasets' bytes and the training runs' batch
order were made with; new streams mix their parts with NumPy's ``SeedSequence``.
"""

from __future__ import annotations

import numpy as np

#: Multipliers of the linear streams: ``seed * m + index``.
LINEAR_STREAMS = {"shard": 1_000_003, "blanks": 1_000_003, "epoch": 7919}


def stream_seed(seed: int, stream: str, index: int) -> int:
    """The seed of element ``index`` (a shard, a step, an epoch) of ``stream``."""
    return seed * LINEAR_STREAMS[stream] + index


def mixed_seed(*parts: int) -> int:
    """A 63-bit seed from any integers (independent streams for any tuple of parts)."""
    return int(np.random.SeedSequence(list(parts)).generate_state(1, np.uint64)[0] >> 1)
