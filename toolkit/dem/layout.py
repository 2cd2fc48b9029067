"""Index names for the structure-of-arrays the kernels share (rows of ``state``, slots of ``prm``).

Particle state is one float64 array ``state[ROW, i]`` so a kernel takes one argument for all of it
and each row is contiguous (SoA). Scalars travel in ``prm`` (float64) and results in ``diag``.
"""

# rows of state (float64, shape (NROWS, N))
X, Y, VX, VY, W, R, INVM, INVI, FX, FY, TQ, X0, Y0 = range(13)
NROWS = 13

# slots of prm (float64)
(P_DT, P_KN, P_KT, P_C0, P_MU, P_MUR, P_ALPHA, P_GX, P_GY, P_SKIN, P_CELL, P_XMIN, P_YMIN, P_XMAX,
 P_YMAX, P_MAXOV, P_NOTENSION, P_ROTATION, P_EREF, P_ETOL, P_WCELL, P_WXMIN, P_WYMIN) = range(23)
NPRM = 23

# slots of iprm (int64)
I_NCX, I_NCY, I_WNCX, I_WNCY, I_NSEG, I_NVERT = range(6)
NIPRM = 6

# slots of diag (float64), written by the kernels
(D_KE, D_ELASTIC, D_PE, D_ELOST, D_LOST, D_WHO, D_WHAT, D_STEPS, D_REBUILDS, D_NPAIRS, D_NWALL,
 D_NEED, D_MAXOV, D_KEROT) = range(14)
NDIAG = 14

# status codes of a chunk
OK, GROW_PAIRS, GROW_WALLS, BAD_NAN, BAD_OVERLAP, BAD_TUNNEL, BAD_ENERGY = 0, 1, 2, 10, 11, 12, 13
