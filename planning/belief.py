"""Beliefs over the hidden state.

`CategoricalBelief`: the exact posterior over the target's candidate cell in the active-search
POMDP. The pose and the visited set are known, so the belief is a distribution b over the K
candidate columns, and an observation o at pose p updates it by Bayes' rule with the detector
model:

    b'(t) ∝ b(t) · P(o | seen(p, t)),   P(1 | seen) = 1 - miss,  P(1 | not seen) = false positive.

Only the columns seen from p get a different factor from the rest, so an update is one pass over
K plus a gather over the seen columns, then the sum and the division, all in one compiled call
(`_bayes`; the update runs every real step, and a numpy call each for the product, the sum and
the quotient cost more than the arithmetic).

`ParticleBelief`: POMCP's unweighted particle belief over packed model states, updated by
POMCP's rejection filter with reinvigoration (`update_particles`, compiled here like the engine:
it steps the model's generative model); used by the validation models. The active-search planner
keeps its particles as target cells, filters them with the model's own compiled filter
(`ActiveSearch.filter_targets`) and reinvigorates them from the exact posterior
(`planning.planner`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from mapping.visibility import VisibilityCache
from planning.entry import array_kind, entry_point
from planning.models.base import Model
from planning.rng import randint, sample_categorical, state_address


def entropy(p: np.ndarray) -> float:
    """Shannon entropy of a probability vector, nats."""
    p = p[p > 0]
    return float(-(p * np.log(p)).sum())


class CategoricalBelief:
    """Exact posterior over K candidate cells given (pose, observation) history and a detector model."""

    def __init__(
        self,
        prior: np.ndarray,
        visibility: VisibilityCache,
        miss_probability: float = 0.0,
        false_positive_probability: float = 0.0,
        recovery_error_probability: float = 0.1,
    ):
        self.prior = _normalised_prior(prior, visibility.n_candidates)
        self.visibility = visibility
        self.miss = float(miss_probability)
        self.false_positive = float(false_positive_probability)
        self.recovery_error = float(recovery_error_probability)
        self.probs = self.prior.copy()
        self.history: list[tuple[int, int]] = []
        self.recovered = False  # True once an update contradicted the detector model

    def likelihood(self, pose: int, observation: int, miss: float, false_positive: float) -> np.ndarray:
        """P(observation | target in each column) at `pose`, float64 (K,)."""
        w = np.full(self.visibility.n_candidates, false_positive if observation else 1.0 - false_positive)
        w[self.visibility.seen_from(pose)] = (1.0 - miss) if observation else miss
        return w

    def update(self, pose: int, observation: int) -> bool:
        """Condition on `observation` (0/1) at `pose`. Returns True if the belief had to recover.

        Recovery: when the observation has probability zero under the current belief (say a
        detection at a pose that sees no remaining candidate, under a deterministic detector
        model), the posterior is recomputed from the prior over the whole history with each
        detector error rate raised to at least `recovery_error_probability`.
        """
        self.history.append((int(pose), int(observation)))
        seen = self.visibility.seen_from(pose)
        probs = self.probs
        out = np.empty_like(probs)
        fp = self.false_positive
        unseen = fp if observation else 1.0 - fp
        args = (probs, seen, float(unseen), float((1.0 - self.miss) if observation else self.miss), out)
        kind = (array_kind(probs), array_kind(seen))
        bayes = _BAYES.get(kind)
        if bayes is None:  # the update runs every real step: `planning.entry`; the other arguments are floats
            bayes = _BAYES[kind] = entry_point(_bayes, *args)
        if bayes(*args) > 1e-300:
            self.probs = out
            return False
        self.recovered = True
        self.probs = self._recompute(max(self.miss, self.recovery_error), max(self.false_positive, self.recovery_error))
        return True

    def _recompute(self, miss: float, false_positive: float) -> np.ndarray:
        log_b = np.log(np.maximum(self.prior, 1e-300))
        for pose, obs in self.history:
            log_b += np.log(self.likelihood(pose, obs, miss, false_positive))
        log_b -= log_b.max()
        b = np.exp(log_b) * (self.prior > 0)
        return b / b.sum()

    def sample(self, n: int, rng: np.ndarray) -> np.ndarray:
        """int64 (n,) candidate columns drawn from the posterior with generator `rng` (`planning.rng`)."""
        return sample_categorical(self.probs, n, rng)

    def entropy(self) -> float:
        return entropy(self.probs)


#: `_bayes`' compiled entry points by the kinds of its array arguments (`planning.entry.array_kind`),
#: shared by every belief of the process (resolving one costs ~0.2 ms, a belief per episode)
_BAYES: dict = {}


@njit(cache=True)
def _bayes(probs, seen, unseen_factor, seen_factor, out):
    """Bayes' rule into `out`: ``out = probs * unseen_factor``, then ``out[seen] = probs[seen] *
    seen_factor`` (the products ``probs * likelihood(...)`` gives, so the same bits), its sum
    `total` as numpy's ``out.sum()`` computes it (`_pairwise_sum`), and, when ``total > 1e-300``,
    ``out /= total`` (IEEE division, as numpy's). Returns `total` (at most 1e-300: `out` is left
    unnormalised and the caller recovers)."""
    for i in range(probs.shape[0]):
        out[i] = probs[i] * unseen_factor
    for j in range(seen.shape[0]):
        out[seen[j]] = probs[seen[j]] * seen_factor
    total = _pairwise_sum(out)
    if total > 1e-300:
        for i in range(out.shape[0]):
            out[i] = out[i] / total
    return total


@njit(cache=True)
def _pairwise_sum(a):
    """The sum of float64 `a` grouped as numpy's pairwise summation of a contiguous array groups it
    (numpy 2.x ``pairwise_sum``: a range of more than 128 is halved at a multiple of 8, the halves
    summed first; a range of 8..128 in 8 interleaved accumulators), so the same bits as
    ``a.sum()``: the posterior stays the one the numpy code computed (a test compares the two;
    a plain loop rounds differently). The recursion runs on an explicit stack: numba's on-disk
    cache loads a self-recursive function broken (it crashed here, numba 0.68)."""
    n = a.shape[0]
    if n < 8:
        res = 0.0
        for i in range(n):
            res += a[i]
        return res
    # frames (lo, n, stage): stage 0 = sum the left half next, 1 = the right half, 2 = add them
    f_lo = np.empty(130, dtype=np.int64)  # depth <= log2(n / 64) + 1 < 64 frames
    f_n = np.empty(130, dtype=np.int64)
    f_stage = np.empty(130, dtype=np.int64)
    sums = np.empty(130, dtype=np.float64)  # partial sums of finished ranges, in order
    f_lo[0], f_n[0], f_stage[0] = 0, n, 0
    top = 1
    n_sums = 0
    while top > 0:
        lo, m, stage = f_lo[top - 1], f_n[top - 1], f_stage[top - 1]
        if m <= 128:
            sums[n_sums] = _block_sum(a, lo, m)
            n_sums += 1
            top -= 1
            continue
        half = m // 2
        half -= half % 8
        if stage == 2:
            sums[n_sums - 2] = sums[n_sums - 2] + sums[n_sums - 1]
            n_sums -= 1
            top -= 1
            continue
        f_stage[top - 1] = stage + 1
        f_lo[top] = lo if stage == 0 else lo + half
        f_n[top] = half if stage == 0 else m - half
        f_stage[top] = 0
        top += 1
    return sums[0]


@njit(cache=True, inline="always")
def _block_sum(a, lo, n):
    """numpy's sum of ``a[lo:lo + n]`` for 8 <= n <= 128: 8 interleaved accumulators, then the rest."""
    r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
    r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    end = lo + n - n % 8
    i = lo + 8
    while i < end:
        r0 += a[i]
        r1 += a[i + 1]
        r2 += a[i + 2]
        r3 += a[i + 3]
        r4 += a[i + 4]
        r5 += a[i + 5]
        r6 += a[i + 6]
        r7 += a[i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < lo + n:
        res += a[i]
        i += 1
    return res


def _normalised_prior(prior: np.ndarray | None, k: int) -> np.ndarray:
    if prior is None:
        return np.full(k, 1.0 / k)
    p = np.asarray(prior, dtype=np.float64)
    if p.shape != (k,):
        raise ValueError(f"prior must have shape ({k},) (one weight per candidate cell), got {p.shape}")
    if not np.all(np.isfinite(p)) or (p < 0).any() or not p.sum() > 0:
        raise ValueError("prior must be finite, non-negative and not all zero")
    return p / p.sum()


@dataclass(frozen=True)
class ParticleUpdate:
    """What a particle-filter update did.

    Attributes:
        n_kept: particles accepted by rejection sampling.
        n_reinvigorated: particles added by reinvigoration.
        recovered: True if no particle explained the observation and the belief was rebuilt.
    """

    n_kept: int
    n_reinvigorated: int
    recovered: bool


class ParticleBelief:
    """POMCP's unweighted particle belief over a model's packed states."""

    def __init__(self, particles: np.ndarray, tries_per_particle: int = 8):
        self.particles = np.ascontiguousarray(particles, dtype=np.int64)
        self.n = self.particles.shape[0]
        self.tries_per_particle = tries_per_particle

    def update(self, model: Model, action: int, observation: int, rng: np.ndarray) -> ParticleUpdate:
        """Rejection filter + reinvigoration; if no particle explains the observation, keep the
        particles propagated through `action` without conditioning (and report it)."""
        out, kept, reinv = update_particles(
            model, self.particles, action, observation, self.n, self.tries_per_particle * self.n, True, rng
        )
        if kept == 0:
            self.particles = propagate(model, self.particles, action, rng)
            return ParticleUpdate(0, 0, True)
        self.particles = out
        return ParticleUpdate(kept, reinv, False)


# -- the particle filter (compiled) ------------------------------------------------------------


def update_particles(
    model: Model, particles: np.ndarray, action: int, observation: int, n_out: int, max_tries: int,
    reinvigorate: bool, rng: np.ndarray,
) -> tuple[np.ndarray, int, int]:  # fmt: skip
    """POMCP's particle filter after the real (action, observation).

    Rejection sampling: draw a particle, step it with `action`, keep the successor if its simulated
    observation equals the real one, until `n_out` are kept or `max_tries` draws are spent. If that
    leaves the belief thin (fewer than `n_out`) and `reinvigorate`, fill up with local
    transformations of kept particles (``model.perturb``) consistent with the observation
    (``model.consistent``), within another `max_tries` draws; then with copies of kept particles.

    Returns (particles int64 (n_out,) — meaningless where n_kept == 0 —, n_kept by rejection,
    n_reinvigorated).
    """
    out, n_kept, n_reinv = _update_particles(
        model.params, np.ascontiguousarray(particles, dtype=np.int64), int(action), int(observation),
        int(n_out), int(max_tries), bool(reinvigorate), state_address(rng),
    )  # fmt: skip
    return out, int(n_kept), int(n_reinv)


@njit(cache=True)
def _update_particles(model, particles, action, observation, n_out, max_tries, reinvigorate, rng):
    out = np.empty(n_out, dtype=np.int64)
    n = 0
    tries = 0
    n_in = particles.shape[0]
    while n < n_out and tries < max_tries:
        tries += 1
        model.begin_simulation()
        s2, o, r, term = model.step(particles[randint(rng, n_in)], action, rng)
        if o == observation:
            out[n] = s2
            n += 1
    n_kept = n
    if n_kept == 0:
        return out, 0, 0
    if reinvigorate:
        tries = 0
        while n < n_out and tries < max_tries:
            tries += 1
            s = model.perturb(out[randint(rng, n_kept)], rng)
            if model.consistent(s, action, observation, rng):
                out[n] = s
                n += 1
    n_reinv = n - n_kept
    while n < n_out:
        out[n] = out[randint(rng, n_kept)]
        n += 1
    return out, n_kept, n_reinv


def propagate(model: Model, particles: np.ndarray, action: int, rng: np.ndarray) -> np.ndarray:
    """Each particle stepped with `action`, not conditioned on any observation (belief recovery)."""
    return _propagate(model.params, np.ascontiguousarray(particles, dtype=np.int64), int(action), state_address(rng))


@njit(cache=True)
def _propagate(model, particles, action, rng):
    out = np.empty_like(particles)
    for i in range(particles.shape[0]):
        model.begin_simulation()
        out[i] = model.step(particles[i], action, rng)[0]
    return out
