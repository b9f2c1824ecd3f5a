"""The job store: every finished job's result on disk, so that a run resumes where it stopped.

A result lives in `DIR/jobs/<name>.<key>.npz`, where `key` hashes the job's full spec, the code that
computes it (`jobs.code_hash()`: the scenario's defaults are code too) and, for a replay, the key of its
trace's job.
Files are numpy archives of plain arrays (no pickle, so a store from elsewhere cannot run code), written
to a temporary name and renamed, so a killed run leaves either a whole result or none. A file that does
not load, or whose recorded key is not its name's, is recomputed. A result of the same job under
another key (other code, another profile, another scenario) is never read: the job is recomputed and the
console says which and why. Each result records the float environment it was computed in
(`floatenv.float_environment`, not part of the key): the console says when a run's results come from
more than one.
"""

from __future__ import annotations

import json
import os
import zipfile
from collections import Counter
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from uavmec.paper import jobs as jb
from uavmec.paper.floatenv import describe
from uavmec.paper.replay import ReplayResult, Trace

FORMAT = 1


def _safe(name: str) -> str:
    return name.replace("/", "~")


class Store:
    """Results of one output directory, keyed by job spec + scenario + code."""

    def __init__(self, out: Path, code: str, say: Callable[[str], None] = print) -> None:
        self.dir = out / "jobs"
        self.dir.mkdir(parents=True, exist_ok=True)
        self.code = code
        self.say = say
        self.keys: dict[str, str] = {}
        self.stale: Counter[str] = Counter()
        self._writer: ThreadPoolExecutor | None = None
        self._writes: list[Future[None]] = []

    # ---- keys

    def key_of(self, job: jb.Job, uavs: int = 0) -> str:
        """The job's spec and the code hash (the scenario a job runs is a function of both: its digest is
        kept in the file, to say why a result was not used)."""
        spec: dict[str, Any] = {"format": FORMAT, "spec": jb.spec_of(job), "uavs": uavs, "code": self.code}
        if isinstance(job, jb.ReplayJob):
            spec["trace"] = self.keys[job.trace_key]
        key = jb.digest(spec)[:20]
        self.keys[job.key] = key
        return key

    def path(self, name: str, key: str) -> Path:
        return self.dir / f"{_safe(name)}.{key}.npz"

    # ---- reading

    def load(self, job: jb.Job, key: str) -> jb.Out | None:
        """The stored result of `job` under `key`, or None (missing, corrupt, or stored under another key)."""
        p = self.path(job.key, key)
        if not p.exists():
            self._why_missing(job, key)
            return None
        try:
            with np.load(p, allow_pickle=False) as z:
                meta = json.loads(bytes(z["meta"]).decode())
                if meta["key"] != key or meta["name"] != job.key:
                    raise ValueError(f"records {meta['name']}.{meta['key']}")
                return _decode(meta, z)
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile, json.JSONDecodeError) as e:
            self.stale["corrupt"] += 1
            self.say(f"store: {p.name} is unreadable ({type(e).__name__}: {e}); recomputing it")
            p.unlink(missing_ok=True)
            return None

    def _why_missing(self, job: jb.Job, key: str) -> None:
        for other in self.dir.glob(f"{_safe(job.key)}.*.npz"):
            try:
                meta = read_meta(other)
            except Exception:
                continue
            profile = meta.get("spec", {}).get("profile", jb.DEFAULT_PROFILE)
            if meta.get("code") != self.code:
                self.stale[f"by other code ({str(meta.get('code', '?'))[:12]}; this code is {self.code[:12]})"] += 1
            elif profile != job.profile:
                self.stale[f"under --profile {profile} (this run: --profile {job.profile})"] += 1
            elif meta.get("scenario") != jb.digest(jb.scenario_of(job, meta.get("uavs", 0))):
                self.stale["for another scenario"] += 1
            else:
                self.stale["for another job spec (horizon, seed or trace)"] += 1
            return

    def report_float_envs(self, outs: list[jb.Out]) -> None:
        """One console line when the results of a run come from more than one float environment."""
        envs = Counter(json.dumps(o.float_env, sort_keys=True) for o in outs)
        if len(envs) > 1:
            each = "; ".join(f"{n} in [{describe(json.loads(e))}]" for e, n in envs.most_common())
            self.say(f"store: the {len(outs)} results in {self.dir} come from {len(envs)} float environments ({each}): "
                     "they may differ in their last bits from a run in one environment (UAVMEC_PORTABLE_FLOATS=1 on "
                     "every machine gives one)")

    def report_stale(self) -> None:
        """One console line per reason a stored result was not used."""
        for why, n in sorted(self.stale.items()):
            if why == "corrupt":
                continue
            self.say(f"store: {n} result(s) in {self.dir} were computed {why}: not used, recomputing them")

    # ---- writing

    def save(self, job: jb.Job, key: str, out: jb.Out, uavs: int = 0) -> None:
        meta = {"format": FORMAT, "key": key, "name": job.key, "code": self.code,
                "scenario": jb.digest(jb.scenario_of(job, uavs)), "uavs": uavs, "spec": jb.spec_of(job)}
        arrays = _encode(out, meta)
        p = self.path(job.key, key)
        tmp = p.with_name(p.name + f".{os.getpid()}.tmp")
        with open(tmp, "wb") as f:
            np.savez(f, **arrays)
        os.replace(tmp, p)

    def save_soon(self, job: jb.Job, key: str, out: jb.Out, uavs: int = 0) -> None:
        """`save` on a writer thread, so the driver goes on dispatching jobs; `flush` waits for it."""
        if self._writer is None:
            self._writer = ThreadPoolExecutor(1, thread_name_prefix="store")
        self._writes.append(self._writer.submit(self.save, job, key, out, uavs))

    def flush(self) -> None:
        """Every `save_soon` written (its errors raised here)."""
        writes, self._writes = self._writes, []
        for f in writes:
            f.result()

    def write_manifest(self, manifest: dict[str, Any]) -> None:
        p = self.dir / "run.json"
        tmp = p.with_name("run.json.tmp")
        tmp.write_text(json.dumps(manifest, indent=1) + "\n")
        os.replace(tmp, p)

    def manifest(self) -> dict[str, Any]:
        out: dict[str, Any] = json.loads((self.dir / "run.json").read_text())
        return out


