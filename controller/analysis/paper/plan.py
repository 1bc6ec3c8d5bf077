"""The study's plan: run sizes (:class:`ExperimentSizes`), the scenario variants and demand files, and
one :class:`Job` per simulation (:func:`plan_jobs`)."""

from __future__ import annotations

import dataclasses
import json
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from cloud_coordinator.params import TABLE1_W_GAP, Params
from controller.errors import ConfigError
from controller.runs.config import RunConfig
from controller.runs.runner import RunSpec, run_name
from sumo_scenarios import scenario_path
from sumo_scenarios.build import BuildOptions, build_scenario
from sumo_scenarios.demand import platoon_demand
from sumo_scenarios.zones import load_zones

__all__ = ["ABLATIONS", "CONTROLLED", "FAIR_FIELD", "METHODS", "PAPER_MAX_GAP_M", "PAPER_PHASE_S", "VARIANTS",
           "ExperimentSizes", "Job", "Variant", "fair_config_fields", "plan_jobs", "sizes_from_json",
           "variant_slug"]

METHODS = ("none", "1+n", "1+n+1")
CONTROLLED = ("1+n", "1+n+1")
PAPER_MAX_GAP_M = 100.0
"""``max_gap_m`` of the reproduction's runs [m]: wide, so that each generated platoon is formed whole."""

PAPER_PHASE_S = 45.0
"""The paper's arrival case [s into the bundled 70 s cycle, whose NS green starts at 0]: the lead enters
the CZ 25 s before the NS green. Derived from Table 2 (docs/paper-study.md): 1+n+1 crosses the 300 m CZ
in 24.78 s without idling, i.e. at v_low = 300 m / 25 s = 12 m/s, the lead reaching the stop line as the
green starts; read as a platoon total, none's 22.6 s of idling is ~1.9 s per vehicle (a short wait at
the end of a red), so the same case for all three methods."""


@dataclass(frozen=True)
class Variant:
    """One row of the study: a registered method and the method options that make it this row."""

    label: str
    method: str
    options: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    params: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    """Changes to the study's parameters (Table 1) for this row."""


#: the ablation rows (issue 18 item 4): each shows one effect on its own
ABLATIONS: tuple[Variant, ...] = (
    Variant("1+n (plant p)", "1+n", {"predict_with_plant_p": True}),
    Variant("1+n+1 (lead timing)", "1+n+1", {"platoon_timing": "lead"}),
    Variant("1+n+1 (w_gap 0)", "1+n+1", {}, {"w_gap": 0.0}),
    Variant("1+n+1 (tool defaults)", "1+n+1", {"oz_advice": True}, {"w_gap": 0.0}),
)
#: every row of Table 2 and of the phase sweep: the paper's three methods, then the ablations
VARIANTS: tuple[Variant, ...] = tuple(Variant(m, m) for m in METHODS) + ABLATIONS
_VARIANT_BY_LABEL = {v.label: v for v in VARIANTS}

#: the RunConfig field that drives every CAV the method does not command with BLOV, like the HDVs
FAIR_FIELD = "blov_uncommanded_cavs"


def variant_slug(label: str) -> str:
    """A folder name for a variant label: ``1+n (plant p)`` -> ``1+n_plant_p``."""
    return re.sub(r"[^A-Za-z0-9+]+", "_", label).strip("_")


def fair_config_fields() -> dict[str, Any]:
    """The RunConfig fields of a fair experiment: every vehicle the method does not command drives the
    same model (BLOV) under every method. Empty with a RunConfig that has no such field yet (then the
    study's output says it was off, read from the runs' metrics.json)."""
    names = {f.name for f in dataclasses.fields(RunConfig)}
    return {FAIR_FIELD: True} if FAIR_FIELD in names else {}


