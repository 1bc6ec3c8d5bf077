"""Safety under load: a bounded sweep of MPR, demand, p, CZ length, step length, seeds and methods.

    mixed-platoon stress [--quick] [--out DIR] [--overwrite] [--jobs N] [--max-minutes M]

(or ``python scripts/stress.py`` with the same options).

Builds the four-arm intersection once per CZ length (``sumo_scenarios.build.build_scenario``, OZ
``--oz-length`` m, approach = CZ + OZ + 100 m), writes seeded flow demands
(``sumo_scenarios.demand.flow_demand``, veh/h per approach = per lane), runs every sampled combination
with the methods none / 1+n / 1+n+1 / glosa through ``controller.runs.batch.run_batch`` and writes
``stress.csv`` and ``stress.md`` (collisions, teleports, emergency braking and stops from SUMO's
statistic-output with collision checks on, safety interventions = steps where SUMO overrode one of our
speed commands, solver failures and fallbacks) into ``--out``. Each controlled run is compared with the
uncontrolled run (``none``) on the same demand and seed: the target is zero collisions, teleports and
emergency braking, and where the baseline has some, no more than the baseline.

The full grid (5 MPR x 3 demands x 3 p x 3 CZ x 2 steps x seeds x 4 methods) is too large; the sweep
samples it (:func:`sample_grid`): the defaults are p 0.9, CZ 300 m, step 0.1 s, seed 1; MPR x demand
(0/25/50/75/100 % x 300/900/1800 veh/h per lane) at the defaults, and one factor at a time around
MPR 50 %: p 0.85/0.95 and CZ 250/350 m (900 and 1800 veh/h), step 0.5 s (900, 1800), seeds 2 and 3
(900, 1800): 29 combinations x 4 methods, ordered so that a budget cut keeps the most informative
runs (saturated and medium demand first). ``--quick``: MPR 50 % at 1800 veh/h with the defaults, and
MPR 100 % at 900 veh/h with p 0.95, CZ 250 m, step 0.5 s, seed 2 (8 runs, 40 s of demand).
``--jobs`` runs go at a time (each a ``run_batch`` of one run in a fresh process); a run that would not
finish inside ``--max-minutes`` (estimated from the slowest run of its method so far) is not started:
it is listed as skipped.

Outputs: ``stress.csv``, ``stress.md``, ``runs/``, ``scenarios/`` and ``demands/`` are written into a
hidden sibling ``.OUT.partial-PID-XXXXXXXX`` and renamed to ``--out`` only when the table is written, so
a failed or interrupted sweep leaves ``--out`` as it was (the partial folder is removed). An occupied
``--out`` is refused; ``--overwrite`` replaces a previous sweep's outputs (only then, at the end), and
refuses a folder that holds anything else (nothing is touched). The run folders record the scenarios and
demands relative to themselves (``RunSpec.tree_root``), so the rename needs no rewriting.

Exit status: 0 every run completed and met the target, 1 some run failed or missed it, 2 bad options
(or the output folder cannot be written), 130 interrupted (Ctrl-C; SIGTERM: 143).
"""

from __future__ import annotations

import argparse
import csv
import json
import logging
import shutil
import signal
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from cloud_coordinator.params import Params
from controller.errors import ConfigError, ControllerError, OutputError
from controller.methods import get_method
from controller.runs.batch import check_sumo_output_path, local_executor, run_batch, stop_workers
from controller.runs.config import RunConfig
from controller.runs.runner import RunResult, RunSpec, run_name
from controller.runs.staging import partial_sibling, swap_into_place
from sumo_scenarios import ScenarioError
from sumo_scenarios.build import BuildOptions, build_scenario
from sumo_scenarios.demand import flow_demand

log = logging.getLogger("stress")

METHODS = ("none", "1+n", "1+n+1", "glosa")
#: fallback reasons that are not a failed solve (no solve was attempted)
_NO_SOLVE_REASONS = ("horizon_too_short", "horizon_too_long")

