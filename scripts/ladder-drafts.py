#!/usr/bin/env python3
"""Grade drafts of a ladder's levels 8-10 on a policies file, as v6's and v7's levels
above 7 were set (docs/arena.md, "Ladders"):

    python3 scripts/ladder-drafts.py CLMARL POLICIES LADDER DRAFT...

DRAFT is three percentages of the enemy's shots landing twice at 8, 9 and 10 (`5,12,25`),
optionally after six of the agents' at 1-6 and a colon (`50,40,30,20,10,5:5,12,25`), and
optionally followed by `@` and three percentages of in-reach focus fire at 8-10
(`5,14,25@0,10,50`, v9's second lever).
Every draft is graded on the same evaluation seeds (`clmarl grade-ladder --draft-below-7
--draft-above-7`). Prints, per draft, each map's masters' median at 7-10 with its largest
step, the checks that fail (but the count of masters, which no draft changes), and
marks the first draft with the smallest largest step among those where none fails.
"""
import sys

from ladder_grading import failed, grade, medians


def main():
    if len(sys.argv) < 5:
        sys.exit(__doc__)
    clmarl, policies, ladder, drafts = sys.argv[1], sys.argv[2], sys.argv[3], sys.argv[4:]
    rows = []
    for d in drafts:
        below, _, above = d.rpartition(":")
        above, _, focus = above.partition("@")
        graded = grade(clmarl, policies, ladder, above=above, below=below, focus=focus)
        by_map = medians(graded)
        fails = failed(graded)
        rows.append((d, by_map, not fails and bool(by_map), fails))
    largest = lambda by_map: max(step for _, step in by_map.values())
    best = min((largest(r[1]) for r in rows if r[2]), default=None)
    maps = sorted({m for r in rows for m in r[1]})
    print("| draft (1-6 : 8 / 9 / 10 @ focus, %) | " + " | ".join(maps) + " | largest step | failing checks |")
    print("|---|" + "---|" * len(maps) + "---|---|")
    marked = False
    for d, by_map, passes, fails in rows:
        cells = [" / ".join(f"{x:.2f}" for x in by_map[m][0]) + f" ({by_map[m][1]:.2f})"
                 if m in by_map else "-" for m in maps]
        step = largest(by_map) if by_map else float("nan")
        mark = ""
        if passes and not marked and step == best:
            mark, marked = " (chosen)", True
        shown = "none" + mark if passes else "; ".join(fails)
        print(f"| {d} | " + " | ".join(cells) + f" | {step:.2f} | {shown} |")


if __name__ == "__main__":
    main()
