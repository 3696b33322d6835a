"""Seeds derived from a base seed and keys, so that every task is reproducible on its own."""

from __future__ import annotations

import numpy as np


def derive_seed(*keys: int | str) -> int:
    """A 32-bit seed determined by ``keys`` (ints or strings), independent of run order."""
    ints = [k if isinstance(k, int) else int.from_bytes(k.encode(), "little") % (2**32) for k in keys]
    return int(np.random.SeedSequence(ints).generate_state(1)[0])