#: what a sweep writes into --out; --overwrite replaces a folder holding only these
OUTPUT_FILES = ("stress.csv", "stress.md")
OUTPUT_DIRS = ("runs", "scenarios", "demands")

COLUMNS = ("run", "method", "mpr", "veh_per_h_lane", "p", "cz_m", "step_s", "seed", "status", "vehicles",
           "completed", "collisions", "teleports", "emergency_braking", "emergency_stops", "interventions",
           "method_interventions", "plans", "solver_failures", "fallbacks", "added_vs_none", "verdict",
           "wall_s", "error")


@dataclass(frozen=True)
class Case:
    """One demand/parameter combination; every method runs on it."""

    mpr: float
    q: float
    """veh/h per approach (one lane per approach)"""
    p: float
    cz: float
    step: float
    seed: int

    @property
    def stem(self) -> str:
        return (f"cz{self.cz:g}_q{self.q:g}_mpr{round(self.mpr * 100):03d}_p{round(self.p * 100):03d}"
                f"_dt{self.step:g}_s{self.seed}").replace(".", "p")


def sample_grid(quick: bool) -> list[Case]:
    """The sampled combinations, most informative first (the budget cuts from the end)."""
    if quick:
        return [Case(0.5, 1800, 0.9, 300, 0.1, 1), Case(1.0, 900, 0.95, 250, 0.5, 2)]
    cases: list[Case] = []

    def add(c: Case) -> None:
        if c not in cases:
            cases.append(c)

    # most informative per CPU second first: the time budget cuts from the end of this list
    for q in (1800, 900):                                   # MPR 50 %, 0 %, 100 % at heavy demand
        for mpr in (0.5, 0.0, 1.0):
            add(Case(mpr, q, 0.9, 300, 0.1, 1))
    for p in (0.85, 0.95):                                  # p, saturated
        add(Case(0.5, 1800, p, 300, 0.1, 1))
    for cz in (250, 350):                                   # CZ length, saturated
        add(Case(0.5, 1800, 0.9, cz, 0.1, 1))
    for q in (1800, 900):                                   # the paper's 0.5 s step
        add(Case(0.5, q, 0.9, 300, 0.5, 1))
    for mpr in (0.0, 0.25, 0.5, 0.75, 1.0):                 # light demand, every MPR
        add(Case(mpr, 300, 0.9, 300, 0.1, 1))
    for q in (1800, 900):                                   # the remaining MPRs
        for mpr in (0.25, 0.75):
            add(Case(mpr, q, 0.9, 300, 0.1, 1))
    for p in (0.85, 0.95):                                  # p and CZ at medium demand
        add(Case(0.5, 900, p, 300, 0.1, 1))
    for cz in (250, 350):
        add(Case(0.5, 900, 0.9, cz, 0.1, 1))
    for seed in (2, 3):                                     # more seeds
        for q in (1800, 900):
            add(Case(0.5, q, 0.9, 300, 0.1, seed))
    return cases


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="stress.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="a small subset (2 combinations x 4 methods)")
    p.add_argument("--out", default="runs/stress", help="output folder (default runs/stress)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing non-empty output folder")
    p.add_argument("--jobs", type=int, default=2, help="runs in parallel (default 2)")
    p.add_argument("--max-minutes", type=float, default=None,
                   help="time budget; remaining runs are skipped (default 2 with --quick, 15 without)")
    p.add_argument("--oz-length", type=float, default=200.0, help="OZ length [m] (default 200)")
    p.add_argument("--flow-s", type=float, default=None, help="demand duration [s] (default 40 quick, 90)")
    p.add_argument("--methods", nargs="+", default=list(METHODS), help="methods (default all four)")
    p.add_argument("-v", "--verbose", action="store_true")
    return p


