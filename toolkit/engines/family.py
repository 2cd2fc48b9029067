"""The LAMMPS family as engines: what running LIGGGHTS and running LAMMPS share, once.

Both run ``ENGINE -in DECK -log LOG`` (under MPI with ``--np``), print the thermo rows and markers of
:mod:`toolkit.engines.lammps_family`, and leave custom dumps in ``post/``. :class:`FamilyEngine` holds
the command, the progress parsing and the read loop (energy series, the named failures, the frames,
the lost grains, how the run stopped); an engine of the family supplies its deck (``write``,
``differences``), its names and two hooks: :meth:`FamilyEngine.halted` (a stop its own deck makes, read
first) and :meth:`FamilyEngine.exits` (what the frames may hold and how a grain that went through a
wall is told).
"""
from __future__ import annotations

import math
import shutil
import time
from pathlib import Path

from .. import physics
from ..particles import Particles
from . import lammps_family as lf
from .base import ExternalEngine, Outcome, stop_message
from .launch import mpi_command


class Exits:
    """An engine's reading of grains at the walls: ``inside(p, ids)`` keeps the grains a frame may hold;
    ``keep_final`` whether post/final.txt is a frame; ``unstable(post, thermo, last)`` why the run went
    unstable at a wall (None: it did not)."""

    keep_final = True
    add_hint = False      # unstable()'s message is followed by the time-step hint

    def inside(self, p, ids):
        return p, ids

    def unstable(self, post, thermo, last) -> str | None:
        return None


