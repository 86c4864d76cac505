"""Offline synthesis of tridiagonal H-infinity state feedback for the segmented arm.

Light on import: ``synthesis.gains`` and ``synthesis.structure`` need only numpy
and yaml (the segment nodes use them); the solvers live in the other submodules.
"""
