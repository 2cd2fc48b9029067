"""runout: granular and debris-flow runout with the Discrete Element Method.

One Scene (``toolkit.scene.load``) feeds four engines: the reference 2D DEM (``ref``), YADE, LIGGGHTS
and LAMMPS (``toolkit.engines``). Their results share one layout (``toolkit.results``).
"""
__version__ = "0.1.0"
