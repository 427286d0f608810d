"""Batch runs: `python -m core batch`, personalize (or track) every input found under a folder, in
parallel processes on this machine or on a Dask cluster.

Inputs, found recursively under --inputs (hidden files and folders, and the output folder if it
lies inside, are ignored):

- personalize (default --kind):
  - a *pair*: a folder holding `front.{png,npy,npz}` or a point cloud `front.{ply,pcd,xyz}` (and
    optionally `back.*`), with its `intrinsics.json` or else the --camera preset (default: kinect1
    for depth images, a camera chosen from the cloud for clouds). Nothing below a pair folder is
    an input of its own.
  - a *scan*: a mesh or point-cloud file (.ply .obj .pcd .glb .gltf .xyz) outside pair folders
    (a file named front.* or back.* makes its folder a pair).
    Files whose name starts with `truth` are the ground truth the project's synth commands write
    beside their inputs (`truth_rest.obj`), never inputs.
- track (--kind track):
  - a *sequence*: a folder (not a pair folder) of numbered depth PNGs (`frame_0001.png`) with
    `intrinsics.json` (or the --camera preset when given), or an `.npz` depth stack (an archive
    holding a `depth` array). The person tracked is the `person.json` in the sequence's folder,
    else in its parent folder, else --person.

Each input's id is its path relative to --inputs ("." for --inputs itself); its outputs go to
OUT/<id>/: person.json + rest.obj (personalize) or track.json + track.bvh (track), and log.txt
(the input's progress, warnings and, on failure, the error; appended to on every attempt).

Resumption. person.json / track.json are written last and atomically, so they exist only when an
input finished: such an input is *skipped* (its headline numbers are read back from that file).
A person.json fitted with another model file than this run's is not complete: it is redone. An
input that failed writes OUT/<id>/error.txt; the next runs do not retry it (bad input fails the
same way again) unless --retry-failed is given or one of its input files is newer than that
error.txt (it was fixed). Inputs whose run was interrupted have no error.txt and run again next
time. A worker process that dies (killed, out of memory) fails the input it was running (with
error.txt) and the rest go on in new worker processes.

OUT/summary.csv (written atomically, rewritten as inputs finish) has one row per input, sorted
by id, with the columns of SUMMARY_COLUMNS:

- id, kind (pair / scan / sequence), status: done (finished in this run), skipped (finished in an
  earlier run), failed (failed in this run, or in an earlier one and not retried: the error then
  says so), interrupted (stopped by Ctrl-C, or never started), pending (only while running);
- seconds: wall time of the input in its worker (blank unless it ran now); cpu_seconds: the CPU
  time of the worker process meanwhile (well below `seconds` when the machine is oversubscribed);
  worker: host:pid of the process (or the Dask worker's address); peak_rss_mb: that worker
  process's peak resident memory so far (MB), once it finished this input;
- height_m, residual_median_mm (personalize) or frames, frames_per_second (track); error.

Parallelism. With the process pool (default) every worker is a fresh (spawned) interpreter that
loads the model (and pose database) once in its initializer, with OMP/OpenBLAS/MKL threads pinned
to 1 (N workers then use N cores, not N x cores). With --scheduler ADDRESS the same per-input
function runs on a Dask cluster (`distributed.Client(ADDRESS)`); each Dask worker process loads
the model once (the pipeline's cache, keyed by the model file) and Dask's nanny already sets the
BLAS thread variables to 1. The Dask workers must import this project (same checkout on
PYTHONPATH) and see the input and output folders at the same absolute paths (a shared file
system), since paths are sent, not data; the model file must also be readable here (its sha256
decides whether earlier outputs are complete). Dask workers start with MALLOC_TRIM_THRESHOLD_ set,
which doubles the fit's CPU time; `_undo_dask_malloc_trim` restores glibc's usual thresholds in
each worker process. Worker processes are spawned, so a script calling `run_batch` needs the usual
`if __name__ == "__main__":` guard (`python -m core batch` needs nothing).

Ctrl-C stops cleanly: inputs not started are cancelled, running ones stop at their next progress
step without writing outputs (process pool; on Dask, running tasks are cancelled but may still
finish and write complete outputs, which the next run skips), the summary is written, exit status
130. A second Ctrl-C ends the worker processes at once.
"""
from __future__ import annotations

import argparse
import contextlib
import csv
import io
import json
import multiprocessing
import os
import resource
import socket
import sys
import time
import traceback
import warnings
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from ..errors import InputError, ScanToRigError
from ..io.files import check_writable_folder, write_text_atomic
from .argtypes import camera_presets, non_negative, positive_int, setting
from ..io.sequence import npz_has
from ..io.views import DEFAULT_PRESET, VIEW_CLOUD_SUFFIXES

KINDS = ("personalize", "track")
DEPTH_SUFFIXES = (".png", ".npy", ".npz")
SCAN_SUFFIXES = (".ply", ".obj", ".pcd", ".glb", ".gltf", ".xyz")
SUMMARY_COLUMNS = ("id", "kind", "status", "seconds", "cpu_seconds", "worker", "peak_rss_mb", "height_m",
                   "residual_median_mm", "frames", "frames_per_second", "error")
