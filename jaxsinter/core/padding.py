"""Padded lengths of pair lists: one geometric ladder, so that runs whose pair counts differ a little
share one compiled program (a pair list's length is a static shape of every step that uses it)."""
from __future__ import annotations

import math


def capacity_class(n_pairs: int, smallest: int = 1024, multiple: int = 64) -> int:
    """The padded length for ``n_pairs`` pairs: the next rung of smallest * 2^(k/4) (k >= 0), rounded
    up to a multiple of ``multiple``; at most 19 % (one rung) above ``n_pairs`` once past ``smallest``."""
    k = max(0, math.ceil(4.0 * math.log2(max(n_pairs, 1) / smallest) - 1e-9))
    return int(math.ceil(smallest * 2.0 ** (k / 4.0) / multiple) * multiple)
