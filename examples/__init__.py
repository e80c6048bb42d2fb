"""Gymnasium agents for ``pomp/AVDSearch-v0`` that ``pomp-eval`` scores beside the built-in
methods (``--methods examples.random_agent:make,examples.greedy_agent:make,pomp``; see
docs/gymnasium.md). Each module is one agent: a class with ``reset(observation, info)`` and
``act(observation) -> int``, and its factory ``make(seed)``."""
