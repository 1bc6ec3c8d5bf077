"""Batch runs on a ``dask.distributed`` cluster (``scripts/run_batch.py --executor dask``).

:class:`DaskRunExecutor` is a :class:`concurrent.futures.Executor` for :func:`controller.runs.batch.run_batch`:
it accepts ``submit(execute_run, spec)`` exactly like the local process pool, so the batch, its progress
bar and its summary are the same for both executors. Each submitted run travels as one dask task:

* **Inputs.** The submitter packs every file the run reads - the ``.sumocfg``, the files named in its
  ``<input>`` section (net, route and additional files), the zones ``.json`` beside each ``.add.xml`` and
  the demand file - into the task, keyed by their path below the files' common folder. Files above
  ``max_input_bytes`` in total, or unreadable ones, are refused with a one-line :class:`InputError`
  before anything runs. Workers need no shared file system, only the same software (``pip install
  .[dask]`` of this project, and SUMO).
* **Run.** The worker writes the files into a scratch folder (its dask ``local_directory``) and runs
  :func:`controller.runs.runner.execute_run` there in a fresh Python process (libsumo holds one simulation per
  process, and the run redirects that process's stdout/stderr), so workers may have any number of
  threads: one thread = one simulation at a time.
* **Results.** The worker sends the run folder back as a ``tar.gz``; the submitter writes it into
  ``--out`` through a hidden temporary folder renamed into place, under the same name as the local
  executor. The run folder records its own files relative to itself; the worker's copies of the
  inputs named in ``metrics.json`` are mapped back to the submitter's (:func:`_to_submitter`) and the
  recorded configuration is the submitter's, so the records equal a local run's apart from timing
  fields (SUMO's own XML headers and logs name the worker's paths, as a local run's name its staging
  folder).
* **Lost workers.** A run whose worker dies mid-run is retried once on another worker; a second loss
  reports the run as failed (one summary row) and the batch goes on. Each start of a run is logged as a
  scheduler event, so only runs that had started count as lost (not those merely queued on the dead
  worker), whatever the scheduler's ``distributed.scheduler.allowed-failures``; when the scheduler gives
  up first (``KilledWorker``) the executor resubmits the run once. A task that *raises* (rather than
  returning a failed run) is also retried once (``retries=1``).

``dask``/``distributed`` are an optional extra: they are imported only when an executor is made, and a
missing install raises :class:`ConfigError` naming ``pip install .[dask]``.
"""

from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import hashlib
import io
import json
import logging
import os
import pickle
import shutil
import subprocess
import sys
import tarfile
import tempfile
import threading
import time
import uuid
import xml.etree.ElementTree as ET
import zlib
from dataclasses import dataclass
from functools import partial
from pathlib import Path, PurePosixPath
from typing import Any, Callable, Mapping, Sequence

from controller.errors import ConfigError, ControllerError, InputError, OutputError
from controller.runs.paths import record_metrics, record_paths
from controller.runs.runner import (RunResult, RunSpec, _clean_nan, _finalize, _tree_root, _write_json, execute_run,
                                    run_name, write_command_txt)
from controller.runs.scenario import resolve_scenario_path
from controller.runs.staging import partial_sibling

__all__ = ["DaskRunExecutor", "connect", "dashboard_link", "DEFAULT_MAX_INPUT_MB", "MAX_ATTEMPTS",
           "MISSING_DASK_MESSAGE"]

log = logging.getLogger(__name__)

#: Default limit on the input files of one run sent to a worker [MB, 10^6 bytes].
DEFAULT_MAX_INPUT_MB = 128.0
#: Executions of a run when its worker is lost: the first one and one retry.
MAX_ATTEMPTS = 2
MISSING_DASK_MESSAGE = ("--executor dask needs the optional dask extra (dask and distributed): "
                        "pip install .[dask]")

