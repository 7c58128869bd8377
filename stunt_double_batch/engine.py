"""Runs the jobs on Dask: a local cluster (one worker process per core) or an existing scheduler."""
from __future__ import annotations

import json
import logging
import os
import platform
import sys
import time
import uuid
from pathlib import Path

import dask  # ImportError here: the batch extra is missing

from . import hashing, report, task
from .manifest import Job


def _versions() -> dict:
    import distributed

    return {"dask": dask.__version__, "distributed": distributed.__version__,
            "python": platform.python_version()}


LOCAL_CLUSTER_CONFIG = {
    "distributed.worker.profile.enabled": False,
    "distributed.admin.system-monitor.gil.enabled": False,
    "distributed.admin.system-monitor.interval": "2s",
    "distributed.admin.tick.interval": "500ms",
    "distributed.worker.memory.monitor-interval": "1s",
}


class BatchError(RuntimeError):
    """The batch could not start (the scheduler cannot be reached); no job ran."""


class Progress:
    """Counts, throughput and ETA; one line redrawn on a terminal, a line per change otherwise."""

    def __init__(self, total: int, skipped: int, stream) -> None:
        self.total, self.skipped, self.stream = total, skipped, stream
        self.done = self.failed = self.running = 0
        self.started = time.perf_counter()
        self.tty = hasattr(stream, "isatty") and stream.isatty()
        self._last = None

    def line(self) -> str:
        finished = self.done + self.failed
        todo = self.total - self.skipped
        elapsed = time.perf_counter() - self.started
        rate = finished / elapsed * 60 if elapsed > 0 and finished else 0.0
        eta = (todo - finished) / (rate / 60) if rate else None
        width = 24
        fill = int(width * finished / todo) if todo else width
        bar = "#" * fill + "-" * (width - fill)
        eta_txt = f"{eta:.0f} s" if eta is not None else "?"
        return (f"[{bar}] {finished}/{todo}  done {self.done}  failed {self.failed}  running {self.running}  "
                f"skipped {self.skipped}  {rate:.1f} jobs/min  ETA {eta_txt}")

    def show(self, force: bool = False) -> None:
        key = (self.done, self.failed, self.running)
        if self.tty:
            self.stream.write("\r" + self.line() + "\033[K")
            self.stream.flush()
        elif force or key != self._last:
            print(self.line(), file=self.stream, flush=True)
        self._last = key

    def say(self, text: str) -> None:
        if self.tty:
            self.stream.write("\r\033[K")
        print(text, file=self.stream, flush=True)
        self.show(force=True)


def _client(workers: int | None, scheduler: str | None, stream):
    from distributed import Client, LocalCluster

    # A task whose worker dies is run once more, then reported (KilledWorker).
    dask.config.set({"distributed.scheduler.allowed-failures": 1,
                     "distributed.scheduler.worker-saturation": 1.0})
    if scheduler:
        try:
            return Client(scheduler, timeout="30s"), None
        except (OSError, TimeoutError, ValueError) as ex:
            raise BatchError(f"cannot reach the Dask scheduler at {scheduler}: {ex}") from None
    n = workers or os.cpu_count() or 1
    # The local cluster's own bookkeeping, kept off the cores the Blender processes need: a task only waits for its
    # Blender process, so the workers' statistical profiler (a stack sample every 10 ms), the GIL monitor and the
    # fast event-loop, memory and system monitors measured nothing but cost ~0.09 cores for 2 idle workers; with
    # these ~0.02 (their figures only feed the dashboard's profile and system plots).
    dask.config.set(LOCAL_CLUSTER_CONFIG)
    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0",
                           silence_logs=logging.ERROR)
    return Client(cluster), cluster


