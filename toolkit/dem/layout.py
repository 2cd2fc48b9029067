"""Index names for the structure-of-arrays the kernels share (rows of ``state``, slots of ``prm``).

Particle state is one float64 array ``state[ROW, i]`` so a kernel takes one argument for all of it
and each row is contiguous (SoA). Scalars travel in ``prm`` (float64) and results in ``diag``.
"""
import numpy as np

# rows of state (float64, shape (NROWS, N))
X, Y, VX, VY, W, R, INVM, INVI, FX, FY, TQ, X0, Y0 = range(13)
NROWS = 13

# rows of the int32 per-particle array iw (shape (NIROWS, N)); "by rank" rows follow the cell order
# of the last list build, the others the particle index
(ORDER,      # by rank: the particle at that place of the cell order
 RANK,       # by particle: its place in the cell order (-1: not listed, it has left)
 OLD_RANK,   # by particle index before the last build: its rank before it
 PREV,       # by particle: its index before the last build (they differ after a reordering)
 CROSS,      # by rank: the cell along its line
 CNT_P,      # by rank: listed pairs it owns
 CNT_W,      # by rank: listed wall features
 ID,         # by particle: its index in the input (outputs are given back in that order)
 CONTACTS,   # by particle: contacts at the last step
 NC_ACC) = range(10)  # by particle: contacts being counted in the present step
NIROWS = 10

# slots of prm (float64)
# P_EPSD: 1 for the elastic-plastic spring-dashpot rolling law, 0 for the constant torque; P_KRF: its
# rolling stiffness as a factor of kt*r_eff^2; P_ETAR: its dashpot's ratio to critical
# P_MUB: the Coulomb coefficient of a grain on a rough base's fixed grain
(P_DT, P_KN, P_KT, P_C0, P_MU, P_MUR, P_ALPHA, P_GX, P_GY, P_SKIN, P_CELL, P_XMIN, P_YMIN, P_XMAX,
 P_YMAX, P_MAXOV, P_NOTENSION, P_ROTATION, P_EREF, P_ETOL, P_WCELL, P_WXMIN, P_WYMIN, P_EPSD, P_KRF,
 P_ETAR, P_MUB) = range(27)
NPRM = 27

# slots of iprm (int64); I_NRANK .. I_AXIS are written by every list build; I_THREADS: how many
# runs of strips a contact pass is cut into (the threads; the result does not depend on it)
(I_NCX, I_NCY, I_WNCX, I_WNCY, I_NSEG, I_NVERT, I_SORT_EVERY, I_THREADS, I_NRANK, I_NSTRIP, I_NLINE,
 I_AXIS) = range(12)
NIPRM = 12

# slots of diag (float64), written by the kernels
(D_KE, D_ELASTIC, D_PE, D_ELOST, D_LOST, D_WHO, D_WHAT, D_STEPS, D_REBUILDS, D_NPAIRS, D_NWALL,
 D_NEED, D_MAXOV, D_KEROT, D_SORTS) = range(15)
NDIAG = 15

# columns of the per-strip results of a step (float64, shape (MAX_STRIPS, NSACC)): the contact pass
# clears the first NSACC_CLEAR; S_TOUCH (the strip's pairs in contact at its last pass) is kept, to
# share the next pass out by work; the integration of the strip's particles sets S_KE .. S_BAD
(S_ELASTIC, S_WORST, S_STATUS, S_WHO, S_WHAT, S_MAXOV, S_TOUCH, S_KE, S_KEROT, S_PE, S_LOST, S_ELOST, S_REBUILD,
 S_BAD) = range(14)
NSACC_CLEAR = 6
NSACC = 14

# columns of the per-chunk results of the path test at a list build (float64, shape (chunks, NCACC))
C_BAD, C_FACE = range(2)
NCACC = 2

# work split, fixed so that the result never depends on the number of threads
MAX_STRIPS = 128   # strips of cell lines per contact pass: 64 of each colour
CHUNK = 256        # particles per chunk of the per-particle passes (clearing, list builds, path test)

# status codes of a chunk
OK, GROW_PAIRS, GROW_WALLS, BAD_NAN, BAD_OVERLAP, BAD_TUNNEL, BAD_ENERGY = 0, 1, 2, 10, 11, 12, 13

# Indices in the hot loops are unsigned: numba then skips the negative-index wraparound test on
# every array access, which was a third of the pair loop (76 against 115 us for 10^4 grains).
U = np.uint64
