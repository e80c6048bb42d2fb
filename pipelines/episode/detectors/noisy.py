"""The ``noisy:`` detectors: ground truth with misses and false positives (see the package docstring).

``noisy:`` has two noise models:

- ``counts`` (the default; the POMP paper's robustness study, its Figure 4): for a target with N
  ground-truth boxes in the scene, exactly ``round(miss * N)`` of them are removed and exactly
  ``round(fp * N)`` boxes of other instances are relabelled as the target (fewer only where the
  scene has fewer such boxes). The subsets are drawn once per (scene, target, seed)
  (`NoisyScene`), so every episode of a target sees the same noisy scene; the subsets are the first
  entries of one random permutation each, so a larger ratio keeps the smaller one's subset.
- ``per-box``: each of the target's boxes is dropped with probability ``miss`` and each other
  instance's box is relabelled with probability ``fp``, independently per box, with draws fixed per
  frame for a seed (`PerBoxNoisyDetector`). In a cluttered scene ``fp`` = 0.2 puts a false target
  in nearly every frame: a different experiment from the paper's.

Both declare their per-frame miss and false-positive probabilities (``model``, ``model_for``):
the expectation under their noise model, derived in `pipelines.episode.detectors.rates`.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass, field, replace

import numpy as np

from mapping.avd import AvdScene
from mapping.avd_files import Box
from pipelines.episode.detectors.base import BACKGROUND_ID, Detection, best_first
from pipelines.episode.detectors.ground_truth import others_as_themselves
from pipelines.episode.detectors.model import DetectorModel
from pipelines.episode.detectors.rates import declared_model, exact_count

#: The ``model=`` values of ``noisy:``, the default first.
NOISE_MODELS = ("counts", "per-box")
#: What each noise model does at a sweep ratio r, per sweep kind (as sweep reports state it).
NOISE_MODEL_DEFINITIONS = {
    "counts": {
        "missing": "exactly round(r * N) of the target's N ground-truth boxes in the scene removed, drawn once per scene, target and seed (the POMP paper's)",
        "false-positive": "exactly round(r * N) boxes of other instances relabelled as the target (N: the target's ground-truth boxes in the scene), drawn once per scene, target and seed (the POMP paper's)",
    },
    "per-box": {
        "missing": "each of the target's boxes removed with probability r, independently, fixed per frame for a seed",
        "false-positive": "each box of another instance relabelled as the target with probability r, independently, fixed per frame for a seed",
    },
}


def target_key(target_ids: frozenset[int]) -> str:
    """The target's ids as text (the sorted ids, comma-separated): what seeds its draws."""
    return ",".join(str(i) for i in sorted(target_ids))


@dataclass(frozen=True)
class NoisyScene:
    """The ``counts`` model's corruption of a scene for one target: which boxes go, which come.

    Boxes are addressed as ``(image name, index in the image's annotation list)``.

    Attributes:
        n_target_boxes: N, the target's ground-truth boxes in the scene.
        removed: the target's boxes removed (``round(miss * N)`` of them).
        relabelled: other instances' boxes reported as the target (``round(fp * N)``, at most as
            many as the scene has), by image.
    """

    n_target_boxes: int
    removed: frozenset[tuple[str, int]]
    relabelled: dict[str, tuple[int, ...]]

    @property
    def n_relabelled(self) -> int:
        return sum(len(v) for v in self.relabelled.values())


def draw_noisy_scene(scene: AvdScene, target_ids: frozenset[int], miss: float, fp: float, seed: int) -> NoisyScene:
    """The ``counts`` model's subsets for a target, drawn from generators seeded by (seed, scene
    name, target ids): one permutation of the target's boxes (the first ``round(miss * N)`` are
    removed) and one of the other instances' boxes (the first ``round(fp * N)`` are relabelled);
    background boxes (id 0) are never relabelled."""
    own, other = [], []
    for im in scene.images:  # sorted by name: a fixed order of the scene's boxes
        for k, b in enumerate(im.boxes):
            if b.instance_id in target_ids:
                own.append((im.name, k))
            elif b.instance_id != BACKGROUND_ID:
                other.append((im.name, k))
    base = [int(seed) & 0xFFFFFFFFFFFFFFFF, zlib.crc32(scene.name.encode()), zlib.crc32(target_key(target_ids).encode())]
    n = len(own)
    drop = np.random.default_rng(base + [0]).permutation(n)[: exact_count(miss, n)]
    n_fp = min(exact_count(fp, n), len(other))
    pick = np.random.default_rng(base + [1]).permutation(len(other))[:n_fp]
    relabelled: dict[str, list[int]] = {}
    for j in sorted(int(i) for i in pick):
        name, k = other[j]
        relabelled.setdefault(name, []).append(k)
    return NoisyScene(n, frozenset(own[int(i)] for i in drop), {k: tuple(v) for k, v in relabelled.items()})


