"""Fit the smooth HBEFA4 fuel model of the OCP (``fuel_model = "hbefa4"``) to SUMO's own map.

Runs SUMO's ``emissionsMap`` (shipped with eclipse-sumo) for one emission class on a grid of speed
and acceleration (slope 0), then fits, by least squares,

    rate [mg/s] = c0 + c1 v + c3 v^3 + a (g0 + g1 v + g2 v^2)    where the map is > 0 (v > 0),
    the map is 0 below a_cut(v) = -(k0 + k1 v)                     (fuel cut-off, coasting),

and prints the coefficients as a ``cloud_coordinator.models.Hbefa4FuelFit`` and the fit's largest
errors. The defaults reproduce ``cloud_coordinator.models.HBEFA4_PC_PETROL_EURO4`` (SUMO 1.28's
default passenger car).

    python scripts/fit_hbefa_fuel.py [--emission-class HBEFA4/PC_petrol_Euro-4]
"""

from __future__ import annotations

import argparse
import logging
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

log = logging.getLogger("fit_hbefa_fuel")


def emissions_map(emission_class: str, v_max: float = 25.0, v_step: float = 0.5,
                  a_min: float = -1.0, a_max: float = 3.0, a_step: float = 0.01) -> np.ndarray:
    """SUMO's fuel map as rows (v [m/s], a [m/s^2], fuel [mg/s]); raises RuntimeError if the
    tool fails (e.g. an unknown emission class)."""
    from sumo import SUMO_HOME  # eclipse-sumo's bin/ holds emissionsMap
    tool = Path(SUMO_HOME) / "bin" / "emissionsMap"
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "map.csv"
        cmd = [str(tool), "-e", emission_class, "--v-min", "0", "--v-max", str(v_max),
               "--v-step", str(v_step), "--a-min", str(a_min), "--a-max", str(a_max),
               "--a-step", str(a_step), "--s-min", "0", "--s-max", "0", "--s-step", "1",
               "-o", str(out)]
        done = subprocess.run(cmd, capture_output=True, text=True)
        if done.returncode != 0 or not out.exists():
            raise RuntimeError(f"emissionsMap -e {emission_class}: "
                               f"{(done.stderr or done.stdout).strip().splitlines()[-1:]}")
        rows = [line.strip().split(";") for line in out.read_text().splitlines() if line.strip()]
    return np.array([[float(r[0]), float(r[1]), float(r[4])] for r in rows if r[3] == "fuel"])


def fit(table: np.ndarray) -> dict[str, float]:
    """Least-squares coefficients of the model in the module docstring (mg/s; m/s; m/s^2)."""
    v, a, f = table.T
    on = (f > 0) & (v > 0)
    X = np.column_stack([np.ones(on.sum()), v[on], v[on] ** 3, a[on], a[on] * v[on],
                         a[on] * v[on] ** 2])
    c = np.linalg.lstsq(X, f[on], rcond=None)[0]
    speeds = np.unique(v[v >= 2.0])
    cut = []
    for s in speeds:
        m = np.isclose(v, s)
        off, on_a = a[m][f[m] == 0], a[m][f[m] > 0]
        cut.append(0.5 * (off.max() + on_a[on_a > off.max()].min()))
    k1, k0 = np.polyfit(speeds, -np.array(cut), 1)
    return {"c0_mgps": c[0], "c1_mg_per_m": c[1], "c3_mg_s2_per_m3": c[2], "g0_mg_per_m": c[3],
            "g1_mg_per_m2_s": c[4], "g2_mg_s_per_m3": c[5], "cut_k0_mps2": k0,
            "cut_k1_per_s": k1}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--emission-class", default="HBEFA4/PC_petrol_Euro-4")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    try:
        table = emissions_map(args.emission_class)
    except (RuntimeError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    coef = fit(table)
    from cloud_coordinator.models import Hbefa4FuelFit, hbefa4_fuel_rate_mgps
    model = Hbefa4FuelFit(emission_class=args.emission_class,
                          **{k: float(f"{val:.6g}") for k, val in coef.items()})
    v, a, f = table.T
    pred = hbefa4_fuel_rate_mgps(v, a, model)
    moving = v >= 2.0
    err = np.abs(pred - f)[moving]
    print(model)
    print(f"v >= 2 m/s: max |error| {err.max():.1f} mg/s (cut-off misplaced on "
          f"{int(np.sum(err > 1.0))} of {err.size} grid points); "
          f"median {np.median(err):.3f} mg/s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