def _foreign_entry(out: Path) -> str | None:
    """The first entry of ``out`` that a sweep does not write (``runs/NAME`` for nested ones), else None.

    A sweep's folder holds :data:`OUTPUT_FILES` (at least one of them) and :data:`OUTPUT_DIRS`: run
    folders (with ``metrics.json``, or a runner's ``.NAME.partial-*`` leftover) in ``runs/``, built
    scenarios (with ``build.json``) in ``scenarios/``, ``*.rou.xml`` files in ``demands/``. Symlinks are
    never ours."""
    entries = sorted(out.iterdir(), key=lambda e: e.name)
    for e in entries:
        if e.is_symlink() or not ((e.name in OUTPUT_FILES and e.is_file())
                                  or (e.name in OUTPUT_DIRS and e.is_dir())):
            return e.name
    for e in entries:
        if e.name not in OUTPUT_DIRS:
            continue
        for c in sorted(e.iterdir(), key=lambda c: c.name):
            if c.is_symlink():
                return f"{e.name}/{c.name}"
            if e.name == "runs":
                ours = c.is_dir() and ((c / "metrics.json").is_file()
                                       or (c.name.startswith(".") and ".partial-" in c.name))
            elif e.name == "scenarios":
                ours = c.is_dir() and (c / "build.json").is_file()
            else:
                ours = c.is_file() and c.name.endswith(".rou.xml")
            if not ours:
                return f"{e.name}/{c.name}"
    return None


def _prepare_out(out: Path, overwrite: bool) -> bool:
    """Check that the sweep may write ``out``; nothing is changed. True when it holds a previous
    sweep's outputs (replaced at the end, with ``overwrite``)."""
    if not out.name:
        raise OutputError(f"{out}: not a usable output folder (field '--out')")
    check_sumo_output_path(out)
    if out.is_symlink() or (out.exists() and not out.is_dir()):
        raise OutputError(f"{out}: the output path exists and is not a folder (field '--out')")
    if not out.is_dir() or not any(out.iterdir()):
        return False
    if not overwrite:
        raise OutputError(f"{out}: the output folder is not empty (use --overwrite to replace a previous "
                          f"sweep, or choose another --out)")
    foreign = _foreign_entry(out)
    if foreign is not None:
        raise OutputError(f"{out}: holds {foreign!r}, which is not a stress output; not replacing it "
                          f"(choose another --out)")
    if not any((out / f).is_file() for f in OUTPUT_FILES):
        raise OutputError(f"{out}: not a stress output folder (no stress.csv or stress.md); not replacing it "
                          f"(choose another --out)")
    return True


def _make_partial(out: Path) -> Path:
    """The hidden sibling the sweep writes into (:mod:`controller.runs.staging`)."""
    try:
        return partial_sibling(out)
    except OSError as exc:
        raise OutputError(f"{out}: cannot create the output folder ({exc.strerror or exc})") from None


def _build(out: Path, cases: list[Case], oz: float, flow_s: float) -> tuple[dict[Case, Path], dict[Case, Path]]:
    """Scenario per CZ length and a demand file per case."""
    cfgs: dict[float, Path] = {}
    demands: dict[Case, Path] = {}
    (out / "demands").mkdir(parents=True, exist_ok=True)
    # the builder's own bundled demand assumes the default 500 m OZ and warns about the short one
    logging.getLogger("sumo_scenarios").setLevel(logging.ERROR)
    for case in cases:
        if case.cz not in cfgs:
            name = f"cz{case.cz:g}"
            folder = out / "scenarios" / name
            build_scenario(folder, BuildOptions(name=name, cz_length_m=case.cz, oz_length_m=oz,
                                                approach_length_m=case.cz + oz + 100.0, platoon_cycles=1,
                                                platoon_size=4, flow_end_s=60.0))
            cfgs[case.cz] = folder / f"{name}.sumocfg"
        net = cfgs[case.cz].with_suffix(".net.xml")
        demands[case] = flow_demand(net, out / "demands" / f"{case.stem}.rou.xml", veh_per_hour=case.q,
                                    mpr=case.mpr, seed=case.seed, end_s=flow_s, cz_length_m=case.cz,
                                    oz_length_m=oz)
    return {case: cfgs[case.cz] for case in cases}, demands


