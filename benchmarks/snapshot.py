"""Full-precision snapshot of every shipped study's tables, to check that a refactor moves no number.

    python benchmarks/snapshot.py write DIR            # run the studies, store their tables in DIR
    python benchmarks/snapshot.py compare OLD NEW      # compare two snapshots column by column

``write`` runs, through the library, every shipped study deterministically (its nominal
scenario), the Monte Carlo studies with a few hundred runs (one with many falls; these two
also with their rows streamed to Parquet and read back), a gain sweep and a parameter sweep, and pickles each table (full float64 precision, unlike the
CSV files, which keep 10 significant digits). ``compare`` reports, per table and shared
column, whether the values are identical, else the largest relative difference; columns
only one snapshot has are listed, not compared. Exit code 0 when every shared column is
identical, 1 otherwise.
"""

from __future__ import annotations

import argparse
import sys
from importlib import resources
from pathlib import Path

import numpy as np
import pandas as pd

STUDIES = Path(str(resources.files("escooter_cli") / "studies"))


def _tables_of_simulation(res) -> dict[str, pd.DataFrame]:
    return {"summary": res.summary, "bounds": res.bounds, "warnings": res.warnings, "timeseries": res.timeseries}


def cases():
    """(name, callable returning {table name: DataFrame}) for every case of the snapshot."""
    import yaml

    from escooter_cli import load_scenario, scenario_from_dict, simulate
    from escooter_cli.montecarlo import run_montecarlo
    from escooter_cli.sweep import sweep_gains, sweep_param

    def det(stem):
        def run():
            sc = load_scenario(STUDIES / f"{stem}.yaml")
            sc = sc.model_copy(update={"uncertainty": None})
            return _tables_of_simulation(simulate(sc))
        return run

    def mc(stem, runs, update=None, streamed=False):
        def run():
            import tempfile

            data = yaml.safe_load((STUDIES / f"{stem}.yaml").read_text(encoding="utf-8"))
            if update:
                update(data)
            sc = scenario_from_dict(data, base_dir=STUDIES)
            with tempfile.TemporaryDirectory() as tmp:
                # streamed: the rows go to a Parquet dataset and are read back whole (every bit kept)
                res = run_montecarlo(sc, runs=runs, seed=11, chunk_size=97,
                                     store=Path(tmp) / "runs" if streamed else None)
                rows = res.runs.read() if streamed else res.runs
            return {"runs": rows, "mc_summary": res.summary, "sensitivity": res.sensitivity,
                    "timeseries": res.timeseries}
        return run

    def falls(data):
        # weak gains (K_p below G = 46.7 N m/rad in part) and a wide start: many runs fall
        data["uncertainty"]["parameters"]["initial.roll_deg"] = {"distribution": "uniform", "low": -60.0,
                                                                 "high": 60.0}
        data["uncertainty"]["parameters"]["controllers.*.kp"] = {"distribution": "uniform", "low": 30.0,
                                                                 "high": 120.0}
        data["analysis"] = {"settle_time": 2.0}

    def gains():
        sc = load_scenario(STUDIES / "paper.yaml")
        res = sweep_gains(sc, np.array([40.0, 150.0, 600.0]), np.array([10.0, 80.0, 200.0]))
        return {"sweep": res.table, "recommended": res.recommendation}

    def param():
        sc = load_scenario(STUDIES / "momentum_wheel.yaml")
        res = sweep_param(sc, "controllers.LEAN.actuator.torque_max", np.array([4.0, 10.0, 20.0]), runs=40)
        return {"sweep": res.table, "recommended": res.recommendation}

    out = [(f"simulate_{p.stem}", det(p.stem)) for p in sorted(STUDIES.glob("*.yaml"))]
    out += [("mc_paper", mc("paper_montecarlo", 300)), ("mc_paper_falls", mc("paper_montecarlo", 300, falls)),
            ("mc_noisy_roll", mc("noisy_roll", 60)), ("mc_momentum_wheel", mc("momentum_wheel", 60)),
            ("mc_paper_streamed", mc("paper_montecarlo", 300, streamed=True)),
            ("mc_paper_falls_streamed", mc("paper_montecarlo", 300, falls, streamed=True)),
            ("sweep_gains_paper", gains), ("sweep_param_wheel", param)]
    return out


def write(directory: Path, only: list[str] | None) -> None:
    directory.mkdir(parents=True, exist_ok=True)
    for name, run in cases():
        if only and not any(o in name for o in only):
            continue
        print(f"{name} ...", flush=True)
        for table, frame in run().items():
            frame.to_pickle(directory / f"{name}__{table}.pkl")


def _compare_column(a: pd.Series, b: pd.Series) -> str | None:
    """None when identical (NaN equal to NaN), else a description of the difference."""
    if len(a) != len(b):
        return f"{len(a)} against {len(b)} rows"
    if a.dtype.kind in "fc" or b.dtype.kind in "fc":
        try:
            x, y = a.to_numpy(dtype=float), b.to_numpy(dtype=float)
        except (TypeError, ValueError):
            x, y = None, None
        if x is not None:
            same = (x == y) | (np.isnan(x) & np.isnan(y))
            if same.all():
                return None
            bad = ~same
            with np.errstate(invalid="ignore", divide="ignore"):
                rel = np.abs(x - y) / np.maximum(np.abs(x), np.abs(y))
            worst = np.nanmax(np.where(bad, rel, np.nan)) if np.isfinite(rel[bad]).any() else np.inf
            return f"{int(bad.sum())} values differ, largest relative difference {worst:.3g}"
    na_a, na_b = a.isna().to_numpy(), b.isna().to_numpy()
    eq = [(p and q) or (not p and not q and x == y)
          for x, y, p, q in zip(a.astype(object), b.astype(object), na_a, na_b)]
    n_bad = len(eq) - sum(eq)
    return None if not n_bad else f"{n_bad} values differ"


def compare(old: Path, new: Path) -> int:
    names = sorted({p.name for p in old.glob("*.pkl")} | {p.name for p in new.glob("*.pkl")})
    differ = 0
    for name in names:
        pa, pb = old / name, new / name
        if not pa.exists() or not pb.exists():
            print(f"{name}: only in {'new' if not pa.exists() else 'old'}")
            continue
        a, b = pd.read_pickle(pa), pd.read_pickle(pb)
        shared = [c for c in a.columns if c in b.columns]
        extra = sorted(set(a.columns) ^ set(b.columns))
        lines = []
        for c in shared:
            d = _compare_column(a[c], b[c])
            if d:
                lines.append(f"  {c}: {d}")
        status = "identical" if not lines else "DIFFERENT"
        differ += bool(lines)
        print(f"{name}: {status} ({len(shared)} shared columns"
              + (f"; not in both: {', '.join(extra)}" if extra else "") + ")")
        for line in lines:
            print(line)
    print("every shared column is identical" if not differ else f"{differ} table(s) differ")
    return 0 if not differ else 1


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    w = sub.add_parser("write")
    w.add_argument("directory", type=Path)
    w.add_argument("--only", nargs="*", help="cases whose name contains one of these")
    c = sub.add_parser("compare")
    c.add_argument("old", type=Path)
    c.add_argument("new", type=Path)
    args = ap.parse_args(argv)
    if args.cmd == "write":
        write(args.directory, args.only)
        return 0
    return compare(args.old, args.new)


if __name__ == "__main__":
    sys.exit(main())