STATUSES = ("done", "skipped", "failed", "interrupted", "pending")
THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
                    "VECLIB_MAXIMUM_THREADS", "NUMEXPR_NUM_THREADS")
ERROR_FILE = "error.txt"
LOG_FILE = "log.txt"
SUMMARY_FILE = "summary.csv"


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


# --- finding the inputs ----------------------------------------------------------------------

@dataclass(frozen=True)
class BatchInput:
    """One unit of work. id: path relative to the inputs folder ('/'-separated); kind: 'pair',
    'scan' or 'sequence'; files: role -> absolute path (front, back, intrinsics / scan /
    sequence, person; a role is absent when there is no such file); out: the output folder;
    problem: set when discovery already knows the input cannot run (e.g. two front images)."""

    id: str
    kind: str
    files: dict
    out: str
    problem: str | None = None

    @property
    def main_file(self) -> str:
        """The file (or folder) that names this input in messages."""
        return self.files.get("front") or self.files.get("scan") or self.files.get("sequence") or self.id


def _visible(names) -> list[str]:
    return sorted(n for n in names if not n.startswith("."))


def _views_in(folder: Path, files: list[str]) -> dict[str, list[str]]:
    """{'front': [...], 'back': [...]}: the views of a pair folder (depth images or point clouds)."""
    found = {"front": [], "back": []}
    for name in files:
        stem, suffix = os.path.splitext(name)
        if stem in found and suffix.lower() in DEPTH_SUFFIXES + VIEW_CLOUD_SUFFIXES:
            found[stem].append(name)
    return found


def _has_frame_pngs(files: list[str]) -> bool:
    return any(n.lower().endswith(".png") and any(c.isdigit() for c in n) for n in files)


def discover_inputs(root: str | Path, out: str | Path, kind: str = "personalize",
                    person: str | Path | None = None) -> list[BatchInput]:
    """The inputs under `root` for `kind` (see the module docstring), sorted by id, each with its
    output folder under `out`. A folder `out` inside `root` is not searched."""
    if kind not in KINDS:
        raise InputError(None, f"unknown batch kind {kind!r} (choose {' or '.join(KINDS)})")
    root, out = Path(root).resolve(), Path(out).resolve()
    if not root.is_dir():
        raise InputError(root, "inputs folder not found" if not root.exists() else "not a folder")
    found: list[BatchInput] = []

    def add(path: Path, kind_: str, files: dict, problem: str | None = None):
        rel = path.relative_to(root).as_posix() if path != root else "."
        found.append(BatchInput(rel, kind_, {k: str(v) for k, v in files.items() if v is not None},
                                str(out if rel == "." else out / rel), problem))

    def person_for(folder: Path) -> Path | None:
        for candidate in (folder / "person.json", folder.parent / "person.json"):
            if candidate.is_file():
                return candidate
        return Path(person).resolve() if person is not None else None

    for folder, dirs, files in os.walk(root, onerror=None, followlinks=False):
        folder = Path(folder)
        # never descend into hidden folders or into the outputs of this (or an earlier) batch
        dirs[:] = _visible(d for d in dirs if (folder / d).resolve() != out)
        files = _visible(files)
        views = _views_in(folder, files)
        intrinsics = folder / "intrinsics.json" if "intrinsics.json" in files else None
        if views["front"]:
            dirs[:] = []                       # a pair folder is one input, whatever lies below it
            if kind != "personalize":
                continue
            problem = None
            for view, names in views.items():
                if len(names) > 1:
                    problem = f"{len(names)} {view} images ({', '.join(names)}): keep one"
            add(folder, "pair", {"front": folder / views["front"][0],
                                 "back": folder / views["back"][0] if views["back"] else None,
                                 "intrinsics": intrinsics}, problem)
            continue
        if kind == "personalize":
            for name in files:
                if os.path.splitext(name)[1].lower() in SCAN_SUFFIXES and not name.lower().startswith("truth"):
                    add(folder / name, "scan", {"scan": folder / name})
            continue
        # kind == "track"
        who = person_for(folder)
        if _has_frame_pngs(files):
            add(folder, "sequence", {"sequence": folder, "intrinsics": intrinsics, "person": who},
                None if who else f"no person.json in {folder} or {folder.parent}, and no --person given")
        for name in files:
            if name.lower().endswith(".npz") and npz_has(folder / name, "depth"):
                add(folder / name, "sequence", {"sequence": folder / name, "intrinsics": intrinsics, "person": who},
                    None if who else f"no person.json in {folder} or {folder.parent}, and no --person given")
    return sorted(found, key=lambda b: b.id)


# --- one input (runs in a worker) ------------------------------------------------------------