#: The folder holding the ``controller`` package (put on the run process's PYTHONPATH).
_PACKAGE_PARENT = str(Path(__file__).resolve().parents[2])  # the folder holding controller/
#: Input files at least this large (compressed) travel as one shared dask task per batch, which every run
#: depending on them fetches (and the scheduler recomputes if its worker is lost); smaller ones ride
#: inside each run's task.
_SHARE_MIN_BYTES = 1024
#: How often a run process checks that its worker is still alive [s].
_PARENT_POLL_S = 0.5
_CHILD_CODE = ("import sys\n"
               "from controller.runs.dask_executor import _child_main\n"
               "sys.exit(_child_main(sys.argv[1:]))\n")


def _distributed() -> Any:
    """The ``distributed`` module, or :class:`ConfigError` naming the extra to install."""
    try:
        import distributed
    except ImportError as exc:
        raise ConfigError(f"{MISSING_DASK_MESSAGE} ({exc})") from None
    return distributed


def connect(address: str, *, timeout_s: float = 15.0) -> Any:
    """A ``distributed.Client`` to the running scheduler at ``address`` (e.g. ``tcp://host:8786``)."""
    distributed = _distributed()
    if not address or not str(address).strip():
        raise ConfigError("--scheduler: give the address of a running dask scheduler "
                          "(e.g. tcp://host:8786)")
    try:
        return distributed.Client(address, timeout=timeout_s, set_as_default=False)
    except (OSError, TimeoutError, ValueError, TypeError) as exc:
        reason = f"{type(exc).__name__}: {exc}".splitlines()[0]
        raise ConfigError(f"--scheduler {address}: cannot connect to the dask scheduler ({reason})") from None


def dashboard_link(client: Any) -> str | None:
    """The scheduler's dashboard address, or None when it runs none."""
    try:
        services = client.scheduler_info().get("services", {})
    except (OSError, TimeoutError, AttributeError) as exc:
        log.debug("no scheduler info: %s", exc)
        return None
    if "dashboard" not in services:
        return None
    return str(client.dashboard_link)


# --- what travels ----------------------------------------------------------------------------

@dataclass(frozen=True)
class _Package:
    """One run as sent to a worker: its spec and its input files (zlib-compressed), by relative path."""

    spec: RunSpec
    name: str
    scenario_rel: str
    demand_rel: str
    files: Mapping[str, bytes]
    digests: Mapping[str, str]
    input_bytes: int
    origin_root: str
    """The submitter's folder the relative paths start from (the inputs named in metrics.json are mapped
    back to it)."""


@dataclass(frozen=True)
class _Outcome:
    """What a worker sends back: the run's result and, for a completed run, its folder as tar.gz."""

    result: RunResult
    archive: bytes | None
    stage_root: str
    out_root: str
    worker: str
    attempt: int


# --- submitter side: packing -----------------------------------------------------------------

def _read_bytes(path: str) -> bytes:
    with open(path, "rb") as fh:
        return fh.read()


def _cfg_input_files(cfg: Path) -> list[str]:
    """Files named in the ``<input>`` section of a ``.sumocfg`` (absolute, not symlink-resolved).

    An unparsable configuration yields none: the worker's run then reports the same error a local run
    would.
    """
    try:
        root = ET.parse(str(cfg)).getroot()
    except (ET.ParseError, OSError):
        return []
    out: list[str] = []
    for section in root.iter("input"):
        for el in section:
            for chunk in (el.get("value") or "").split(","):
                for part in chunk.split():
                    out.append(os.path.normpath(os.path.join(str(cfg.parent), os.path.expanduser(part))))
    for path in list(out):
        if path.endswith(".add.xml"):
            out.append(path[: -len(".add.xml")] + ".json")  # the zones file the runner looks for
    return out


