"""``taskseq.sweep``: one schedule planned for many variants, on local cores, any
``concurrent.futures`` executor, or a Ray cluster.

The driver loads the schedule, expands the variants and reads every input file (URDF,
demonstrations) once into a *bundle*: the files' bytes keyed by their path relative to the
schedule's folder. Workers receive the bundle as data (for Ray through ``ray.put``, once per
cluster), write it into a private temporary folder once per process, and plan there, so they need
the wheel but no project checkout and no shared file system. Every executor runs the same worker
function on the same bundle, and a plan is deterministic, so a variant's row does not depend on
the executor, the number of workers or the order of completion.

The table's columns and the output folder's layout come from the compiled core, shared with
``taskseq sweep`` on the command line: a sweep written by one can be resumed by the other.
"""

from __future__ import annotations

import concurrent.futures as cf
import hashlib
import json
import os
import tempfile
import threading
import time
from typing import TYPE_CHECKING, Any, Callable, Optional, Union, cast

import numpy as np

from . import _json, _taskseq
from ._taskseq import TaskseqError

if TYPE_CHECKING:
    from ._progress import _ProgressBar

__all__ = ["sweep"]

#: A variant as a worker plans it: (index, schedule JSON, source path or None).
_Item = tuple[int, str, Optional[str]]
#: A variant to plan: (index, id, overrides JSON, override pairs, schedule JSON).
_Work = tuple[int, str, str, list[tuple[str, Any]], str]
#: A finished chunk's results, or None with ``(items, message)`` for a chunk lost with its worker.
_OnDone = Callable[[Optional[list[dict[str, Any]]], Optional[tuple[list[_Item], str]]], None]
_Progress = Union[None, bool, Callable[[dict[str, Any]], Any]]

#: Columns that hold wall-clock times; compare tables without them.
TIMING_COLUMNS = ("wall_s", "elapsed_s", "timings.load_s", "timings.model_s", "timings.optimize_s",
                  "timings.finish_s", "timings.total_s")


class _Bundle:
    """The schedule's input files as data: ``files`` maps a relative path to its bytes."""

    files: dict[str, bytes]
    digest: str

    def __init__(self, files: dict[str, bytes]) -> None:
        self.files = files
        h = hashlib.sha256()
        for rel in sorted(files):
            h.update(rel.encode())
            h.update(b"\0")
            h.update(hashlib.sha256(files[rel]).digest())
        self.digest = h.hexdigest()[:20]

    def __reduce__(self) -> tuple[type[_Bundle], tuple[dict[str, bytes]]]:
        return (_Bundle, (self.files,))


_MATERIALIZED: dict[str, str] = {}
_MATERIALIZE_LOCK = threading.Lock()


def _materialize(bundle: _Bundle) -> str:
    """The folder holding the bundle's files on this machine: ``<tmp>/taskseq-sweep-<digest>``,
    written once (staged under a private name and renamed, so concurrent workers agree), the same
    path for every worker so that messages naming an input file do not depend on the worker."""
    with _MATERIALIZE_LOCK:
        got = _MATERIALIZED.get(bundle.digest)
        if got is not None:
            return got
        root = os.path.join(tempfile.gettempdir(), f"taskseq-sweep-{bundle.digest}")
        if not os.path.isfile(os.path.join(root, ".complete")):
            stage = tempfile.mkdtemp(prefix=f".taskseq-sweep-{bundle.digest}-")
            for rel, data in bundle.files.items():
                path = os.path.join(stage, rel)
                os.makedirs(os.path.dirname(path), exist_ok=True)
                with open(path, "wb") as f:
                    f.write(data)
            with open(os.path.join(stage, ".complete"), "wb"):
                pass
            try:
                os.rename(stage, root)
            except OSError:  # another worker got there first (same digest, same files)
                import shutil

                shutil.rmtree(stage, ignore_errors=True)
                if not os.path.isfile(os.path.join(root, ".complete")):
                    raise
        _MATERIALIZED[bundle.digest] = root
        return root


