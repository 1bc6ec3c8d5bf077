"""The study's plan: run sizes (:class:`ExperimentSizes`), the scenario variants and demand files, and
one :class:`Job` per simulation (:func:`plan_jobs`)."""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from cloud_coordinator.params import Params
from controller.errors import ConfigError
from controller.runs.config import RunConfig
from controller.runs.runner import RunSpec, run_name
from sumo_scenarios import scenario_path
from sumo_scenarios.build import BuildOptions, build_scenario
from sumo_scenarios.demand import platoon_demand
from sumo_scenarios.zones import load_zones

__all__ = ["CONTROLLED", "METHODS", "PAPER_MAX_GAP_M", "ExperimentSizes", "Job", "plan_jobs", "sizes_from_json"]

METHODS = ("none", "1+n", "1+n+1")
CONTROLLED = ("1+n", "1+n+1")
PAPER_MAX_GAP_M = 100.0
"""``max_gap_m`` of the reproduction's runs [m]: wide, so that each generated platoon is formed whole."""


@dataclass(frozen=True)
class ExperimentSizes:
    """Run sizes of every part. ``quick`` is the short version the tests use."""

    quick: bool = False
    seeds: tuple[int, ...] = (1, 2, 3)
    mpr: float = 0.5
    platoon_spacing_s: float = 91.0
    # Table 2 / Table 3 / Fig. 5 / Fig. 7 (and Fig. 10 at CZ = 300 m)
    size: int = 12
    cycles: int = 6
    # Fig. 6
    fig6_greens_s: tuple[float, ...] = (20.0, 30.0, 40.0)
    fig6_size: int = 10
    fig6_cycles: int = 6
    fig6_seeds: tuple[int, ...] = (1,)
    fig6_spacing_s: float = 45.5
    """Fig. 6 departs a platoon every 45.5 s (two per 91 s): held platoons bunch and the green, not the
    platoon size, limits how many pass."""
    # Figs. 8-9 (1+n+1 only)
    sens_ps: tuple[float, ...] = (0.85, 0.9, 0.95)
    sens_sizes: tuple[int, ...] = (6, 9, 12)
    sens_cycles: int = 3
    sens_seeds: tuple[int, ...] = (1,)
    # Fig. 10 (1+n+1 only)
    cz_lengths_m: tuple[float, ...] = (250.0, 300.0, 350.0)
    cz_size: int = 12
    cz_cycles: int = 3
    cz_seed: int = 1
    # solver: a generous wall-clock budget so that results do not depend on the machine's load
    time_budget_s: float = 300.0
    parts: tuple[str, ...] = ("table2", "fig6", "sens", "fig10")

    @classmethod
    def full(cls, **changes: Any) -> "ExperimentSizes":
        return dataclasses.replace(cls(), **changes)

    @classmethod
    def quick_sizes(cls, **changes: Any) -> "ExperimentSizes":
        base = cls(quick=True, seeds=(1, 2), size=6, cycles=2,
                   fig6_greens_s=(20.0, 30.0), fig6_size=6, fig6_cycles=4, fig6_seeds=(1,),
                   fig6_spacing_s=30.0,
                   sens_ps=(0.85, 0.95), sens_sizes=(6,), sens_cycles=1, sens_seeds=(1,),
                   cz_lengths_m=(250.0, 300.0), cz_size=6, cz_cycles=1, cz_seed=1,
                   parts=("table2", "fig6"))
        return dataclasses.replace(base, **changes)

    def validate(self, source: str | Path | None = None) -> None:
        """Check every field (type and range); a :class:`ConfigError` names the command-line option of
        the field (``--cycles``), else the field, or with ``source`` that file and its key."""

        def where(name: str) -> str:
            if source is not None:
                return f"{source}: field '{name}'"
            return _OPTIONS.get(name, name)

        def bad(name: str, what: str) -> ConfigError:
            return ConfigError(f"{where(name)}: {what}, got {getattr(self, name)!r}")

        def is_int(v: Any) -> bool:
            return isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))

        def is_num(v: Any) -> bool:
            return (isinstance(v, (int, float, np.integer, np.floating))
                    and not isinstance(v, (bool, np.bool_)) and math.isfinite(float(v)))

        def seq(name: str) -> tuple:
            v = getattr(self, name)
            if not isinstance(v, (tuple, list)) or not v:
                raise bad(name, "must be a non-empty list")
            return tuple(v)

        if not isinstance(self.quick, bool):
            raise bad("quick", "must be true or false")
        if isinstance(self.seeds, (tuple, list)) and not self.seeds:
            raise ConfigError(f"{where('seeds')}: give at least one seed")
        for name in ("seeds", "fig6_seeds", "sens_seeds"):
            if any(not is_int(s) or s < 0 for s in seq(name)):
                raise bad(name, "seeds must be integers >= 0")
        if not is_int(self.cz_seed) or self.cz_seed < 0:
            raise bad("cz_seed", "seeds must be integers >= 0")
        for name in ("size", "fig6_size", "cz_size"):
            if not is_int(getattr(self, name)) or getattr(self, name) < 3:
                raise bad(name, "a platoon needs >= 3 vehicles (an integer)")
        if any(not is_int(s) or s < 3 for s in seq("sens_sizes")):
            raise bad("sens_sizes", "platoon sizes must be integers >= 3")
        for name in ("cycles", "fig6_cycles", "sens_cycles", "cz_cycles"):
            if not is_int(getattr(self, name)) or getattr(self, name) < 1:
                raise bad(name, "the number of platoons per run must be an integer >= 1")
        if not is_num(self.mpr) or not 0.0 <= self.mpr <= 1.0:
            raise bad("mpr", "must be a number in [0, 1]")
        for name in ("platoon_spacing_s", "fig6_spacing_s", "time_budget_s"):
            if not is_num(getattr(self, name)) or getattr(self, name) <= 0:
                raise bad(name, "must be a finite number > 0")
        for name in ("fig6_greens_s", "cz_lengths_m"):
            if any(not is_num(x) or x <= 0 for x in seq(name)):
                raise bad(name, "values must be finite numbers > 0")
        if any(not is_num(x) or not 0.5 < x <= 1.0 for x in seq("sens_ps")):
            raise bad("sens_ps", "values of p must be numbers in (0.5, 1]")
        if self.cz_size < 10 and not self.quick:
            raise ConfigError(f"{where('cz_size')}: Fig. 10 needs vehicles 3, 6, 9 (size >= 10), "
                              f"got {self.cz_size!r}")
        if any(not isinstance(x, str) for x in seq("parts")):
            raise bad("parts", "must be a list of part names")
        unknown = set(self.parts) - {"table2", "fig6", "sens", "fig10"}
        if unknown:
            raise ConfigError(f"{where('parts')}: unknown part(s) {', '.join(sorted(unknown))}")
        if "table2" not in self.parts:
            raise ConfigError(f"{where('parts')}: table2 is required (Tables 2-3, Figs. 5 and 7)")