class _Packer:
    """Packs runs; each input file is read and compressed once per batch."""

    def __init__(self, max_input_bytes: int) -> None:
        self.max_input_bytes = int(max_input_bytes)
        self._cache: dict[tuple[str, int, int], tuple[bytes, str]] = {}
        self._lock = threading.Lock()

    def pack(self, spec: RunSpec) -> _Package:
        config = spec.config
        name = run_name(config)
        if config.gui:
            raise ConfigError(f"{name}: sumo-gui cannot run on dask workers (field 'gui')")
        cfg = resolve_scenario_path(config.scenario)
        demand = os.path.realpath(os.path.expanduser(config.demand))  # as the runner resolves it
        wanted = [str(cfg), *_cfg_input_files(cfg), demand]
        try:
            root = os.path.commonpath([os.path.dirname(p) for p in wanted])
        except ValueError:
            raise InputError(f"{config.demand}: the demand and the scenario {cfg} share no common folder "
                             f"(different drives), cannot send them to dask workers") from None
        files: dict[str, bytes] = {}
        digests: dict[str, str] = {}
        total = 0
        largest = (0, "")
        for path in dict.fromkeys(wanted):  # a missing file is left out: the run reports it as locally
            if not os.path.isfile(path):
                continue
            rel = PurePosixPath(Path(os.path.relpath(path, root)).as_posix())
            if rel.is_absolute() or ".." in rel.parts:
                raise InputError(f"{path}: cannot place the input below {root} for the dask workers")
            blob, digest, size = self._blob(path)
            total += size
            largest = max(largest, (size, path))
            files[str(rel)] = blob
            digests[str(rel)] = digest
        if total > self.max_input_bytes:
            raise InputError(
                f"{largest[1]}: the inputs of run {name} are {total / 1e6:.1f} MB, above the "
                f"{self.max_input_bytes / 1e6:g} MB limit for sending them to dask workers "
                f"(largest file {largest[0] / 1e6:.1f} MB; raise --max-input-mb)")
        return _Package(spec, name, Path(os.path.relpath(str(cfg), root)).as_posix(),
                        Path(os.path.relpath(demand, root)).as_posix(), files, digests, total, root)

    def _blob(self, path: str) -> tuple[bytes, str, int]:
        """(zlib-compressed content, its sha256, size) of an input file."""
        try:
            st = os.stat(path)
        except OSError as exc:
            raise InputError(f"{path}: cannot read input file for the dask workers "
                             f"({exc.strerror or exc})") from None
        key = (path, st.st_size, st.st_mtime_ns)
        with self._lock:
            hit = self._cache.get(key)
        if hit is None:
            try:
                data = _read_bytes(path)
            except OSError as exc:
                raise InputError(f"{path}: cannot read input file for the dask workers "
                                 f"({exc.strerror or exc})") from None
            blob = zlib.compress(data, 6)
            hit = (blob, hashlib.sha256(blob).hexdigest())
            with self._lock:
                self._cache[key] = hit
        return hit[0], hit[1], st.st_size


# --- worker side -----------------------------------------------------------------------------

def _worker_context() -> tuple[str, str | None]:
    """(worker address, scratch folder); placeholders outside a dask worker."""
    try:
        from distributed import get_worker
        worker = get_worker()
    except (ImportError, ValueError):
        return "local", None
    return str(worker.address), getattr(worker, "local_directory", None)


def _attempts_started(topic: str, client: Any = None) -> int:
    """How many executions of a run have started (one scheduler event per start, see :func:`_remote_run`).

    A worker that dies while a run merely waits in its queue does not count: only started runs are lost.
    """
    if client is None:
        from distributed import get_client
        client = get_client()
    return len(client.get_events(topic))


def _safe_target(base: Path, rel: str) -> Path:
    parts = PurePosixPath(rel)
    if parts.is_absolute() or ".." in parts.parts or not parts.parts:
        raise InputError(f"{rel}: refusing an input path outside the run's folder")
    return base.joinpath(*parts.parts)


def _materialise(files: Mapping[str, bytes], stage: Path) -> None:
    for rel, blob in files.items():
        target = _safe_target(stage, rel)
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes(zlib.decompress(blob))


def _pack_folder(folder: Path) -> bytes:
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w:gz", compresslevel=3) as tar:
        for path in sorted(folder.rglob("*")):
            if path.is_file():
                tar.add(str(path), arcname=path.relative_to(folder).as_posix(), recursive=False)
    return buf.getvalue()


def _last_line(path: Path) -> str:
    try:
        lines = [ln.strip() for ln in path.read_text(encoding="utf-8", errors="replace").splitlines()]
    except OSError:
        return ""
    lines = [ln for ln in lines if ln]
    return lines[-1] if lines else ""


