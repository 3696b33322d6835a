"""Seeds derived from a base seed and keys, so that every task is reproducible on its own."""

from __future__ import annotations

import hashlib

import numpy as np


def _key(k: int | str) -> int:
    """A string key becomes 32 bits of a hash of all its bytes (``"era@ep0"`` and ``"era@ep100"``,
    or ``"dataset/medium"`` and ``"dataset/extreme"``, must not share a seed)."""
    if isinstance(k, str):
        return int.from_bytes(hashlib.blake2b(k.encode(), digest_size=4).digest(), "little")
    return k


def derive_seed(*keys: int | str) -> int:
    """A 32-bit seed determined by ``keys`` (ints or strings), independent of run order."""
    return int(np.random.SeedSequence([_key(k) for k in keys]).generate_state(1)[0])
