"""Run folders that hold the same samples: copies of one run in one analysis.

Two run folders whose run.json records one identity (the physics, seeds included:
:mod:`taichi_school.config.identity`) and the same replica seeds computed the same
trajectories; pooled, each of their replicas would count once per copy, as if independent.
``analyze`` keeps their rows and says so in a warning and a note (:func:`duplicate_notes`).
A folder without a recorded identity (a hand-made one) is compared with none.
"""
from __future__ import annotations

import json

import numpy as np

__all__ = ["DUPLICATES", "sample_key", "duplicate_notes"]

#: The words in a note (and warning) that says run folders hold the same samples.
DUPLICATES = "the same samples"


def sample_key(run):
    """What a run's samples are, for comparing runs.

    Parameters
    ----------
    run : RunData
        A loaded run folder (:func:`~taichi_school.analysis.rundata.load_run`).

    Returns
    -------
    tuple or None
        (run.json's ``identity`` as canonical JSON, the (R,) replica seeds as a tuple); None
        for a run that records no identity.
    """
    ident = (run.meta or {}).get("identity")
    if not isinstance(ident, dict):
        return None
    seeds = tuple(np.asarray(run.params["seed"]).ravel().tolist())
    return json.dumps(ident, sort_keys=True, default=str), seeds


def duplicate_notes(keyed) -> list[str]:
    """One note per set of run folders that hold the same samples.

    Parameters
    ----------
    keyed : iterable of (key, dict)
        Each run's :func:`sample_key` and its entry of
        :attr:`~taichi_school.analysis.table.Analysis.runs` (``run``: its label; ``notes``:
        a list, which gets the note too).

    Returns
    -------
    list of str
        The notes, naming the folders (in the order given); [] when no two runs match.
    """
    groups: dict = {}
    for key, entry in keyed:
        if key is not None:
            groups.setdefault(key, []).append(entry)
    notes = []
    for entries in (e for e in groups.values() if len(e) > 1):
        note = (f"{len(entries)} run folders hold {DUPLICATES} (one identity and the same seeds: "
                f"copies of one run): {', '.join(e['run'] for e in entries)}; each of their replicas "
                f"counts {len(entries)} times in the groups, analyze one copy")
        for e in entries:
            e["notes"].append(note)
        notes.append(note)
    return notes
