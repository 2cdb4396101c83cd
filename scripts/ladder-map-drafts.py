#!/usr/bin/env python3
"""Grade every draft of one map's levels 8-10 on that map's masters, as ladder v10's
levels were set per map (docs/arena.md, "v10"):

    python3 scripts/ladder-map-drafts.py CLMARL POLICIES LADDER [--json OUT]

POLICIES lists one map's masters; LADDER gives levels 1-7. The drafts are v10's grid:
8 at 4, 5, 6 or 8%; 9 at 12-22%; 10 at 25-45% (the share of the enemy's shots landing
twice). A level's win rates depend on that level's share alone (every level plays the
same evaluation seeds, `clmarl grade-ladder`), so each share is evaluated once per level
(six `grade-ladder --draft-above-7` calls that cover every share of the grid), every
draft's win rates are composed from those, and `clmarl grade-ladder --rates` checks each
composition: the masters' median at 7-10, its largest step and the map's three checks
on its masters (falls step by step, no step over 0.4, at most 0.2 at 10) are its.
Prints one markdown row per draft and the rule's choice: the smallest largest step among
drafts failing no check, else the fewest failures, ties to the smallest largest step.
"""
import itertools
import json
import sys

from ladder_grading import failed, grade, grade_rates, medians

SHARES_8 = [4, 5, 6, 8]
SHARES_9 = [12, 14, 16, 18, 20, 22]
SHARES_10 = [25, 30, 35, 40, 45]


def covering_drafts():
    """Drafts (s8 <= s9 <= s10) that between them play every share of the grid at its level."""
    n = max(len(SHARES_8), len(SHARES_9), len(SHARES_10))
    pick = lambda xs, i: xs[min(i, len(xs) - 1)]
    return [(pick(SHARES_8, i), pick(SHARES_9, i), pick(SHARES_10, i)) for i in range(n)]


def level_rates(clmarl, policies, ladder):
    """The policies as graded (levels 1-7) and {(level, share): each policy's win rate}."""
    rates, base = {}, None
    for draft in covering_drafts():
        graded = grade(clmarl, policies, ladder, above=draft)["policies"]
        if base is None:
            base = graded
        elif [p["win_rates"][:7] for p in graded] != [p["win_rates"][:7] for p in base]:
            sys.exit("levels 1-7 read differently in two calls")
        for level, share in zip((8, 9, 10), draft):
            got = [p["win_rates"][level - 1] for p in graded]
            if rates.setdefault((level, share), got) != got:
                sys.exit(f"level {level} at {share}% read differently in two calls")
    return base, rates


def composed(base, rates, draft):
    """The policies with levels 8-10 read from the draft's shares."""
    out = []
    for i, p in enumerate(base):
        tops = [rates[(level, share)][i] for level, share in zip((8, 9, 10), draft)]
        out.append(dict(p, win_rates=p["win_rates"][:7] + tops))
    return out


def main():
    if len(sys.argv) < 4:
        sys.exit(__doc__)
    clmarl, policies, ladder = sys.argv[1:4]
    out_json = sys.argv[sys.argv.index("--json") + 1] if "--json" in sys.argv else None
    base, rates = level_rates(clmarl, policies, ladder)
    maps = {p["map"] for p in base}
    if len(maps) != 1:
        sys.exit(f"the file lists policies of {len(maps)} maps; give one map's masters")
    (the_map,) = maps
    rows = []
    for draft in itertools.product(SHARES_8, SHARES_9, SHARES_10):
        graded = grade_rates(clmarl, composed(base, rates, draft))
        if the_map not in medians(graded):
            sys.exit("no policy in the file masters level 7")
        med, largest = medians(graded)[the_map]
        fails = [f.removeprefix(the_map + ": ") for f in failed(graded, only_map=the_map)]
        rows.append({"draft": draft, "median": med, "largest_step": largest, "failed": fails})
    chosen = min(rows, key=lambda r: (len(r["failed"]), r["largest_step"]))
    seven = [p["win_rates"][6] for p in base if not p["early"] and p["win_rates"][6] >= 0.9]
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
            json.dump({"rates": {f"{l},{s}": v for (l, s), v in rates.items()},
                       "rows": rows, "chosen": chosen["draft"]}, f, indent=1)


if __name__ == "__main__":
    main()