@dataclass(frozen=True)
class ExperimentSizes:
    """Run sizes of every part. ``quick`` is the short version the tests use."""

    quick: bool = False
    seeds: tuple[int, ...] = (1, 2, 3)
    mpr: float = 0.5
    platoon_spacing_s: float = 70.0
    """Departure spacing of the platoons of one run [s]: the signal cycle, so that every platoon of a
    Table 2 or sweep run meets the signal at the same phase (with ``cycles`` = 1, the default, unused)."""
    # Table 2 / Table 3 / Fig. 5 / Fig. 7 at the paper's arrival case (and Fig. 10 at CZ = 300 m)
    size: int = 12
    cycles: int = 1
    paper_phase_s: float = PAPER_PHASE_S
    # the phase sweep: the lead enters the CZ at each of these times into the 70 s cycle [s]
    sweep_phases_s: tuple[float, ...] = tuple(float(x) for x in range(0, 70, 5))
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
    parts: tuple[str, ...] = ("table2", "sweep", "fig6", "sens", "fig10")
    variants: tuple[str, ...] = tuple(v.label for v in VARIANTS)
    """Rows of Table 2 and the sweep (labels of :data:`VARIANTS`); the paper's three methods always."""

    @classmethod
    def full(cls, **changes: Any) -> "ExperimentSizes":
        return dataclasses.replace(cls(), **changes)

    @classmethod
    def quick_sizes(cls, **changes: Any) -> "ExperimentSizes":
        # the most expensive runs are the controlled ones with several platoons (Fig. 6; at a 20 s green
        # 1+n+1 cuts and re-plans most, 6 times the CPU of a 30 s green): 2 platoons, 30 and 40 s greens
        base = cls(quick=True, seeds=(1,), size=6, cycles=1, sweep_phases_s=(60.0, PAPER_PHASE_S),
                   fig6_greens_s=(30.0, 40.0), fig6_size=6, fig6_cycles=2, fig6_seeds=(1,),
                   fig6_spacing_s=30.0,
                   sens_ps=(0.85, 0.95), sens_sizes=(6,), sens_cycles=1, sens_seeds=(1,),
                   cz_lengths_m=(250.0, 300.0), cz_size=6, cz_cycles=1, cz_seed=1,
                   parts=("table2", "sweep", "fig6"))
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
        if not is_num(self.paper_phase_s) or not 0.0 <= self.paper_phase_s:
            raise bad("paper_phase_s", "must be a finite number >= 0")
        if any(not is_num(x) or x < 0 for x in seq("sweep_phases_s")):
            raise bad("sweep_phases_s", "phases must be finite numbers >= 0")
        if any(not isinstance(x, str) for x in seq("variants")):
            raise bad("variants", "must be a list of row labels")
        unknown_v = [x for x in self.variants if x not in _VARIANT_BY_LABEL]
        if unknown_v:
            raise ConfigError(f"{where('variants')}: unknown row {unknown_v[0]!r} (known: "
                              f"{', '.join(_VARIANT_BY_LABEL)})")
        if any(m not in self.variants for m in METHODS):
            raise ConfigError(f"{where('variants')}: the rows {', '.join(METHODS)} are required")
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
        unknown = set(self.parts) - set(PARTS)
        if unknown:
            raise ConfigError(f"{where('parts')}: unknown part(s) {', '.join(sorted(unknown))}")
        if "table2" not in self.parts:
            raise ConfigError(f"{where('parts')}: table2 is required (Tables 2-3, Figs. 5 and 7)")


    def variant_rows(self) -> tuple[Variant, ...]:
        """The :class:`Variant` of each row, in :data:`VARIANTS` order."""
        return tuple(v for v in VARIANTS if v.label in self.variants)

    def all_phases(self) -> tuple[float, ...]:
        """The sweep's phases and the paper's case, sorted (the paper's case is run once, as Table 2)."""
        return tuple(sorted({float(x) for x in self.sweep_phases_s} | {float(self.paper_phase_s)}))


#: the parts of the study
PARTS = ("table2", "sweep", "fig6", "sens", "fig10")

