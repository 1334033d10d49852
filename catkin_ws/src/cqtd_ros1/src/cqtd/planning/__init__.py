"""Planners behind one ``Planner`` interface."""