#: command-line options (:mod:`.cli`) that set a field of ExperimentSizes
_OPTIONS = {"quick": "--quick", "seeds": "--seeds", "size": "--size", "cycles": "--cycles", "parts": "--parts"}


# --------------------------------------------------------------------------------------------- jobs

@dataclass(frozen=True, eq=False)
class Job:
    """One run of the experiment: its group, its coordinates and its spec."""

    group: str
    key: Mapping[str, Any]
    spec: RunSpec
    cost: float = 1.0

    @property
    def folder(self) -> Path:
        return Path(self.spec.out_dir) / run_name(self.spec.config)


def _method_options(method: str, size: int, budget: float) -> dict[str, Any]:
    if method == "none":
        return {}
    # the whole generated platoon is one platoon, as in the paper: its headways start at
    # 19-25 m but may open past the default guidance range (30 m) before it is formed
    return {"min_guided": size - 2, "max_guided": max(size - 2, 1), "max_gap_m": PAPER_MAX_GAP_M,
            "time_budget_s": float(budget)}


def _cost(method: str, size: int, cycles: int) -> float:
    if method == "none":
        return 0.1 * cycles
    return cycles * (1.0 + 0.15 * (size - 2) ** 2)


def _scenario_variant(root: Path, label: str, build_files: bool = True, **build: Any) -> str:
    """The bundled scenario for the defaults, else a variant built into ``root/scenarios/<label>``."""
    defaults = BuildOptions()
    opts = dataclasses.replace(defaults, platoon_cycles=1, **build)
    if all(getattr(opts, k) == getattr(defaults, k) for k in build):
        return "intersection"
    out = root / "scenarios" / label
    if build_files:
        build_scenario(out, opts, overwrite=True)
    return str(out / f"{opts.name}.sumocfg")


def _net_of(scenario: str) -> Path:
    cfg = Path(scenario_path(scenario))
    return cfg.with_name(cfg.stem + ".net.xml")


def _demand(root: Path, group: str, name: str, scenario: str, size: int, cycles: int, seed: int,
            sizes: ExperimentSizes, spacing_s: float | None = None, build_files: bool = True) -> str:
    out = root / "demand" / group / f"{name}.rou.xml"
    if not build_files:
        return str(out)
    cfg = Path(_net_of(scenario))
    zones = load_zones(cfg.with_name(cfg.name.replace(".net.xml", ".zones.json")))
    out.parent.mkdir(parents=True, exist_ok=True)
    platoon_demand(cfg, out, size=size, mpr=sizes.mpr, seed=seed, cycles=cycles, approaches=["N"],
                   cycle_s=spacing_s or sizes.platoon_spacing_s, lead_offset_m=zones.oz_length_m, zones=zones)
    return str(out)


