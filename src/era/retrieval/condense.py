"""A condensed bank: runs of consecutive near-duplicate steps become one entry that remembers them.

Consecutive steps of an episode see nearly the same scene, so a bank of every step pays its
index for copies. :func:`condense` walks each episode's entries in step order and lets a run grow
while the next step is the very next step of the same episode and source, its latent stays within
squared distance ``max_sq_latent`` of the run's first entry, and the run is shorter than
``max_span``. The run becomes its first entry (its latent, action, successor and stored scene: a
real experience that ``era explain`` can show) with the run's mean reliability and ``span`` = the
run's length, so the provenance ``(source, episode, step .. step + span - 1)`` still reaches every
step it replaced. No condition is put on the action: the teacher's command jitters between
consecutive steps of the same scene (VPF's by a median 0.76 m/s on the default data), so an action
condition keeps most entries while dropping those labels was measured to cost nothing.
"""

from __future__ import annotations

import math

import numpy as np

from era.errors import InputError
from era.retrieval.bank import KnowledgeBank


def runs(source: np.ndarray, episode: np.ndarray, step: np.ndarray, z: np.ndarray, max_span: int,
         max_sq_latent: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(first, span)``: the first row of every run and its length, for entries in episode and
    step order (rows that do not follow their predecessor start a run of their own); ``max_sq_latent``
    None: no latent limit, runs of ``max_span``."""
    if not (isinstance(max_span, (int, np.integer)) and max_span >= 1):
        raise InputError(f"max_span: expected an integer >= 1, got {max_span!r}")
    if max_sq_latent is None:
        max_sq_latent = math.inf
    if not max_sq_latent >= 0:  # also refuses NaN
        raise InputError(f"max_sq_latent: expected a squared distance >= 0, got {max_sq_latent!r}")
    n = len(z)
    follows = np.zeros(n, bool)
    follows[1:] = (source[1:] == source[:-1]) & (episode[1:] == episode[:-1]) & (step[1:] == step[:-1] + 1)
    starts = np.flatnonzero(~follows)
    ends = np.append(starts[1:], n)
    first: list[int] = []
    for s, e in zip(starts.tolist(), ends.tolist()):  # one pass per stretch of consecutive steps
        r = s
        while r < e:
            w = min(e, r + max_span)
            if math.isinf(max_sq_latent):
                nxt = w
            else:  # the run ends at the first step whose latent left the first entry's neighbourhood
                far = np.flatnonzero(((z[r + 1 : w] - z[r]) ** 2).sum(1) > max_sq_latent)
                nxt = r + 1 + int(far[0]) if far.size else w
            first.append(r)
            r = nxt
    first_rows = np.asarray(first, np.int64)
    return first_rows, np.diff(np.append(first_rows, n)).astype(np.int32)


def condense(bank: KnowledgeBank, max_span: int, max_sq_latent: float | None = None) -> tuple[KnowledgeBank, np.ndarray]:
    """The bank with each run of :func:`runs` as one entry; also returns the kept rows of ``bank``.

    The bank's entries must be in episode and step order within each source (an expert bank is).
    """
    if np.any(bank.span != 1):
        raise InputError("bank: already condensed (an entry spans several steps)")
    first, span = runs(bank.source, bank.episode, bank.step, bank.z, max_span, max_sq_latent)
    reliability = np.add.reduceat(bank.reliability, first) / span if len(first) else bank.reliability[:0]
    out = KnowledgeBank(bank.dim, bank.requested, bank.index_config)
    out.add(bank.z[first], bank.action[first], bank.z_next[first], bank.source[first], bank.episode[first],
            bank.step[first], reliability.astype(np.float32), span)
    return out, first
