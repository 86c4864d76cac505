"""Semi-discrete Euler-Bernoulli model of the segmented soft arm and its simulation.

Kept light on import: ``import sim`` loads nothing heavier than numpy, so the
segment nodes can use :mod:`sim.params` cheaply. Import the
submodules (``sim.beam``, ``sim.simulate``, ``sim.modes``) for the model itself.
"""
