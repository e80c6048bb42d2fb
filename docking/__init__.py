"""Docking: localise a detected target, choose the destination pose facing it, plan and follow the
shortest path there (replanning on every detection for ``pomp``, the first plan for
``partial-pomp``). Imports only `mapping`, numpy and scipy."""

from docking.destination import DestinationChoice, DestinationConfig, choose_destination, choose_destination_detailed
from docking.docker import Docker, Plan
from docking.estimates import localise_from_bearing, localise_from_depth
from docking.path import UNREACHABLE, MoveGraph, bfs_distances_to_set, shortest_path

__all__ = [
    "DestinationChoice",
    "DestinationConfig",
    "Docker",
    "MoveGraph",
    "Plan",
    "UNREACHABLE",
    "bfs_distances_to_set",
    "choose_destination",
    "choose_destination_detailed",
    "localise_from_bearing",
    "localise_from_depth",
    "shortest_path",
]
