"""Procedural apartments as axis-aligned solids: rooms, walls, furniture, target objects.

Frame and units: the internal world frame is z-up, metres, floor at z = 0 (the reader's world frame
for a level synthetic camera, see `mapping.avd`). Every solid is an axis-aligned box or an upright
cylinder, given by its bounding box; the preset geometry comes from
``data_manifests/synthetic_presets.json`` and the seed only shifts furniture by its ``jitter_m``,
draws colours and places the targets.

Targets go on low surfaces (categories in ``surface_categories``, tops below the default map band)
or on the floor at the foot of a wall, never in a tall item's footprint; their
heights are capped so that their tops stay below ``target_top_max_m`` (just under the default band),
so their grid cells are candidates and not occlusions.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from data_manifests import load_manifest
from common.errors import ConfigError

PRESET_NAMES: tuple[str, ...] = ("tiny", "easy", "medium", "hard")

#: Solid kinds. Obstacles for the agent: wall, furniture, target (on the floor or not).
KINDS = ("floor", "ceiling", "wall", "furniture", "target")


@dataclass(frozen=True)
class Solid:
    """One primitive of the scene.

    Attributes:
        name: unique name in the scene (furniture name, instance name, ``wall_3``...).
        kind: one of `KINDS`.
        category: furniture category (``counter``, ``shelving``...), ``wall``, ``floor``,
            ``ceiling``, or ``target`` for target objects.
        shape: ``box`` or ``cylinder`` (upright, axis along z, inscribed in the bounding box).
        min_xyz_m: bounding-box minimum corner, metres.
        max_xyz_m: bounding-box maximum corner, metres.
        colour_rgb: base colour, each channel in [0, 1].
        instance_id: AVD instance id for targets, else -1.
        surface: for targets, the name of the solid it stands on, or ``floor``; else "".
    """

    name: str
    kind: str
    category: str
    shape: str
    min_xyz_m: tuple[float, float, float]
    max_xyz_m: tuple[float, float, float]
    colour_rgb: tuple[float, float, float]
    instance_id: int = -1
    surface: str = ""

    @property
    def centre_m(self) -> np.ndarray:
        return (np.asarray(self.min_xyz_m) + np.asarray(self.max_xyz_m)) / 2.0

    @property
    def size_m(self) -> np.ndarray:
        return np.asarray(self.max_xyz_m) - np.asarray(self.min_xyz_m)

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        for k in ("min_xyz_m", "max_xyz_m", "colour_rgb"):
            d[k] = [round(float(v), 6) for v in d[k]]
        return d

    @staticmethod
    def from_json(d: dict[str, Any]) -> "Solid":
        return Solid(
            name=d["name"], kind=d["kind"], category=d["category"], shape=d["shape"],
            min_xyz_m=tuple(float(v) for v in d["min_xyz_m"]), max_xyz_m=tuple(float(v) for v in d["max_xyz_m"]),
            colour_rgb=tuple(float(v) for v in d["colour_rgb"]), instance_id=int(d.get("instance_id", -1)),
            surface=str(d.get("surface", "")),
        )


@dataclass(frozen=True)
class Room:
    """A room rectangle of the apartment interior (floor area), metres."""

    name: str
    kind: str
    min_xy_m: tuple[float, float]
    max_xy_m: tuple[float, float]


@dataclass(frozen=True)
class Layout:
    """A generated apartment.

    Attributes:
        preset: preset name.
        seed: the seed it was drawn with.
        scene_number: AVD scene number (image_name[1:4]).
        size_m: interior (x, y) extent; the interior is [0, size_x] x [0, size_y].
        rooms: the rectangles tiling the interior.
        solids: every primitive (floor, ceiling, walls, furniture, targets), in render order.
        params: the preset's resolved ``defaults`` (camera height, lattice step, clearance...).
    """

    preset: str
    seed: int
    scene_number: int
    size_m: tuple[float, float]
    rooms: tuple[Room, ...]
    solids: tuple[Solid, ...]
    params: dict[str, Any]

    @property
    def targets(self) -> tuple[Solid, ...]:
        return tuple(s for s in self.solids if s.kind == "target")


def presets_manifest() -> dict[str, Any]:
    return load_manifest("synthetic_presets")


def _colour(base: list[float], rng: np.random.Generator, spread: float = 0.05) -> tuple[float, float, float]:
    c = np.clip(np.asarray(base, dtype=np.float64) + rng.uniform(-spread, spread, 3), 0.0, 1.0)
    return tuple(round(float(v), 4) for v in c)


def _overlap_2d(a_min, a_max, b_min, b_max, margin: float = 0.0) -> bool:
    return bool(np.all(np.asarray(a_min) - margin < np.asarray(b_max)) and np.all(np.asarray(b_min) - margin < np.asarray(a_max)))


def _walls(size: tuple[float, float], partitions: list[dict], h: float, th: float) -> list[tuple[tuple, tuple]]:
    """Wall boxes (min_xyz, max_xyz): four exterior walls outside the interior, then partitions."""
    sx, sy = size
    boxes = [
        ((-th, -th, 0.0), (sx + th, 0.0, h)),
        ((-th, sy, 0.0), (sx + th, sy + th, h)),
        ((-th, 0.0, 0.0), (0.0, sy, h)),
        ((sx, 0.0, 0.0), (sx + th, sy, h)),
    ]
    for p in partitions:
        lo, hi = float(p["from_m"]), float(p["to_m"])
        cuts = [lo]
        for g0, g1 in sorted(p.get("gaps_m", [])):
            cuts += [float(g0), float(g1)]
        cuts.append(hi)
        for a, b in zip(cuts[::2], cuts[1::2]):
            if b - a <= 1e-9:
                continue
            at = float(p["at_m"])
            if p["axis"] == "x":
                boxes.append(((at - th / 2, a, 0.0), (at + th / 2, b, h)))
            elif p["axis"] == "y":
                boxes.append(((a, at - th / 2, 0.0), (b, at + th / 2, h)))
            else:
                raise ConfigError(f"synthetic_presets.json: partition axis {p['axis']!r} is not 'x' or 'y'")
    return boxes


def build_layout(preset: str, rng: np.random.Generator, seed: int) -> Layout:
    """The apartment of `preset`, with furniture jitter, colours and targets drawn from `rng`."""
    manifest = presets_manifest()
    if preset not in manifest["presets"]:
        raise ConfigError(f"unknown preset {preset!r}; valid: {sorted(manifest['presets'])}")
    spec = manifest["presets"][preset]
    params = dict(manifest["defaults"])
    params.update(spec.get("defaults", {}))
    colours = manifest["colours_rgb"]
    size = (float(spec["size_m"][0]), float(spec["size_m"][1]))
    h_wall, th = float(params["wall_height_m"]), float(params["wall_thickness_m"])

    solids: list[Solid] = []
    solids.append(Solid("floor", "floor", "floor", "box", (-th, -th, -0.05), (size[0] + th, size[1] + th, 0.0), _colour(colours["floor"], rng)))
    solids.append(Solid("ceiling", "ceiling", "ceiling", "box", (-th, -th, h_wall), (size[0] + th, size[1] + th, h_wall + 0.05), _colour(colours["ceiling"], rng, 0.02)))
    for k, (lo, hi) in enumerate(_walls(size, spec.get("partitions", []), h_wall, th)):
        solids.append(Solid(f"wall_{k}", "wall", "wall", "box", lo, hi, _colour(colours["wall"], rng, 0.03)))

    # Furniture: one uniform shift per group, clipped so that nothing leaves the interior.
    shifts: dict[str, np.ndarray] = {}
    for item in spec["furniture"]:
        group = item.get("group", item["name"])
        if group not in shifts:
            j = np.asarray(item.get("jitter_m", [0.0, 0.0]), dtype=np.float64)
            shifts[group] = rng.uniform(-1.0, 1.0, 2) * j
    for item in spec["furniture"]:
        lo = np.asarray(item["min_xy"], dtype=np.float64)
        hi = np.asarray(item["max_xy"], dtype=np.float64)
        d = shifts[item.get("group", item["name"])].copy()
        d = np.clip(d, -lo, np.asarray(size) - hi)
        lo, hi = np.round(lo + d, 4), np.round(hi + d, 4)
        cat = item["category"]
        solids.append(Solid(item["name"], "furniture", cat, "box", (lo[0], lo[1], 0.0), (hi[0], hi[1], float(item["height_m"])), _colour(colours[cat], rng)))

    targets = _place_targets(spec, params, manifest["instances"], solids, size, rng)
    rooms = tuple(Room(r["name"], r["kind"], tuple(r["min_xy"]), tuple(r["max_xy"])) for r in spec["rooms"])
    return Layout(preset, int(seed), int(spec["scene_number"]), size, rooms, tuple(solids + targets), params)


def _place_targets(spec: dict, params: dict, instances: dict[str, int], solids: list[Solid], size: tuple[float, float], rng: np.random.Generator) -> list[Solid]:
    band_lo = float(params["target_top_max_m"])
    h_lo, h_hi = (float(v) for v in params["target_height_range_m"])
    f_lo, f_hi = (float(v) for v in params["target_footprint_range_m"])
    surface_cats = set(params["surface_categories"])
    furniture = [s for s in solids if s.kind == "furniture"]
    obstacles = [s for s in solids if s.kind in ("wall", "furniture")]
    surfaces = [s for s in furniture if s.category in surface_cats and s.max_xyz_m[2] + h_lo <= band_lo + 1e-9]
    placed: list[Solid] = []
    palette = rng.uniform(0.1, 0.95, (len(spec["targets"]), 3))
    for k, name in enumerate(spec["targets"]):
        if name not in instances:
            raise ConfigError(f"synthetic_presets.json: target {name!r} has no instance id in 'instances'")
        shape = "cylinder" if rng.random() < 0.4 else "box"
        fx, fy = rng.uniform(f_lo, f_hi, 2)
        if shape == "cylinder":
            fx = fy = min(fx, fy)
        on_floor = not surfaces or rng.random() < float(params["floor_target_fraction"])
        for _attempt in range(400):
            if on_floor:
                base, surface_name = 0.0, "floor"
                cx, cy = rng.uniform(0.05 + fx / 2, size[0] - 0.05 - fx / 2), rng.uniform(0.05 + fy / 2, size[1] - 0.05 - fy / 2)
            else:
                s = surfaces[int(rng.integers(len(surfaces)))]
                base, surface_name = s.max_xyz_m[2], s.name
                lo, hi = np.asarray(s.min_xyz_m[:2]) + [fx / 2 + 0.04, fy / 2 + 0.04], np.asarray(s.max_xyz_m[:2]) - [fx / 2 + 0.04, fy / 2 + 0.04]
                if np.any(lo >= hi):
                    continue
                cx, cy = rng.uniform(lo, hi)
            h_max = min(h_hi, band_lo - base)
            h = float(rng.uniform(h_lo, max(h_lo, h_max)))
            mn = (round(cx - fx / 2, 4), round(cy - fy / 2, 4), round(base, 4))
            mx = (round(cx + fx / 2, 4), round(cy + fy / 2, 4), round(base + h, 4))
            if any(_overlap_2d(mn[:2], mx[:2], t.min_xyz_m[:2], t.max_xyz_m[:2], 0.05) for t in placed):
                continue
            if not on_floor and any(
                o.name != surface_name and _overlap_2d(mn[:2], mx[:2], o.min_xyz_m[:2], o.max_xyz_m[:2], 0.02) for o in obstacles
            ):
                continue  # e.g. under a sofa's back or against a shelving unit
            if on_floor:
                # On the floor: clear of every obstacle, but within 0.15 m of a wall (at its foot,
                # not in a walkway between pieces of furniture, where it would cut the viewpoints).
                if any(_overlap_2d(mn[:2], mx[:2], o.min_xyz_m[:2], o.max_xyz_m[:2], 0.03) for o in obstacles):
                    continue
                if not any(_overlap_2d(mn[:2], mx[:2], o.min_xyz_m[:2], o.max_xyz_m[:2], 0.15) for o in obstacles if o.kind == "wall"):
                    continue
                if _near_gap(spec, (cx, cy), 0.6):
                    continue
            placed.append(Solid(name, "target", "target", shape, mn, mx, tuple(round(float(v), 4) for v in palette[k]), int(instances[name]), surface_name))
            break
        else:
            raise ConfigError(f"preset could not place target {name!r} (no free surface); check synthetic_presets.json")
    return placed


def _near_gap(spec: dict, xy: tuple[float, float], dist: float) -> bool:
    """Whether a point is within `dist` of a doorway gap or an open partition end (keeps passages clear)."""
    for p in spec.get("partitions", []):
        at = float(p["at_m"])
        ends = [float(p["from_m"]), float(p["to_m"])] + [float(v) for g in p.get("gaps_m", []) for v in g]
        for e in ends:
            pt = (at, e) if p["axis"] == "x" else (e, at)
            if np.hypot(xy[0] - pt[0], xy[1] - pt[1]) < dist:
                return True
    return False
