"""Helpers the subcommands share: loading a scene with its warnings shown."""
from __future__ import annotations

import sys

from .. import scene as scene_mod


def load_scene(path):
    sc = scene_mod.load(path)
    for w in sc.warnings:
        print(f"warning: {w}", file=sys.stderr)
    return sc


def progress_flag(args):
    """None lets the bar decide (on a terminal only); --no-progress turns it off."""
    return False if getattr(args, "no_progress", False) else None
