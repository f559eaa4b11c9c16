"""Resolve NAVSIM's per-track "ignore after the first harmless contact" rule for a list of contact events."""
from __future__ import annotations

import numpy as np


def counted_violations(proposal: np.ndarray, track: np.ndarray, order: np.ndarray, violation: np.ndarray,
                       num_tracks: int) -> np.ndarray:
    """Which violating events count, given that a harmless event puts the track on the proposal's ignore list.

    NAVSIM walks the events in time order; a non-violating contact adds the track to an ignore list, so any later
    event with that track is skipped, while violating contacts never add it. An event therefore counts iff it
    violates and no harmless event of the same (proposal, track) came strictly earlier.
    :param proposal, track, order, violation: (E,) per event (order = position in NAVSIM's loop).
    :return: (E,) bool.
    """
    if len(proposal) == 0:
        return np.zeros(0, dtype=bool)
    key = proposal.astype(np.int64) * num_tracks + track
    first_harmless = np.full(int(key.max()) + 1, np.iinfo(np.int64).max, dtype=np.int64)
    harmless = ~violation
    np.minimum.at(first_harmless, key[harmless], order[harmless].astype(np.int64))
    return violation & (order < first_harmless[key])