def _run_chunk(bundle: _Bundle, items: list[_Item], threads: int, full_outputs: bool) -> list[dict[str, Any]]:
    """Plans each ``(index, schedule_json, source)`` of ``items`` on the bundle; one result dict
    per item. A failing plan is a result with its error; this never raises for a bad variant."""
    base = _materialize(bundle)
    out = []
    for index, text, source in items:
        start = time.perf_counter()
        result: dict[str, Any] = {"index": index, "summary": None, "error": None, "files": None}
        try:
            r = _taskseq.plan(text, source, base, threads, None, None)
            result["summary"] = json.loads(r.summary_json())
            if full_outputs:
                result["files"] = _plan_files(r)
        except (TaskseqError, ValueError) as exc:
            result["error"] = str(exc)
        result["wall_s"] = time.perf_counter() - start
        out.append(result)
    return out


def _plan_files(r: _taskseq.PlanResult) -> dict[str, bytes]:
    """plan.mcap and trajectory.csv of a plan, as bytes."""
    with tempfile.TemporaryDirectory(prefix="taskseq-sweep-out-") as d:
        files: dict[str, bytes] = {}
        for name, write in (("plan.mcap", r.write_mcap), ("trajectory.csv", r.write_csv)):
            write(os.path.join(d, name))
            with open(os.path.join(d, name), "rb") as f:
                files[name] = f.read()
        return files


def _read_tree(path: str) -> dict[str, bytes]:
    """``{relative path: bytes}`` of a file, or of every file under a folder (a bag)."""
    if os.path.isdir(path):
        out: dict[str, bytes] = {}
        for root, _, names in os.walk(path):
            for n in sorted(names):
                p = os.path.join(root, n)
                out[os.path.relpath(p, path)] = _read_file(p)
        return out
    return {"": _read_file(path)}


def _read_file(path: str) -> bytes:
    try:
        with open(path, "rb") as f:
            return f.read()
    except OSError as exc:
        raise TaskseqError(f"{path}: {exc.strerror}") from None


def _relative_name(path: str, base_dir: str) -> str:
    """Where an input file goes in the bundle: its path relative to the schedule's folder, or
    ``_external/<hash>/<name>`` for a file outside it."""
    ap = os.path.abspath(path)
    rel = os.path.relpath(ap, base_dir)
    if rel.startswith(os.pardir) or os.path.isabs(rel):
        tag = hashlib.sha256(ap.encode()).hexdigest()[:12]
        rel = os.path.join("_external", tag, os.path.basename(ap))
    return rel.replace(os.sep, "/")


def _prepare(text: str, source: Optional[str], base_dir: str, pairs: list[tuple[str, Any]], files: dict[str, bytes],
             seen: set[str]) -> str:
    """The variant's schedule JSON with its input paths pointing into the bundle (adding the
    files not yet ``seen`` to ``files``), or raises the variant's error."""
    applied = _taskseq.sweep_apply(text, json.dumps(pairs))
    urdf, demos = _taskseq.schedule_inputs(applied, source, base_dir)
    cfg = json.loads(applied)

    def add(path: str) -> str:
        rel = _relative_name(path, base_dir)
        if rel not in seen:
            seen.add(rel)
            for sub, data in _read_tree(path).items():
                files[rel if not sub else f"{rel}/{sub}"] = data
        return rel

    cfg["robot"]["urdf"] = add(os.fspath(urdf))
    for k, task_files in enumerate(demos):
        cfg["tasks"][k]["demos"] = [add(os.fspath(p)) for p in task_files]
    return json.dumps(cfg)


def _write_variant(variants_dir: str, vid: str, overrides_json: str, rec: dict[str, Any]) -> None:
    """``variants/<id>/`` written whole by the core's sweep store (the CLI's layout and code)."""
    summary = None if rec["summary"] is None else json.dumps(rec["summary"])
    _taskseq.sweep_write_variant(variants_dir, vid, overrides_json, (summary, rec["error"], float(rec["wall_s"])),
                                 list((rec.get("files") or {}).items()))