@dataclass(frozen=True)
class BatchSettings:
    """What every input of a batch shares: the options of the pipeline's requests
    (core/app/pipeline.py) that are not per input. model / posedb: file paths (None: the shipped
    ones of the worker's checkout); camera: preset name for inputs without intrinsics.json (None:
    kinect1 for depth pairs and a camera chosen from the cloud for point-cloud pairs, and sequences
    then need their own intrinsics); no_posedb, no_backward,
    backward_iterations, smooth: as `track`'s options of those names; settings: track's --set,
    ((name, value), ...) of TrackerSettings."""

    kind: str = "personalize"
    model: str | None = None
    camera: str | None = None
    posedb: str | None = None
    no_posedb: bool = False
    no_backward: bool = False
    backward_iterations: int | None = None
    smooth: float | None = None
    settings: tuple = ()


class Interrupted(Exception):
    """The batch was asked to stop while this input was running."""


_STOP = None                      # multiprocessing Event set by the parent on Ctrl-C (process pool)
_STARTED = None                   # multiprocessing SimpleQueue of the input ids begun (process pool)


def _model_path(settings: BatchSettings) -> Path:
    from ..body.model import DEFAULT_MODEL

    return Path(settings.model) if settings.model else DEFAULT_MODEL


def cached_model(settings: BatchSettings):
    """The body model, loaded once per process (the pipeline's cache)."""
    from .pipeline import load_model_cached

    return load_model_cached(_model_path(settings))


def cached_posedb(settings: BatchSettings):
    """The tracker's pose database (None with no_posedb), loaded once per process."""
    from .pipeline import load_posedb_cached

    if settings.no_posedb:
        return None
    return load_posedb_cached(settings.posedb, cached_model(settings))


def _init_worker(settings: BatchSettings, stop, started=None) -> None:
    """Process-pool initializer: Ctrl-C is the parent's business (it sets `stop`), the ids of the
    inputs begun go to `started` (so the parent knows which input a dead worker was running), and
    the model is loaded before the first input. A load failure is left for the inputs to report."""
    import signal

    global _STOP, _STARTED
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _STOP, _STARTED = stop, started
    with contextlib.suppress(Exception):
        cached_model(settings)
        if settings.kind == "track":
            cached_posedb(settings)


def _worker_name() -> str:
    if "distributed" in sys.modules:
        with contextlib.suppress(Exception):
            from distributed import get_worker

            return get_worker().address
    return f"{socket.gethostname()}:{os.getpid()}"


_ALLOCATOR = {"checked": False, "note": None}


def _undo_dask_malloc_trim() -> str | None:
    """Dask's nanny starts workers with MALLOC_TRIM_THRESHOLD_=65536 (to hand freed memory back
    to the OS). Setting it also switches off glibc's adaptive mmap threshold, so every array over
    128 KB is mapped and unmapped afresh: the fit then spends about twice the CPU time in page
    faults (docs/experiments.md, Application). Here the adaptive steady state is set
    instead (mmap above 32 MB, trim above 64 MB: what glibc settles at by itself), once per
    process; returns what was done, or None. Only glibc Linux; elsewhere nothing changes."""
    if _ALLOCATOR["checked"]:
        return None
    _ALLOCATOR["checked"] = True
    if "MALLOC_TRIM_THRESHOLD_" not in os.environ or not sys.platform.startswith("linux"):
        return None
    with contextlib.suppress(OSError, AttributeError):
        import ctypes

        libc = ctypes.CDLL("libc.so.6")
        m_trim_threshold, m_mmap_threshold = -1, -3          # glibc's mallopt parameter numbers
        if libc.mallopt(m_mmap_threshold, 32 << 20) == 1 and libc.mallopt(m_trim_threshold, 64 << 20) == 1:
            _ALLOCATOR["note"] = (f"MALLOC_TRIM_THRESHOLD_={os.environ['MALLOC_TRIM_THRESHOLD_']} (set by "
                                  f"Dask) replaced by mmap 32 MB / trim 64 MB thresholds for this process")
    return _ALLOCATOR["note"]


def _peak_rss_mb() -> float:
    """This process's peak resident set size (MB): VmHWM, else getrusage (KB on Linux)."""
    with contextlib.suppress(OSError, ValueError):
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return round(int(line.split()[1]) / 1024, 1)
    return round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)


class _InputLog:
    """OUT/<id>/log.txt, appended to line by line (so it shows progress while the input runs)."""

    def __init__(self, path: Path):
        self.file = open(path, "a", encoding="utf-8")

    def __call__(self, msg: str) -> None:
        stamp = time.strftime("%Y-%m-%d %H:%M:%S")
        for line in str(msg).splitlines() or [""]:
            self.file.write(f"{stamp} {line}\n")
        self.file.flush()

    def close(self) -> None:
        self.file.close()


def _stopping() -> bool:
    return _STOP is not None and _STOP.is_set()


def _progress_to(log: Callable[[str], None], step: float = 0.1):
    """A progress(fraction, message) callback logging every `step` of the way; returns True (stop)
    once the batch is being stopped."""
    state = {"next": 0.0}

    def progress(fraction: float, message: str) -> bool:
        if fraction >= state["next"] or fraction >= 1.0:
            log(f"{100 * fraction:3.0f}% {message}")
            state["next"] = fraction + step
        return _stopping()

    return progress


