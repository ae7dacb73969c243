"""Gather the 25,000-cell droplet runs into one CSV: for each run, the rows of
observables.csv at whole t/T (the snapshot frames) and the last row.

usage: collect.py OUT.csv RUN_DIR...   (each RUN_DIR named euler_seedS or rkc1_TOL_seedS)
"""
import csv, re, sys

out, runs = sys.argv[1], sys.argv[2:]
rows, columns = [], []
for d in runs:
    name = d.rstrip("/").split("/")[-1]
    m = re.fullmatch(r"(euler|rkc1)(?:_([0-9e.-]+))?_seed(\d+)", name)
    if not m:
        sys.exit(f"{name}: not STEPPER[_TOL]_seedS")
    stepper = {"euler": "euler 0.005", "rkc1": f"adaptive-rkc1 {m.group(2)}"}[m.group(1)]
    obs = list(csv.DictReader(open(f"{d}/observables.csv")))
    for c in obs[0].keys():
        if c not in columns:
            columns.append(c)
    for k, r in enumerate(obs):
        t = float(r["t_over_T"])
        if k == len(obs) - 1 or abs(t - round(t)) < 1e-9:
            r = {c: (f"{float(v):.7g}" if v not in ("", None) and c not in ("frame", "step") else v) for c, v in r.items()}
            rows.append({"method": stepper, "seed": m.group(3), "last": int(k == len(obs) - 1), **r})
with open(out, "w", newline="") as f:
    w = csv.DictWriter(f, ["method", "seed", "last"] + columns)
    w.writeheader()
    w.writerows(rows)
print(f"{out}: {len(rows)} rows from {len(runs)} runs")