def read_meta(path: Path) -> dict[str, Any]:
    """The metadata a stored result records (its job, key, code, figures); numpy's and json's errors as raised."""
    with np.load(path, allow_pickle=False) as z:
        meta: dict[str, Any] = json.loads(bytes(z["meta"]).decode())
    return meta


def _encode(out: jb.Out, meta: dict[str, Any]) -> dict[str, Any]:
    meta = meta | {"wall_s": out.wall_s, "cpu_s": out.cpu_s, "worker_code": out.code, "float_env": out.float_env}
    if isinstance(out, jb.PathOut):
        meta |= {"train_steps": out.train_steps, "has_trace": out.trace is not None}
        arrays: dict[str, Any] = {"urgency": out.urgency}
        if out.trace is not None:
            arrays |= {"collected_bits": out.trace.collected_bits, "gain": out.trace.gain,
                       "fading": out.trace.fading}
    else:
        r = out.result
        meta |= {"processed_bits": r.processed_bits, "offloaded_bits": r.offloaded_bits}
        arrays = {"mean_queue_bits": r.mean_queue_bits, "weighted_power_w": r.weighted_power_w}
    return arrays | {"meta": np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)}


def _decode(meta: dict[str, Any], z: Any) -> jb.Out:
    if meta["spec"]["kind"] == "PathJob":
        trace = (Trace(z["collected_bits"], z["gain"], z["fading"]) if meta["has_trace"] else None)
        return jb.PathOut(meta["name"], z["urgency"], trace, int(meta["train_steps"]), float(meta["wall_s"]),
                          float(meta["cpu_s"]), meta["worker_code"], meta.get("float_env"))
    res = ReplayResult(z["mean_queue_bits"], z["weighted_power_w"], int(meta["processed_bits"]),
                       int(meta["offloaded_bits"]))
    return jb.ReplayOut(meta["name"], res, float(meta["wall_s"]), float(meta["cpu_s"]), meta["worker_code"],
                        meta.get("float_env"))
