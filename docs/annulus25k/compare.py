"""Euler against an adaptive method in the 25,000-cell annulus runs of
docs/annulus25k/runs.csv (rows made by docs/droplet25k/collect.py).

usage: compare.py docs/annulus25k/runs.csv [METHOD]   (default adaptive-rkc1 1e-2)

With fewer than two Euler seeds, each Euler colony is placed in METHOD's
band instead (its distance from METHOD's mean in METHOD's spreads, and
from METHOD's colony of the same seed).

At the last frame, for each observable the scenario measures: each method's
mean +- sd over its seeds (n); METHOD's mean minus Euler's, in Euler's
spreads and in METHOD's, with Welch's t; and the same-seed difference
(METHOD - Euler at each seed both have: same start, same growth rates):
its mean, paired t, and the seeds where METHOD is above and below. Then the
same-seed difference at each whole t/T from 5 on, for the periphery
fractions and the radial order.
"""
import csv, math, sys
from collections import defaultdict

path = sys.argv[1]
method = sys.argv[2] if len(sys.argv) > 2 else "adaptive-rkc1 1e-2"
rows = list(csv.DictReader(open(path)))
OBS = [c for c in rows[0] if c.startswith(("periphery_fraction", "radial_order", "heterozygosity"))] + [
    "boundary_radius", "radius", "contacts", "mean_overlap", "max_overlap"]
OBS = [o for o in OBS if any(r.get(o, "") != "" for r in rows)]
last = defaultdict(dict)  # method -> seed -> row
whole = defaultdict(dict)  # (method, seed) -> t/T -> row
for r in rows:
    if r["last"] == "1":
        last[r["method"]][int(r["seed"])] = r
    t = float(r["t_over_T"])
    if abs(t - round(t)) < 1e-9:
        whole[(r["method"], int(r["seed"]))][round(t)] = r
euler = next(m for m in last if m.startswith("euler"))


def stats(xs):
    m = sum(xs) / len(xs)
    sd = math.sqrt(sum((x - m) ** 2 for x in xs) / (len(xs) - 1)) if len(xs) > 1 else float("nan")
    return m, sd


def value(r, o):
    return float(r[o]) if r is not None and r.get(o, "") != "" else None


def paired(a, b, o):
    """b - a over the seeds both have, from the rows a[s], b[s]."""
    d = [value(b[s], o) - value(a[s], o) for s in sorted(set(a) & set(b))
         if value(a[s], o) is not None and value(b[s], o) is not None]
    if len(d) < 2:
        return None
    md, sd = stats(d)
    t = md / (sd / math.sqrt(len(d))) if sd > 0 else float("nan")
    return md, t, sum(x > 0 for x in d), sum(x < 0 for x in d), len(d)


print("seeds:", {m: sorted(last[m]) for m in sorted(last)})
print("cells at the last frame:", {m: sorted({int(r["n_cells"]) for r in last[m].values()}) for m in sorted(last)})
print("t/T at the last frame:", {m: f"{min(float(r['t_over_T']) for r in last[m].values()):.3f}-"
                                    f"{max(float(r['t_over_T']) for r in last[m].values()):.3f}" for m in sorted(last)})
worst = 0.0
for o in OBS:
    ve = [v for v in (value(r, o) for r in last[euler].values()) if v is not None]
    va = [v for v in (value(r, o) for r in last.get(method, {}).values()) if v is not None]
    if len(ve) < 2 or len(va) < 2:
        continue
    (me, se), (ma, sa) = stats(ve), stats(va)
    pooled = math.sqrt(sa ** 2 / len(va) + se ** 2 / len(ve))
    if pooled == 0:
        # Every colony of both methods has the same value (a periphery
        # that is all of one population, say).
        print(f"{o:26s} {euler}: {me:.4g} ({len(ve)}) | {method}: {ma:.4g} ({len(va)}) | every colony the same")
        continue
    welch = (ma - me) / pooled
    z = (ma - me) / se if se > 0 else float("nan")
    worst = max(worst, abs(z))
    line = (f"{o:26s} {euler}: {me:.4g} ± {se:.3g} ({len(ve)}) | {method}: {ma:.4g} ± {sa:.3g} ({len(va)})"
            f" | diff {z:+.2f} Euler spreads, {(ma - me) / sa if sa > 0 else float('nan'):+.2f} its own, Welch t {welch:+.2f}")
    p = paired(last[euler], last[method], o)
    if p:
        line += f" | same seed {p[0]:+.3g}, paired t {p[1]:+.2f}, above {p[2]} below {p[3]} of {p[4]}"
    print(line)
print(f"largest |mean difference| in Euler's spreads: {worst:.2f}")

# With fewer than two Euler seeds there is no Euler spread: each Euler
# colony against METHOD's band instead (its distance from METHOD's mean, and
# from METHOD's colony of the same seed, in METHOD's spreads).
if len(last[euler]) < 2:
    print(f"\neach {euler} seed in {method}'s band (its mean ± sd over n seeds)")
    for o in OBS:
        va = [v for v in (value(r, o) for r in last.get(method, {}).values()) if v is not None]
        if len(va) < 2:
            continue
        ma, sa = stats(va)
        if sa == 0:
            sa = float("nan")
        for seed, r in sorted(last[euler].items()):
            e = value(r, o)
            if e is None:
                continue
            line = f"{o:26s} {method}: {ma:.4g} ± {sa:.3g} ({len(va)}) | {euler} seed {seed}: {e:.4g}, {(e - ma) / sa:+.2f} spreads"
            same = value(last[method].get(seed), o)
            if same is not None:
                line += f" | its {method} twin {same:.4g}: {method} - {euler} = {(same - e) / sa:+.2f} spreads"
            print(line)

print(f"\n{method} - {euler} at the same seed, by t/T (mean, paired t, seeds above / below)")
for o in [o for o in OBS if o.startswith(("periphery_fraction_A", "periphery_fraction_B", "radial_order"))]:
    line = f"{o:26s}"
    for t in range(5, 12):
        a = {s: whole[(euler, s)].get(t) for s in last[euler] if whole[(euler, s)].get(t)}
        b = {s: whole[(method, s)].get(t) for s in last.get(method, {}) if whole[(method, s)].get(t)}
        p = paired(a, b, o)
        if p:
            line += f" | {t}: {p[0]:+.3g} (t {p[1]:+.1f}, {p[2]}/{p[3]})"
    print(line)

if len(last[euler]) < 2:
    print(f"\n{method} - {euler} at the same seed, by t/T, in {method}'s spread over its seeds at that t/T")
    for o in [o for o in OBS if o.startswith(("periphery_fraction_A", "periphery_fraction_B", "radial_order"))]:
        for seed in sorted(last[euler]):
            line = f"{o:26s} seed {seed}"
            for t in range(5, 12):
                e = value(whole[(euler, seed)].get(t), o)
                twin = value(whole[(method, seed)].get(t), o)
                band = [v for v in (value(whole[(method, s)].get(t), o) for s in last.get(method, {})) if v is not None]
                if e is None or twin is None or len(band) < 2 or stats(band)[1] == 0:
                    continue
                line += f" | {t}: {(twin - e) / stats(band)[1]:+.2f}"
            print(line)