def _load_finished(variants_dir: str, vid: str, overrides_json: str) -> Optional[dict[str, Any]]:
    """The record of a variant an earlier run finished, or None (read by the core's sweep store)."""
    done = _taskseq.sweep_load_finished(variants_dir, vid, overrides_json)
    if done is None:
        return None
    summary, error, wall_s = done
    return {"summary": None if summary is None else json.loads(summary), "error": error, "wall_s": wall_s}


def _refuse_overwriting(out: str, text: str, source: Optional[str], base_dir: str) -> None:
    """Refuses an ``out`` whose tables or variant folders would replace the schedule or a file it
    reads (compared as real paths)."""
    inputs = [source] if source is not None else []
    try:
        urdf, demos = _taskseq.schedule_inputs(text, source, base_dir)
        inputs += [os.fspath(urdf)] + [os.fspath(p) for files in demos for p in files]
    except (TaskseqError, ValueError):
        pass  # the plans report their inputs' errors
    real = [os.path.realpath(p) for p in inputs]
    variants_dir = os.path.realpath(os.path.join(out, "variants"))
    for name in ("results.csv", "results.json"):
        target = os.path.realpath(os.path.join(out, name))
        for given, r in zip(inputs, real):
            if r == target:
                raise ValueError(f"out: {os.path.join(out, name)} is the input {given}; nothing was written (choose another out)")
    for given, r in zip(inputs, real):
        if r == variants_dir or r.startswith(variants_dir + os.sep):
            raise ValueError(f"out: {os.path.join(out, 'variants')} holds the input {given}; nothing was written "
                             "(choose another out)")