# Request fields each input fills in (from what discovery found, and OUT/<id>/), and those a batch
# cannot set: one pixel (or point) on the person means nothing across many inputs.
PER_INPUT_FIELDS = {"personalize": ("front", "back", "scan", "intrinsics", "out"),
                    "track": ("sequence", "person", "intrinsics", "out")}
NOT_IN_BATCH = ("front_pixel", "back_pixel", "front_point", "back_point", "pixel")


def personalize_request(inp: BatchInput, settings: BatchSettings):
    """The pipeline's PersonalizeRequest of one input (a pair or a scan)."""
    from .pipeline import PersonalizeRequest

    f = inp.files
    if inp.kind == "scan":
        return PersonalizeRequest(scan=f["scan"], model=settings.model, out=inp.out)
    return PersonalizeRequest(front=f["front"], back=f.get("back"), intrinsics=f.get("intrinsics"),
                              camera=settings.camera, model=settings.model, out=inp.out)


def track_request(inp: BatchInput, settings: BatchSettings):
    """The pipeline's TrackRequest of one input (a sequence). Its intrinsics are the sequence's own
    (read by the sequence reader), else the --camera preset."""
    from .pipeline import TrackRequest

    f = inp.files
    return TrackRequest(sequence=f["sequence"], person=f["person"], camera=settings.camera,
                        posedb=settings.posedb, use_posedb=not settings.no_posedb,
                        backward=not settings.no_backward, backward_iterations=settings.backward_iterations,
                        smooth=settings.smooth, model=settings.model, out=inp.out,
                        settings=dict(settings.settings) or None)


def _personalize(inp: BatchInput, settings: BatchSettings, log) -> dict:
    from .pipeline import Cancelled, personalize_job

    request = personalize_request(inp, settings)
    if inp.kind == "pair" and not request.intrinsics:
        log(f"camera: preset:{request.camera} (no intrinsics.json beside the images)" if request.camera else
            f"camera: preset:{DEFAULT_PRESET} for depth images, one chosen from the cloud for point clouds "
            f"(no intrinsics.json beside the views)")
    try:
        result = personalize_job(request, progress=_progress_to(log), cancel=_stopping)
    except Cancelled as e:
        raise Interrupted(str(e)) from e
    log(f"wrote {result.person_json} and {result.rest_obj}: height {result.height_m:.3f} m, residual median "
        f"{result.residual_median_mm:.1f} mm, fit {result.seconds:.1f} s")
    return {"height_m": result.height_m, "residual_median_mm": result.residual_median_mm}


def _track(inp: BatchInput, settings: BatchSettings, log) -> dict:
    from .pipeline import Cancelled, prepare_track, track_job

    prepared = prepare_track(track_request(inp, settings))
    if prepared.intrinsics:
        log(f"camera: {prepared.intrinsics}")
    for note in prepared.sequence.notes:
        log(f"note: {note}")
    try:
        result = track_job(prepared, progress=_progress_to(log), cancel=_stopping)
    except Cancelled as e:
        raise Interrupted(str(e)) from e
    for s in result.skipped:
        log(f"frame {s['index']} skipped: {s['reason']}")
    log(f"wrote {result.track_json} and {result.track_bvh}: {len(result.frames)} frames, "
        f"{result.frames_per_second} frames/s")
    return {"frames": len(result.frames), "frames_per_second": result.frames_per_second}


def _describe_error(inp: BatchInput, e: BaseException) -> str:
    """One line naming the file: the project's own errors already do; anything else is a bug or
    an unforeseen input, so it gets the input's path and the exception type."""
    if isinstance(e, ScanToRigError):
        return str(e)
    return f"{inp.main_file}: unexpected {type(e).__name__}: {e} (traceback in {LOG_FILE})"


