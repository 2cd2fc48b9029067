"""The reference 2D DEM: numba kernels apart from the Python API (``solver``).

The kernels, one job per module: ``law`` (the contact and rolling laws), ``contacts`` (the contact
pass), ``integration`` (the leapfrog step), ``lists`` (cell order and Verlet lists), ``tunnelling``
(the wall-crossing guard) and ``kernels`` (the step loop that calls them, and the whole scheme in its
docstring); ``layout`` names the arrays' rows and slots, ``jit`` compiles them."""
from .solver import Simulation, Unstable

__all__ = ["Simulation", "Unstable"]