def _run_in_subprocess(spec: RunSpec, tmp: Path) -> RunResult:
    """``execute_run(spec)`` in a fresh Python process (one libsumo simulation per process)."""
    name = run_name(spec.config)
    spec_file, result_file, log_file = tmp / "spec.pickle", tmp / "result.pickle", tmp / "run-process.log"
    with open(spec_file, "wb") as fh:
        pickle.dump(spec, fh, protocol=pickle.HIGHEST_PROTOCOL)
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (_PACKAGE_PARENT, env.get("PYTHONPATH", "")) if p)
    t0 = time.perf_counter()
    with open(log_file, "wb") as out:
        proc = subprocess.run([sys.executable, "-c", _CHILD_CODE, str(spec_file), str(result_file), str(tmp)],
                              stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT, cwd=str(tmp),
                              env=env, check=False)
    if proc.returncode == 0 and result_file.is_file():
        with open(result_file, "rb") as fh:
            return pickle.load(fh)
    how = f"signal {-proc.returncode}" if proc.returncode < 0 else f"code {proc.returncode}"
    tail = _last_line(log_file)
    return RunResult(name, False, None, f"the run process on the dask worker exited with {how}"
                     + (f": {tail}" if tail else ""), time.perf_counter() - t0)


def _child_main(argv: Sequence[str]) -> int:
    """Entry of the run process: ``SPEC_PICKLE RESULT_PICKLE SCRATCH_DIR``."""
    spec_file, result_file, scratch = argv
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    parent = os.getppid()

    def watch_parent() -> None:  # the worker died (killed): stop, do not linger as an orphan
        while True:
            time.sleep(_PARENT_POLL_S)
            if os.getppid() != parent:
                shutil.rmtree(scratch, ignore_errors=True)
                os._exit(70)

    threading.Thread(target=watch_parent, name="watch-worker", daemon=True).start()
    with open(spec_file, "rb") as fh:
        spec = pickle.load(fh)
    result = execute_run(spec)
    part = f"{result_file}.part"
    with open(part, "wb") as fh:
        pickle.dump(result, fh, protocol=pickle.HIGHEST_PROTOCOL)
    os.replace(part, result_file)
    return 0


def _input_blob(blob: bytes) -> bytes:
    """The dask task holding one shared input file."""
    return blob


def _remote_run(package: _Package, files: Mapping[str, bytes], topic: str) -> _Outcome:
    """The dask task: materialise the inputs, run in a fresh process, return the run folder.

    ``topic`` names the scheduler event log of this run's starts: an execution that finds
    :data:`MAX_ATTEMPTS` earlier starts (their workers were lost mid-run) reports the run failed.
    """
    worker, local_dir = _worker_context()
    try:
        losses = _attempts_started(topic)
        from distributed import get_worker
        get_worker().log_event(topic, {"worker": worker, "attempt": losses + 1})
    except (ImportError, ValueError, OSError, TimeoutError, RuntimeError) as exc:
        # without the count, the scheduler's own limit (distributed.scheduler.allowed-failures) applies
        log.warning("run %s: cannot count its earlier attempts on the scheduler: %s", package.name, exc)
        losses = 0
    attempt = losses + 1
    if attempt > MAX_ATTEMPTS:
        log.warning("run %s: its worker was lost %d times; not trying again", package.name, losses)
        return _Outcome(RunResult(package.name, False, None, _lost_message(losses, None), 0.0),
                        None, "", "", worker, attempt)
    if attempt > 1:
        log.warning("run %s: attempt %d after a lost worker", package.name, attempt)
    tmp = Path(tempfile.mkdtemp(prefix=f"mixed-platoon-{package.name}-", dir=local_dir)).resolve()
    try:
        stage, out = tmp / "in", tmp / "out"
        _materialise(files, stage)
        spec = package.spec
        config = spec.config.replace(scenario=str(stage / package.scenario_rel),
                                     demand=str(stage / package.demand_rel))
        # the submitter records its inputs against its own tree root (_write_run_folder)
        local = dataclasses.replace(spec, config=config, out_dir=str(out), overwrite=False, tree_root=None)
        result = _run_in_subprocess(local, tmp)
        archive = _pack_folder(Path(result.folder)) if result.ok and result.folder else None
        return _Outcome(result, archive, str(stage), str(out), worker, attempt)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _lost_message(losses: int, last_worker: str | None) -> str:
    where = f", last on {last_worker}" if last_worker else ""
    return (f"the dask worker running it was lost {losses} time{'s' if losses != 1 else ''} "
            f"(retried once{where}); see the worker logs")