#: command-line options (:mod:`.cli`) that set a field of ExperimentSizes
_OPTIONS = {"quick": "--quick", "seeds": "--seeds", "size": "--size", "cycles": "--cycles", "parts": "--parts",
            "sweep_phases_s": "--phases", "variants": "--variants"}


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


def _method_options(method: str, size: int, budget: float, extra: Mapping[str, Any] | None = None
                    ) -> dict[str, Any]:
    if method == "none":
        return {}
    # the whole generated platoon is one platoon, as in the paper: its headways start at
    # 19-25 m but may open past the default guidance range (30 m) before it is formed; the paper
    # controls CAVs in the CZ only, so no advice in the OZ (the platoons start in it)
    return {"min_guided": size - 2, "max_guided": max(size - 2, 1), "max_gap_m": PAPER_MAX_GAP_M,
            "time_budget_s": float(budget), "oz_advice": False, **dict(extra or {})}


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
            sizes: ExperimentSizes, spacing_s: float | None = None, build_files: bool = True,
            begin_s: float = 0.0) -> str:
    out = root / "demand" / group / f"{name}.rou.xml"
    if not build_files:
        return str(out)
    cfg = Path(_net_of(scenario))
    zones = load_zones(cfg.with_name(cfg.name.replace(".net.xml", ".zones.json")))
    out.parent.mkdir(parents=True, exist_ok=True)
    platoon_demand(cfg, out, size=size, mpr=sizes.mpr, seed=seed, cycles=cycles, approaches=["N"],
                   cycle_s=spacing_s or sizes.platoon_spacing_s, lead_offset_m=zones.oz_length_m, zones=zones,
                   begin_s=float(begin_s))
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
    # the paper's Table 1, omega_3 included (the tool's default w_gap is 0: the "w_gap 0" row)
    base_params = Params(w_gap=TABLE1_W_GAP)

    fair = fair_config_fields()

    def add(group: str, key: dict, scenario: str, demand: str, method: str, seed: int, size: int,
            cycles: int, params: Params = base_params, fcd: bool = False, variant: Variant | None = None
            ) -> None:
        variant = variant or Variant(method, method)
        if variant.params:
            params = dataclasses.replace(params, **variant.params)
        config = RunConfig(scenario=scenario, demand=demand, method=method, seed=seed,
                           method_options=_method_options(method, size, budget, variant.options), fcd=fcd,
                           params=params, sumo_args=("--fcd-output.acceleration", "true") if fcd else (),
                           **fair)
        # rows of the same method (an ablation) run in a folder of their own
        out = runs / group if variant.label == method else runs / group / variant_slug(variant.label)
        # the inputs built under root are recorded relative to the run folder: root is renamed as a whole
        spec = RunSpec(config, str(out), False, tuple(command), True, tree_root=str(root))
        jobs.append(Job(group, {**key, "method": variant.label, "seed": seed, "size": size}, spec,
                        _cost(method, size, cycles)))

    # Table 2 / 3, Figs. 5 and 7 at the paper's arrival case (fcd for the first seed), and the phase
    # sweep: one platoon entering the CZ at each phase, the same demand file for every row
    phases = sizes.all_phases() if "sweep" in sizes.parts else (float(sizes.paper_phase_s),)
    for phase in phases:
        paper_case = phase == float(sizes.paper_phase_s)
        group = "table2" if paper_case else "sweep"
        for seed in sizes.seeds:
            demand = _demand(root, group, f"{group}_ph{phase:g}_n{sizes.size}_seed{seed}", "intersection",
                             sizes.size, sizes.cycles, seed, sizes, build_files=build_files, begin_s=phase)
            for variant in sizes.variant_rows():
                add(group, {"phase_s": phase}, "intersection", demand, variant.method, seed, sizes.size,
                    sizes.cycles, fcd=(paper_case and seed == sizes.seeds[0] and variant.label in METHODS),
                    variant=variant)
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
