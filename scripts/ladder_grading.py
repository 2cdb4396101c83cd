"""What the ladder scripts share: `clmarl grade-ladder` called on a policies file (with a
draft of a ladder's levers) or on win rates composed from earlier gradings (`--rates`),
and its verdicts read back. The checks and their thresholds live in
`crates/core/src/arena/ladder_grade.rs` alone; these helpers only read what it says.
"""
import json
import os
import subprocess
import sys
import tempfile


def _run(args):
    out = subprocess.run(args, capture_output=True, text=True)
    if out.returncode not in (0, 1):
        sys.exit(out.stderr)
    return json.loads(out.stdout)


def grade(clmarl, policies, ladder, above=None, below=None, focus=None):
    """Play every level of `ladder` (with the drafts given) for each listed policy."""
    args = [clmarl, "grade-ladder", policies, "--ladder", ladder, "--json"]
    for flag, shares in (("--draft-above-7", above), ("--draft-below-7", below),
                         ("--draft-focus-above-7", focus)):
        if shares:
            args += [flag, shares if isinstance(shares, str) else ",".join(map(str, shares))]
    return _run(args)


def grade_rates(clmarl, policies):
    """The checks on win rates given as `grade-ladder --json` writes its policies."""
    with tempfile.NamedTemporaryFile("w", suffix=".json", delete=False) as f:
        json.dump({"policies": policies}, f)
    try:
        return _run([clmarl, "grade-ladder", f.name, "--rates", "--json"])
    finally:
        os.unlink(f.name)


def medians(graded):
    """{map: (masters' median at 7-10, its largest drop)} for maps with masters."""
    return {m["map"]: (m["median_7_to_10"], m["largest_drop"])
            for m in graded["maps"] if m["median_7_to_10"] is not None}


def failed(graded, only_map=None):
    """Failing checks, but the count of masters (no draft changes it); with `only_map`,
    that map's checks on its masters alone."""
    out = []
    for c in graded["checks"]:
        what = c["what"]
        if c["passed"] or "policies master level 7" in what:
            continue
        if only_map is None or what.startswith(only_map + ":"):
            out.append(what)
    return out
