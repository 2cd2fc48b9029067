"""Parameter sweeps: one scene, a grid of changed keys, several packings each, on one machine or many.

``runout sweep SCENE --vary material.friction=0.2,0.4,0.6 [--vary ...] --seeds K -o OUT`` runs the
cartesian product of the ``--vary`` lists, each grid point with K packings (seeds packing.seed ..
packing.seed + K - 1), and writes

* ``OUT/manifest.json`` -- the plan: every run (scene, engine, seed, options, identity, folder);
* ``OUT/runs/<key=value,...>/seed-S/`` -- each run in the common layout, plus ``sweep-run.json`` (its
  metrics, written last), so a second call keeps the runs that finished (``--force`` reruns them);
* ``OUT/scenes/`` -- the scene file of every shipped template the sweep used;
* ``OUT/runs.csv`` -- one row per run; ``OUT/sweep.csv`` and ``OUT/sweep.md`` -- one row per grid
  point: the status counts and, for every metric, toolkit.compare's group statistics over the seeds
  (mean, sample std, min, max, clusters); ``OUT/plots/<metric>_vs_<key>.png``;
* ``OUT/verdicts.json`` -- every grid point against its table's reference point (the base scene's
  point, the standard scene of a study; else the first point): the verdict rows ``runout compare``
  writes into metrics.json for those two points' runs (toolkit.analysis.verdicts.judge_pair), the headline ones
  in sweep.md, with the runs missing or excluded on each side.

On a cluster the three steps are apart: ``--plan DIR`` (the manifest, every packing settled once into
DIR/cache), ``--run DIR --shard I/N`` (one slice, anywhere DIR is mounted, by any executor: local
processes or Dask; SLURM arrays by ``--emit-slurm``) and ``--collect DIR`` (the tables and verdicts
of whatever finished, naming what did not).

The package: :mod:`.grid` (values, special keys, grid points), :mod:`.studies` (the catalogue),
:mod:`.manifest` (runs and the plan file), :mod:`.executors`, :mod:`.report` (tables, plots and
verdicts from compare's statistics) and :mod:`.workflow` (plan, execute, collect).
"""
from __future__ import annotations

from .executors import EXECUTORS, emit_slurm
from .executors import local as execute_tasks
from .grid import (DEFAULT_LOCAL_DAMPING, SPECIAL_KEYS, Group, SweepError, folder_name, format_value, grid,
                   load_base, parse_assignment, parse_value, point_scene, special_changes, split_values)
from .manifest import RUN_FIELDS, Plan, Task, run_task, settle_task
from .manifest import load as load_plan
from .report import TABLE_METRICS, aggregate, command_line, metric_keys, stats
from .studies import STUDIES, study_groups
from .workflow import collect, execute, parse_shard, plan, run_study, settle, study_plan, sweep

__all__ = ["DEFAULT_LOCAL_DAMPING", "EXECUTORS", "Group", "Plan", "RUN_FIELDS", "SPECIAL_KEYS", "STUDIES",
           "SweepError", "TABLE_METRICS", "Task", "aggregate", "collect", "command_line", "emit_slurm", "execute",
           "execute_tasks",
           "folder_name", "format_value", "grid", "load_base", "load_plan", "metric_keys", "parse_assignment",
           "parse_shard", "parse_value", "plan", "point_scene", "run_study", "run_task", "settle",
           "settle_task", "special_changes", "split_values", "stats", "study_groups", "study_plan", "sweep"]
