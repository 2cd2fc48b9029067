"""What a run will cost, known before it starts: particles, steps, frames, particle-steps, memory, disk.

``estimate(scene)`` computes it from the scene alone (no packing generated, nothing settled);
``enforce(scene, out_dir)`` raises :class:`BudgetError` naming every limit the run would pass and
the flag that lifts them (``--allow-large``). ``runout check`` prints the estimate, ``runout run``
enforces it. The limits:

* memory: the reference DEM's working set (it also settles every packing) against this machine's
  memory (the smaller of the physical memory and the cgroup limit);
* :data:`MAX_PARTICLE_STEPS` particle-steps per run (settling included): about an hour of the
  reference DEM on one core at its 3e7 particle-steps/s, three of LIGGGHTS at 1e7;
* :data:`MAX_STEPS` steps per run, whatever the particle count (a step has a fixed cost too);
* :data:`MAX_FRAMES` frames per run (each a VTU file, and frames.pvd lists them all);
* disk: the frames, final.csv and result.json against the free space of the output folder.

The memory model follows the arrays of :class:`toolkit.dem.solver.Simulation` (their sizes are in
the comments below); ``tests/test_safety_inputs.py`` checks it against ``Simulation.memory_bytes``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from . import machine
from .errors import RunoutError

MAX_PARTICLE_STEPS = 1e11
MAX_STEPS = 1e9
MAX_FRAMES = 10_000
OVERRIDE = "--allow-large"

BASE_BYTES = 200 * 2**20     # the interpreter with numpy, scipy and numba's compiled kernels
# per particle, the arrays of Simulation: state 13 x float64 (104), alive uint8 (1), ncontact int32 (4),
# ids int64 (8), mass float64 (8), cell_ix/row_next/cell_next/row_count int32 (16), the start offsets
# pp_start/old_start/pw_start/wold_start int32 (16)
PARTICLE_BYTES = 104 + 1 + 4 + 8 + 8 + 16 + 16
PAIR_SLOTS = 4.0             # listed pairs per particle the lists grow to (3 at start, +30 % per growth)
# pp_j, old_j, tmp_a, tmp_b int32 (16) + pp_s, old_s, old_m float64 (24; old_m also holds the contact
# pass's touching pairs); pp_m float64 (8) only under the epsd law, the one that keeps rolling springs
PAIR_BYTES = 40
ROLLING_SPRING_BYTES = 8
WALL_SLOTS = 0.5             # listed wall contacts per particle (n/2 + 16 at start at most; fewer away from walls)
WALL_BYTES = 42              # pw_f, wold_f int32 (8) + pw_s, wold_s, pw_m, wold_m float64 (32) + sides int8 (2)
SEGMENT_BYTES = 32 + 8 + 8 + 4 + 8 + 1 + 8   # seg, seg_vert, friction, owner, seg_mu, seg_active, vs_idx
VERTEX_BYTES = 16 + 8 + 8 + 8                # vert, vert_friction, vert_mu, vs_ptr
GRID_ENTRY_BYTES = 4 + 32    # wg_feat int32, and the sort's work arrays while it is built
GRID_BOX_BYTES = 56          # per cell of one feature's bounding box while the grid is built
SAMPLE_BYTES = 256           # kinetic-energy samples: two Python floats in lists, then JSON in result.json
FRAME_COPY_BYTES = 200       # per particle, while a frame is written (copies and meshio's arrays)
FRAME_DISK_BYTES = 160       # per particle and frame in a binary VTU (base64 of ~120 bytes)
FINAL_DISK_BYTES = 130       # per particle in final.csv (repr floats)
SAMPLE_DISK_BYTES = 50       # per kinetic-energy sample in result.json
CSV_ROW_BYTES = 1000         # reading an explicit packing: Python lists of strings, then floats, per row


class BudgetError(RunoutError):
    """A run that would pass a resource limit; the message names each limit and the override."""


@dataclass
class Estimate:
    """The cost of one run of a scene (SI units; bytes)."""
    particles: int
    particles_exact: bool          # counted (an explicit or given packing) or estimated from the region
    rmin: float                    # m
    rmax: float                    # m
    segments: int
    vertices: int
    dt: float                      # s
    steps: int                     # of the run, to run.duration
    frames: int
    samples: int                   # kinetic-energy samples kept in memory and in result.json
    settle_steps: int              # of settling the packing (0 if explicit, not settled or cached)
    cells: tuple                   # (columns, rows) of the contact-detection cells
    wall_grid: tuple               # (cells, entries) of the static wall grid
    memory: dict = field(default_factory=dict)   # bytes by part
    disk_bytes: int = 0

    @property
    def particle_steps(self) -> float:
        """Particle-steps of the run and of the settling it needs."""
        return float(self.particles) * (self.steps + self.settle_steps)

    @property
    def memory_bytes(self) -> int:
        return int(sum(self.memory.values()))

    def lines(self) -> list[str]:
        """The estimate in words, as ``runout check`` prints it."""
        n = f"{self.particles}" if self.particles_exact else f"about {self.particles:.3g}"
        out = [f"cost: {n} particles x {self.steps} steps = {self.particles * self.steps:.3g} particle-steps"
               + (f", settling up to {self.particles * self.settle_steps:.3g} more" if self.settle_steps else "")
               + f"; {self.frames} frames ({self.disk_bytes / 2**20:.3g} MiB on disk)"]
        parts = ", ".join(f"{k} {v / 2**20:.3g}" for k, v in self.memory.items() if v >= 0.05 * 2**20)
        out.append(f"memory: about {self.memory_bytes / 2**20:.1f} MiB in the reference DEM ({parts} MiB); "
                   f"contact cells {self.cells[0]} x {self.cells[1]}, wall grid {self.wall_grid[0]} cells")
        return out


def machine_memory() -> int:
    """Bytes of memory this process may use (:func:`toolkit.machine.memory`)."""
    return machine.memory()


def estimate(scene, seed: int | None = None, particles=None, geometry=None) -> Estimate:
    """The cost of one run of ``scene`` from packing ``seed``.

    ``particles`` (the run's initial packing) makes the count exact; without it an explicit packing is
    counted by its lines and a generated one estimated from its region, without generating it.
    ``geometry`` saves building the walls again."""
    from . import packing, physics
    from .dem.settle import MAX_SETTLE_TIME, SETTLE_DT_FRACTION
    from .geometry import build
    from .particles import count_rows, read_csv

    spec = scene.packing
    seed = spec.seed if seed is None else seed
    geo = build(scene) if geometry is None else geometry
    sites = 0
    if particles is not None:
        n, exact = len(particles), True
        rmin, rmax = float(particles.r.min()), float(particles.r.max())
    elif spec.file is not None:
        rows = count_rows(spec.file)
        if rows * CSV_ROW_BYTES > machine_memory():
            n, exact, rmin, rmax = rows, False, math.nan, math.nan
        else:
            p = read_csv(spec.file, scene.label)
            n, exact, rmin, rmax = len(p), True, float(p.r.min()), float(p.r.max())
    else:
        rmin, rmax = spec.rmin, spec.rmax
        sites = packing.grid_sites(spec.region, rmax)
        (x0, y0), (x1, y1) = _bbox(spec.region)
        box = (x1 - x0) * (y1 - y0)
        from .geometry.crossing import polygon_area

        n = max(int(round(sites * polygon_area(spec.region) / box)) if box > 0 else 0, 1)
        exact = False

    if math.isnan(rmin):  # a file too large to read: the budget refuses it on memory alone
        dt, total, out_every, sample = math.nan, 0, 1, 1
    else:
        plan = physics.schedule(scene, rmin)
        dt, total, out_every, sample = plan.dt, plan.total, plan.out_every, plan.sample
    frames = total // out_every + 2
    samples = total // sample + 1

    settle_steps = 0
    g = math.hypot(*scene.gravity)
    if packing.needs_settling(scene) and g > 0 and not math.isnan(rmin):
        if packing.cached(scene, seed, look_only=True) is None:
            dtc = physics.critical_time_step(scene, rmin)["dt_crit"]
            phases = 2 if spec.settle_frictionless else 1
            settle_steps = phases * int(math.ceil(MAX_SETTLE_TIME / (SETTLE_DT_FRACTION * dtc)))

    mem = {"interpreter": BASE_BYTES}
    # a rough base's fixed grains are rows of the kernels' arrays too (and size the cells)
    nb = len(geo.base)
    pair = PAIR_BYTES + (ROLLING_SPRING_BYTES if physics.epsd(scene.material) else 0)
    solver = n * (PARTICLE_BYTES + PAIR_SLOTS * pair + WALL_SLOTS * WALL_BYTES) \
        + nb * (PARTICLE_BYTES + PAIR_SLOTS * pair)
    cells, grid = (0, 0), (0, 0)
    if not math.isnan(rmax):
        if nb:
            rmin, rmax = min(rmin, float(geo.base.r.min())), max(rmax, float(geo.base.r.max()))
        skin = physics.neighbour_skin(rmin, rmax)
        cell = 2.0 * rmax + skin
        (xmin, ymin), (xmax, ymax) = scene.domain.bounds
        ncx, ncy = int((xmax - xmin) / cell) + 1, int((ymax - ymin) / cell) + 1
        cells = (ncx, ncy)
        mem["cell lists"] = 4 * (2 * ncx + ncy)
        wcells, entries, box_peak = _wall_grid(scene, geo, rmax + skin, cell, n + nb)
        grid = (wcells, entries)
        mem["wall grid"] = 4 * (wcells + 1) + GRID_ENTRY_BYTES * entries + GRID_BOX_BYTES * box_peak
    mem["particles and contacts"] = int(solver)
    mem["walls"] = SEGMENT_BYTES * geo.n_segments + VERTEX_BYTES * len(geo.vert)
    mem["frames"] = FRAME_COPY_BYTES * n
    mem["energy samples"] = SAMPLE_BYTES * samples
    if sites:  # generation comes before the solver and is freed: the peak is the larger of the two
        gen = packing.GENERATE_BYTES_PER_SITE * sites
        held = mem["particles and contacts"] + mem["frames"]
        if gen > held:
            mem["generation"] = gen - held
    disk = FRAME_DISK_BYTES * n * frames + FINAL_DISK_BYTES * n + SAMPLE_DISK_BYTES * samples
    return Estimate(particles=int(n), particles_exact=exact, rmin=rmin, rmax=rmax, segments=geo.n_segments,
                    vertices=len(geo.vert), dt=dt, steps=int(total), frames=int(frames), samples=int(samples),
                    settle_steps=int(settle_steps), cells=cells, wall_grid=grid,
                    memory={k: int(v) for k, v in mem.items()}, disk_bytes=int(disk))


def _bbox(points):
    xs, ys = [p[0] for p in points], [p[1] for p in points]
    return (min(xs), min(ys)), (max(xs), max(ys))


def _wall_grid(scene, geo, reach, cell, n):
    """(cells, entries, largest bounding box in cells) of the solver's static wall grid, counted the
    way ``Simulation._wall_grid`` lays it out, without laying it out."""
    import numpy as np

    (xmin, ymin), (xmax, ymax) = scene.domain.bounds
    area = (xmax - xmin) * (ymax - ymin)
    wcell = max(cell, math.sqrt(area / (4 * n + 4096)))
    wncx, wncy = int((xmax - xmin) / wcell) + 1, int((ymax - ymin) / wcell) + 1
    a = np.vstack([geo.seg[:, :2], geo.vert]) if len(geo.vert) else geo.seg[:, :2]
    b = np.vstack([geo.seg[:, 2:], geo.vert]) if len(geo.vert) else geo.seg[:, 2:]
    lo = np.minimum(a, b) - reach - wcell
    hi = np.maximum(a, b) + reach + wcell
    i0 = np.maximum(((lo[:, 0] - xmin) / wcell).astype(np.int64), 0)
    i1 = np.minimum(((hi[:, 0] - xmin) / wcell).astype(np.int64), wncx - 1)
    j0 = np.maximum(((lo[:, 1] - ymin) / wcell).astype(np.int64), 0)
    j1 = np.minimum(((hi[:, 1] - ymin) / wcell).astype(np.int64), wncy - 1)
    box = np.clip(i1 - i0 + 1, 0, None) * np.clip(j1 - j0 + 1, 0, None)
    # a feature is listed in the cells within reach of it: a band along it, at most its whole box
    length = np.hypot(*(b - a).T)
    band = (length / wcell + 2) * (2 * (reach + wcell / math.sqrt(2.0)) / wcell + 2)
    entries = int(np.minimum(box, np.ceil(band)).sum())
    return wncx * wncy, entries, int(box.max(initial=0))


def problems(est: Estimate, out_dir=None, memory_limit: int | None = None, writes=("**",)) -> list[str]:
    """Every limit ``est`` passes, in words (empty when the run fits); ``writes``: the names a run folder
    holds (toolkit.engines.run_files), of which an earlier run's in ``out_dir`` count as free space."""
    out = []
    have = machine_memory() if memory_limit is None else memory_limit
    if est.memory_bytes > have:
        top = max(est.memory, key=est.memory.get)
        out.append(f"it needs about {est.memory_bytes / 2**30:.3g} GiB of memory (most of it {top}, "
                   f"{est.memory[top] / 2**30:.3g} GiB), more than this machine's {have / 2**30:.3g} GiB")
    ps = est.particle_steps
    if ps > MAX_PARTICLE_STEPS:
        settle = f" and up to {est.settle_steps} of settling" if est.settle_steps else ""
        out.append(f"it needs {ps:.3g} particle-steps ({est.particles} particles x {est.steps} steps of "
                   f"dt = {est.dt:.3g} s{settle}), more than the budget of {MAX_PARTICLE_STEPS:.3g} (about an "
                   "hour of the reference DEM): shorten run.duration, raise run.dt_fraction or use fewer grains")
    if est.steps > MAX_STEPS:
        out.append(f"it needs {est.steps:.3g} steps of dt = {est.dt:.3g} s, more than the budget of "
                   f"{MAX_STEPS:.3g}: shorten run.duration or raise run.dt_fraction")
    if est.frames > MAX_FRAMES:
        out.append(f"it writes {est.frames} frames, more than the budget of {MAX_FRAMES}: raise run.output_interval")
    if out_dir is not None:
        free = machine.free_disk(out_dir)
        if free is not None:      # a rerun deletes what the earlier run wrote there before it writes
            from .runfolder import replaced_bytes

            free += replaced_bytes(out_dir, writes)
        if free is not None and est.disk_bytes > free:
            out.append(f"its frames need about {est.disk_bytes / 2**30:.3g} GiB on disk, more than the "
                       f"{free / 2**30:.3g} GiB free under {out_dir}: raise run.output_interval")
    return out


@dataclass
class Refusal:
    """One reason ``runout run`` will not start a scene; ``lifted_by``: the flag that runs it anyway,
    None where nothing does (the answer would be wrong, not just costly)."""
    text: str
    lifted_by: str | None

    def words(self) -> str:
        return self.text + (f" ({self.lifted_by} runs it anyway)" if self.lifted_by else " (no flag lifts it)")


def refusals(scene, est: Estimate, out_dir=None, memory_limit: int | None = None, writes=("**",)) -> list[Refusal]:
    """Every refusal ``runout run`` makes before anything starts: the costs of :func:`problems` and
    the time steps no engine can run right (:func:`toolkit.physics.step_problem`, for the scene's
    smallest grain: a packing holds it or, generated, may). ``runout check`` prints the same list."""
    from . import physics

    out = [Refusal(text, OVERRIDE) for text in problems(est, out_dir, memory_limit, writes)]
    # a generated packing is judged by the smallest radius the scene allows, whatever one seed drew,
    # so that `check` (which draws one) and `run` (which has not yet) say the same
    rmin = scene.packing.rmin if scene.packing.file is None else est.rmin
    if math.isfinite(rmin):
        step = physics.step_problem(scene, rmin)
        if step:
            out.append(Refusal(step, None))
    return out


def enforce(scene, out_dir=None, seed: int | None = None, allow_large: bool = False, particles=None,
            geometry=None) -> Estimate:
    """Refuse (BudgetError) a run past any limit of :func:`problems`, unless ``allow_large``."""
    est = estimate(scene, seed, particles=particles, geometry=geometry)
    found = problems(est, out_dir)
    if found and not allow_large:
        raise BudgetError(f"{scene.label}: refused before starting: " + "; ".join(found)
                          + f" ({OVERRIDE} runs it anyway; docs/safety.md lists the limits)")
    return est