def plan_jobs(root: Path, sizes: ExperimentSizes, command: Sequence[str] = (), build_files: bool = True
              ) -> list[Job]:
    """Build the scenario variants and demand files under ``root`` and describe every run
    (``build_files=False``: only describe them, for re-analysing an existing output folder)."""
    sizes.validate()
    root = Path(root)
    jobs: list[Job] = []
    runs = root / "runs"
    budget = sizes.time_budget_s
    base_params = Params()

    def add(group: str, key: dict, scenario: str, demand: str, method: str, seed: int, size: int,
            cycles: int, params: Params = base_params, fcd: bool = False) -> None:
        config = RunConfig(scenario=scenario, demand=demand, method=method, seed=seed,
                           method_options=_method_options(method, size, budget), fcd=fcd, params=params,
                           sumo_args=("--fcd-output.acceleration", "true") if fcd else ())
        # the inputs built under root are recorded relative to the run folder: root is renamed as a whole
        spec = RunSpec(config, str(runs / group), False, tuple(command), True, tree_root=str(root))
        jobs.append(Job(group, {**key, "method": method, "seed": seed, "size": size}, spec,
                        _cost(method, size, cycles)))

    # Table 2 / 3, Figs. 5 and 7 (fcd for the first seed)
    for seed in sizes.seeds:
        demand = _demand(root, "table2", f"table2_n{sizes.size}_seed{seed}", "intersection", sizes.size,
                         sizes.cycles, seed, sizes, build_files=build_files)
        for method in METHODS:
            add("table2", {}, "intersection", demand, method, seed, sizes.size, sizes.cycles,
                fcd=(seed == sizes.seeds[0]))
    if "fig6" in sizes.parts:
        for green in sizes.fig6_greens_s:
            scen = _scenario_variant(root, f"green{green:g}", build_files, green_s=(float(green), 30.0))
            for seed in sizes.fig6_seeds:
                demand = _demand(root, f"fig6_green{green:g}", f"fig6_g{green:g}_n{sizes.fig6_size}_seed{seed}",
                                 scen, sizes.fig6_size, sizes.fig6_cycles, seed, sizes,
                                 spacing_s=sizes.fig6_spacing_s, build_files=build_files)
                for method in METHODS:
                    add(f"fig6_green{green:g}", {"green_s": float(green)}, scen, demand, method, seed,
                        sizes.fig6_size, sizes.fig6_cycles)
    if "sens" in sizes.parts:
        for n in sizes.sens_sizes:
            for seed in sizes.sens_seeds:
                demand = _demand(root, "sens", f"sens_n{n}_seed{seed}", "intersection", n, sizes.sens_cycles,
                                 seed, sizes, build_files=build_files)
                for p in sizes.sens_ps:
                    add(f"sens_p{p:g}", {"p": float(p)}, "intersection", demand, "1+n+1", seed, n,
                        sizes.sens_cycles, params=base_params.replace(p=float(p)), fcd=True)
    if "fig10" in sizes.parts:
        for cz in sizes.cz_lengths_m:
            scen = _scenario_variant(root, f"cz{cz:g}", build_files, cz_length_m=float(cz))
            demand = _demand(root, f"fig10_cz{cz:g}", f"fig10_cz{cz:g}_n{sizes.cz_size}_seed{sizes.cz_seed}",
                             scen, sizes.cz_size, sizes.cz_cycles, sizes.cz_seed, sizes, build_files=build_files)
            add(f"fig10_cz{cz:g}", {"cz_length_m": float(cz)}, scen, demand, "1+n+1", sizes.cz_seed,
                sizes.cz_size, sizes.cz_cycles, fcd=True)
    return jobs


def sizes_from_json(path: Path) -> ExperimentSizes:
    """The run sizes recorded in ``experiment.json``; a :class:`ConfigError` names the file and the key."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise ConfigError(f"{path}: not valid JSON ({exc.msg} at line {exc.lineno} column {exc.colno})") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not valid JSON (not UTF-8 text)") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read the file ({exc.strerror or exc})") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: must hold a JSON object of run sizes, got {type(data).__name__}")
    names = {f.name for f in dataclasses.fields(ExperimentSizes)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(f"{path}: field '{unknown[0]}': unknown key")
    kw = {k: (tuple(v) if isinstance(v, list) else v) for k, v in data.items()}
    sizes = ExperimentSizes(**kw)
    sizes.validate(source=path)
    return sizes
