"""The reference 2D DEM: numba kernels (``kernels``) apart from the Python API (``solver``)."""
from .solver import Simulation, Unstable

__all__ = ["Simulation", "Unstable"]
