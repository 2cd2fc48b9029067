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
 CNT_W,      # by rank: listed wall features (during a list build); dormant or not between builds
 ID,         # by particle: its index in the input (outputs are given back in that order)
 CONTACTS,   # by particle: contacts at the last step
 NC_ACC,     # by particle: contacts being counted in the present step
 SLEEP) = range(11)   # by particle: SLEEP_* below, or (>= 0) the steps in a row it has been quiet
NIROWS = 11

# iw[SLEEP] of a grain that is not awake (run.sleep): asleep, or asleep with a wake asked for (the
# next step, a full one, wakes it); a rough base's fixed grains are always asleep
SLEEPING, WAKING = -1, -2

# slots of prm (float64)
# P_EPSD: 1 for the elastic-plastic spring-dashpot rolling law, 0 for the constant torque; P_KRF: its
# rolling stiffness as a factor of kt*r_eff^2; P_ETAR: its dashpot's ratio to critical
# P_MUB: the Coulomb coefficient of a grain on a rough base's fixed grain
# sleeping grains (run.sleep, physics.sleep_rule): P_SLEEP 1 when on; P_VSLEEP2 and P_ASLEEP2 the squared
# speed (m/s) and acceleration (m/s^2) a grain stays below to count a quiet step; P_SLEEPK the quiet
# steps in a row before it sleeps, also the period of the full steps; P_FULL 1 when the present step
# computes every contact (always, with sleep off); P_SINCE the steps since the last full step;
# P_MARKED 1 while iw[CNT_W] marks, by rank, the dormant ranks: a sleeper whose listed partners all sleep
# (contacts.touching; stale after a list build, which counts wall features in that row, or a wake)
(P_DT, P_KN, P_KT, P_C0, P_MU, P_MUR, P_ALPHA, P_GX, P_GY, P_SKIN, P_CELL, P_XMIN, P_YMIN, P_XMAX,
 P_YMAX, P_MAXOV, P_NOTENSION, P_ROTATION, P_EREF, P_ETOL, P_WCELL, P_WXMIN, P_WYMIN, P_EPSD, P_KRF,
 P_ETAR, P_MUB, P_SLEEP, P_VSLEEP2, P_ASLEEP2, P_SLEEPK, P_FULL, P_SINCE, P_MARKED) = range(34)
NPRM = 34

# slots of iprm (int64); I_NRANK .. I_AXIS are written by every list build; I_THREADS: how many
# runs of strips a contact pass is cut into (the threads; the result does not depend on it)
(I_NCX, I_NCY, I_WNCX, I_WNCY, I_NSEG, I_NVERT, I_SORT_EVERY, I_THREADS, I_NRANK, I_NSTRIP, I_NLINE,
 I_AXIS) = range(12)
NIPRM = 12

# slots of diag (float64), written by the kernels; D_FROZEN: the elastic energy (J) of the contacts
# between sleeping grains (and walls), taken at the last full step and added to D_ELASTIC between full
# steps; D_PESLEEP, likewise, the sleepers' potential energy (J), added to D_PE; D_WAKE > 0 asks for a
# full step next; D_ASLEEP: grains asleep after the last full step; D_FULLSTEPS: full steps taken (all
# steps with sleep off)
(D_KE, D_ELASTIC, D_PE, D_ELOST, D_LOST, D_WHO, D_WHAT, D_STEPS, D_REBUILDS, D_NPAIRS, D_NWALL,
 D_NEED, D_MAXOV, D_KEROT, D_SORTS, D_FROZEN, D_WAKE, D_ASLEEP, D_FULLSTEPS, D_PESLEEP) = range(20)
NDIAG = 20

# columns of the per-strip results of a step (float64, shape (MAX_STRIPS, NSACC)): the contact pass
# clears the first NSACC_CLEAR; S_TOUCH (the strip's pairs in contact at its last pass) is kept, to
# share the next pass out by work; the integration of the strip's particles sets S_KE .. S_BAD.
# S_FROZEN: the elastic energy of its sleeping contacts (a full step); S_WAKE: the wakes it asked for;
# S_PESLEEP: the potential energy of its sleepers (a full step)
(S_ELASTIC, S_WORST, S_STATUS, S_WHO, S_WHAT, S_MAXOV, S_FROZEN, S_WAKE, S_TOUCH, S_KE, S_KEROT, S_PE, S_LOST,
 S_ELOST, S_REBUILD, S_BAD, S_PESLEEP) = range(17)
NSACC_CLEAR = 8
NSACC = 17

# columns of the per-chunk results of the path test at a list build (float64, shape (chunks, NCACC)),
# and of the sleep transitions of a full step (C_ASLEEP: the grains asleep after it)
C_BAD, C_FACE, C_ASLEEP = range(3)
NCACC = 3

# work split, fixed so that the result never depends on the number of threads
MAX_STRIPS = 128   # strips of cell lines per contact pass: 64 of each colour
CHUNK = 256        # particles per chunk of the per-particle passes (clearing, list builds, path test)

# status codes of a chunk
OK, GROW_PAIRS, GROW_WALLS, BAD_NAN, BAD_OVERLAP, BAD_TUNNEL, BAD_ENERGY = 0, 1, 2, 10, 11, 12, 13

# Indices in the hot loops are unsigned: numba then skips the negative-index wraparound test on
# every array access, which was a third of the pair loop (76 against 115 us for 10^4 grains).
U = np.uint64
