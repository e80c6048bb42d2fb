"""The method registry: every method the toolkit can run, by name.

A method is one module that registers itself when imported (`register`): its name (the
``--method`` / ``--methods`` value), the label reports and plots print, its colour in figures and
recordings, the config groups it reads (``planner``, ``docking``, ...: what ``--show-config``
lists for it) and its policy factory (an `pipelines.episode.context.EpisodeContext` → a
`pipelines.episode.policy.Policy`). The built-in methods are the modules of `pipelines.methods`,
found by listing that package (this module imports none of them by name, so no import circle runs
through it); an installed package adds one through the ``pomp.methods`` entry-point group, whose
entry names a module that registers on import.

An *outside policy* (a Gymnasium-style agent: `pipelines.methods.outside`) is a method named by
its address, ``pkg.module:factory`` (``--methods pkg.module:factory``, or a ``pomp.methods``
entry ``name = pkg.module:factory``): `method` registers it on first use, in whichever process asks
(evaluation workers included), through the loader that module installs (`set_address_loader`).

Everything that names methods (the commands' choices, `pipelines.episode.spec.EpisodeSpec`,
report labels, plot colours) reads `methods()` / `method()`, never a list of its own.
"""

from __future__ import annotations

import importlib
import pkgutil
from collections.abc import Callable
from dataclasses import dataclass
from importlib.metadata import entry_points
from typing import TYPE_CHECKING, Any

from common.errors import PompError

if TYPE_CHECKING:
    from pipelines.episode.context import EpisodeContext
    from pipelines.episode.policy import Policy

RGB = tuple[int, int, int]
#: The entry-point group through which installed packages add methods.
ENTRY_POINT_GROUP = "pomp.methods"
#: The package whose modules are the built-in methods.
BUILTIN_PACKAGE = "pipelines.methods"


@dataclass(frozen=True)
class Method:
    """One registered method.

    Attributes:
        name: the method's name on the command line and in ``episodes.csv`` (lower case, ``-``).
        label: how tables and plots name it (the paper's names for its methods).
        colour: its colour in ``eval.rrd`` and figures, RGB 0-255.
        settings: the config groups its policy reads (``planner``, ``docking``; every method is
            scored with ``success_rule``).
        make_policy: builds the method's policy for one episode.
        order: where it sorts among the methods (the built-ins in the paper's order, then others).
        source: for an outside policy, the sha256 of its module's file (its episodes' provenance
            hashes it, so an edited agent's rows are re-run); None for the methods of this toolkit.
    """

    name: str
    label: str
    colour: RGB
    settings: tuple[str, ...]
    make_policy: Callable[["EpisodeContext"], "Policy"]
    order: int = 100
    source: str | None = None


_REGISTRY: dict[str, Method] = {}
_loaded = False
#: (name, "pkg.module:factory") -> the outside policy's `Method`; installed by `pipelines.methods.outside`.
_address_loader: Callable[[str, str], Method] | None = None


def is_address(name: str) -> bool:
    """Whether `name` is an outside policy's address, ``pkg.module:factory``."""
    module, sep, attr = name.partition(":")
    return bool(sep and module and attr)


def set_address_loader(loader: Callable[[str, str], Method]) -> None:
    """Install what turns an address into a `Method` (`pipelines.methods.outside` does, on import)."""
    global _address_loader
    _address_loader = loader


def _register_address(name: str, address: str) -> Method:
    if _address_loader is None:
        raise PompError(f"method {name!r}: no loader of outside policies is installed (pipelines.methods.outside)")
    return register(_address_loader(name, address))


def register(method: Method) -> Method:
    """Add `method` to the registry (a module calls this at import); a second method of the same
    name from another module is refused."""
    old = _REGISTRY.get(method.name)
    if old is not None and getattr(old.make_policy, "__module__", None) != getattr(method.make_policy, "__module__", None):
        raise PompError(f"method {method.name!r} is registered twice ({old.make_policy.__module__} and {method.make_policy.__module__})")
    _REGISTRY[method.name] = method
    return method


def _load() -> None:
    """Import the built-in method modules and the installed ``pomp.methods`` entry points, once."""
    global _loaded
    if _loaded:
        return
    _loaded = True
    package = importlib.import_module(BUILTIN_PACKAGE)
    for info in sorted(pkgutil.iter_modules(package.__path__), key=lambda m: m.name):
        importlib.import_module(f"{BUILTIN_PACKAGE}.{info.name}")
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        try:
            taken = ep.name in _REGISTRY
            importlib.import_module(ep.value.split(":")[0])  # a module that registers on import
            if is_address(ep.value) and (taken or ep.name not in _REGISTRY):
                _register_address(ep.name, ep.value)  # else the entry names an outside policy's factory
        except Exception as exc:  # a broken plug-in must not take the built-in methods down
            raise PompError(f"entry point {ep.name!r} of {ENTRY_POINT_GROUP!r} ({ep.value}) failed to import: {exc}") from None


def methods() -> tuple[Method, ...]:
    """Every registered method, built-ins first in the paper's order."""
    _load()
    return tuple(sorted(_REGISTRY.values(), key=lambda m: (m.order, m.name)))


def names() -> tuple[str, ...]:
    """The registered methods' names, in `methods` order."""
    return tuple(m.name for m in methods())


def method(name: str) -> Method:
    """The method called `name` (an outside policy's address is loaded and registered on first
    use); a `PompError` naming the registered ones, or why the address did not load, otherwise."""
    _load()
    found = _REGISTRY.get(name)
    if found is not None:
        return found
    if is_address(name):
        return _register_address(name, name)
    raise PompError(f"method {name!r} is not one of {list(names())}")


def label(name: str) -> str:
    """The display label of a method (its name where it is not registered, e.g. an old report's)."""
    _load()
    m = _REGISTRY.get(name)
    return m.label if m is not None else name


def colour(name: str, index: int) -> RGB:
    """The colour of a method; one that is not registered gets a spare colour by its `index`."""
    _load()
    m = _REGISTRY.get(name)
    if m is not None:
        return m.colour
    spare = ((44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75), (227, 119, 194))
    return spare[index % len(spare)]


def make_policy(ctx: "EpisodeContext") -> Any:
    """The policy of the episode's method (`Method.make_policy`)."""
    return method(ctx.spec.method).make_policy(ctx)