def _dashboard(client) -> str | None:
    """The dashboard's link, if the scheduler serves one (without bokeh it only serves an install hint)."""
    try:
        if "dashboard" not in client.scheduler_info().get("services", {}):
            return None
        import importlib.util

        # A plain library function, so a scheduler without this package can run it too.
        return client.dashboard_link if client.run_on_scheduler(importlib.util.find_spec, "bokeh") else None
    except Exception:  # a link is a nicety
        return None


def _failed(job: Job, message: str, attempts: int = 0) -> dict:
    return {"job": job.id, "kind": job.kind, "status": "failed", "message": message, "exit_code": None,
            "input": job.input, "outputs": {}, "settings": job.settings, "import_settings": job.import_settings,
            "range": [job.start, job.end], "armatures": [], "attempts": attempts, "wall_time_s": 0.0,
            "cpu_time_s": 0.0}


def _reusable(out: Path, job: Job, digest: str) -> dict | None:
    """The previous record when it is a success for the same content hash whose outputs still exist."""
    rec = report.read_record(out, job.id)
    if not rec or rec.get("status") != "ok" or rec.get("content_hash") != digest:
        return None
    outs = rec.get("outputs", {})
    paths = [p for p in (outs.get("blend"), outs.get("clip"), *outs.get("previews", [])) if p]
    return rec if all(Path(p).is_file() for p in paths) else None


