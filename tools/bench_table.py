#!/usr/bin/env python3
"""Turns tools/bench.sh's JSON (out/bench/) into the Markdown tables of
BENCHMARKS.md: the roofline, then every kernel stage with its cold and warm
first-dispatch times, its rate and that rate's fraction of the ceiling
measured in the same run (roofline.json)."""
import json
import sys

d = sys.argv[1] if len(sys.argv) > 1 else "out/bench"
cold = json.load(open(f"{d}/kernels-cold.json"))
warm = json.load(open(f"{d}/kernels-warm.json"))
roof = {c["name"]: c for c in json.load(open(f"{d}/roofline.json"))["ceilings"]}


def key(s):
    return (s["name"], s.get("variant"), s["size"])


cm = {key(s): s for s in cold["stages"]}
print(f"Device: {warm['device']} ({warm['driver']}); commit {warm['git_commit']}; {warm['date']}.\n")
print("| ceiling | rate | median ms | what |")
print("|---|---:|---:|---|")
for c in roof.values():
    print(f"| {c['name']} | {c['rate']:.3f} {c['unit']} | {c['timing']['ms_median']:.2f} | {c['what']} |")
print()
print("| stage | variant | size | first dispatch ms (cold / warm) | median ms (min-max) | rate | of ceiling | max rel err vs oracle | oracle ms (1 core) | kernel / oracle speed |")
print("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|")
for s in warm["stages"]:
    c = cm.get(key(s))
    if s["name"].startswith("mlp") and s.get("gflops"):
        rate, frac = f"{s['gflops']:.1f} GFLOP/s", s["gflops"] / roof["fma"]["rate"]
        kind = "fma"
    elif s.get("gathers_per_second"):
        g = s["gathers_per_second"] / 1e9
        rate, frac, kind = f"{g:.3f} Ggather/s", g / roof["gather_ssbo"]["rate"], "gather_ssbo"
    elif s.get("gbps"):
        rate, frac, kind = f"{s['gbps']:.2f} GB/s", s["gbps"] / roof["stream"]["rate"], "stream"
    else:
        rate, frac, kind = "-", None, ""
    fr = f"{frac * 100:.0f}% {kind}" if frac is not None else "-"
    om = f"{s['oracle_ms']:.0f}" if s.get("oracle_ms") else "-"
    sp = f"{s['speedup_vs_oracle']:.1f}x" if s.get("speedup_vs_oracle") else "-"
    cf = f"{c['ms_first']:.0f}" if c else "-"
    ok = "pass" if s["pass"] else "FAIL"
    print(
        f"| {s['name']} | {s.get('variant') or '-'} | {s['size']} {s['size_unit']} | {cf} / {s['ms_first']:.0f} "
        f"| {s['ms_median']:.1f} ({s['ms_min']:.1f}-{s['ms_max']:.1f}) | {rate} | {fr} "
        f"| {s['max_rel_err']:.1e} {ok} | {om} | {sp} |"
    )
