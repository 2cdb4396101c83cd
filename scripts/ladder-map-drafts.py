#!/usr/bin/env python3
"""Grade every draft of one map's levels 8-10 on that map's masters, as ladder v10's
levels were set per map (docs/arena.md, "v10"):

    python3 scripts/ladder-map-drafts.py CLMARL POLICIES LADDER [--json OUT]

POLICIES lists one map's masters; LADDER gives levels 1-7. The drafts are v10's grid:
8 at 4, 5, 6 or 8%; 9 at 12-22%; 10 at 25-45% (the share of the enemy's shots landing
twice). A level's win rates depend on that level's share alone (every level plays the
same evaluation seeds, `clmarl grade-ladder`), so each share is evaluated once per level
(six `grade-ladder --draft-above-7` calls that cover every share of the grid) and every
draft is read from those: the masters' median at 7-10, its largest step, and the map's
three checks on its masters (falls step by step, no step over 0.4, at most 0.2 at 10).
Prints one markdown row per draft and the rule's choice: the smallest largest step among
drafts failing no check, else the fewest failures, ties to the smallest largest step.
"""
import itertools
import json
import statistics
import subprocess
import sys

SHARES_8 = [4, 5, 6, 8]
SHARES_9 = [12, 14, 16, 18, 20, 22]
SHARES_10 = [25, 30, 35, 40, 45]
MAX_STEP_DROP = 0.4
MAX_TOP_WIN = 0.2


def covering_drafts():
    """Drafts (s8 <= s9 <= s10) that between them play every share of the grid at its level."""
    n = max(len(SHARES_8), len(SHARES_9), len(SHARES_10))
    pick = lambda xs, i: xs[min(i, len(xs) - 1)]
    return [(pick(SHARES_8, i), pick(SHARES_9, i), pick(SHARES_10, i)) for i in range(n)]


def grade(clmarl, policies, ladder, draft):
    args = [clmarl, "grade-ladder", policies, "--ladder", ladder, "--json",
            "--draft-above-7", ",".join(map(str, draft))]
    out = subprocess.run(args, capture_output=True, text=True)
    if out.returncode not in (0, 1):
        sys.exit(out.stderr)
    return json.loads(out.stdout)


def level_rates(clmarl, policies, ladder):
    """{(level, share): [each master's win rate]} and the masters' win rates at 7."""
    rates, seven = {}, None
    for draft in covering_drafts():
        graded = grade(clmarl, policies, ladder, draft)
        masters = [p for p in graded["policies"] if not p["early"] and p["win_rates"][6] >= 0.9]
        if not masters:
            sys.exit("no policy in the file masters level 7")
        seven = [p["win_rates"][6] for p in masters]
        for level, share in zip((8, 9, 10), draft):
            got = [p["win_rates"][level - 1] for p in masters]
            if rates.setdefault((level, share), got) != got:
                sys.exit(f"level {level} at {share}% read differently in two calls")
    return rates, seven


def read_draft(rates, seven, draft):
    med = [statistics.median(seven)] + [statistics.median(rates[(l, s)]) for l, s in zip((8, 9, 10), draft)]
    steps = [a - b for a, b in zip(med, med[1:])]
    failed = []
    if not all(b < a for a, b in zip(med, med[1:])):
        failed.append("falls step by step")
    if max(steps) > MAX_STEP_DROP + 1e-12:
        failed.append(f"no step over {MAX_STEP_DROP}")
    if med[3] > MAX_TOP_WIN + 1e-12:
        failed.append(f"at most {MAX_TOP_WIN} at 10")
    return med, max(steps), failed


def main():
    if len(sys.argv) < 4:
        sys.exit(__doc__)
    clmarl, policies, ladder = sys.argv[1:4]
    out_json = sys.argv[sys.argv.index("--json") + 1] if "--json" in sys.argv else None
    rates, seven = level_rates(clmarl, policies, ladder)
    rows = []
    for draft in itertools.product(SHARES_8, SHARES_9, SHARES_10):
        med, largest, failed = read_draft(rates, seven, draft)
        rows.append({"draft": draft, "median": med, "largest_step": largest, "failed": failed})
    chosen = min(rows, key=lambda r: (len(r["failed"]), r["largest_step"]))
    print(f"{len(seven)} masters; level 7: " + " ".join(f"{w:.2f}" for w in seven))
    print("| draft (8 / 9 / 10, %) | masters' median at 7 / 8 / 9 / 10 | largest step | failing checks |")
    print("|---|---|---|---|")
    for r in rows:
        mark = " (chosen)" if r is chosen else ""
        shown = "; ".join(r["failed"]) or "none"
        print(f"| {','.join(map(str, r['draft']))} | " + " / ".join(f"{x:.2f}" for x in r["median"])
              + f" | {r['largest_step']:.3f} | {shown}{mark} |")
    print(f"chosen: {','.join(map(str, chosen['draft']))}")
    if out_json:
        with open(out_json, "w") as f:
            json.dump({"rates": {f"{l},{s}": v for (l, s), v in rates.items()}, "seven": seven,
                       "rows": rows, "chosen": chosen["draft"]}, f, indent=1)


if __name__ == "__main__":
    main()
