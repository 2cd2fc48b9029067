"""The reference DEM's Python API: sets up the kernels' arrays from a Scene and steps them.

    sim = Simulation(scene, particles, threads=2)
    sim.release()                    # gate removed
    sim.step(1000)                   # raises Unstable with the named cause if a guard trips
    p, ids = sim.particles()

The kernels (``kernels.py``, the step loop, and the modules it calls: ``law``, ``contacts``,
``integration``, ``lists``, ``tunnelling``) hold the physics; this module only decides what to call when. A whole
run with its outputs is :mod:`toolkit.engines.ref`; dem/ takes arrays and returns state, it writes
no file. The kernels keep the particles in their own (cell) order; everything this module hands out --
:meth:`Simulation.particles`, :meth:`Simulation.contacts` -- is in the input order, with its ids.
"""
from __future__ import annotations

import math
import time

import numpy as np

from .. import physics
from ..errors import RunoutError
from ..geometry import build as build_geometry
from ..geometry.distance import distance_to_segment
from ..particles import Particles
from . import jit
from .chooser import ThreadChooser
from . import kernels as K
from . import layout as L

ENERGY_TOLERANCE = 0.05   # fraction of the available energy the total may grow by before it is "unstable"
INDEX = np.int32          # list offsets: 2^31 pairs is ~10^9 particles, and 4 bytes less per particle each
MAX_OVERLAP = physics.MAX_OVERLAP
SORT_EVERY = 1            # reorder the particle arrays by cell at every list build (see kernels.build_lists)

CAUSES = {
    L.BAD_NAN: "a position or velocity became NaN/inf",
    L.BAD_OVERLAP: "an overlap exceeded {maxov:.0%} of the smaller radius",
    L.BAD_TUNNEL: "a particle crossed a wall between two steps (tunnelling)",
    L.BAD_ENERGY: "the total energy grew by more than {etol:.0%} of the available energy with no work done",
}


class Unstable(RunoutError):
    def __init__(self, message, step):
        super().__init__(message)
        self.step = step