# --- submitter side: results -----------------------------------------------------------------

def _to_submitter(obj: Any, outcome: _Outcome, origin_root: str, out_dir: Path) -> Any:
    """``obj`` (a string, or lists and dicts of them) with the worker's folders named as this machine's.

    What is left of path translation now that a run folder records its own files relative to itself: the
    worker ran on its own copies of the inputs, in a stage of its scratch folder, so ``metrics.json``
    names the scenario, demand and additional files there (``scenario``, ``demand``, ``sumo_command``);
    they become the submitter's originals below ``origin_root``. A failed run's error message may also
    name the worker's output folder, which becomes ``out_dir``. SUMO's own files (XML headers,
    ``sumo.log``) keep the paths SUMO was started with, as a local run's keep its staging folder.
    """
    pairs = [(root if root.endswith(os.sep) else root + os.sep, new if new.endswith(os.sep) else new + os.sep)
             for root, new in ((outcome.stage_root, origin_root), (outcome.out_root, str(out_dir))) if root]

    def walk(v: Any) -> Any:
        if isinstance(v, str):
            for old, new in pairs:
                v = v.replace(old, new)
            return v
        if isinstance(v, list):
            return [walk(x) for x in v]
        if isinstance(v, dict):
            return {k: walk(x) for k, x in v.items()}
        return v
    return walk(obj)


def _write_run_folder(spec: RunSpec, outcome: _Outcome, origin_root: str) -> Path:
    """Unpack a worker's run folder into ``spec.out_dir`` atomically. ``metrics.json`` names this
    machine's inputs, recorded as a local run records them (``spec.tree_root``); ``config.json`` is the
    submitter's own configuration; ``command.txt`` is written from both."""
    name = run_name(spec.config)
    out_dir = Path(spec.out_dir).expanduser().resolve()
    final = out_dir / name
    tree_root = _tree_root(spec)
    own_config = record_paths(_clean_nan(spec.config.to_dict()), final, tree_root=tree_root)
    try:
        work = partial_sibling(final)
    except OSError as exc:
        raise OutputError(f"{out_dir}: cannot create the run folder ({exc.strerror or exc})") from None
    try:
        metrics = None
        with tarfile.open(fileobj=io.BytesIO(outcome.archive or b""), mode="r:gz") as tar:
            for member in tar.getmembers():
                if not member.isfile():
                    continue
                target = _safe_target(work, member.name)
                fh = tar.extractfile(member)
                data = fh.read() if fh is not None else b""
                target.parent.mkdir(parents=True, exist_ok=True)
                if target.parent == work and target.name == "metrics.json":
                    metrics = json.loads(data)
                elif target.parent != work or target.name not in ("config.json", "command.txt"):
                    target.write_bytes(data)
        if not isinstance(metrics, dict):
            raise OutputError(f"{final}: the dask worker sent the run folder back without metrics.json")
        metrics = record_metrics(_to_submitter(metrics, outcome, origin_root, out_dir), final,
                                 tree_root=tree_root)
        metrics["config"] = own_config
        _write_json(work / "metrics.json", metrics)
        _write_json(work / "config.json", own_config)
        write_command_txt(work / "command.txt", metrics.get("command", spec.command),
                          metrics.get("sumo_command", []))
        _finalize(work, final, spec.overwrite)
    except (OSError, ValueError, tarfile.TarError, EOFError, zlib.error) as exc:
        shutil.rmtree(work, ignore_errors=True)
        raise OutputError(f"{final}: cannot write the run folder sent back by the dask worker "
                          f"({type(exc).__name__}: {exc})".splitlines()[0]) from None
    except BaseException:
        shutil.rmtree(work, ignore_errors=True)
        raise
    return final


# --- the executor ----------------------------------------------------------------------------

