"""Outside policies: agents written against the Gymnasium environment, scored by ``pomp-eval``
beside the built-in methods.

The protocol. An outside policy is named by its address ``pkg.module:factory``
(``pomp-eval --methods pkg.module:factory``, ``pomp-run --method pkg.module:factory``), or by
the name of an entry ``name = "pkg.module:factory"`` in the ``pomp.methods`` entry-point group of
an installed package. For each episode the toolkit calls ``factory(seed=S)`` once (``S``: the
episode's seed) and drives the object it returns:

- ``agent.reset(observation, info)`` at the start pose;
- ``agent.act(observation) -> int`` at every later decision, an action in AVD's numbering
  (0 forward, 1 backward, 2 rotate_cw, 3 rotate_ccw, 4 stop); a blocked move stays where it is
  and counts. The episode ends at ``stop``, or after the move budget (the agent is not asked at
  the last pose).

``observation`` and ``info`` are exactly the environment's (`pipelines.env.observation`): the pose
index, the detector's boxes of the target, the frame where the scene has one, and at reset the
target's name, the move budget, the bundle (the agent's map) and the frame size. The agent never
sees the success set or the ground-truth boxes. Optional attributes of ``factory``:
``label`` (how tables and plots name it; default its address) and ``observation`` (a dict of
`pipelines.env.observation.ObservationConfig` fields, e.g. ``{"image_size": None}`` to skip
reading frames, ``{"online": True}`` for the known map).

Its episodes are stored, resumed, exported to ``aos/``, tabled and plotted like any method's. Their
provenance hashes the module's file (`Method.source`), so editing the agent re-runs its episodes.
A module that is not importable from ``sys.path`` is looked for in the current directory too (as
``python -m`` would), which the local executor's workers inherit; with ``--executor ray`` it must
be importable on the cluster.
"""

from __future__ import annotations

import hashlib
import importlib
import operator
import os
import sys
import time
import zlib
from collections.abc import Callable
from typing import Any

from common.errors import PompError
from pipelines.env.observation import ACTIONS, STOP, ObservationConfig, Observer, move_index
from pipelines.episode.context import EpisodeContext
from pipelines.episode.detectors import Detection
from pipelines.episode.policy import STOP as STOP_DECISION
from pipelines.episode.policy import Decision, WithoutBelief
from pipelines.episode.registry import Method, methods, set_address_loader
from pipelines.episode.stepper import Frame

#: Colours of outside policies in figures, picked by a hash of the name (none is a built-in's).
COLOURS = ((214, 39, 40), (148, 103, 189), (140, 86, 75), (227, 119, 194), (188, 189, 34), (23, 190, 207))


def _import(module_name: str) -> Any:
    """The module, from ``sys.path`` or else from the current directory."""
    try:
        return importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        cwd = os.getcwd()
        if exc.name != module_name.split(".")[0] or cwd in sys.path:
            raise
        sys.path.append(cwd)  # after everything else: never shadows an installed module
        return importlib.import_module(module_name)


def load_factory(name: str, address: str) -> tuple[Callable[..., Any], str]:
    """The factory at `address` (``pkg.module:factory``) and the sha256 of its module's file."""
    module_name, _, attr = address.partition(":")
    try:
        module = _import(module_name)
    except Exception as exc:  # any failure of the user's module is one line naming it
        raise PompError(f"method {name!r}: cannot import {module_name!r} ({type(exc).__name__}: {exc}); "
                        "is its folder on PYTHONPATH?") from None  # fmt: skip
    factory = module
    for part in attr.split("."):
        factory = getattr(factory, part, None)
    if not callable(factory):
        raise PompError(f"method {name!r}: {module_name!r} has no callable {attr!r}")
    path = getattr(module, "__file__", None)
    if not path:
        raise PompError(f"method {name!r}: module {module_name!r} has no file to hash for provenance")
    with open(path, "rb") as f:
        return factory, hashlib.sha256(f.read()).hexdigest()


def outside_method(name: str, address: str) -> Method:
    """The registry's `Method` for the outside policy at `address`, called `name`."""
    factory, source = load_factory(name, address)
    try:
        config = ObservationConfig(**dict(getattr(factory, "observation", None) or {}))
    except TypeError as exc:
        raise PompError(f"method {name!r}: its factory's observation attribute is not ObservationConfig's fields ({exc})") from None
    label = str(getattr(factory, "label", None) or name)
    return Method(name, label, _free_colour(name), settings=(), make_policy=_policy_factory(name, factory, config), source=source)


def _free_colour(name: str) -> tuple[int, int, int]:
    """A colour no registered method has: from `COLOURS`, starting at a hash of `name`."""
    taken = {m.colour for m in methods()}
    start = zlib.crc32(name.encode())
    for k in range(len(COLOURS)):
        colour = COLOURS[(start + k) % len(COLOURS)]
        if colour not in taken:
            return colour
    return (start & 0xFF, (start >> 8) & 0xFF, (start >> 16) & 0xFF)  # more outside policies than colours


def _policy_factory(name: str, factory: Callable[..., Any], config: ObservationConfig) -> Callable[[EpisodeContext], "OutsidePolicy"]:
    """`Method.make_policy` of an outside policy: a new agent, ``factory(seed=S)``, per episode."""

    def make_policy(ctx: EpisodeContext) -> OutsidePolicy:
        return OutsidePolicy(ctx, name, factory(seed=ctx.spec.seed), config)

    return make_policy


class OutsidePolicy(WithoutBelief):
    """An outside agent in the `pipelines.episode.policy.Policy` interface: each frame becomes the
    environment's observation (`pipelines.env.observation.Observer`), each answer a move."""

    def __init__(self, ctx: EpisodeContext, name: str, agent: Any, config: ObservationConfig) -> None:
        for attr in ("reset", "act"):
            if not callable(getattr(agent, attr, None)):
                raise PompError(f"method {name!r}: its factory made a {type(agent).__name__} without {attr}()")
        self.ctx, self.name, self.agent = ctx, name, agent
        self.observer = Observer(ctx, config)
        self._obs: dict[str, Any] | None = None

    def perceive(self, step: int, pose: int, image: str, detections: list[Detection]) -> None:
        frame = Frame(step, pose, image, detections)
        self._obs = self.observer.observe(frame)
        if step == 0:
            self.agent.reset(self._obs, self.observer.reset_info(frame))
        return None

    def phase(self) -> str:
        return "search"

    def decide(self, pose: int, at_end: bool) -> Decision:
        if at_end:
            return STOP_DECISION  # as the environment truncates: no decision at the last pose
        t0 = time.perf_counter()
        answer = self.agent.act(self._obs)
        seconds = time.perf_counter() - t0
        try:
            action = operator.index(answer)
        except TypeError:
            action = -1
        if isinstance(answer, bool) or not 0 <= action < len(ACTIONS):
            raise PompError(f"method {self.name!r}: act() returned {answer!r}, not an action 0-{len(ACTIONS) - 1} {ACTIONS}")
        if action == STOP:
            return STOP_DECISION
        return Decision(move_index(self.ctx, action), planning_seconds=seconds)


set_address_loader(outside_method)
