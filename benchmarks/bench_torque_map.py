"""Step 2 under real mismatch: the torque map (model-free and nominal prior) beside transition
marking and the paper's method, against the verified oracle.

For each path × mismatch × seed it plans ``oracle-verified`` once (the continuous optimum on the
plant's own dynamics, its torque limits derated until its run on the plant is clean), then runs
``topto plan`` (Python API, MuJoCo closed loop by default) with each method and prints one row:
the runs made, the run that was first clean, how it ended, the worst peak |τ|/τmax of the first
run and of every run after it, the runs whose worst joint was over its limit and worse than the
run before, T of the final run and ``T_final / T_oracle-verified``. Every figure comes from the
runs' measurements. The last lines check the bar of the torque map (both priors) over every case.

    python benchmarks/bench_torque_map.py [--paths line,cosine,examples/paths/topto6_pick_place.csv]
        [--mismatches default,mild,friction,payload] [--seeds 0,1,2] [--plant mujoco]
        [--max-interactions 10] [--workers 2] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor

#: (label, learner, update, update options). ``None``: the plan's default.
METHODS = (("torque-map none", None, "torque-map", {"prior": "none"}),
           ("torque-map nominal", None, "torque-map", {"prior": "nominal"}),
           ("transition", None, "transition", {}),
           ("paper", "topto-sarsa", "paper", {}))
#: The bar for the torque map (issue 16).
BAR = {"runs": 4, "median_runs": 3, "peak_after": 1.05, "T_over_oracle": 1.01}


def _plan(path, mismatch, seed, plant, learner, update, options, cap, baselines=()) -> dict:
    from topto.app.plan import PlanConfig, plan
    from topto.core.errors import ToptoError

    fields = {"learner": learner} if learner else {}
    with tempfile.TemporaryDirectory() as out:
        try:
            result = plan(PlanConfig(path=path, plant=plant, mismatch=mismatch, seed=seed, update=update,
                                     update_options=options, max_interactions=cap, out=out,
                                     baselines=list(baselines), **fields))
            return result.summary
        except ToptoError as exc:
            with open(f"{out}/summary.json") as fh:
                summary = json.load(fh)
            summary["final"].setdefault("note", str(exc).splitlines()[0])
            return summary


def oracle_T(path, mismatch, seed, plant) -> float | None:
    """T of ``oracle-verified`` on this case (planned beside a one-run plan), or None."""
    summary = _plan(path, mismatch, seed, plant, None, "transition", {}, 1, baselines=["oracle-verified"])
    record = summary.get("baselines", {}).get("oracle-verified", {})
    return record.get("T") if record.get("executed") else None


def case(path, mismatch, seed, plant, method, cap, t_oracle) -> dict:
    label, learner, update, options = method
    t0 = time.perf_counter()
    summary = _plan(path, mismatch, seed, plant, learner, update, options, cap)
    runs = summary["interactions"]
    peaks = [max(r["max_torque_ratio"]) for r in runs]
    worse = sum(1 for a, b in zip(peaks, peaks[1:], strict=False) if b > 1.0 and b > a)
    clean = summary["final"].get("status") == "violation-free"
    # Runs until the first clean one (the bar's "runs to violation-free"); the runs after it are
    # the improvements a clean run allows, counted in ``runs``.
    first_clean = next((i + 1 for i, r in enumerate(runs) if r["violations"] == 0 and not r.get("fault")), None)
    t_final = runs[-1]["T"] if runs else None
    return {"path": os.path.basename(path), "mismatch": mismatch, "seed": seed, "update": label,
            "runs": len(runs), "to_clean": first_clean, "status": summary["final"].get("status"),
            "peak_first": peaks[0] if peaks else None,
            "peak_after": max(peaks[1:]) if len(peaks) > 1 else None, "worse_runs": worse,
            "T_first": runs[0]["T"] if runs else None, "T_final": t_final,
            "T_over_oracle": t_final / t_oracle if (clean and t_oracle and t_final) else None,
            "wall_s": time.perf_counter() - t0}


def _f(v, spec=".3f"):
    return "-" if v is None else format(v, spec)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--paths", default="line,cosine,examples/paths/topto6_pick_place.csv")
    ap.add_argument("--mismatches", default="default,mild,friction,payload")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--plant", default="mujoco")
    ap.add_argument("--max-interactions", type=int, default=10)
    ap.add_argument("--methods", default=",".join(m[0] for m in METHODS))
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", help="also write the rows to this file")
    args = ap.parse_args()
    chosen = [m for m in METHODS if m[0] in args.methods.split(",")]
    combos = [(p, m, int(s)) for p in args.paths.split(",") for m in args.mismatches.split(",")
              for s in args.seeds.split(",")]
    print(f"plant {args.plant}, cap {args.max_interactions} runs, {len(combos)} cases × {len(chosen)} methods")
    print(f"{'path':22s} {'mismatch':9s} {'seed':>4s} {'method':19s} {'runs':>4s} {'clean':>5s} {'status':16s} "
          f"{'peak 0':>7s} {'after':>7s} {'worse':>5s} {'T first':>8s} {'T final':>8s} {'T/T_ov':>7s}")
    rows = []
    with ProcessPoolExecutor(args.workers) as pool:
        oracles = dict(zip(combos, pool.map(oracle_T, *zip(*[(p, m, s, args.plant) for p, m, s in combos],
                                                             strict=True)), strict=True))
        jobs = [(c, meth, pool.submit(case, *c, args.plant, meth, args.max_interactions, oracles[c]))
                for c in combos for meth in chosen]
        for (p, m, s), meth, job in jobs:
            row = job.result()
            row["T_oracle_verified"] = oracles[(p, m, s)]
            rows.append(row)
            print(f"{row['path'][:22]:22s} {m:9s} {s:4d} {meth[0]:19s} {row['runs']:4d} "
                  f"{_f(row['to_clean'], 'd'):>5s} {row['status'] or '-':16s} "
                  f"{_f(row['peak_first']):>7s} {_f(row['peak_after']):>7s} {row['worse_runs']:5d} "
                  f"{_f(row['T_first'], '.4f'):>8s} {_f(row['T_final'], '.4f'):>8s} "
                  f"{_f(row['T_over_oracle'], '.4f'):>7s}", flush=True)
    for label in ("torque-map none", "torque-map nominal"):
        mine = [r for r in rows if r["update"] == label]
        if not mine:
            continue
        clean = [r for r in mine if r["status"] == "violation-free"]
        runs = [r["runs"] for r in mine]
        to_clean = [r["to_clean"] for r in clean]
        after = [r["peak_after"] for r in mine if r["peak_after"] is not None]
        ratio = [r["T_over_oracle"] for r in clean if r["T_over_oracle"] is not None]
        print(f"{label}: violation-free {len(clean)}/{len(mine)}; runs to violation-free max "
              f"{max(to_clean) if to_clean else '-'} median "
              f"{format(statistics.median(to_clean), 'g') if to_clean else '-'} "
              f"(bar ≤ {BAR['runs']}, median ≤ {BAR['median_runs']}), with the improvements after it max "
              f"{max(runs)} median {statistics.median(runs):g}; "
              f"worst peak after run 0 {_f(max(after) if after else None)} (bar ≤ {BAR['peak_after']}); "
              f"runs worse than the one before {sum(r['worse_runs'] for r in mine)} (bar 0); "
              f"T/T_oracle-verified max {_f(max(ratio) if ratio else None, '.4f')} median "
              f"{_f(statistics.median(ratio) if ratio else None, '.4f')} (bar ≤ {BAR['T_over_oracle']})")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"plant": args.plant, "rows": rows}, fh, indent=1)


if __name__ == "__main__":
    main()
