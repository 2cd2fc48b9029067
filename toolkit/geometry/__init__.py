"""Wall geometry: parametric cubic splines, their segments, STL extrusions."""
from .segments import Geometry, build, stl_mesh, write_stl
from .spline import ParametricSpline, chord_error, cut_by_tolerance, cut_uniform, overshoot

__all__ = ["Geometry", "build", "stl_mesh", "write_stl", "ParametricSpline", "chord_error",
           "cut_by_tolerance", "cut_uniform", "overshoot"]
