"""The 25,000-cell droplet runs of docs/droplet25k/runs.csv at their last frame.

usage: compare.py docs/droplet25k/runs.csv [FAST SLOW]   (default adaptive-rkc1 1e-2 and 1e-3)
Prints, for each observable at the last frame: every method's mean +- sd
over seeds (n); Euler's mean against FAST and SLOW in their spreads (z),
with Welch's t when Euler has two seeds or more; and SLOW - FAST at the
same seed (mean, in FAST's spreads, paired t, seeds where SLOW is above
and below FAST). Then SLOW - FAST at the same seed at each whole t/T
from 4 to 10, for six observables. Last, each Euler seed against the
adaptive runs of the same seed (same start, same growth rates).
"""
import csv, math, sys
from collections import defaultdict

path = sys.argv[1]
fast, slow = (sys.argv[2:4] if len(sys.argv) >= 4 else ["adaptive-rkc1 1e-2", "adaptive-rkc1 1e-3"])
OBS = ["correlation_length", "correlation_length_d", "heterozygosity",
       "heterozygosity_A", "heterozygosity_B", "heterozygosity_balanced",
       "nematic_order"] + [f"periphery_fraction_A{w}" for w in ["", "_w1", "_w2", "_w3", "_w10", "_w20"]] + [
       "radial_order", "radial_order_A", "radial_order_B",
       "boundary_radius", "defects_plus", "defects_minus", "contacts", "mean_overlap"]
rows = list(csv.DictReader(open(path)))
last = defaultdict(dict)  # method -> seed -> row
for r in rows:
    if r["last"] == "1":
        last[r["method"]][int(r["seed"])] = r

def stats(xs):
    m = sum(xs) / len(xs)
    sd = math.sqrt(sum((x - m) ** 2 for x in xs) / (len(xs) - 1)) if len(xs) > 1 else float("nan")
    return m, sd

methods = sorted(last)
print("seeds:", {m: sorted(last[m]) for m in methods})
print("cells at the last frame:", {m: sorted({int(r["n_cells"]) for r in last[m].values()}) for m in methods})
for o in OBS:
    vals = {m: [float(r[o]) for r in last[m].values() if r[o] != ""] for m in methods}
    line = f"{o:26s}"
    for m in methods:
        if vals[m]:
            mu, sd = stats(vals[m])
            line += f" | {m}: {mu:.4g} ± {sd:.3g} ({len(vals[m])})"
    print(line)
    eu = [m for m in methods if m.startswith("euler")]
    for e in eu:
        me, se_ = stats(vals[e]) if vals[e] else (float("nan"),) * 2
        for a in (fast, slow):
            if a in vals and len(vals[a]) > 1 and vals[e]:
                ma, sa = stats(vals[a])
                welch = ""
                if len(vals[e]) > 1:
                    t = (me - ma) / math.sqrt(sa ** 2 / len(vals[a]) + se_ ** 2 / len(vals[e]))
                    welch = f", Welch t {t:+.2f}"
                print(f"{'':26s}   {e} ({len(vals[e])}) - {a}: z {(me - ma) / sa:+.2f}{welch}")
    common = sorted(set(last.get(fast, {})) & set(last.get(slow, {})))
    d = [float(last[slow][s][o]) - float(last[fast][s][o]) for s in common
         if last[slow][s][o] != "" and last[fast][s][o] != ""]
    if len(d) > 1 and vals.get(fast):
        md, sd_d = stats(d)
        _, sf = stats(vals[fast])
        t = md / (sd_d / math.sqrt(len(d))) if sd_d > 0 else float("inf")
        up = sum(1 for x in d if x > 0)
        down = sum(1 for x in d if x < 0)
        print(f"{'':26s}   {slow} - {fast}, same seed: {md:+.4g} = {md / sf:+.2f} spreads, paired t {t:+.2f}, above in {up} of {len(d)}, below in {down}")

# The paired difference through time, at the snapshot frames (whole t/T),
# for the observables whose last-frame difference is the largest.
print(f"\n{slow} - {fast} at the same seed, by t/T (mean, paired t, seeds above / below)")
by_t = defaultdict(dict)  # (method, seed) -> t -> row
for r in rows:
    t = float(r["t_over_T"])
    if abs(t - round(t)) < 1e-9:
        by_t[(r["method"], int(r["seed"]))][round(t)] = r
for o in ["periphery_fraction_A_w1", "periphery_fraction_A", "radial_order", "radial_order_A", "defects_plus", "correlation_length_d"]:
    line = f"{o:26s}"
    for t in range(4, 11):
        d = []
        for s in sorted(set(last.get(fast, {})) & set(last.get(slow, {}))):
            a, b = by_t.get((fast, s), {}).get(t), by_t.get((slow, s), {}).get(t)
            if a and b and a[o] != "" and b[o] != "":
                d.append(float(b[o]) - float(a[o]))
        if len(d) > 1:
            md, sd_d = stats(d)
            tt = md / (sd_d / math.sqrt(len(d))) if sd_d > 0 else float("nan")
            line += f" | {t}: {md:+.3g} (t {tt:+.1f}, {sum(x > 0 for x in d)}/{sum(x < 0 for x in d)})"
    print(line)

# Euler against the adaptive runs of the same seeds. A seed fixes the
# initial droplet and the growth rates, and much of the seed-to-seed
# spread at 25,000 cells follows from them (the rim fraction of seed 4 is
# 0.000, 0.011 and 0.009 at the three tolerances), so a few Euler seeds are
# compared with the adaptive runs at those seeds: each Euler seed minus the
# mean of its seed's adaptive runs. The scale of one such difference is
# estimated from the same-seed differences between two tolerances (FAST and
# SLOW), whose runs also part chaotically from the same start.
eu = [m for m in methods if m.startswith("euler")]
adaptive = [m for m in methods if not m.startswith("euler")]
for e in eu:
    seeds = sorted(last[e])
    print(f"\n{e} against the adaptive runs of its seeds {seeds} (each seed: Euler - mean of {', '.join(adaptive)})")
    for o in OBS:
        val = lambda m, s: float(last[m][s][o]) if s in last[m] and last[m][s][o] != "" else None
        per = []
        for s in seeds:
            same = [v for v in (val(a, s) for a in adaptive) if v is not None]
            if val(e, s) is not None and same:
                per.append(val(e, s) - sum(same) / len(same))
        pair = [val(slow, s) - val(fast, s) for s in set(last.get(fast, {})) & set(last.get(slow, {}))
                if val(slow, s) is not None and val(fast, s) is not None]
        spread = [v for v in (val(fast, s) for s in last.get(fast, {})) if v is not None]
        if len(per) < 1 or len(pair) < 2 or len(spread) < 2:
            continue
        md = sum(per) / len(per)
        _, sd_pair = stats(pair)
        _, sf = stats(spread)
        t = md / (sd_pair / math.sqrt(len(per))) if sd_pair > 0 else float("nan")
        print(f"{o:26s} {', '.join(f'{x:+.3g}' for x in per):24s} mean {md:+.3g} = {md / sf:+.2f} spreads of {fast}, {t:+.2f} same-seed scatters / sqrt({len(per)})")