class _RayRunner:
    """Chunks as Ray tasks on an existing (or, for ``"ray"`` without one, a local) cluster."""

    ray: Any  # the ray module
    remote: Any  # _run_chunk as a Ray remote function
    workers: int

    def __init__(self, address: str, threads: int, retries: int) -> None:
        try:
            import ray
        except ImportError:
            raise ImportError("executor='ray' needs Ray: pip install 'ray[default]'") from None
        self.ray = ray
        if not ray.is_initialized():
            ray.init(address=None if address == "ray" else address, ignore_reinit_error=True,
                     log_to_driver=False)
        self.remote = ray.remote(_run_chunk).options(num_cpus=threads, max_retries=retries,
                                                      retry_exceptions=False)
        self.workers = max(1, int(ray.cluster_resources().get("CPU", 1)) // threads)

    def run(self, bundle: _Bundle, chunks: list[list[_Item]], threads: int, full_outputs: bool,
            on_done: _OnDone) -> None:
        ray = self.ray
        ref = ray.put(bundle)
        pending = {self.remote.remote(ref, items, threads, full_outputs): items for items in chunks}
        try:
            while pending:
                ready, _ = ray.wait(list(pending), num_returns=1)
                for fut in ready:
                    items = pending.pop(fut)
                    try:
                        on_done(ray.get(fut), None)
                    except (ray.exceptions.RayError, OSError) as exc:
                        on_done(None, (items, f"the Ray task failed after its retries: {type(exc).__name__}: {exc}"))
        except BaseException:
            for fut in pending:
                ray.cancel(fut, force=True)
            raise


class _PoolRunner:
    """Chunks on a ``concurrent.futures`` executor (ours for ``executor=None``)."""

    executor: cf.Executor
    own: bool
    workers: int

    def __init__(self, executor: cf.Executor, own: bool) -> None:
        self.executor, self.own = executor, own
        self.workers = getattr(executor, "_max_workers", None) or os.cpu_count() or 1

    def run(self, bundle: _Bundle, chunks: list[list[_Item]], threads: int, full_outputs: bool,
            on_done: _OnDone) -> None:
        futures = {self.executor.submit(_run_chunk, bundle, items, threads, full_outputs): items for items in chunks}
        try:
            for fut in cf.as_completed(futures):
                items = futures[fut]
                try:
                    on_done(fut.result(), None)
                except Exception as exc:  # a dead process-pool worker, a lost Dask worker, ...
                    on_done(None, (items, f"the executor failed: {type(exc).__name__}: {exc}"))
        except BaseException:
            # Ctrl-C (or an error writing `out`): queued chunks are dropped and the exception is
            # raised at once; the chunks already running finish in the background, unrecorded.
            for fut in futures:
                fut.cancel()
            if self.own:
                self.executor.shutdown(wait=False, cancel_futures=True)
            raise
        if self.own:
            self.executor.shutdown(wait=True)


def sweep(schedule: Union[str, os.PathLike[str], dict[str, Any]],
          variants: Union[list[dict[str, Any]], dict[str, Any]], *,
          executor: Union[None, cf.Executor, str] = None, threads_per_plan: int = 1,
          out: Optional[Union[str, os.PathLike[str]]] = None, resume: bool = False, chunk_size: Optional[int] = None,
          full_outputs: bool = False, retries: int = 3, progress: _Progress = None) -> Any:
    """Plans ``schedule`` once per variant and returns the table of outcomes.

    Parameters
    ----------
    schedule : str, os.PathLike or dict
        The schedule every variant starts from (as for :func:`taskseq.plan`).
    variants : list of dict or dict
        A list of override dicts, ``[{"optimizer.noise_variance": 0.02}, ...]``, or a grid,
        ``{"optimizer.seed": [0, 1, 2], "tasks[1].start": [4.5, 5.0]}``, expanded to the product
        of its axes (keys in sorted order, the last varying fastest); every axis is a non-empty
        list or numpy array (one value is ``[value]``), and values may be numpy scalars. Keys are
        dotted schedule fields; ``[i]`` indexes a list and ``[name]`` picks the task of that name.
        Every key and value is checked against the schedule's schema before the first plan.
    executor : None, concurrent.futures.Executor, "ray" or str, optional
        None: local cores (a thread pool of ``cpu_count // threads_per_plan``; the GIL is released
        while planning). An ``Executor`` (a ``ThreadPoolExecutor``, ``ProcessPoolExecutor``, a
        Dask client's ``get_executor()``): chunks are submitted to it. ``"ray"``: the Ray cluster
        ``ray.init()`` finds (the one ``ray.init`` already joined, else the one ``ray start``
        started on this machine or ``RAY_ADDRESS`` names, else a new local one); any other string
        is a cluster address for ``ray.init(address=...)``.
    threads_per_plan : int
        Rollout threads of each plan (and Ray CPUs per task). Results do not depend on it.
    out : str or os.PathLike, optional
        Folder for ``results.csv``, ``results.json`` and ``variants/<id>/`` (``variant.json``,
        ``summary.json``; with ``full_outputs`` also ``plan.mcap`` and ``trajectory.csv``), the
        layout of ``taskseq sweep``. A variant's folder is written whole once it is finished.
    resume : bool
        With ``out``: keep the variants ``out`` already holds (failed ones included, their error
        is deterministic) and plan only the others. Without it, an ``out`` that holds a sweep is
        refused.
    chunk_size : int, optional
        Variants per executor task (default: about four chunks per worker).
    full_outputs : bool
        Also keep each plan's ``plan.mcap`` and ``trajectory.csv`` in ``out``.
    retries : int
        Ray: how often a task whose worker died is run again (>= 0).
    progress : None, True or callable, optional
        True: a progress bar on stderr (hidden when stderr is not a terminal); a callable gets
        ``{"done", "total", "cost"}`` (``cost`` the best ``cost_final`` so far) after each chunk.

    Returns
    -------
    pandas.DataFrame or list of dict
        One row per variant in variant order: ``variant`` (its id: a hash of its overrides), the
        overrides under their keys, ``error`` (None on success), ``wall_s``, then every
        ``summary.json`` field (objects flattened: ``timings.total_s``). A DataFrame when pandas
        is installed.

    Raises
    ------
    TaskseqError
        An unreadable schedule or a malformed ``variants`` (naming the entry): an empty sweep, a
        key that names no field or task, a value of the wrong type. A variant whose plan fails
        (a value of the right type the plan refuses, a missing file) does not raise: its row
        carries the error.
    ValueError
        A NaN or infinity in ``variants`` (naming where), ``retries < 0``, or an ``out`` whose
        files would replace an input.

    Notes
    -----
    Each variant plans with the seed its schedule gives (``optimizer.seed`` after the
    overrides); sweep ``"optimizer.seed"`` to repeat a configuration over seeds. Ctrl-C raises
    ``KeyboardInterrupt`` at once: queued work is dropped (Ray tasks are cancelled), plans
    already running on local threads finish in the background unrecorded, and the variants
    finished before are in ``out`` for ``resume=True``.
    """
    _check_arguments(threads_per_plan, chunk_size, retries, resume, out)
    text, source, base_dir = _json.schedule_source(schedule)
    # Every key and value checked against the schedule before the first plan.
    vs = _taskseq.sweep_variants(_variant_spec(variants), text)
    variants_dir: Optional[str] = None
    if out is not None:
        _refuse_overwriting(os.fspath(out), text, source, base_dir)
        # Refused when out already holds a sweep (unless resume); stale staging removed.
        variants_dir = os.fspath(_taskseq.sweep_open(os.fspath(out), bool(resume)))
    run = _Run(variants_dir)
    work, bundle = run.pending(vs, text, source, base_dir, resume)
    runner = _runner(executor, threads_per_plan, retries)
    size = chunk_size or max(1, len(work) // (4 * runner.workers))
    chunks = [[(w[0], w[4], source) for w in work[i:i + size]] for i in range(0, len(work), size)]
    bar, run.callback = _progress(progress)
    try:
        if chunks:
            runner.run(bundle, chunks, threads_per_plan, full_outputs, run.on_done)
    finally:
        if bar is not None:
            bar.close()
    return _table(run.records, out)


def _check_arguments(threads_per_plan: int, chunk_size: Optional[int], retries: int, resume: bool,
                     out: Optional[Union[str, os.PathLike[str]]]) -> None:
    if not isinstance(threads_per_plan, int) or threads_per_plan < 1:
        raise ValueError(f"threads_per_plan: must be an integer >= 1, got {threads_per_plan!r}")
    if chunk_size is not None and (not isinstance(chunk_size, int) or chunk_size < 1):
        raise ValueError(f"chunk_size: must be an integer >= 1 or None, got {chunk_size!r}")
    if isinstance(retries, bool) or not isinstance(retries, int) or retries < 0:
        raise ValueError(f"retries: must be an integer >= 0, got {retries!r}")
    if resume and out is None:
        raise ValueError("resume=True needs out=DIR (the folder of the sweep to continue)")


def _variant_spec(variants: Any) -> str:
    """The variants as the core reads them (JSON), numpy arrays as lists; NaN and infinity refused."""
    if isinstance(variants, np.ndarray):
        variants = variants.tolist()
    if not isinstance(variants, (dict, list, tuple)):
        raise ValueError(f"variants: expected a grid dict {{'field.path': [values]}} or a list of override dicts, "
                         f"got {type(variants).__name__}")
    if isinstance(variants, dict):
        # A numpy array is an axis like a list; a scalar is refused by the core, naming the axis.
        variants = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in variants.items()}
    return _json.dumps(variants, "variants")


def _runner(executor: Union[None, cf.Executor, str], threads_per_plan: int,
            retries: int) -> Union[_PoolRunner, _RayRunner]:
    if executor is None:
        return _PoolRunner(cf.ThreadPoolExecutor(max(1, (os.cpu_count() or 1) // threads_per_plan)), own=True)
    if isinstance(executor, str):
        return _RayRunner(executor, threads_per_plan, retries)
    if isinstance(executor, cf.Executor):
        return _PoolRunner(executor, own=False)
    raise ValueError(f"executor: expected None, a concurrent.futures.Executor, 'ray' or a Ray address, got "
                     f"{type(executor).__name__}")


def _progress(progress: _Progress) -> tuple[Optional[_ProgressBar], Optional[Callable[[dict[str, Any]], Any]]]:
    """``(bar to close or None, callback or None)`` for ``sweep(progress=...)``."""
    if progress is True:
        from ._progress import _ProgressBar

        bar = _ProgressBar(desc="sweeping", unit="plan")
        return bar, bar
    if progress is None or progress is False:
        return None, None
    if callable(progress):
        return None, progress
    raise ValueError(f"progress: expected None, True or a callable, got {type(progress).__name__}")


class _Run:
    """One sweep's records as its variants finish, each written to ``variants/`` as it comes."""

    variants_dir: Optional[str]
    best: float
    count: int
    callback: Optional[Callable[[dict[str, Any]], Any]]

    def __init__(self, variants_dir: Optional[str]) -> None:
        self.variants_dir = variants_dir
        self.records: dict[int, dict[str, Any]] = {}
        self.by_index: dict[int, _Work] = {}
        self.best = float("nan")
        self.count = 0
        self.callback = None

    def pending(self, vs: list[tuple[int, str, str]], text: str, source: Optional[str], base_dir: str,
                resume: bool) -> tuple[list[_Work], _Bundle]:
        """The variants to plan, as ``(index, id, overrides_json, pairs, schedule_json)``, and the
        bundle of the files they read; finished ones (``resume``) and ones whose schedule cannot
        be built (an error row) are recorded at once."""
        files: dict[str, bytes] = {}
        seen: set[str] = set()
        work: list[_Work] = []
        for index, vid, overrides_json in vs:
            pairs = list(json.loads(overrides_json).items())
            if resume:
                # resume needs out (_check_arguments), so variants_dir is set.
                done = _load_finished(cast(str, self.variants_dir), vid, overrides_json)
                if done is not None:
                    self.records[index] = dict(done, index=index, id=vid, overrides=pairs)
                    continue
            try:
                vtext = _prepare(text, source, base_dir, pairs, files, seen)
            except (TaskseqError, ValueError) as exc:
                rec = {"index": index, "id": vid, "overrides": pairs, "summary": None, "error": str(exc),
                       "wall_s": 0.0}
                self.records[index] = rec
                if self.variants_dir is not None:
                    _write_variant(self.variants_dir, vid, overrides_json, rec)
                continue
            work.append((index, vid, overrides_json, pairs, vtext))
        self.by_index = {w[0]: w for w in work}
        return work, _Bundle(files)

    # results: the chunk's result dicts, or None with a failure (Any: a type checker cannot tie the
    # two arguments together; _OnDone is the precise type the runners call this with).
    def on_done(self, results: Any, failure: Optional[tuple[list[_Item], str]]) -> None:
        """A finished chunk (or a chunk lost with its worker: ``failure = (items, message)``)."""
        if failure is not None:
            items, message = failure
            results = [{"index": i, "summary": None, "error": message, "wall_s": 0.0, "files": None, "lost": True}
                       for i, _, _ in items]
        for r in results:
            _, vid, overrides_json, pairs, _ = self.by_index[r["index"]]
            rec = {"index": r["index"], "id": vid, "overrides": pairs, "summary": r["summary"],
                   "error": r["error"], "wall_s": r["wall_s"], "files": r.get("files")}
            self.records[r["index"]] = rec
            if self.variants_dir is not None and not r.get("lost"):
                _write_variant(self.variants_dir, vid, overrides_json, rec)
            if r["summary"] is not None:
                c = r["summary"]["cost_final"]
                self.best = c if not self.best <= c else self.best
        self.count += len(results)
        if self.callback is not None:
            self.callback({"done": self.count, "total": len(self.by_index), "cost": self.best})


def _table(records: dict[int, dict[str, Any]], out: Optional[Union[str, os.PathLike[str]]]) -> Any:
    """The result table in variant order (``results.json`` and ``results.csv`` in ``out``)."""
    ordered = [records[i] for i in sorted(records)]
    table_json, table_csv = _taskseq.sweep_tables(json.dumps(
        [{k: r[k] for k in ("index", "id", "overrides", "summary", "error", "wall_s")} for r in ordered]))
    if out is not None:
        _taskseq.write_atomic(os.path.join(os.fspath(out), "results.json"), table_json.encode())
        _taskseq.write_atomic(os.path.join(os.fspath(out), "results.csv"), table_csv.encode())
    rows = json.loads(table_json)
    try:
        import pandas as pd
    except ImportError:
        return rows
    return pd.DataFrame(rows, columns=list(dict.fromkeys(k for r in rows for k in r)))
