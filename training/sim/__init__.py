"""Simulation: the procedural walker, the waist camera's observation of it, synthetic RGB-D rendering."""
