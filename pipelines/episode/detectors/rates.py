"""Per-frame error rates of the ``noisy:`` detectors, derived from their noise models, and the
frames they are counted over (shared with calibration, `pipelines.episode.detectors.calibrate`).

The rates are those of `pipelines.episode.detectors.model` (per frame, "shows the target" = the
frame's annotation has a box of it), averaged uniformly over the scene's frames and, pooled, over
its *present targets* (`present_targets`: the instances the ``avdb`` protocol searches for). For a
target and a frame, let k be the frame's boxes of the target and m its boxes of other instances
(background, id 0, never counts: it is never relabelled). A frame with k >= 1 is missed when
every target box is dropped *and* no other box is relabelled as the target; a frame with k = 0 is
a false positive when at least one other box is relabelled.

``model=per-box`` (each box's fate independent, P(drop) = R, P(relabel) = Q):

    P(miss | frame) = R^k (1 - Q)^m,      P(false positive | frame) = 1 - (1 - Q)^m.

AVD annotates each instance at most once per frame (k = 1), so with Q = 0 the per-frame miss is
R itself; with Q > 0 the relabelled boxes of a frame that shows the target hide some misses. The
per-frame false-positive rate grows with the clutter: Q = 0.1 with four other boxes is 0.34.

``model=counts`` (the paper's: exactly M = round(R N) of the target's N boxes dropped, exactly
F = min(round(Q N), O) of the scene's O boxes of other instances relabelled, each a uniform subset,
the two drawn independently): the expectation over the seed's draw, hypergeometric,

    P(all k dropped) = prod_{j<k} (M - j) / (N - j),   P(none of m relabelled) = prod_{j<m} (O - F - j) / (O - j),
    P(miss | frame) = P(all k dropped) P(none of m relabelled),   P(fp | frame) = 1 - P(none of m relabelled).

With k = 1 the miss is M / N = R up to rounding. The false positives are a number of boxes tied
to the target's own count N, spread over the O boxes of every frame, so the per-frame rate is
far below Q: on Home_001_2 (targets in 7-25 % of its 1392 frames, about four other boxes a frame)
Q = 0.4 and 0.8 give 0.057 and 0.108 per frame that does not show the target, pooled
(`declared_model` computes them).
"""

from __future__ import annotations

import numpy as np

from mapping.avd import AvdScene
from pipelines.episode.detectors.base import BACKGROUND_ID
from pipelines.episode.detectors.model import DetectorModel


def exact_count(ratio: float, n: int) -> int:
    """``round(ratio * n)``, halves rounded up (not to even): the paper's "r × N boxes"."""
    return int(np.floor(ratio * n + 0.5))


def present_targets(scene: AvdScene) -> list[tuple[str, frozenset[int]]]:
    """(name, ids) of the scene's present instances that some frame shows, by name: the targets
    calibration and pooled rates run over (the ``avdb`` protocol's)."""
    shown = {b.instance_id for im in scene.images for b in im.boxes}
    ids = scene.instance_ids
    return [(n, frozenset({ids[n]})) for n in sorted(set(scene.present_instances)) if n in ids and ids[n] in shown]


def frame_box_counts(scene: AvdScene, target_ids: frozenset[int]) -> np.ndarray:
    """int64 (n_frames, 2), frames in the scene's (name) order: per frame, its boxes of the target
    (k) and of other instances but background (m)."""
    out = np.zeros((len(scene.images), 2), dtype=np.int64)
    for i, im in enumerate(scene.images):
        for b in im.boxes:
            if b.instance_id in target_ids:
                out[i, 0] += 1
            elif b.instance_id != BACKGROUND_ID:
                out[i, 1] += 1
    return out


def _all_drawn(k: np.ndarray, drawn: int, pool: int) -> np.ndarray:
    """P(k given items are all in a uniform `drawn`-subset of `pool` items), per entry of k."""
    kmax = int(k.max(initial=0))
    steps = np.array([(drawn - j) / (pool - j) if pool > j else 0.0 for j in range(kmax)], dtype=np.float64)
    table = np.concatenate([[1.0], np.cumprod(np.clip(steps, 0.0, 1.0))])
    return table[k]


def _none_drawn(m: np.ndarray, drawn: int, pool: int) -> np.ndarray:
    """P(none of m given items is in a uniform `drawn`-subset of `pool` items), per entry of m."""
    mmax = int(m.max(initial=0))
    steps = np.array([(pool - drawn - j) / (pool - j) if pool > j else 0.0 for j in range(mmax)], dtype=np.float64)
    table = np.concatenate([[1.0], np.cumprod(np.clip(steps, 0.0, 1.0))])
    return table[m]


def expected_errors(counts: np.ndarray, noise_model: str, miss: float, fp: float) -> tuple[float, int, float, int]:
    """(expected missed frames, frames showing the target, expected false-positive frames, frames
    not showing it) of one target under a noise model (the module docstring), from its
    `frame_box_counts`."""
    k, m = counts[:, 0], counts[:, 1]
    shows = k > 0
    if noise_model == "per-box":
        quiet = (1.0 - fp) ** m.astype(np.float64)  # no other box relabelled
        lost = miss ** k.astype(np.float64)  # every target box dropped
    elif noise_model == "counts":
        n, pool = int(k.sum()), int(m.sum())
        quiet = _none_drawn(m, min(exact_count(fp, n), pool), pool)
        lost = _all_drawn(k, exact_count(miss, n), n)
    else:
        raise ValueError(f"unknown noise model {noise_model!r}")
    return float((lost * quiet)[shows].sum()), int(shows.sum()), float((1.0 - quiet)[~shows].sum()), int((~shows).sum())


def declared_model(scene: AvdScene, noise_model: str, miss: float, fp: float, target_ids: frozenset[int] | None = None) -> DetectorModel:
    """The per-frame model a ``noisy:`` detector declares: for `target_ids`, or pooled over
    `present_targets` (events and frames summed over them) when None."""
    targets = [ids for _, ids in present_targets(scene)] if target_ids is None else [frozenset(target_ids)]
    e_miss = n_show = e_fp = n_absent = 0.0
    for ids in targets:
        a, b, c, d = expected_errors(frame_box_counts(scene, ids), noise_model, miss, fp)
        e_miss, n_show, e_fp, n_absent = e_miss + a, n_show + b, e_fp + c, n_absent + d
    source = f"declared:{noise_model},miss={miss:g},fp={fp:g}"
    return DetectorModel(e_miss / n_show if n_show else 0.0, e_fp / n_absent if n_absent else 0.0, None, source)
