"""`uavmec paper compare NEW OLD`: a rerun's results against another store's, job by job, byte for byte.

A store keys each result by its job and by the code that computed it, so a run of new code recomputes
everything and never reads an older result. This says whether the new code gave the same numbers: jobs
are matched by what they compute (name, spec, fleet size: the profile is in the spec), and two results
are the same when every array and every result figure recorded beside them are equal to the bit.
Provenance (the code hash, wall and CPU time, the float environment) is not compared, and the scenario's
digest is: a changed default is a different job.
"""

from __future__ import annotations

import json
import zipfile
from collections import Counter
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from uavmec.paper.store import read_meta

PROVENANCE = ("key", "code", "worker_code", "wall_s", "cpu_s", "float_env")
"""meta fields that say how a result was computed, not what it is."""


class Result(NamedTuple):
    path: Path
    meta: dict[str, Any]


class Comparison(NamedTuple):
    same: int
    differ: list[tuple[str, list[str]]]
    """(job name, what differs) per job whose results are not the same."""
    only_new: list[str]
    only_old: list[str]
    unreadable: list[str]
    codes_new: Counter[str]
    codes_old: Counter[str]


class StoreError(ValueError):
    """A directory that is not a job store."""


def identity(meta: dict[str, Any]) -> str:
    """What a result is a result of, whatever code computed it."""
    return json.dumps({"name": meta["name"], "spec": meta["spec"], "uavs": meta.get("uavs", 0)}, sort_keys=True)


def read_store(out: Path, unreadable: list[str]) -> dict[str, Result]:
    """Every readable result of `out/jobs`, by identity; unreadable files are named in `unreadable`."""
    jobs = out / "jobs"
    if not jobs.is_dir():
        raise StoreError(f"{out}: no job store there (no {jobs} folder; give the --out DIR of a `uavmec paper` run)")
    found: dict[str, Result] = {}
    for p in sorted(jobs.glob("*.npz")):
        try:
            meta = read_meta(p)
            found[identity(meta)] = Result(p, meta)
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as e:
            unreadable.append(f"{p} ({type(e).__name__})")
    return found


def differences(a: Result, b: Result) -> list[str]:
    """The arrays and result figures in which two results of one job differ (empty: the same to the bit)."""
    out = [f"meta {k}" for k in sorted(set(a.meta) | set(b.meta))
           if k not in PROVENANCE and a.meta.get(k) != b.meta.get(k)]
    with np.load(a.path, allow_pickle=False) as za, np.load(b.path, allow_pickle=False) as zb:
        for name in sorted((set(za.files) | set(zb.files)) - {"meta"}):
            if name not in za.files or name not in zb.files:
                out.append(f"{name} (only in one)")
                continue
            x, y = za[name], zb[name]
            if x.dtype != y.dtype or x.shape != y.shape:
                out.append(f"{name} ({x.dtype}{list(x.shape)} vs {y.dtype}{list(y.shape)})")
            elif x.tobytes() != y.tobytes():
                gap = float(np.max(np.abs(x.astype(np.float64) - y.astype(np.float64)))) if x.size else 0.0
                out.append(f"{name} (max |difference| {gap:.3g})")
    return out


def compare(new: Path, old: Path) -> Comparison:
    unreadable: list[str] = []
    a, b = read_store(new, unreadable), read_store(old, unreadable)
    same = 0
    differ: list[tuple[str, list[str]]] = []
    for ident in sorted(set(a) & set(b)):
        what = differences(a[ident], b[ident])
        if what:
            differ.append((a[ident].meta["name"], what))
        else:
            same += 1
    return Comparison(same, differ, sorted(a[i].meta["name"] for i in set(a) - set(b)),
                      sorted(b[i].meta["name"] for i in set(b) - set(a)), unreadable,
                      Counter(str(r.meta.get("code", "?"))[:12] for r in a.values()),
                      Counter(str(r.meta.get("code", "?"))[:12] for r in b.values()))


def lines(c: Comparison, new: Path, old: Path) -> list[str]:
    """The console's account of a comparison: totals first, then each job that differs."""
    def codes(cnt: Counter[str]) -> str:
        return ", ".join(f"{n} by code {h}" for h, n in cnt.most_common()) or "no results"

    out = [f"{c.same + len(c.differ)} jobs in both: {c.same} the same to the bit (every array and result figure), "
           f"{len(c.differ)} differ; {len(c.only_new)} only in {new}, {len(c.only_old)} only in {old}",
           f"{new}: {codes(c.codes_new)}; {old}: {codes(c.codes_old)}"]
    out += [f"differs: {name}: {', '.join(what)}" for name, what in c.differ]
    out += [f"unreadable, not compared: {u}" for u in c.unreadable]
    return out