def _failed(name: str, error: str, wall: float = 0.0) -> RunResult:
    return RunResult(name, False, None, error.splitlines()[0] if error else "failed", wall)


class DaskRunExecutor(cf.Executor):
    """Runs ``execute_run(spec)`` tasks on a dask cluster; results land in ``spec.out_dir`` locally.

    ``submit`` returns a :class:`concurrent.futures.Future` resolving to the :class:`RunResult` of the
    run (never an exception), after the run folder has been written. Use :meth:`prepare` first to refuse
    unsendable inputs before anything runs.
    """

    def __init__(self, client: Any, *, max_input_mb: float = DEFAULT_MAX_INPUT_MB,
                 close_client: bool = False) -> None:
        _distributed()
        if not (max_input_mb > 0):
            raise ConfigError(f"--max-input-mb: must be > 0, got {max_input_mb}")
        self._client = client
        self._close_client = close_client
        self._packer = _Packer(int(max_input_mb * 1e6))
        self._packages: dict[int, tuple[RunSpec, _Package]] = {}
        self._lock = threading.Lock()
        self._pending: dict[str, tuple[Any, cf.Future]] = {}
        self._futures: set[cf.Future] = set()
        self._inputs: dict[str, Any] = {}
        self._shutdown = False

    @classmethod
    def connect(cls, address: str, *, max_input_mb: float = DEFAULT_MAX_INPUT_MB,
                timeout_s: float = 15.0) -> "DaskRunExecutor":
        """An executor owning a new client to the scheduler at ``address`` (closed on shutdown)."""
        client = connect(address, timeout_s=timeout_s)
        try:
            ex = cls(client, max_input_mb=max_input_mb, close_client=True)
        except ControllerError:
            client.close()
            raise
        ex.check_workers()
        return ex

    @property
    def client(self) -> Any:
        return self._client

    @property
    def dashboard_link(self) -> str | None:
        return dashboard_link(self._client)

    def check_workers(self) -> None:
        """Warn when no worker is connected yet (the runs then wait for workers)."""
        try:
            n = len(self._client.scheduler_info().get("workers", {}))
        except (OSError, TimeoutError) as exc:
            log.warning("cannot list the dask workers: %s", exc)
            return
        if n == 0:
            log.warning("the dask scheduler has no workers yet; the runs wait until workers join")
        else:
            log.info("dask scheduler %s: %d worker(s)", self._client.scheduler.address, n)

    def prepare(self, specs: Sequence[RunSpec]) -> int:
        """Pack every run now; raises :class:`ControllerError` (one line) for inputs that cannot travel.

        Returns the total size of the input files [bytes] (each file counted once per run).
        """
        total = 0
        for spec in specs:
            total += self._package(spec).input_bytes
        return total

    def _package(self, spec: RunSpec) -> _Package:
        with self._lock:
            hit = self._packages.get(id(spec))
        if hit is not None and hit[0] is spec:
            return hit[1]
        package = self._packer.pack(spec)
        with self._lock:
            self._packages[id(spec)] = (spec, package)
        return package

    def submit(self, fn: Callable[..., Any], /, *args: Any, **kwargs: Any) -> cf.Future:
        if fn is not execute_run or kwargs or len(args) != 1 or not isinstance(args[0], RunSpec):
            raise TypeError("DaskRunExecutor runs controller.runs.runner.execute_run(spec) tasks only")
        if self._shutdown:
            raise RuntimeError("cannot submit runs after shutdown")
        spec: RunSpec = args[0]
        future: cf.Future = cf.Future()
        future.set_running_or_notify_cancel()
        with self._lock:
            self._futures.add(future)
        name = run_name(spec.config)
        final = Path(spec.out_dir).expanduser().resolve() / name
        try:
            if final.exists() and not spec.overwrite:
                raise OutputError(f"{final}: the run folder already holds results (use --overwrite)")
            package = self._package(spec)
        except ControllerError as exc:
            future.set_result(_failed(name, str(exc)))
            return future
        self._send(spec, package, future, f"mixed-platoon-attempts-{uuid.uuid4().hex}", 1)
        return future

    def _send(self, spec: RunSpec, package: _Package, future: cf.Future, topic: str, sends: int) -> None:
        key = f"mixed-platoon-run-{uuid.uuid4().hex}"
        files = {rel: self._shared_input(package.digests[rel], blob) if len(blob) >= _SHARE_MIN_BYTES else blob
                 for rel, blob in package.files.items()}
        slim = dataclasses.replace(package, files={}, digests={})
        dfut = self._client.submit(_remote_run, slim, files, topic, key=key, pure=False, retries=1)
        with self._lock:
            self._pending[key] = (dfut, future)
        dfut.add_done_callback(partial(self._done, spec, package, future, topic, sends, key))

    def _shared_input(self, digest: str, blob: bytes) -> Any:
        with self._lock:
            fut = self._inputs.get(digest)
            if fut is None:
                fut = self._client.submit(_input_blob, blob, key=f"mixed-platoon-input-{digest}", pure=False)
                self._inputs[digest] = fut
        return fut

    def _done(self, spec: RunSpec, package: _Package, future: cf.Future, topic: str, sends: int, key: str,
              dfut: Any) -> None:
        """Runs in dask's callback thread: turn a finished task into a RunResult and a run folder."""
        distributed = _distributed()
        name = package.name
        result: RunResult
        try:
            status = dfut.status
            if status == "finished":
                outcome: _Outcome = dfut.result()
                res = outcome.result
                if res.ok:
                    folder = _write_run_folder(spec, outcome, package.origin_root)
                    result = RunResult(res.name, True, str(folder), None, res.wall_time_s, res.summary)
                else:
                    error = _to_submitter(res.error or "failed", outcome, package.origin_root,
                                          Path(spec.out_dir).expanduser().resolve())
                    result = RunResult(res.name, False, None, error, res.wall_time_s, res.summary)
                if outcome.attempt > 1:
                    log.warning("run %s: attempt %d on %s: %s", name, outcome.attempt, outcome.worker,
                                "ok" if result.ok else "failed")
            elif status == "error":
                exc = dfut.exception()
                if isinstance(exc, distributed.KilledWorker):
                    # the scheduler gave up (distributed.scheduler.allowed-failures): resubmit while the
                    # run has started fewer than MAX_ATTEMPTS times
                    last = getattr(exc.last_worker, "address", None)
                    try:
                        losses = _attempts_started(topic, self._client)
                    except (OSError, TimeoutError, RuntimeError) as err:
                        log.warning("run %s: cannot count its attempts: %s", name, err)
                        losses = sends
                    if losses < MAX_ATTEMPTS and sends < MAX_ATTEMPTS and not self._shutdown:
                        log.warning("run %s: its worker %s was lost; retrying once", name, last)
                        self._send(spec, package, future, topic, sends + 1)
                        return
                    result = _failed(name, _lost_message(losses, last))
                else:
                    result = _failed(name, f"dask task failed twice: {type(exc).__name__}: {exc}")
            else:
                result = _failed(name, f"dask task {status} (client, scheduler or batch stopped)")
        except ControllerError as exc:
            result = _failed(name, str(exc))
        except Exception as exc:  # never leave the batch waiting on a future  # noqa: BLE001
            log.exception("run %s: cannot collect the dask result", name)
            result = _failed(name, f"cannot collect the dask result: {type(exc).__name__}: {exc}")
        finally:
            with self._lock:
                self._pending.pop(key, None)
            dfut.release()
        try:
            future.set_result(result)
        except cf.InvalidStateError:    # cancelled: an interrupted batch stopped waiting for it
            pass

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        self._shutdown = True
        if cancel_futures:
            with self._lock:
                pending = [d for d, _ in self._pending.values()]
            for dfut in pending:
                dfut.cancel()
        if wait:
            with self._lock:
                futures = list(self._futures)
            cf.wait(futures, timeout=None if not cancel_futures else 30.0)
        with self._lock:
            inputs, self._inputs = list(self._inputs.values()), {}
        for fut in inputs:
            fut.release()
        if self._close_client:
            self._client.close()
            self._close_client = False

    def __exit__(self, exc_type: Any, exc_val: Any, exc_tb: Any) -> bool:
        self.shutdown(wait=True, cancel_futures=exc_type is not None)
        return False