def _row(case: Case, method: str, result) -> dict:
    row = {"run": result.name, "method": method, "mpr": case.mpr, "veh_per_h_lane": case.q, "p": case.p,
           "cz_m": case.cz, "step_s": case.step, "seed": case.seed,
           "status": "ok" if result.ok else "FAILED", "wall_s": round(result.wall_time_s, 1),
           "error": result.error or ""}
    if not result.ok:
        return row
    m = json.loads((Path(result.folder) / "metrics.json").read_text(encoding="utf-8"))
    s, c, mm = m["safety"], m["control"], m.get("method_metrics") or {}
    reasons = mm.get("fallback_reasons") or {}
    row.update({
        "vehicles": m["vehicles"], "completed": m["completed"], "collisions": s["collisions"],
        "teleports": s["teleports"], "emergency_braking": s["emergency_braking"],
        "emergency_stops": s["emergency_stops"],
        "interventions": sum(c["overrides"].values()),
        "method_interventions": c["overrides"].get(method, 0),
        "plans": mm.get("plans", ""),
        "solver_failures": (sum(n for r, n in reasons.items() if not r.startswith(_NO_SOLVE_REASONS))
                            if "fallbacks" in mm else ""),
        "fallbacks": mm.get("fallbacks", ""),
    })
    return row


def _verdicts(rows: list[dict]) -> None:
    """Target: no collisions, teleports, emergency braking; else no more than the `none` run."""
    keys = ("collisions", "teleports", "emergency_braking")
    base = {(r["run"].split("__")[0], r["seed"]): r for r in rows
            if r["method"] == "none" and r["status"] == "ok"}
    for r in rows:
        if r["status"] != "ok":
            r["verdict"] = "failed" if r["status"] == "FAILED" else "skipped"
            continue
        b = base.get((r["run"].split("__")[0], r["seed"]))
        added = {k: r[k] - (b[k] if b else 0) for k in keys}
        r["added_vs_none"] = sum(max(0, v) for v in added.values()) if b is not None else ""
        if all(r[k] == 0 for k in keys):
            r["verdict"] = "ok"
        elif b is not None and all(v <= 0 for v in added.values()):
            r["verdict"] = "ok (baseline has some)"
        else:
            r["verdict"] = "SAFETY"


def _totals(rows: list[dict]) -> dict:
    done = [r for r in rows if r["status"] == "ok"]

    def tot(k):
        return sum(int(r[k]) for r in done if r.get(k) not in ("", None))
    return {"runs": len(rows), "completed": len(done),
            "failed": sum(r["status"] == "FAILED" for r in rows),
            "skipped": sum(r["status"] == "skipped" for r in rows),
            "collisions": tot("collisions"), "teleports": tot("teleports"),
            "emergency_braking": tot("emergency_braking"), "emergency_stops": tot("emergency_stops"),
            "interventions": tot("interventions"), "solver_failures": tot("solver_failures"),
            "fallbacks": tot("fallbacks"), "safety_misses": sum(r.get("verdict") == "SAFETY" for r in rows)}


