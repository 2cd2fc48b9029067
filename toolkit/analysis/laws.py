"""The published laws of the 2D granular column collapse that runout validates against (runout validate):
the experiments' runout and final height against the aspect ratio a = H0/L0, with their sources.

Lube et al. 2005, Lajeunesse et al. 2005, Balmforth & Kerswell 2005 (experiments); Staron & Hinch 2005
and Zenit 2005 (2D DEM). docs/validation.md compares the model with them.
"""
from __future__ import annotations

import numpy as np

SMALL_A = 2.3             # Lajeunesse et al. 2005: the linear law holds for a up to about 2.3
LARGE_A = 2.8             # Lube et al. 2005: the a^(2/3) law holds above the crossover band 1.8-2.8
STOP_TIME = 2.5           # Staron & Hinch 2005: the flow stops at t ~ 2.5 sqrt(2 H0 / g)

LAWS = (
    {"id": "lube2005", "what": "runout", "law": "(L_inf - L0)/L0 = 1.2 a (small a); 1.9 a^(2/3) (large a); "
     "crossover quoted between a = 1.8 and 2.8", "source": "Lube, Huppert, Sparks & Freundt 2005, Phys. Rev. E "
     "72, 041301, 'Collapses of two-dimensional granular columns', as quoted by Lagrée, Staron & Popinet 2011, "
     "J. Fluid Mech. 686, Eq. 3.1", "note": "no dependence on the material reported"},
    {"id": "lube2005_height", "what": "height", "law": "H_inf/L0 = a (small a); a^(2/5) (large a)",
     "source": "Lube et al. 2005 (as above)", "note": ""},
    {"id": "lajeunesse2005", "what": "runout", "law": "(L_inf - L0)/L0 = 1.2 a for a <~ 2.3; 1.9 a^(2/3) above "
     "(another reading: prefactor 1.8, crossover near 3)", "source": "Lajeunesse, Monnier & Homsy 2005, Phys. "
     "Fluids 17, 103302, 'Granular slumping on a horizontal surface'", "note": "failure surface at 50-55 deg; "
     "the prefactor depends on the grains' friction"},
    {"id": "balmforth2005", "what": "runout", "law": "(L_inf - L0)/L0 ~ a^0.9 (wide channel), a^0.65 (narrow "
     "slot)", "source": "Balmforth & Kerswell 2005, J. Fluid Mech. 538, 'Granular collapse in two dimensions'",
     "note": "prefactors depend on the material"},
    {"id": "staron2005", "what": "2D DEM", "law": "runout a power law of a; flow stops at t ~ 2.5 sqrt(2 H0/g)",
     "source": "Staron & Hinch 2005, J. Fluid Mech. 545, 2D contact dynamics", "note": "the collapse is "
     "dominated by the column's free fall; the prefactor depends on friction"},
    {"id": "zenit2005", "what": "2D DEM", "law": "runout scales with a; prefactors depend on friction",
     "source": "Zenit 2005, Phys. Fluids 17, 031703, 2D DEM of disk columns", "note": ""},
)

CAVEAT = ("The experiments are quasi-2D: grains in a channel between two side walls (Lube 2005, Lajeunesse "
          "2005, Balmforth & Kerswell 2005), whose friction on the flowing layer the model does not have. The "
          "model is 2D: grains move in a plane with nothing in front of or behind them. Balmforth & Kerswell "
          "found the exponent itself depends on the channel's width (0.9 wide, 0.65 narrow), so a 2D model is "
          "expected to sit on the wide-channel, long-runout side, and agreement of the prefactor to better "
          "than this is not to be expected without calibration.")


def experiment_runout(a):
    """(L_inf - L0)/L0 of the experiments at settled aspect ratio a: 1.2 a up to a = 2.3, 1.9 a^(2/3)
    above (Lajeunesse et al. 2005's reading of both laws, Lube et al. 2005's prefactors)."""
    a = np.asarray(a, float)
    return np.where(a <= SMALL_A, 1.2 * a, 1.9 * a ** (2.0 / 3.0))


def experiment_height(a):
    """H_inf/L0 of the experiments: a for small a, a^(2/5) for large a (Lube et al. 2005); the two
    meet at a = 1, so the law is min(a, a^(2/5))."""
    a = np.asarray(a, float)
    return np.minimum(a, a ** 0.4)
