"""Elevation maps and the terrain/task generator."""