def run_input(inp: BatchInput, settings: BatchSettings) -> dict:
    """Personalize or track one input into inp.out; never raises for a problem of the input:
    returns its summary row (a dict over SUMMARY_COLUMNS) with status done, failed or interrupted."""
    t0, c0 = time.perf_counter(), time.process_time()
    row = {"id": inp.id, "kind": inp.kind, "worker": _worker_name()}
    if _stopping():                             # queued before Ctrl-C, picked up after it
        return {**row, "status": "interrupted", "error": f"{inp.main_file}: interrupted before it started"}
    if _STARTED is not None:
        _STARTED.put((inp.id, os.getpid()))
    out = Path(inp.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
        log = _InputLog(out / LOG_FILE)
    except OSError as e:
        row.update(status="failed", seconds=round(time.perf_counter() - t0, 3), peak_rss_mb=_peak_rss_mb(),
                   error=f"{out}: cannot write here ({e.strerror or e})")
        return row
    try:
        log(f"--- {settings.kind} {inp.kind} {inp.id} on {row['worker']}")
        if "distributed" in sys.modules:
            note = _undo_dask_malloc_trim()
            if note:
                log(note)
        for role, path in inp.files.items():
            log(f"{role}: {path}")
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                if inp.problem:
                    raise InputError(inp.main_file, inp.problem)
                numbers = (_personalize if settings.kind == "personalize" else _track)(inp, settings, log)
            finally:
                for w in caught:
                    log(f"warning: {w.category.__name__}: {w.message}")
        row.update(status="done", **numbers)
        with contextlib.suppress(FileNotFoundError):
            (out / ERROR_FILE).unlink()
    except Interrupted as e:
        row.update(status="interrupted", error=f"{inp.main_file}: interrupted ({e})")
        log(f"interrupted: {e}")
    except Exception as e:                       # one bad input must not stop the batch
        row.update(status="failed", error=_describe_error(inp, e))
        log(f"failed: {row['error']}")
        if not isinstance(e, ScanToRigError):
            log(traceback.format_exc())
        with contextlib.suppress(OSError, ScanToRigError):
            write_text_atomic(out / ERROR_FILE, row["error"] + "\n")
    finally:
        row.update(seconds=round(time.perf_counter() - t0, 3), cpu_seconds=round(time.process_time() - c0, 3),
                   peak_rss_mb=_peak_rss_mb())
        log(f"{row['status']} in {row['seconds']:.1f} s, CPU {row['cpu_seconds']:.1f} s (peak memory of this worker {row['peak_rss_mb']:.0f} MB)")
        log.close()
    return row


# --- what is already done --------------------------------------------------------------------

def _newest_mtime(inp: BatchInput) -> float:
    newest = 0.0
    for role, p in inp.files.items():
        p = Path(p)
        with contextlib.suppress(OSError):
            newest = max(newest, p.stat().st_mtime)
            if p.is_dir():
                for q in p.iterdir():
                    newest = max(newest, q.stat().st_mtime)
    return newest


def previous_state(inp: BatchInput, settings: BatchSettings, model_sha: str | None) -> dict | None:
    """The row of an input that needs no run now (skipped, or failed earlier and not to retry
    unless forced: the caller decides), or None. Reads only small JSON files."""
    out = Path(inp.out)
    row = {"id": inp.id, "kind": inp.kind}
    if settings.kind == "personalize":
        person = out / "person.json"
        if person.is_file() and (out / "rest.obj").is_file():
            try:
                doc = json.loads(person.read_text())
                if model_sha is None or doc["model"]["sha256"] == model_sha:
                    return {**row, "status": "skipped", "height_m": doc.get("height_m"),
                            "residual_median_mm": doc.get("fit", {}).get("residual_median_mm")}
            except (OSError, ValueError, KeyError, TypeError):
                pass                            # unreadable or of another model: redo it
    else:
        track = out / "track.json"
        if track.is_file() and (out / "track.bvh").is_file():
            try:
                frames = json.loads(track.read_text())["frames"]
                secs = sum(f.get("seconds", 0.0) for f in frames)
                return {**row, "status": "skipped", "frames": len(frames),
                        "frames_per_second": round(len(frames) / secs, 2) if secs > 0 else None}
            except (OSError, ValueError, KeyError, TypeError, AttributeError):
                pass
    err = out / ERROR_FILE
    if err.is_file():
        with contextlib.suppress(OSError):
            if _newest_mtime(inp) <= err.stat().st_mtime:
                message = err.read_text(encoding="utf-8", errors="replace").strip()
                return {**row, "status": "failed",
                        "error": f"{message} (in an earlier run; --retry-failed runs it again)"}
    return None


# --- the summary -----------------------------------------------------------------------------

def _cell(value) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return f"{value:g}" if abs(value) >= 1e-3 or value == 0 else f"{value:.3g}"
    return str(value).replace("\n", " ")


def write_summary(path: Path, rows: dict[str, dict]) -> Path:
    """OUT/summary.csv: a header of SUMMARY_COLUMNS and one row per input (sorted by id), atomically."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(SUMMARY_COLUMNS)
    for key in sorted(rows):
        w.writerow([_cell(rows[key].get(c)) for c in SUMMARY_COLUMNS])
    return write_text_atomic(path, buf.getvalue())


def read_summary(path: str | Path) -> list[dict]:
    """The rows of a summary.csv as dicts of strings (for tests and tools)."""
    with open(path, newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


# --- running many ----------------------------------------------------------------------------

@contextlib.contextmanager
def one_thread_environment():
    """Set the BLAS/OpenMP thread variables to 1 while worker processes start (they read them when
    numpy loads), and restore them after."""
    old = {v: os.environ.get(v) for v in THREAD_VARIABLES}
    os.environ.update({v: "1" for v in THREAD_VARIABLES})
    try:
        yield
    finally:
        for v, value in old.items():
            if value is None:
                os.environ.pop(v, None)
            else:
                os.environ[v] = value


def _run_pool(todo: list[BatchInput], settings: BatchSettings, workers: int,
              on_result: Callable[[dict], None]) -> bool:
    """Run `todo` in `workers` spawned processes; on_result(row) as each finishes. Returns True if
    the run was interrupted (Ctrl-C).

    A worker process that dies (killed, out of memory, a crash in native code) breaks the pool:
    the inputs that were running in it are failed (with error.txt, like any failure: a scan that
    exhausts memory would do so again) and the ones not started go on in a new pool."""
    ctx = multiprocessing.get_context("spawn")    # fresh interpreters: the thread variables apply
    stop = ctx.Event()
    started = ctx.SimpleQueue()                   # ids the workers began (written synchronously)
    remaining = list(todo)
    while remaining:
        remaining, interrupted = _pool_round(remaining, settings, workers, on_result, ctx, stop, started)
        if interrupted:
            return True
    return False


def _pool_round(todo, settings, workers, on_result, ctx, stop, started):
    """One process pool over `todo`; returns (inputs still to run after a worker died, interrupted)."""
    with one_thread_environment():
        pool = ProcessPoolExecutor(max_workers=min(workers, len(todo)), mp_context=ctx,
                                   initializer=_init_worker, initargs=(settings, stop, started))
        futures = {pool.submit(run_input, inp, settings): inp for inp in todo}
    # pid -> Process: all are started by now (one per submit up to max_workers); their exit codes
    # tell, after a break, which worker died and which were only ended by the pool (SIGTERM)
    processes = dict(getattr(pool, "_processes", None) or {})
    seen, broken = set(), []
    ended = interrupted = False

    def collect(fut):
        seen.add(fut)
        inp = futures[fut]
        if fut.cancelled():
            on_result({"id": inp.id, "kind": inp.kind, "status": "interrupted",
                       "error": f"{inp.main_file}: interrupted before it started"})
            return
        try:
            on_result(fut.result())
        except BrokenProcessPool:
            broken.append(inp)                 # decided below, once every future is in
        except Exception as e:                 # e.g. a result that cannot be unpickled: a bug
            on_result({"id": inp.id, "kind": inp.kind, "status": "failed",
                       "error": f"{inp.main_file}: {type(e).__name__}: {e}"})

    try:
        try:
            for fut in as_completed(futures):
                collect(fut)
        except KeyboardInterrupt:
            interrupted = True
            stop.set()                         # running inputs stop at their next progress step
            for fut in futures:
                fut.cancel()
            _log("batch: interrupted; stopping the running inputs (Ctrl-C again to end them at once)")
            try:
                for fut in as_completed([f for f in futures if f not in seen]):
                    collect(fut)
            except KeyboardInterrupt:
                ended = True
                for proc in list((getattr(pool, "_processes", None) or {}).values()):
                    with contextlib.suppress(Exception):
                        proc.terminate()
                for fut in futures:
                    if fut not in seen:
                        seen.add(fut)
                        inp = futures[fut]
                        why = "before it started" if fut.cancelled() else "(the workers were ended)"
                        on_result({"id": inp.id, "kind": inp.kind, "status": "interrupted",
                                   "error": f"{inp.main_file}: interrupted {why}"})
    finally:
        pool.shutdown(wait=not ended, cancel_futures=True)
    if not broken or ended:                    # ended: the workers were terminated on purpose
        return [], interrupted
    began = {}                                 # input id -> pid of the worker that began it
    while not started.empty():
        input_id, pid = started.get()
        began[input_id] = pid
    dead = {pid for pid, proc in processes.items() if proc.exitcode not in (None, 0, -15)}
    running = [inp for inp in broken if inp.id in began]
    # the input of the worker that died; the others running were ended by the pool and run again
    suspects = [inp for inp in running if began[inp.id] in dead] or running
    if not suspects:                           # died before any input began: the workers cannot start
        suspects = broken
    for inp in suspects:
        error = (f"{inp.main_file}: its worker process died while running it (killed, out of memory, or a "
                 f"crash in native code)")
        with contextlib.suppress(OSError, ScanToRigError):
            write_text_atomic(Path(inp.out) / ERROR_FILE, error + "\n")
        on_result({"id": inp.id, "kind": inp.kind, "status": "failed", "error": error})
    rest = [inp for inp in broken if inp not in suspects]
    if rest and not interrupted:
        _log(f"batch: a worker process died; {len(rest)} inputs go on in new worker processes")
    return ([] if interrupted else rest), interrupted


def _run_dask(todo: list[BatchInput], settings: BatchSettings, address: str,
              on_result: Callable[[dict], None]) -> bool:
    """Run `todo` on the Dask scheduler at `address`; on_result(row) as each finishes. Returns True
    if interrupted."""
    try:
        from distributed import Client, as_completed as dask_completed
    except ImportError as e:
        raise ScanToRigError(f"--scheduler needs the Dask 'distributed' package ({e}); install the "
                             f"project's 'batch' extra (dask, distributed)") from e
    try:
        client = Client(address)                # connect timeout: distributed.comm.timeouts.connect
    except (OSError, TimeoutError, ValueError) as e:
        raise ScanToRigError(f"cannot reach the Dask scheduler at {address}: {e}") from e
    interrupted = False
    with client:
        futures = {}
        for inp in todo:
            futures[client.submit(run_input, inp, settings, pure=False,
                                  key=f"scan-to-rig-{settings.kind}-{inp.id}-{os.getpid()}-{time.time_ns()}")] = inp
        seen = set()
        try:
            for fut in dask_completed(list(futures)):
                seen.add(fut)
                inp = futures[fut]
                try:
                    on_result(fut.result())
                except Exception as e:         # KilledWorker, a worker that cannot import core, ...
                    on_result({"id": inp.id, "kind": inp.kind, "status": "failed",
                               "error": f"{inp.main_file}: the Dask task failed ({type(e).__name__}: {e}); "
                                        f"it runs again next time"})
        except KeyboardInterrupt:
            interrupted = True
            with contextlib.suppress(Exception):
                client.cancel([f for f in futures if f not in seen])
            for fut, inp in futures.items():
                if fut not in seen:
                    on_result({"id": inp.id, "kind": inp.kind, "status": "interrupted",
                               "error": f"{inp.main_file}: interrupted (cancelled on the cluster)"})
    return interrupted


@dataclass
class BatchResult:
    """rows: id -> summary row; summary: the summary.csv path; interrupted: Ctrl-C stopped it."""

    rows: dict
    summary: Path
    interrupted: bool = False
    seconds: float = 0.0
    counts: dict = field(default_factory=dict)


def run_batch(inputs: str | Path, out: str | Path, settings: BatchSettings = BatchSettings(),
              workers: int | None = None, scheduler: str | None = None, person: str | Path | None = None,
              retry_failed: bool = False, progress_bar: bool = True, log=_log) -> BatchResult:
    """Find the inputs under `inputs`, skip those done, run the rest (process pool of `workers`,
    default one per CPU, or the Dask scheduler at `scheduler`) and write out/summary.csv."""
    t0 = time.perf_counter()
    out = check_writable_folder(Path(out).resolve())     # before any work: a clear error now
    if person is not None and not Path(person).is_file():
        raise InputError(person, "person file not found")
    found = discover_inputs(inputs, out, settings.kind, person)
    if not found:
        what = ("front/back pair folders (front.png + intrinsics.json) or scans (.ply .obj .pcd .glb .gltf .xyz)"
                if settings.kind == "personalize" else "sequences (folders of frame PNGs, or .npz depth stacks)")
        raise InputError(inputs, f"no inputs found: expected {what}")
    if workers is not None and workers < 1:
        raise InputError(None, f"--workers must be at least 1, got {workers}")

    # the model is checked once here, so a bad --model is one clear error rather than N failures
    from ..body.person import sha256

    model_path = _model_path(settings)
    cached_model(settings)
    if settings.kind == "track":
        cached_posedb(settings)
    from .pipeline import clear_cache

    clear_cache()                                # the workers load their own; free this copy
    model_sha = sha256(model_path)

    rows: dict[str, dict] = {}
    todo = []
    for inp in found:
        prev = previous_state(inp, settings, model_sha)
        if prev is not None and not (retry_failed and prev["status"] == "failed"):
            rows[inp.id] = prev
        else:
            rows[inp.id] = {"id": inp.id, "kind": inp.kind, "status": "pending"}
            todo.append(inp)
    summary = out / SUMMARY_FILE
    write_summary(summary, rows)
    n_skipped = sum(r["status"] == "skipped" for r in rows.values())
    n_old_failed = len(found) - n_skipped - len(todo)
    where = f"Dask scheduler {scheduler}" if scheduler else None
    if workers is None:
        workers = max(1, min(len(todo), len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity")
                             else os.cpu_count() or 1))
    log(f"batch {settings.kind}: {len(found)} inputs under {inputs}: {n_skipped} done earlier (skipped), "
        f"{n_old_failed} failed earlier (not retried), {len(todo)} to run"
        + (f" on {where}" if where else f" in {min(workers, max(len(todo), 1))} worker processes" if todo else ""))

    bar = None
    if progress_bar and todo:
        from tqdm import tqdm

        bar = tqdm(total=len(todo), desc=f"batch {settings.kind}", unit="input", file=sys.stderr)
    state = {"last_write": time.monotonic(), "done": 0, "failed": 0}

    def on_result(row: dict) -> None:
        rows[row["id"]] = {**rows.get(row["id"], {}), **row}
        if row["status"] in ("done", "failed"):
            state[row["status"]] += 1
        if bar is not None:
            bar.update(1)
            bar.set_postfix_str(f"{state['done']} done, {state['failed']} failed")
        if row["status"] == "failed":
            (bar.write if bar is not None else log)(f"failed: {row['error']}")
        if time.monotonic() - state["last_write"] > 2.0:      # keep the summary current, cheaply
            write_summary(summary, rows)
            state["last_write"] = time.monotonic()

    interrupted = False
    try:
        if todo:
            if scheduler:
                interrupted = _run_dask(todo, settings, scheduler, on_result)
            else:
                interrupted = _run_pool(todo, settings, workers, on_result)
    finally:
        if bar is not None:
            bar.close()
        for r in rows.values():            # only a failure of the batch itself leaves these
            if r["status"] == "pending":
                r.update(status="interrupted", error="the batch stopped before this input ran")
        write_summary(summary, rows)
    counts = {s: sum(r["status"] == s for r in rows.values()) for s in STATUSES if s != "pending"}
    seconds = time.perf_counter() - t0
    log(f"batch {settings.kind}{' interrupted' if interrupted else ''}: "
        + ", ".join(f"{n} {s}" for s, n in counts.items() if n) + f" in {seconds:.1f} s; summary: {summary}")
    return BatchResult(rows=rows, summary=summary, interrupted=interrupted, seconds=seconds, counts=counts)


# --- the command -----------------------------------------------------------------------------

def settings_from_args(args) -> BatchSettings:
    """BatchSettings of parsed `batch` arguments (model and posedb as absolute paths: the workers
    may run elsewhere)."""
    return BatchSettings(kind=args.kind, model=str(Path(args.model).resolve()) if args.model else None,
                         camera=args.camera, posedb=str(Path(args.posedb).resolve()) if args.posedb else None,
                         no_posedb=args.no_posedb, no_backward=args.no_backward,
                         backward_iterations=args.backward_iterations, smooth=args.smooth,
                         settings=tuple(args.settings or ()))


def cmd_batch(args) -> int:
    """`python -m core batch`: exit status 0 when every input is done (or was done earlier), 1 when
    some failed, 130 when interrupted; 2 (the CLI's) when the batch cannot run at all."""
    settings = settings_from_args(args)
    try:
        result = run_batch(args.inputs, args.out, settings, workers=args.workers, scheduler=args.scheduler,
                           person=args.person, retry_failed=args.retry_failed,
                           progress_bar=not args.no_progress)
    except KeyboardInterrupt:               # before or after the workers ran: nothing to keep
        _log("interrupted")
        return 130
    print(json.dumps({"summary": str(result.summary), "seconds": round(result.seconds, 2), **result.counts}))
    if result.interrupted:
        return 130
    return 1 if result.counts.get("failed") else 0


def add_batch_parser(sub) -> argparse.ArgumentParser:
    """Add the `batch` subcommand to an argparse subparsers object (core/app/cli.py build_parser)."""
    ba = sub.add_parser(
        "batch", help="personalize (or track) every input under a folder, in parallel processes or on Dask",
        description="Find every front/back pair folder (front.png [back.png] intrinsics.json) and full scan "
                    "(.ply .obj .pcd .glb .gltf .xyz) under --inputs (with --kind track: every sequence, a "
                    "folder of frame PNGs or an .npz stack, with person.json in its folder or its parent, or "
                    "--person), run each in a worker and write OUT/<id>/ (person.json + rest.obj, or "
                    "track.json + track.bvh, and log.txt) and OUT/summary.csv. Inputs done earlier are skipped; "
                    "failed ones are retried only with --retry-failed or when their files changed. Exit "
                    "status: 0 all done, 1 some failed, 130 interrupted.")
    ba.add_argument("--inputs", required=True, metavar="DIR", help="folder to search (recursively)")
    ba.add_argument("--out", required=True, metavar="DIR", help="output folder: OUT/<id>/ per input, OUT/summary.csv")
    ba.add_argument("--kind", choices=KINDS, default="personalize", help="personalize (default) or track")
    ba.add_argument("--workers", type=int, metavar="N", help="worker processes (default: one per CPU)")
    ba.add_argument("--scheduler", metavar="ADDRESS",
                    help="run on this Dask scheduler (e.g. tcp://host:8786) instead of local processes")
    ba.add_argument("--person", metavar="person.json",
                    help="track: the person for sequences without person.json in their folder or its parent")
    ba.add_argument("--model", metavar="M", help="body model file (default: the shipped model)")
    ba.add_argument("--camera", metavar="PRESET",
                    help=f"camera preset for inputs without intrinsics.json: {camera_presets()} (pairs default "
                         f"to kinect1 for depth images and a camera chosen from the cloud for point clouds; "
                         f"sequences then need their own intrinsics)")
    ba.add_argument("--posedb", metavar="FILE.npz", help="track: pose database (default: the shipped one)")
    ba.add_argument("--no-posedb", action="store_true",
                    help="track: frame-to-frame fitting alone: no database look-ups, no extremum anchors")
    ba.add_argument("--no-backward", action="store_true",
                    help="track: the forward pass alone, as in real time: no backward pass from the later frames")
    ba.add_argument("--backward-iterations", type=positive_int, metavar="N",
                    help="track: ICP iterations per frame of the backward pass's fits (default: the tracker's)")
    ba.add_argument("--smooth", type=non_negative, metavar="FRAMES",
                    help="track: sigma in frames of the temporal smoothing after the backward pass (default: "
                         "the tracker's; 0: not)")
    ba.add_argument("--set", dest="settings", type=setting, action="append", metavar="NAME=VALUE",
                    help="track: a tracker setting (a TrackerSettings field, core/track/settings.py), repeatable")
    ba.add_argument("--retry-failed", action="store_true", help="run again the inputs that failed earlier")
    ba.add_argument("--no-progress", action="store_true", help="no progress bar")
    ba.set_defaults(func=cmd_batch)
    return ba
