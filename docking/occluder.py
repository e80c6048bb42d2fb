"""Telling an occluder's edge from the object in the depth of a detection box's core.

The paper's estimate is the closest point in the box. The core (`docking.estimates.localise_in_box_core`)
keeps background and occluders at the box's border out, but furniture whose edge cuts *into* the
core (an object half hidden under an armchair, seen as a few pixels) still holds the closest reading.
A box is drawn around the object's visible pixels, so the core is mostly the object: its readings
form one thin *depth layer* holding most of them, and a nearer layer holding fewer is the occluder.
Ranges are metres from the camera.
"""

from __future__ import annotations

import numpy as np

#: Share of a box core's readings the object's own depth layer holds at least.
OBJECT_LAYER_SHARE = 0.5


def object_layer_rank(sorted_rng: np.ndarray, k: int, layer_m: float, share: float = OBJECT_LAYER_SHARE) -> int:
    """Rank, into ascending ranges `sorted_rng` (metres), of the closest reading of the object's layer.

    A layer starting at rank j is the readings whose range lies in ``[r_j, r_j + layer_m]``. The
    answer is `k` (the plain rule's rank) when the layer from `k` holds at least `share` of the
    readings, else the first rank j > k whose layer does; `k` when none does (no layer stands out:
    the plain rule stands).
    """
    m = sorted_rng.size
    # readings in each rank's layer: those up to the first range beyond r_j + layer_m
    counts = np.searchsorted(sorted_rng, sorted_rng + layer_m, side="right") - np.arange(m)
    big = np.flatnonzero(counts[k:] >= share * m)
    return k + int(big[0]) if big.size else k