def _markdown(rows: list[dict], totals: dict, header: str) -> str:
    cols = [c for c in COLUMNS if c not in ("error",)]
    lines = [header, "", "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        lines.append("| " + " | ".join(str(r.get(c, "")) for c in cols) + " |")
    lines += ["", "Totals: " + ", ".join(f"{k} {v}" for k, v in totals.items())]
    errors = [r for r in rows if r["status"] == "FAILED"]
    for r in errors:
        lines.append(f"FAILED {r['run']}: {r['error']}")
    return "\n".join(lines) + "\n"


class _Interrupted(KeyboardInterrupt):
    """SIGTERM, handled as Ctrl-C."""


@dataclass
class _OutState:
    """Where the sweep writes, for the clean-up and the one-line message on failure or Ctrl-C."""

    out: Path
    tmp: Path | None = None
    had_old: bool = False
    published: bool = False

    def discard(self) -> None:
        """Remove the partial folder."""
        if self.tmp is not None:
            shutil.rmtree(self.tmp, ignore_errors=True)

    def public(self, text: str) -> str:
        """``text`` with the partial folder's path shown as the output folder's."""
        return text.replace(str(self.tmp), str(self.out)) if self.tmp is not None else text

    def kept(self) -> str:
        if self.published:
            return f"{self.out} was already written"
        if self.had_old:
            return f"previous outputs in {self.out} kept"
        return "nothing written"


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    args = _parser().parse_args(argv)
    state = _OutState(Path(args.out).expanduser().resolve())
    previous_term = None
    if (threading.current_thread() is threading.main_thread()
            and signal.getsignal(signal.SIGTERM) is not signal.SIG_IGN):
        def on_term(signum, frame):
            raise _Interrupted()
        previous_term = signal.signal(signal.SIGTERM, on_term)
    try:
        return _sweep(args, argv, state)
    except KeyboardInterrupt as exc:
        state.discard()
        how = "terminated (SIGTERM)" if isinstance(exc, _Interrupted) else "interrupted"
        print(f"{how}; {state.kept()}", file=sys.stderr, flush=True)
        return 143 if isinstance(exc, _Interrupted) else 130
    finally:
        if previous_term is not None:
            signal.signal(signal.SIGTERM, previous_term)


def _sweep(args: argparse.Namespace, argv: list[str], state: _OutState) -> int:
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")

    t0 = time.monotonic()
    budget_min = args.max_minutes if args.max_minutes is not None else (2.0 if args.quick else 15.0)
    flow_s = args.flow_s if args.flow_s is not None else (40.0 if args.quick else 90.0)
    out = state.out
    try:
        if not budget_min > 0:
            raise ConfigError(f"--max-minutes: must be > 0, got {budget_min}")
        if args.jobs < 1:
            raise ConfigError(f"--jobs: must be >= 1, got {args.jobs}")
        if not flow_s > 0 or not args.oz_length > 0:
            raise ConfigError("--flow-s/--oz-length: must be > 0")
        for method in args.methods:
            get_method(method)
        state.had_old = _prepare_out(out, args.overwrite)
    except (ControllerError, ScenarioError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    try:
        state.tmp = _make_partial(out)
        work = state.tmp
        cases = sample_grid(args.quick)
        scenarios, demands = _build(work, cases, args.oz_length, flow_s)
        end_s = flow_s + 70.0
        command = [Path(sys.executable).name, "scripts/stress.py", *argv]
        jobs: list[tuple[Case, str, RunSpec]] = []
        for case in cases:
            for method in args.methods:
                config = RunConfig(scenario=str(scenarios[case]), demand=str(demands[case]), method=method,
                                   seed=case.seed, end_s=end_s, step_length_s=case.step,
                                   params=Params(p=case.p))   # the zones are the built scenario's detectors
                # scenarios and demands are in the same tree: recorded relative to the run folder
                jobs.append((case, method, RunSpec(config, str(work / "runs"), True, tuple(command), True,
                                                   tree_root=str(work))))
        deadline = t0 + 60.0 * budget_min
        results: dict[int, tuple[Case, str, RunResult]] = {}
        slowest: dict[str, float] = {}
        lock = threading.Lock()
        queue = list(range(len(jobs)))
        skipped: list[int] = []
        stop = threading.Event()
        executor = local_executor(args.jobs)

        def worker() -> None:
            while True:
                with lock:
                    if not queue or stop.is_set():
                        return
                    i = queue.pop(0)
                    case, method, spec = jobs[i]
                    estimate = slowest.get(method, max(slowest.values(), default=0.0))
                    if time.monotonic() + estimate > deadline:
                        skipped.append(i)
                        continue
                try:
                    res = run_batch([spec], executor=executor, progress=False)[0]
                except BaseException as exc:  # pool stopped (Ctrl-C: BatchInterrupted) or broken: no traceback
                    res = RunResult(run_name(spec.config), False, None,
                                    f"worker failed: {type(exc).__name__}: {exc}".splitlines()[0], 0.0)
                if stop.is_set():
                    return
                with lock:
                    slowest[method] = max(slowest.get(method, 0.0), res.wall_time_s)
                    results[i] = (case, method, res)
                print(f"[{time.monotonic() - t0:6.0f} s] {res.name}: {'ok' if res.ok else 'FAILED'} "
                      f"({res.wall_time_s:.0f} s)", file=sys.stderr, flush=True)

        try:
            threads = [threading.Thread(target=worker, daemon=True) for _ in range(args.jobs)]
            for th in threads:
                th.start()
            for th in threads:
                th.join()
        except BaseException:                       # Ctrl-C: no new runs, stop the running ones
            stop.set()
            with lock:
                queue.clear()
            stop_workers(executor)
            raise
        finally:
            executor.shutdown(wait=True, cancel_futures=True)
        rows: list[dict] = []
        for i, (case, method, spec) in enumerate(jobs):
            if i in results:
                rows.append(_row(*results[i]))
            else:
                rows.append(_row(case, method, RunResult(run_name(spec.config), False, None,
                                                         "skipped: time budget", 0.0)) | {"status": "skipped"})
        for r in rows:
            r["error"] = state.public(r["error"])
        _verdicts(rows)
        totals = _totals(rows)
        elapsed = time.monotonic() - t0
        header = (f"# Stress sweep ({'quick' if args.quick else 'full'}): {len(cases)} combinations x "
                  f"{len(args.methods)} methods, {totals['completed']} runs completed in {elapsed / 60:.1f} min "
                  f"(budget {budget_min:g} min, --jobs {args.jobs})\n\n"
                  f"Demand: Poisson flows for {flow_s:g} s on every approach (1 lane), simulation end {end_s:g} s, "
                  f"OZ {args.oz_length:g} m. interventions = steps where SUMO's checks overrode a speed command "
                  f"(BLOV and the method); solver_failures = fallbacks after a failed, infeasible or over-budget "
                  f"solve (fallbacks also count plans not attempted: horizon too short/long).")
        if skipped:
            header += (f"\n\nTime budget reached: {len(skipped)} of {len(jobs)} runs skipped "
                       f"(listed with status 'skipped').")
        with open(work / "stress.csv", "w", newline="", encoding="utf-8") as fh:
            w = csv.DictWriter(fh, fieldnames=COLUMNS, extrasaction="ignore", lineterminator="\n")
            w.writeheader()
            for r in rows:
                w.writerow(r)
        md = _markdown(rows, totals, header)
        (work / "stress.md").write_text(md, encoding="utf-8")
        ok = totals["failed"] == 0 and totals["safety_misses"] == 0
        code = 0 if ok else 1
        _prepare_out(out, args.overwrite)          # again: it may have changed meanwhile
        swap_into_place(state.tmp, out)
        state.published, state.tmp = True, None
    except (ControllerError, ScenarioError) as exc:
        state.discard()
        print(f"error: {state.public(str(exc))}; {state.kept()}", file=sys.stderr)
        return 2
    except OSError as exc:
        state.discard()
        print(f"error: {out}: cannot write the outputs ({state.public(str(exc.strerror or exc))}); "
              f"{state.kept()}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        raise                                       # main() cleans up and says so
    except BaseException:
        state.discard()
        raise
    print(md)
    return code


if __name__ == "__main__":
    sys.exit(main())
