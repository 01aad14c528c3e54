"""Step 2 under real mismatch: the torque map (model-free and nominal prior) beside transition marking.

For each path × mismatch × seed × update, runs ``topto plan`` (Python API, MuJoCo closed loop
by default) and prints one row: the runs made, how it ended, the worst peak |τ|/τmax of the
first run and of every run after it, the runs whose worst joint was over its limit and worse
than the run before, and T of the final run. Every figure comes from the runs' measurements.

    python benchmarks/bench_torque_map.py [--paths line,cosine] [--mismatches payload,friction,default]
        [--seeds 0] [--plant mujoco] [--max-interactions 10] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time

UPDATES = (("torque-map none", "torque-map", {"prior": "none"}),
           ("torque-map nominal", "torque-map", {"prior": "nominal"}),
           ("transition", "transition", {}))


def case(path, mismatch, seed, plant, update, options, cap) -> dict:
    from topto.app.plan import PlanConfig, plan
    from topto.core.errors import ToptoError

    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        try:
            result = plan(PlanConfig(path=path, plant=plant, mismatch=mismatch, seed=seed, update=update,
                                     update_options=options, max_interactions=cap, out=out))
            summary = result.summary
        except ToptoError as exc:
            summary = json.load(open(f"{out}/summary.json"))
            summary["final"].setdefault("note", str(exc).splitlines()[0])
        wall = time.perf_counter() - t0
    runs = summary["interactions"]
    peaks = [max(r["max_torque_ratio"]) for r in runs]
    worse = sum(1 for a, b in zip(peaks, peaks[1:], strict=False) if b > 1.0 and b > a)
    return {"path": path, "mismatch": mismatch, "seed": seed, "runs": len(runs),
            "status": summary["final"].get("status"), "peak_first": peaks[0] if peaks else None,
            "peak_after": max(peaks[1:]) if len(peaks) > 1 else None, "worse_runs": worse,
            "T_first": runs[0]["T"] if runs else None, "T_final": runs[-1]["T"] if runs else None,
            "wall_s": wall}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--paths", default="line,cosine")
    ap.add_argument("--mismatches", default="payload,friction,default")
    ap.add_argument("--seeds", default="0")
    ap.add_argument("--plant", default="mujoco")
    ap.add_argument("--max-interactions", type=int, default=10)
    ap.add_argument("--updates", default=",".join(label for label, _, _ in UPDATES))
    ap.add_argument("--json", help="also write the rows to this file")
    args = ap.parse_args()
    chosen = [u for u in UPDATES if u[0] in args.updates.split(",")]
    rows = []
    header = (f"{'path':7s} {'mismatch':9s} {'seed':>4s} {'update':19s} {'runs':>4s} {'status':16s} "
              f"{'peak run 0':>10s} {'peak after':>10s} {'worse':>5s} {'T first':>8s} {'T final':>8s}")
    print(header)
    for path in args.paths.split(","):
        for mismatch in args.mismatches.split(","):
            for seed in (int(s) for s in args.seeds.split(",")):
                for label, update, options in chosen:
                    row = case(path, mismatch, seed, args.plant, update, options, args.max_interactions)
                    row["update"] = label
                    rows.append(row)

                    def f(v):
                        return "-" if v is None else f"{v:.3f}"
                    print(f"{path:7s} {mismatch:9s} {seed:4d} {label:19s} {row['runs']:4d} {row['status'] or '-':16s} "
                          f"{f(row['peak_first']):>10s} {f(row['peak_after']):>10s} {row['worse_runs']:5d} "
                          f"{f(row['T_first']):>8s} {f(row['T_final']):>8s}", flush=True)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"plant": args.plant, "rows": rows}, fh, indent=1)


if __name__ == "__main__":
    main()