class DeclaredRates:
    """The detector model a noisy detector declares from its own noise model (`noise_model`, its
    ``miss`` and ``fp``): per box R and Q, per frame the formulas of
    `pipelines.episode.detectors.rates`, each target's computed once (``_models``)."""

    noise_model: str

    @property
    def model(self) -> DetectorModel:
        """Its per-frame rates pooled over the scene's present targets."""
        return self.model_for(None)

    def model_for(self, target_ids: frozenset[int] | None) -> DetectorModel:
        """Its per-frame rates for a target (None: pooled), the expectation over the seed's draws;
        with ``declare=F``, each rate F times that (at most 0.99): a mis-specified model, for
        measuring how the rules that read it degrade."""
        if target_ids not in self._models:
            model = declared_model(self.scene, self.noise_model, self.miss, self.fp, target_ids)
            if self.declare != 1.0:
                f = self.declare
                model = replace(model, miss_probability=min(0.99, f * model.miss_probability),
                                false_positive_probability=min(0.99, f * model.false_positive_probability),
                                source=f"{model.source},declare={f:g}")  # fmt: skip
            self._models[target_ids] = model
        return self._models[target_ids]


@dataclass
class NoisyDetector(DeclaredRates):
    """Ground truth with exactly ``round(miss * N)`` misses and ``round(fp * N)`` relabelled false
    positives per target (``noisy:``, ``model=counts``, the paper's definition; see the module)."""

    scene: AvdScene
    miss: float
    fp: float
    seed: int
    spec: str = ""
    declare: float = 1.0
    """The declared rates are this many times the noise model's (``declare=F``; 1: the true ones)."""
    _drawn: dict[frozenset[int], NoisyScene] = field(default_factory=dict, repr=False)
    _models: dict[frozenset[int] | None, DetectorModel] = field(default_factory=dict, repr=False)
    noise_model = "counts"

    def noisy_scene(self, target_ids: frozenset[int]) -> NoisyScene:
        """The target's corruption (drawn once, then kept)."""
        if target_ids not in self._drawn:
            self._drawn[target_ids] = draw_noisy_scene(self.scene, target_ids, self.miss, self.fp, self.seed)
        return self._drawn[target_ids]

    def detect(self, image_name: str, target_ids: frozenset[int]) -> list[Detection]:
        boxes = self.scene.image(image_name).boxes
        if not target_ids:
            return []
        noisy = self.noisy_scene(target_ids)
        label = min(target_ids)
        out = [Detection(b, 1.0) for k, b in enumerate(boxes) if b.instance_id in target_ids and (image_name, k) not in noisy.removed]
        for k in noisy.relabelled.get(image_name, ()):
            b = boxes[k]
            out.append(Detection(Box(b.xmin, b.ymin, b.xmax, b.ymax, label, b.difficulty), 1.0, relabelled_from=b.instance_id))
        return best_first(out)

    def detect_others(self, image_name: str, target_ids: frozenset[int]) -> list[Detection]:
        """The frame's boxes of other instances as themselves, the relabelled ones left out (they are reported as the target)."""
        relabelled = self.noisy_scene(target_ids).relabelled.get(image_name, ()) if target_ids else ()
        return others_as_themselves(self.scene.image(image_name).boxes, target_ids, frozenset(relabelled))


@dataclass
class PerBoxNoisyDetector(DeclaredRates):
    """Ground truth with independent per-box misses and false positives (``noisy:``,
    ``model=per-box``; see the module)."""

    scene: AvdScene
    miss: float
    fp: float
    seed: int
    spec: str = ""
    declare: float = 1.0
    """The declared rates are this many times the noise model's (``declare=F``; 1: the true ones)."""
    _models: dict[frozenset[int] | None, DetectorModel] = field(default_factory=dict, repr=False)
    noise_model = "per-box"

    def frame_draws(self, image_name: str) -> np.ndarray:
        """float64 (n_boxes,) uniform draws of a frame: fixed for (seed, image name)."""
        n = len(self.scene.image(image_name).boxes)
        rng = np.random.default_rng([int(self.seed) & 0xFFFFFFFFFFFFFFFF, zlib.crc32(image_name.encode())])
        return rng.random(n)

    def relabelled(self, image_name: str, target_ids: frozenset[int]) -> frozenset[int]:
        """Indices of the frame's boxes of other instances (never background) reported as the target."""
        return self._relabelled(self.scene.image(image_name).boxes, self.frame_draws(image_name), target_ids)

    def _relabelled(self, boxes, u: np.ndarray, target_ids: frozenset[int]) -> frozenset[int]:
        """`relabelled` from the frame's `boxes` and their draws `u` (`frame_draws`)."""
        if not target_ids:
            return frozenset()
        return frozenset(k for k, (b, draw) in enumerate(zip(boxes, u))
                         if b.instance_id not in target_ids and b.instance_id != BACKGROUND_ID and draw < self.fp)  # fmt: skip

    def detect(self, image_name: str, target_ids: frozenset[int]) -> list[Detection]:
        boxes = self.scene.image(image_name).boxes
        u = self.frame_draws(image_name)
        relabelled = self._relabelled(boxes, u, target_ids)
        label = min(target_ids) if target_ids else -1
        out = []
        for k, (b, draw) in enumerate(zip(boxes, u)):
            if b.instance_id in target_ids:
                if draw >= self.miss:
                    out.append(Detection(b, 1.0))
            elif k in relabelled:
                out.append(Detection(Box(b.xmin, b.ymin, b.xmax, b.ymax, label, b.difficulty), 1.0, relabelled_from=b.instance_id))
        return best_first(out)

    def detect_others(self, image_name: str, target_ids: frozenset[int]) -> list[Detection]:
        """The frame's boxes of other instances as themselves, those relabelled as the target left out."""
        return others_as_themselves(self.scene.image(image_name).boxes, target_ids, self.relabelled(image_name, target_ids))