def run(jobs: list[Job], out: Path, *, workers: int | None = None, scheduler: str | None = None,
        blender: str | None = None, python: str | None = None, force: bool = False, stream=None,
        title: str = "Stunt Double batch") -> dict:
    """Run (or skip) every job; write records, ``summary.csv`` and ``summary.html`` into ``out``.

    Returns ``{"ok": n, "failed": n, "skipped": n, "seconds": s, "records": {...}}``.
    """
    stream = stream or sys.stdout
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    source = hashing.addon_source()
    identity = {"stunt_double": hashing.stunt_double_version(source), "sources": hashing.source_digest(source),
                "batch": hashing.file_sha256(task.BLENDER_TASK),
                "engine": hashing.engine_identity(blender, python)}
    versions = _versions()
    ctx = {"out_dir": str(out), "blender": blender, "python": python, "batch_id": uuid.uuid4().hex,
           "addon_path": str(source) if source is not None else None,
           # what the client itself runs with, for the variables the Dask nanny changes on its workers
           "env": {k: os.environ[k] for k in ("MALLOC_TRIM_THRESHOLD_",) if k in os.environ}}

    records: dict[str, dict] = {}
    statuses: dict[str, str] = {}
    todo: list[tuple[Job, str]] = []
    for job in jobs:
        if not Path(job.input).is_file():
            records[job.id] = _failed(job, f"the input {job.input} does not exist")
            statuses[job.id] = "failed"
            report.write_record(out, records[job.id])
            continue
        digest = hashing.job_hash(job, identity)
        prev = None if force else _reusable(out, job, digest)
        if prev is not None:
            records[job.id], statuses[job.id] = prev, "skipped"
        else:
            todo.append((job, digest))

    progress = Progress(len(jobs), sum(1 for s in statuses.values() if s == "skipped"), stream)
    progress.failed = sum(1 for s in statuses.values() if s == "failed")
    started = time.perf_counter()
    if todo:
        import distributed

        client, cluster = _client(workers, scheduler, stream)
        try:
            where = scheduler or f"a local cluster of {len(client.scheduler_info()['workers'])} workers"
            print(f"stunt-double batch: {len(todo)} job(s) to run on {where}, "
                  f"{progress.skipped} unchanged job(s) skipped", file=stream, flush=True)
            link = _dashboard(client)
            print(f"Dask dashboard: {link}" if link else "Dask dashboard: not available (the scheduler needs bokeh: "
                  "pip install 'stunt-double[batch]' brings it)", file=stream, flush=True)
            started_jobs: dict[str, str] = {}  # job -> the worker that last started it

            def _started(event) -> None:
                started_jobs[event[1]["job"]] = event[1]["worker"]

            client.subscribe_topic(task.EVENT_TOPIC, _started)
            live: set[str] = set()
            threads, checked = 0, 0.0
            pending = {}
            for job, digest in todo:
                fut = client.submit(task.run_job, job, ctx, key=f"stunt-double-{job.id}-{digest[:12]}", pure=False)
                pending[fut] = (job, digest)
            progress.show(force=True)
            while pending:
                for fut in [f for f in pending if f.done()]:
                    job, digest = pending.pop(fut)
                    try:
                        rec = fut.result()
                    except Exception as ex:  # KilledWorker and anything else: reported, not fatal
                        rec = _failed(job, f"{type(ex).__name__}: {ex}", attempts=2)
                    # Let go of the result at once: a result still held on a worker that dies later is "lost"
                    # to the scheduler, which would run the finished job again over its outputs.
                    fut.release()
                    rec.update(content_hash=digest, versions={**versions, **_run_versions(rec)})
                    report.write_record(out, rec)
                    records[job.id], statuses[job.id] = rec, rec["status"]
                    progress.running = min(threads, sum(1 for j, _ in pending.values()
                                                        if started_jobs.get(j.id) in live))
                    if rec["status"] == "ok":
                        progress.done += 1
                        notes = [f"{rec['wall_time_s']:.1f} s"]
                        if rec["attempts"] > 1:
                            notes.append(f"{rec['attempts']} attempts")
                        if rec.get("worker_restarts"):
                            notes.append("run again after its worker died")
                        progress.say(f"ok      {job.id} ({', '.join(notes)})")
                    else:
                        progress.failed += 1
                        progress.say(f"FAILED  {job.id}: {rec['message']}")
                if not pending:
                    break
                if time.monotonic() - checked > 1.0:  # a job whose worker died waits to run again: not running
                    try:
                        workers_info = client.scheduler_info()["workers"]
                        live = set(workers_info)
                        threads = sum(int(w.get("nthreads", 1)) for w in workers_info.values())
                    except Exception:  # the count is a nicety
                        pass
                    checked = time.monotonic()
                progress.running = min(threads, sum(1 for job, _ in pending.values()
                                                    if started_jobs.get(job.id) in live))
                progress.show()
                # Back as soon as a job finishes (no polling delay on the batch's end), else in 0.25 s to redraw.
                try:
                    distributed.wait(list(pending), timeout=0.25, return_when="FIRST_COMPLETED")
                except (TimeoutError, distributed.TimeoutError):
                    pass
            progress.running = 0
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
    seconds = time.perf_counter() - started

    rows = [report.row(records[j.id], statuses[j.id]) for j in jobs]
    report.write_csv(out / "summary.csv", rows)
    counts = {s: sum(1 for v in statuses.values() if v == s) for s in ("ok", "failed", "skipped")}
    ran = counts["ok"] + counts["failed"]
    rate = ran / seconds * 60 if seconds > 0 and ran else 0.0
    totals = (f"{len(jobs)} jobs: {counts['ok']} baked, {counts['failed']} failed, {counts['skipped']} unchanged "
              f"(skipped); {seconds:.1f} s, {rate:.1f} jobs/min")
    report.write_html(out / "summary.html", rows, records, title, totals)
    if stream is not None and progress.tty:
        stream.write("\n")
    print(f"stunt-double batch: {totals}", file=stream, flush=True)
    print(f"stunt-double batch: summary {out / 'summary.csv'} and {out / 'summary.html'}", file=stream, flush=True)
    (out / "batch.json").write_text(json.dumps({"counts": counts, "seconds": seconds, "jobs_per_min": rate,
                                                "identity": identity, "versions": versions}, indent=1))
    return {**counts, "seconds": seconds, "jobs_per_min": rate, "records": records, "statuses": statuses}


def _run_versions(rec: dict) -> dict:
    runs = rec.get("armatures") or []
    return dict(runs[0].get("versions", {})) if runs else {}