class FamilyEngine(ExternalEngine):
    """LIGGGHTS or LAMMPS: set ``label`` (the program's name in messages), ``log_name``, ``deck_word``
    (what its input is called), ``loop_field`` (result.json's key for its own loop time); override
    :meth:`extra_args`, :meth:`max_speed`, :meth:`halted` and :meth:`exits` where it differs."""

    label = "?"
    log_name = "log.lammps"
    deck_word = "input"
    loop_field = "loop_seconds"
    # the deck, its data and names, and what the program dumps into post/ (frames, the last state, the
    # exits' records: toolkit.engines.liggghts.exits)
    case_files: tuple[str, ...] = ("in.runout", "README", "names.json", "data/particles.data", "post/README", "post/frame.*.txt",
                  "post/final.txt", "post/crossed.*.txt", "post/exit.*.txt", "post/fast.txt")
    frame_ext = "txt"   # the frames runout reads: post/frame.<step>.<frame_ext> (LAMMPS dump custom text)

    def engine_dirs(self):
        return ("post",)

    def frame_dumps(self, post: Path) -> list:
        """(step, path) of the frames a case's program wrote, by step: post/frame.<step>.<frame_ext>, or,
        in a case written before its frames took that name (LAMMPS' were .txt), post/frame.<step>.txt."""
        return lf.dumps(post, ext=self.frame_ext) or lf.dumps(post)

    def initial(self, case):
        """The case's grains from its data file: a rough base's fixed grains, after them, left out."""
        p = lf.read_data(case / "data" / "particles.data")
        nb = self.fixed_atoms(case)
        if nb and nb >= len(p):
            from ..errors import EngineError

            raise EngineError(f"{case / 'data' / 'particles.data'}: {len(p)} atoms, and names.json says {nb} of them "
                              "are a rough base's: no grain left")
        if not nb:
            return p
        k = len(p) - nb
        return Particles(p.x[:k].copy(), p.y[:k].copy(), p.r[:k].copy(), p.vx[:k].copy(), p.vy[:k].copy(),
                         p.omega[:k].copy())

    def variables(self, scene) -> list[tuple[str, float]]:
        """The deck's override variables (``-var NAME VALUE``) and the scene's values for them."""
        from ..geometry import build
        from .codegen import deck_ids

        geometry = build(scene)
        return lf.override_variables(scene, geometry, list(deck_ids(geometry.owners).values()))

    def var_format(self, value: float) -> str:
        """How the deck writes a variable's default (its tables' number format)."""
        raise NotImplementedError

    def check_import(self, scene, case, options):
        """A run whose -var changed a scene value is not the scene's, and one without its final dump did
        not end (or was not copied back): refused."""
        from ..errors import RunoutError, shown

        log = case / self.log_name
        final = case / "post" / "final.txt"
        if final.is_symlink():      # a case may come from anyone: its outputs are files in it, not links out
            raise RunoutError(f"{shown(final)}: a symbolic link; a case's outputs are read only as files of its own")
        text = self.case_log(case)  # refuses a linked log too
        from ..geometry import build, roughness

        want, got = len(roughness.inside_domain(scene, build(scene).base)), self.fixed_atoms(case)
        if want != got:     # the case was written for another floor than the scene's
            raise RunoutError(f"{shown(case)}: its data holds {got} fixed grains of a rough base, the scene's rough "
                              f"base has {want}: the case's inputs are not this scene's")
        if not final.is_file():
            raise RunoutError(f"{shown(case)}: no post/final.txt: the run by hand did not finish, or its dumps "
                              "(post/) were not copied back with the case")
        if any(ln.startswith(lf.MARKER + lf.RESUMED_MARK) for ln in text.splitlines()):
            raise RunoutError(f"{shown(log)}: a run resumed by hand from a restart file: its log holds the steps from "
                              "the restart on, not the whole run; `runout run --resume` resumes a run runout reads "
                              "whole")
        changed = lf.overridden(text, self.variables(scene), self.var_format)
        if changed:
            raise RunoutError(f"{shown(log)}: the run overrode {', '.join(f'{k} = {shown(v)}' for k, v in changed.items())} "
                              "(-var), so it is not the scene in scene.toml: import a run without overrides, or "
                              "change the scene and write the case again")
        return options

    def run_fields(self, options):
        return {"np": int(options.get("np") or 1)}

    def restarts(self, scene, seed, out, dt, particles=None, options=None):
        """Its deck's restart files, sealed into OUT/checkpoint.npz as they come (``resumes``)."""
        if not self.resumes:
            return None
        from . import restarts

        return restarts.keeper(restarts.DeckRestarts, self.name, self.version(), scene, seed, out, dt, particles)

    def extra_args(self, options) -> list[str]:
        """Command-line arguments after ``-in DECK -log LOG`` (e.g. ``-var`` switches)."""
        return []

    def command(self, exe, script, options):
        core = [exe, "-in", script.name, "-log", self.log_name] + self.extra_args(options) \
            + list(options.get("resume_args") or [])
        if shutil.which("stdbuf"):    # line-buffered output, so progress and errors arrive as they happen
            core = ["stdbuf", "-oL", "-eL"] + core
        return mpi_command(core, int(options.get("np") or 1), options.get("mpirun"))

    def parse_line(self, state, line):
        thermo = state.setdefault("thermo", lf.Thermo())
        marks = len(thermo.markers)
        step = thermo.feed(line)
        if len(thermo.markers) > marks and state.get("restarts") is not None:
            state["restarts"].seen(thermo.markers[-1], time.perf_counter() - state["t0"], thermo=thermo)
        if step is None:
            return None
        el = time.perf_counter() - state["t0"]
        return step * state["dt"], step * state["n"] / max(el, 1e-9)

    def max_speed(self, value: float) -> float:
        """The fastest grain's speed (m/s) from the thermo row's column."""
        return value

    def halted(self, scene, case, thermo, dt: float, last: int, unstable: str, fields: dict) -> Outcome | None:
        """A stop the deck itself made, read before the named failures (None: none)."""
        return None

    def exits(self, scene, case, thermo, dt: float) -> Exits:
        return Exits()

    def fixed_atoms(self, case) -> int:
        """Atoms of the case that are no grains (a rough base's fixed grains, after them), counted in thermo's
        ``atoms``: names.json's ``base_grains`` (0 where it says none, or is not what the case wrote)."""
        import json

        from ..fileio import LIMITS, read_regular
        from .codegen import NAMES_FILE

        try:       # a case may come from anyone: a regular file of bounded size (a FIFO would hang)
            doc = json.loads(read_regular(Path(case) / NAMES_FILE, LIMITS["json"]))
        except (OSError, ValueError, RecursionError):
            return 0
        n = doc.get("base_grains") if isinstance(doc, dict) else None
        return n if isinstance(n, int) and not isinstance(n, bool) and n >= 0 else 0

    def read(self, scene, case, state, launched, writer) -> Outcome:
        thermo = state.get("thermo", lf.Thermo())
        steps = thermo.steps()
        dt = state["dt"]
        # kinetic energy: translation + rotation (erotate/sphere assumes 0.4 m r^2; see the case)
        factor = physics.erotate_sphere_factor(scene)
        writer.info["energy"] = {"t": [s * dt for s in steps],
                                 "kinetic": [thermo.rows[s][0] + factor * thermo.rows[s][1] for s in steps],
                                 "max_speed": [self.max_speed(thermo.rows[s][2]) if len(thermo.rows[s]) > 2
                                               else math.nan for s in steps]}
        loop_s, rate = thermo.loop_rate()
        last = steps[-1] if steps else 0
        fields = {"steps": last, "simulated_time": last * dt, self.loop_field: loop_s,
                  "particle_steps_per_second": rate}
        unstable = f"dt = {dt:.4g} s = {scene.run.dt_fraction:g} x dt_crit: try a smaller run.dt_fraction"
        early = self.halted(scene, case, thermo, dt, last, unstable, fields)
        if early is not None:
            return early
        bad = [s for s in steps if not all(math.isfinite(v) for v in thermo.rows[s])]
        if thermo.errors:
            return Outcome("failed", "failed", f"{self.label} stopped with: {thermo.errors[0]} (log: {launched.log})",
                           fields=fields)
        if bad:
            return Outcome("unstable", "unstable",
                           f"unstable: the kinetic energy became NaN/inf at step {bad[0]} (t = {bad[0] * dt:.6g} s); "
                           f"{unstable}", fields=fields)
        failure = launched.failure(self.label)
        if failure:
            return Outcome("failed", "failed", failure, fields=fields)
        if thermo.marker("finished") is None:
            return Outcome("failed", "failed", f"{self.label} ended before the end of its {self.deck_word} "
                                               f"(log: {launched.log})", fields=fields)
        post = case / "post"
        walls = self.exits(scene, case, thermo, dt)
        final = post / "final.txt"
        p_final = None
        last_written = None
        entries = self.frame_dumps(post) + ([(None, final)] if final.is_file() and walls.keep_final else [])
        for _, path in entries:
            s, cols = lf.read_dump(path)
            p, ids = walls.inside(*lf.dump_particles(cols))
            if path == final:
                p_final = (p, ids)
                if s == last_written:
                    continue
            writer.frame(s * dt, p, ids)
            last_written = s
        n_final = (len(p_final[1]) if p_final is not None else
                   (thermo.atoms[last] - self.fixed_atoms(case) if steps else writer.info["n_particles"]))
        lost = int(writer.info["n_particles"] - n_final)
        fields = dict(fields, lost=lost)
        why = walls.unstable(post, thermo, last)
        if why:
            return Outcome("unstable", "unstable", f"{why}; {unstable}" if walls.add_hint else why, fields=fields)
        stop = "at_rest" if thermo.marker("at rest") else "all_lost" if thermo.marker("left the domain") else "duration"
        message = stop_message(scene, stop, state.get("rest")) + (f"; {lost} particles left the domain (lost)"
                                                                  if lost and stop != "all_lost" else "")
        return Outcome("ok", stop, message, final=p_final, fields=fields)