class Simulation:
    """One scene's particles and walls, ready to step (SI units)."""

    def __init__(self, scene, particles: Particles, geometry=None, *, local_damping=None,
                 max_overlap: float = MAX_OVERLAP, threads: int | None = None, sort_every: int = SORT_EVERY,
                 sleep: bool | None = None):
        """``sleep``: grains quiet for long enough leave the step until a moving grain wakes them
        (physics.sleep_rule, dem/sleep.py; default the scene's run.sleep). ``threads``: how many
        threads the kernels use; by default the run chooses, window by window, between the free
        cores (capped by $RUNOUT_THREADS) and one, whichever its own steps run faster on (one below
        jit.PARALLEL_MIN_PARTICLES grains); the result does not depend on it,
        bit for bit. ``sort_every``: reorder the particle arrays by cell every that
        many list builds (0: never; the result changes at round-off level, not its physics)."""
        self.scene = scene
        self._threads = jit.resolve_threads(threads, len(particles))
        # not told: the run times its own steps on these threads and on one, and keeps the faster
        self.chooser = ThreadChooser(self._threads) if threads is None and self._threads > 1 else None
        self.geometry = build_geometry(scene) if geometry is None else geometry
        g = self.geometry
        n = len(particles)
        self.n = n                      # the grains; a rough base's fixed grains follow them in the arrays
        base = g.base
        nall = n + len(base)
        self.n_all = nall
        r = np.asarray(particles.r, float)
        m = physics.mass(scene, r)
        inertia = physics.inertia(scene, r, m)
        st = np.zeros((L.NROWS, nall))
        st[L.X, :n], st[L.Y, :n], st[L.R, :n] = particles.x, particles.y, r
        st[L.VX, :n], st[L.VY, :n], st[L.W, :n] = particles.vx, particles.vy, particles.omega
        st[L.INVM, :n], st[L.INVI, :n] = 1.0 / m, 1.0 / inertia
        # base grains: infinite mass and inertia (1/m = 0), so the kernels never move them and a contact
        # with one is a contact with a fixed grain (m_eff the moving grain's mass)
        st[L.X, n:], st[L.Y, n:], st[L.R, n:] = base.x, base.y, base.r
        st[L.X0], st[L.Y0] = st[L.X], st[L.Y]
        self.state = st
        self.r_min, self.r_max = (float(r.min()), float(r.max())) if n else (0.0, 0.0)
        self.alive = np.ones(nall, dtype=np.uint8)
        self.iw = np.zeros((L.NIROWS, nall), dtype=np.int32)
        self.iw[L.ID] = np.arange(nall)
        self.iw[L.SLEEP, n:] = L.SLEEPING      # a rough base's fixed grains never move: always asleep
        self.ncontact = self.iw[L.CONTACTS]  # contacts of each particle at the last step (kernel order)
        self.dt, self.dt_crit = physics.time_step(scene, float(r.min()))
        mat = scene.material
        self.seg_mu = g.seg_friction.copy()
        self.vert_mu = g.vert_friction.copy()
        self.seg_active = np.ones(g.n_segments, dtype=np.uint8)

        rall = st[L.R]
        rmax, rmin = float(rall.max()), float(rall.min())
        skin = physics.neighbour_skin(rmin, rmax)
        cell = 2.0 * rmax + skin
        (xmin, ymin), (xmax, ymax) = scene.domain.bounds
        prm = np.zeros(L.NPRM)
        prm[L.P_DT], prm[L.P_KN], prm[L.P_KT] = self.dt, mat.kn, mat.kt
        prm[L.P_C0] = float(physics.dashpot(scene, 1.0))  # cn / sqrt(m_eff)
        prm[L.P_MU], prm[L.P_MUR] = mat.friction, mat.rolling_friction
        prm[L.P_MUB] = float(base.mu[0]) if len(base) else mat.friction
        # the base's coefficient is the grains' unless a rough curve gives its own
        self._base_is_grains = all(c.roughness.is_grains for c in scene.slope if c.roughness is not None)
        prm[L.P_EPSD] = 1.0 if physics.epsd(mat) else 0.0
        prm[L.P_KRF], prm[L.P_ETAR] = mat.rolling_stiffness, mat.rolling_damping
        alpha = mat.local_damping if mat.local else 0.0
        prm[L.P_ALPHA] = alpha if local_damping is None else local_damping
        prm[L.P_GX], prm[L.P_GY] = scene.gravity
        prm[L.P_SKIN], prm[L.P_CELL] = skin, cell
        prm[L.P_XMIN], prm[L.P_YMIN], prm[L.P_XMAX], prm[L.P_YMAX] = xmin, ymin, xmax, ymax
        prm[L.P_MAXOV] = max_overlap
        prm[L.P_NOTENSION] = 1.0 if mat.no_tension else 0.0
        frictions = [mat.friction, float(g.seg_friction.max(initial=0.0)), float(base.mu.max(initial=0.0))]
        if scene.release.kind == "friction_drop":
            frictions += [scene.release.friction or 0.0, scene.release.wall_friction or 0.0]
        # model only what the scene needs: without friction no torque ever acts
        spins = bool(np.any(particles.omega != 0.0))
        prm[L.P_ROTATION] = 1.0 if (mat.kt > 0 and max(frictions) > 0) or spins else 0.0
        prm[L.P_EREF] = math.inf
        prm[L.P_FULL] = 1.0                 # every step computes every contact, unless grains sleep
        sleep = scene.run.sleep if sleep is None else bool(sleep)
        self.sleep_rule = physics.sleep_rule(scene, float(r.min()), self.dt) if sleep and n else None
        if self.sleep_rule is not None:
            prm[L.P_SLEEP] = 1.0
            prm[L.P_VSLEEP2], prm[L.P_ASLEEP2] = self.sleep_rule.speed ** 2, self.sleep_rule.accel ** 2
            prm[L.P_SLEEPK] = self.sleep_rule.steps
        self.prm = prm
        iprm = np.zeros(L.NIPRM, dtype=np.int64)
        iprm[L.I_NCX] = int((xmax - xmin) / cell) + 1
        iprm[L.I_NCY] = int((ymax - ymin) / cell) + 1
        iprm[L.I_NSEG], iprm[L.I_NVERT] = g.n_segments, len(g.vert)
        iprm[L.I_SORT_EVERY] = int(sort_every)
        iprm[L.I_THREADS] = self._threads
        # the first build starts from row-major cell order, so its sort within lines is short
        ix = np.clip(((st[L.X] - xmin) / cell).astype(np.int64), 0, iprm[L.I_NCX] - 1)
        iy = np.clip(((st[L.Y] - ymin) / cell).astype(np.int64), 0, iprm[L.I_NCY] - 1)
        self.iw[L.ORDER] = np.lexsort((ix, iy))
        self.iw[L.RANK] = -1
        iprm[L.I_NRANK] = nall
        self.iprm = iprm
        self._wall_grid(rmax + skin, cell, nall)
        self.diag = np.zeros(L.NDIAG)
        self.diag[L.D_NEED] = 1.0
        # a settled 2D packing has ~2.2 listed pairs per particle (half list, with the skin): start
        # at 3 and grow by 30 % when a rebuild finds more
        self._alloc_pairs(3 * nall + 16)
        # the wall list starts with room for half the grains, or for what the walls near the grains
        # could list now where that is less (a grain lists only features of its own wall-grid cell):
        # in a wide deposit on a floor few grains touch a wall, and half the grains' worth of wall
        # slots was 21 B a grain never used. It grows by 30 % when a build finds more.
        self._alloc_walls(min(int(1.3 * self._wall_room()), nall // 2) + 16)
        self.line_start = np.zeros(max(iprm[L.I_NCX], iprm[L.I_NCY]) + 2, INDEX)
        self.strip_start = np.zeros(L.MAX_STRIPS + 1, INDEX)
        self.sacc = np.zeros((L.MAX_STRIPS, L.NSACC))
        self.cacc = np.zeros(((nall + L.CHUNK - 1) // L.CHUNK, L.NCACC))
        self.t = 0.0
        self.steps = 0
        # load the compiled step loop now (0.7-1.6 s from the cache here), so that the first step
        # times stepping only, as the other engines' loop times do
        self._use_threads()
        self._advance(0)

    # -- set-up -------------------------------------------------------------------------------

    def _alloc_pairs(self, cap):
        n = self.n_all
        old = getattr(self, "pp_start", None)
        self.pp_start = np.zeros(n + 1, INDEX) if old is None else old
        self.pp_j = np.zeros(cap, np.int32)
        self.pp_s = np.zeros(cap)   # tangential springs (m)
        # rolling springs (N m, the torque on the grain of lower id), kept only by the epsd law: one
        # slot otherwise (8 bytes a listed pair not spent), which the kernels read as "none kept"
        self.pp_m = np.zeros(cap if self.prm[L.P_EPSD] > 0.0 else 1)
        self.old_start = np.zeros(n + 1, INDEX)
        self.old_j = np.zeros(cap, np.int32)
        self.old_s = np.zeros(cap)
        self.old_m = np.zeros(cap)
        # each strip's touching pairs of a step (contacts.touching) live in old_m's memory: old_m holds
        # the last list's rolling springs only within a list build (copied in at its start, read by its
        # end), and no contact pass runs inside a build. 8 bytes a listed pair not spent twice.
        self.pp_c = self.old_m.view(np.int64)

    def _grow_pairs(self, need):
        keep_j, keep_s, keep_m, npp = self.pp_j, self.pp_s, self.pp_m, int(self.pp_start[-1])
        self._alloc_pairs(int(need * 1.3) + 16)
        self.pp_j[:npp], self.pp_s[:npp], self.pp_m[:npp] = keep_j[:npp], keep_s[:npp], keep_m[:npp]

    def _alloc_walls(self, cap):
        n = self.n_all
        old = getattr(self, "pw_start", None)
        self.pw_start = np.zeros(n + 1, INDEX) if old is None else old
        self.pw_f = np.zeros(cap, np.int32)
        self.pw_s = np.zeros(cap)
        self.pw_m = np.zeros(cap)
        self.pw_side = np.zeros(cap, np.int8)
        self.wold_start = np.zeros(n + 1, INDEX)
        self.wold_f = np.zeros(cap, np.int32)
        self.wold_s = np.zeros(cap)
        self.wold_m = np.zeros(cap)
        self.wold_side = np.zeros(cap, np.int8)

    def _grow_walls(self, need):
        keep = (self.pw_f, self.pw_s, self.pw_m, self.pw_side)
        nw = int(self.pw_start[-1])
        self._alloc_walls(int(need * 1.3) + 16)
        self.pw_f[:nw], self.pw_s[:nw], self.pw_m[:nw], self.pw_side[:nw] = (a[:nw] for a in keep)

    def _wall_grid(self, reach, cell, n):
        """Map each face and vertex once into the cells of a static grid it may touch from."""
        g = self.geometry
        (xmin, ymin), (xmax, ymax) = self.scene.domain.bounds
        area = (xmax - xmin) * (ymax - ymin)
        # at most a few cells per particle, so the grid's memory stays O(N)
        wcell = max(cell, math.sqrt(area / (4 * n + 4096)))
        wncx = int((xmax - xmin) / wcell) + 1
        wncy = int((ymax - ymin) / wcell) + 1
        half_diag = wcell / math.sqrt(2.0)
        feats, cells = [], []
        nseg = g.n_segments
        shapes = [(k, g.seg[k, :2], g.seg[k, 2:]) for k in range(nseg)]
        shapes += [(nseg + v, g.vert[v], g.vert[v]) for v in range(len(g.vert))]
        for f, a, b in shapes:
            lo = np.minimum(a, b) - reach - wcell
            hi = np.maximum(a, b) + reach + wcell
            i0 = max(int((lo[0] - xmin) / wcell), 0)
            i1 = min(int((hi[0] - xmin) / wcell), wncx - 1)
            j0 = max(int((lo[1] - ymin) / wcell), 0)
            j1 = min(int((hi[1] - ymin) / wcell), wncy - 1)
            if i1 < i0 or j1 < j0:
                continue
            ii, jj = np.meshgrid(np.arange(i0, i1 + 1), np.arange(j0, j1 + 1))
            cx = xmin + (ii.ravel() + 0.5) * wcell
            cy = ymin + (jj.ravel() + 0.5) * wcell
            d = distance_to_segment(np.stack([cx, cy], axis=1), a, b)
            near = d <= reach + half_diag
            cells.append((jj.ravel() * wncx + ii.ravel())[near])
            feats.append(np.full(int(near.sum()), f, dtype=np.int32))
        cells = np.concatenate(cells) if cells else np.zeros(0, np.int64)
        feats = np.concatenate(feats) if feats else np.zeros(0, np.int32)
        order = np.lexsort((feats, cells))
        cells, feats = cells[order], feats[order]
        self.wg_start = np.zeros(wncx * wncy + 1, np.int32 if len(feats) < 2**31 else np.int64)
        np.add.at(self.wg_start, cells + 1, 1)
        self.wg_start = np.cumsum(self.wg_start).astype(self.wg_start.dtype)
        self.wg_feat = feats.astype(np.int32)
        self.prm[L.P_WCELL], self.prm[L.P_WXMIN], self.prm[L.P_WYMIN] = wcell, xmin, ymin
        self.iprm[L.I_WNCX], self.iprm[L.I_WNCY] = wncx, wncy
        # segments meeting at each vertex (CSR)
        vs = [[] for _ in range(len(g.vert))]
        for k, (a, b) in enumerate(g.seg_vert):
            vs[a].append(k)
            vs[b].append(k)
        self.vs_ptr = np.concatenate([[0], np.cumsum([len(v) for v in vs])]).astype(np.int64)
        self.vs_idx = np.asarray([k for v in vs for k in v], dtype=np.int32)

    def _wall_room(self) -> int:
        """How many wall features the grains could list at their present places: for each grain in
        the domain, the features its wall-grid cell holds (a build lists a subset of them)."""
        st, wcell = self.state, self.prm[L.P_WCELL]
        wncx, wncy = int(self.iprm[L.I_WNCX]), int(self.iprm[L.I_WNCY])
        # as lists.scan_walls finds the cell: truncation toward zero, and no cell outside the grid
        ix = np.trunc((st[L.X] - self.prm[L.P_WXMIN]) / wcell)
        iy = np.trunc((st[L.Y] - self.prm[L.P_WYMIN]) / wcell)
        inside = (ix >= 0) & (iy >= 0) & (ix < wncx) & (iy < wncy)
        c = iy[inside].astype(np.int64) * wncx + ix[inside].astype(np.int64)
        per_cell = np.diff(self.wg_start.astype(np.int64))
        return int(per_cell[c].sum())

    # -- scene events -------------------------------------------------------------------------

    def remove_wall(self, wall_id: str):
        """Deactivate a wall's segments (the gate release): it acts no more from the next step. Every
        grain wakes: the walls no longer hold what they held."""
        self.seg_active[self.geometry.segments_of(wall_id)] = 0
        self.wake_all()

    def wake_all(self):
        """Wake every sleeping grain now (a wall removed, the friction dropped): from the next step on
        every contact is computed again, so none of their energy is held aside."""
        grains = self.state[L.INVM] > 0.0
        self.iw[L.SLEEP][grains] = 0
        self.diag[L.D_FROZEN] = 0.0
        self.diag[L.D_PESLEEP] = 0.0
        self.diag[L.D_WAKE] = 0.0
        self.diag[L.D_ASLEEP] = 0.0
        self.prm[L.P_FULL] = 1.0
        self.prm[L.P_SINCE] = 0.0
        self.prm[L.P_MARKED] = 0.0     # no rank is dormant now

    def asleep(self) -> int:
        """Grains asleep now (0 without run.sleep)."""
        grains = (self.state[L.INVM] > 0.0) & (self.alive > 0)
        return int(np.count_nonzero(self.iw[L.SLEEP][grains] < 0))

    def sleep_summary(self) -> dict | None:
        """What sleeping did, for result.json: the rule, the full steps (every contact) among the steps,
        and the grains asleep at the end; None when grains do not sleep."""
        if self.sleep_rule is None:
            return None
        rule = self.sleep_rule
        return {"speed": rule.speed, "accel": rule.accel, "steps": rule.steps,
                "full_steps": int(self.diag[L.D_FULLSTEPS]),
                "of_steps": int(self.steps), "asleep_at_end": self.asleep()}

    def release(self):
        if self.scene.release.kind == "gate":
            self.remove_wall(self.scene.release.wall)

    def set_friction(self, friction=None, wall_friction=None):
        """Change the Coulomb coefficients (a friction drop); wall_friction applies to every wall and
        to a rough base's grains (they are the bed); friction applies to the base too where its
        coefficient is the grains' by default (no roughness.friction), unless wall_friction is given."""
        if friction is not None:
            self.prm[L.P_MU] = friction
            if self._base_is_grains:
                self.prm[L.P_MUB] = friction
        if wall_friction is not None:
            self.seg_mu[:] = wall_friction
            self.vert_mu[:] = wall_friction
            self.prm[L.P_MUB] = wall_friction
        if friction is not None or wall_friction is not None:
            self.wake_all()     # a sleeper held by the old friction may not be held by the new

    # -- stepping -----------------------------------------------------------------------------

    @property
    def threads(self) -> int:
        """The threads the kernels run on now (chosen step by step unless told; see dem/chooser.py)."""
        return self._threads

    @threads.setter
    def threads(self, n: int):
        # told between steps: that count from now on, no more choosing
        self._threads = jit.resolve_threads(n, self.n)
        self.chooser = None

    def thread_choice(self) -> dict:
        """How the threads were chosen: {"auto": False, "threads": n} when told (or when one thread is the
        only choice: one free core, or fewer than jit.PARALLEL_MIN_PARTICLES grains), else the chooser's
        counts of steps run on each."""
        return {"auto": False, "threads": self._threads} if self.chooser is None else self.chooser.summary()

    def _use_threads(self):
        self.iprm[L.I_THREADS] = self._threads
        jit.use_threads(self._threads)

    def step(self, nsteps: int) -> int:
        """Advance ``nsteps`` steps; raise Unstable with the named cause if a guard trips."""
        if self.chooser is None:
            return self._step(nsteps)
        done = 0
        while done < nsteps:
            self._threads = self.chooser.threads()
            k = self.chooser.window(nsteps - done)
            t0 = time.perf_counter()
            self._step(k)
            self.chooser.record(k, time.perf_counter() - t0)
            done += k
        return done

    def _step(self, nsteps: int) -> int:
        self._use_threads()
        done = 0
        while done < nsteps:
            status = self._advance(nsteps - done)
            k = int(self.diag[L.D_STEPS])
            done += k
            self.steps += k
            self.t = self.steps * self.dt
            if status == L.GROW_PAIRS:
                self._grow_pairs(int(self.diag[L.D_NPAIRS]))
            elif status == L.GROW_WALLS:
                self._grow_walls(int(self.diag[L.D_NWALL]))
            elif status != L.OK:
                raise Unstable(self._describe(status), self.steps)
        return done

    def _advance(self, nsteps):
        return K.advance(nsteps, self.state, self.alive, self.iw, self.prm, self.iprm, self.diag,
                         self.line_start, self.strip_start, self.sacc, self.cacc,
                         self.pp_start, self.pp_j, self.pp_s, self.pp_m, self.pp_c, self.old_start, self.old_j, self.old_s,
                         self.old_m, self.geometry.seg, self.geometry.seg_vert, self.seg_mu, self.seg_active,
                         self.geometry.vert, self.vert_mu, self.vs_ptr, self.vs_idx, self.wg_start,
                         self.wg_feat, self.pw_start, self.pw_f, self.pw_s, self.pw_m, self.pw_side,
                         self.wold_start, self.wold_f, self.wold_s, self.wold_m, self.wold_side)

    def build_lists(self):
        """Rebuild the pair and wall lists now (growing them as needed), as a step does when due."""
        self._use_threads()
        while True:
            st = K.build_lists(self.state, self.alive, self.iw, self.prm, self.iprm, self.diag, self.line_start,
                               self.strip_start, self.pp_start, self.pp_j, self.pp_s, self.pp_m, self.old_start, self.old_j,
                               self.old_s, self.old_m, self.wg_start, self.wg_feat, self.geometry.seg, self.geometry.vert,
                               self.pw_start, self.pw_f, self.pw_s, self.pw_m, self.pw_side, self.wold_start, self.wold_f,
                               self.wold_s, self.wold_m, self.wold_side)
            if st == L.GROW_PAIRS:
                self._grow_pairs(int(self.diag[L.D_NPAIRS]))
            elif st == L.GROW_WALLS:
                self._grow_walls(int(self.diag[L.D_NWALL]))
            else:
                return

    def evaluate_forces(self, rebuild: bool = True):
        """Build the contact lists (unless ``rebuild`` is False) and evaluate the contact forces at
        the present state without stepping (state rows FX, FY, TQ in kernel order; gravity is added
        when stepping)."""
        if rebuild:
            self.build_lists()
        self._use_threads()
        K.clear_forces(self.state, self.iw)
        full = self.prm[L.P_FULL]
        self.prm[L.P_FULL] = 1.0        # every contact, sleepers' too: the forces at this state, whole
        st = K.forces(False, self.state, self.alive, self.iw, self.strip_start, self.pp_start, self.pp_j, self.pp_s, self.pp_m,
                      self.pp_c, self.pw_start, self.pw_f, self.pw_s, self.pw_m, self.pw_side, self.geometry.seg,
                      self.geometry.seg_vert, self.seg_mu, self.seg_active, self.geometry.vert, self.vert_mu, self.vs_ptr,
                      self.vs_idx, self.prm, self.iprm, self.sacc, self.diag)
        self.prm[L.P_FULL] = full
        self.iw[L.CONTACTS] = self.iw[L.NC_ACC]
        if st != L.OK:
            raise Unstable(self._describe(st), self.steps)

    def _describe(self, status) -> str:
        cause = CAUSES[status].format(maxov=self.prm[L.P_MAXOV], etol=ENERGY_TOLERANCE)
        who, what = int(self.diag[L.D_WHO]), int(self.diag[L.D_WHAT])
        nseg = self.geometry.n_segments
        detail = ""
        ids = self.iw[L.ID]  # the kernels name particles by their place in the arrays: say their input ids
        if who >= 0:
            detail = f", {self._grain(ids[who])}"
            if status == L.BAD_OVERLAP:
                if what >= 0:
                    detail += f" and {self._grain(ids[what])} (overlap {self.diag[L.D_MAXOV]:.0%})"
                else:
                    detail += f" and {self._feature(-1 - what, nseg)} (overlap {self.diag[L.D_MAXOV]:.0%})"
            elif status == L.BAD_TUNNEL:
                detail += f" through {self._feature(what, nseg)}"
        frac = self.scene.run.dt_fraction
        return (f"unstable at step {self.steps} (t = {self.t:.6g} s): {cause}{detail}; "
                f"dt = {self.dt:.4g} s = {frac:g} x dt_crit: try run.dt_fraction = {min(frac / 2, 0.2):g}")

    def _grain(self, ident: int) -> str:
        """A row's name in a message: its input id, or which base grain of which rough curve it is."""
        if ident < self.n:
            return f"particle {ident}"
        g = self.geometry
        k = int(ident - self.n)
        owner = int(g.base.owner[k])
        first = int(np.flatnonzero(g.base.owner == owner)[0])
        return f"base grain {k - first} of the rough curve '{g.owners[owner]}'"

    def _feature(self, f, nseg) -> str:
        g = self.geometry
        if f < nseg:
            return f"wall '{g.owners[g.seg_owner[f]]}' segment {f}"
        return f"wall vertex {f - nseg} at ({g.vert[f - nseg, 0]:.4g}, {g.vert[f - nseg, 1]:.4g})"

    def arm_energy_guard(self):
        """Take the present total energy as the reference it may not grow above."""
        e = self.total_energy() + self.diag[L.D_ELOST]
        (xmin, ymin), (xmax, ymax) = self.scene.domain.bounds
        gx, gy = self.scene.gravity
        corners = [(xmin, ymin), (xmin, ymax), (xmax, ymin), (xmax, ymax)]
        grains = (self.alive > 0) & (self.state[L.INVM] > 0.0)     # a base grain holds no energy
        mass = float(physics.mass(self.scene, self.state[L.R][grains]).sum())
        floor = mass * min(-(gx * cx + gy * cy) for cx, cy in corners)
        available = max(e - self.diag[L.D_ELOST] - floor, 0.0)
        self.prm[L.P_EREF] = e
        self.prm[L.P_ETOL] = ENERGY_TOLERANCE * available + 1e-300

    def memory_bytes(self) -> int:
        """Bytes held in the arrays of this simulation (its whole working set: kernels allocate nothing)."""
        total = sum(v.nbytes for v in vars(self).values() if isinstance(v, np.ndarray) and v.flags.owndata)
        g = self.geometry
        return total + sum(a.nbytes for a in (g.seg, g.seg_vert, g.seg_friction, g.seg_owner, g.vert, g.vert_friction))

    # -- checkpoints ---------------------------------------------------------------------------

    # what a step reads that an earlier step wrote: the whole state between two calls of step(). The
    # lists' scratch (old_*, wold_*, pp_c) is written before it is read within each list build and
    # contact pass; the wall grid and the vertex table come from the scene.
    SNAPSHOT = ("state", "alive", "iw", "prm", "iprm", "diag", "line_start", "strip_start", "sacc", "cacc",
                "pp_start", "pp_j", "pp_s", "pp_m", "pw_start", "pw_f", "pw_s", "pw_m", "pw_side",
                "seg_mu", "vert_mu", "seg_active")
    SNAPSHOT_NAMES = SNAPSHOT + ("steps",)       # a snapshot's keys: the arrays and the step count
    _PAIRS = ("pp_j", "pp_s")               # as long as the pair list's capacity (pp_m too under epsd)
    _WALLS = ("pw_f", "pw_s", "pw_m", "pw_side")

    def snapshot(self, copy: bool = True) -> dict:
        """The arrays and the step count from which :meth:`restore` continues this run bit for bit:
        ``{name: array}`` with ``steps`` as a 0-d int64 array. ``copy=False``: the arrays themselves, to
        write out before the next step (no second copy of the state in memory)."""
        out = {name: getattr(self, name).copy() if copy else getattr(self, name) for name in self.SNAPSHOT}
        out["steps"] = np.asarray(self.steps, dtype=np.int64)
        return out

    def restore(self, snap: dict):
        """Continue from a :meth:`snapshot` of a Simulation of the same scene and particles (its arrays
        replace these). Raises ValueError naming an array of another kind or shape than this run's."""
        def problem(name, want_dtype, want_shape):
            a = snap.get(name)
            if not isinstance(a, np.ndarray):
                return f"'{name}' is missing"
            if a.dtype != want_dtype or a.shape != want_shape:
                return (f"'{name}' is {a.dtype}{list(a.shape)}, where this run holds "
                        f"{np.dtype(want_dtype)}{list(want_shape)}")
            return None

        missing = [k for k in self.SNAPSHOT_NAMES if k not in snap]
        if missing:
            raise ValueError(f"'{missing[0]}' is missing")
        cap = snap["pp_j"].shape[0] if snap["pp_j"].ndim == 1 else -1
        wcap = snap["pw_f"].shape[0] if snap["pw_f"].ndim == 1 else -1
        if cap < 1 or wcap < 1:
            raise ValueError("the pair or wall list has no capacity")
        epsd = self.prm[L.P_EPSD] > 0.0
        want = {name: (getattr(self, name).dtype, getattr(self, name).shape) for name in self.SNAPSHOT}
        want.update({k: (getattr(self, k).dtype, (cap,)) for k in self._PAIRS})
        want["pp_m"] = (self.pp_m.dtype, (cap if epsd else 1,))
        want.update({k: (getattr(self, k).dtype, (wcap,)) for k in self._WALLS})
        want["steps"] = (np.dtype(np.int64), ())
        for name, (dtype, shape) in want.items():
            why = problem(name, dtype, shape)
            if why:
                raise ValueError(why)
        if cap != self.pp_j.shape[0]:
            self._alloc_pairs(cap)
        if wcap != self.pw_f.shape[0]:
            self._alloc_walls(wcap)
        for name in self.SNAPSHOT:
            getattr(self, name)[...] = snap[name]
        self.ncontact = self.iw[L.CONTACTS]
        self.steps = int(snap["steps"])
        self.t = self.steps * self.dt

    # -- observables --------------------------------------------------------------------------

    def kinetic_energy(self) -> float:
        """Kinetic energy (J, translation + rotation) at the last step's full time level."""
        return float(self.diag[L.D_KE])

    def max_speed(self) -> float:
        """The fastest grain's speed (m/s, half-step velocities) among those in the domain; 0 if none."""
        s, live = self.state, self.alive > 0
        if not live.any():
            return 0.0
        return float(np.sqrt(np.max(s[L.VX][live] ** 2 + s[L.VY][live] ** 2)))

    def total_energy(self) -> float:
        """Kinetic + gravitational + elastic energy (J) at the last step."""
        return float(self.diag[L.D_KE] + self.diag[L.D_PE] + self.diag[L.D_ELASTIC])

    @property
    def lost(self) -> int:
        return int(self.diag[L.D_LOST])

    def _input_order(self, only_alive: bool):
        """Kernel indices of the particles in input order (only the live ones if asked), and their ids."""
        where = np.empty(self.n_all, np.int64)
        where[self.iw[L.ID]] = np.arange(self.n_all)
        where = where[:self.n]          # the grains; the base's fixed grains are geometry
        if not only_alive:
            return where, np.arange(self.n)
        live = self.alive[where] > 0
        return where[live], np.flatnonzero(live)

    def particles(self, only_alive: bool = True) -> tuple[Particles, np.ndarray]:
        """Current particles (copies) in input order and their ids (input indices); velocities are
        the half-step ones."""
        s = self.state
        sel, ids = self._input_order(only_alive)
        p = Particles(s[L.X][sel], s[L.Y][sel], s[L.R][sel], s[L.VX][sel], s[L.VY][sel], s[L.W][sel])
        return p, ids

    def max_contacts(self) -> int:
        """The most contacts any grain had at the last step (a rough base's fixed grains left out: they
        have no motion to go unstable)."""
        grains = self.state[L.INVM] > 0.0
        return int(self.ncontact[grains].max(initial=0))

    def contacts(self, only_alive: bool = True) -> np.ndarray:
        """Contacts of each particle at the last step, in the order of :meth:`particles`."""
        sel, _ = self._input_order(only_alive)
        return self.ncontact[sel]


