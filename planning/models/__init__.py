"""POMDP models for the compiled POMCP engine: the active-search model and two validation models."""
