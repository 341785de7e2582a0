"""Regenerate the analysis fixtures in tests/data/ (seeded; the CSVs are committed).

Run: .venv/bin/python tests/data/make_fixtures.py  (then Rscript tests/r/reference.R)
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
CONDITIONS = ["MC", "H", "V-T", "V-B", "HV-T", "HV-B"]
ASSISTED = CONDITIONS[1:]
HAPTIC = ["H", "HV-T", "HV-B"]


def write(name: str, header: list[str], rows: list[list[object]]) -> None:
    with (HERE / name).open("w", newline="", encoding="utf-8") as handle:
        out = csv.writer(handle, lineterminator="\n")
        out.writerow(header)
        out.writerows(rows)


def likert(rng: np.random.Generator, centre: float, spread: float = 1.3) -> int:
    return int(np.clip(np.rint(rng.normal(centre, spread)), 1, 7))


def paper_like(rng: np.random.Generator) -> list[list[object]]:
    """15 participants x 6 conditions, objective (3 trials/cell) and 7-point measures."""
    rows: list[list[object]] = []
    shift = {"MC": 0.0, "H": -1.2, "V-T": 0.5, "V-B": 0.1, "HV-T": 0.2, "HV-B": 0.1}
    for i in range(1, 16):
        p = f"P{i:02d}"
        skill = rng.normal(0, 0.6)
        for c in CONDITIONS:
            for _trial in range(3):
                rows.append([p, c, "intimate_intrusions", int(rng.poisson(0.5))])
                rows.append([p, c, "path_length_m", round(float(rng.normal(18.5, 2.0)), 2)])
                rows.append([p, c, "trial_time_s", round(float(rng.normal(50, 12) + 5 * skill), 1)])
            rows.append([p, c, "helpfulness", likert(rng, 5.2 + shift[c] + skill)])
            rows.append([p, c, "ease_of_use", likert(rng, 5.4 + shift[c] + skill)])
            # not asked in MC: stored as missing (empty), not 0
            intent = likert(rng, 5.0 + 1.5 * shift[c]) if c in ASSISTED else ""
            rows.append([p, c, "intent_understanding", intent])
            if c in HAPTIC:  # only asked in haptic conditions: no row at all elsewhere
                rows.append([p, c, "force_anticipation", likert(rng, 3.9 + (c == "HV-B"), 1.6)])
            if c in ASSISTED:
                coop = "" if (p == "P03" and c == "HV-B") else likert(rng, 4.8 + shift[c])
                rows.append([p, c, "cooperation", coop])
                rows.append([p, c, "mean_disagreement", round(float(rng.normal(0.3, 0.1)), 3)])
            rows.append([p, c, "sense_of_control", likert(rng, 6.0 + 1.2 * shift[c], 0.8)])
            rows.append([p, c, "all_equal", 4])
    # asked once per participant after the study: empty condition (the paper: M = 5.07)
    for i, v in enumerate([5, 6, 4, 7, 5, 3, 6, 5, 4, 6, 5, 7, 4, 5, 4], start=1):
        rows.append([f"P{i:02d}", "", "skill_confidence", v])
    # P16 answered only some blocks: dropped for every measure it lacks a cell in
    for c in CONDITIONS[:4]:
        rows.append(["P16", c, "helpfulness", likert(rng, 5)])
    return rows


def small_n(rng: np.random.Generator) -> list[list[object]]:
    """Small samples: the exact branch, n = 1 and 2, k = 2, a zero difference, all ties."""
    rows: list[list[object]] = []
    conds3 = ["A", "B", "C"]
    for i in range(6):  # continuous, no ties: exact p
        for j, c in enumerate(conds3):
            rows.append([f"S{i}", c, "exact_n6", round(float(rng.normal(j * 0.4, 1.0)), 4)])
    for i in range(2):
        for j, c in enumerate(conds3):
            rows.append([f"S{i}", c, "n2", round(float(rng.normal(j, 1.0)), 4)])
    for j, c in enumerate(conds3):
        rows.append(["S0", c, "n1", [3.0, 1.0, 2.0][j]])
    for i in range(8):  # two conditions only
        rows.append([f"S{i}", "A", "two_conditions", round(float(rng.normal(0, 1)), 3)])
        rows.append([f"S{i}", "B", "two_conditions", round(float(rng.normal(0.8, 1)), 3)])
    for i in range(7):  # one zero difference A-B (S0) and a tie in |d| for A-C
        a = [1.0, 2.5, 3.1, 4.7, 2.2, 3.3, 1.9][i]
        b = [1.0, 2.1, 3.9, 4.0, 2.0, 4.6, 1.2][i]
        c = [a + 0.5, a - 0.5, a + 1.1, a + 2.0, a - 0.3, a + 0.9, a + 1.4][i]
        rows += [[f"S{i}", "A", "zero_and_tie", a], [f"S{i}", "B", "zero_and_tie", b]]
        rows.append([f"S{i}", "C", "zero_and_tie", round(c, 10)])
    for i in range(5):  # every participant gives the same answer everywhere
        for c in conds3:
            rows.append([f"S{i}", c, "all_equal", 5])
    for i in range(5):  # ties within participants only
        for c, v in zip(
            conds3, [[1, 1, 2], [2, 2, 2], [3, 1, 1], [1, 2, 2], [2, 2, 3]][i], strict=True
        ):
            rows.append([f"S{i}", c, "within_ties", v])
    for i in range(6):  # A == B for everyone: that pair's p is NaN, so Bonferroni's m is 2
        a = [2.0, 3.5, 1.25, 4.0, 2.75, 3.0][i]
        c = a + [0.5, 1.5, -0.25, 2.0, 1.0, 0.75][i]
        rows += [[f"S{i}", "A", "one_pair_all_zero", a], [f"S{i}", "B", "one_pair_all_zero", a]]
        rows.append([f"S{i}", "C", "one_pair_all_zero", c])
    return rows


def large_n(rng: np.random.Generator) -> list[list[object]]:
    """n = 49 (exact branch, largest) and n = 55 (normal branch without ties)."""
    rows: list[list[object]] = []
    for name, n in (("n49", 49), ("n55", 55)):
        for i in range(n):
            for j, c in enumerate(["A", "B", "C"]):
                rows.append([f"L{i:02d}", c, name, round(float(rng.normal(0.25 * j, 1.0)), 6)])
    return rows


def r_examples() -> list[list[object]]:
    """The examples of R's documentation: friedman.test's RoundingTimes, wilcox.test's x/y."""
    rounding = [
        [5.40, 5.50, 5.55],
        [5.85, 5.70, 5.75],
        [5.20, 5.60, 5.50],
        [5.55, 5.50, 5.40],
        [5.90, 5.85, 5.70],
        [5.45, 5.55, 5.60],
        [5.40, 5.40, 5.35],
        [5.45, 5.50, 5.35],
        [5.25, 5.15, 5.00],
        [5.85, 5.80, 5.70],
        [5.25, 5.20, 5.10],
        [5.65, 5.55, 5.45],
        [5.60, 5.35, 5.45],
        [5.05, 5.00, 4.95],
        [5.50, 5.50, 5.40],
        [5.45, 5.55, 5.50],
        [5.55, 5.55, 5.35],
        [5.45, 5.50, 5.55],
        [5.50, 5.45, 5.25],
        [5.65, 5.60, 5.40],
        [5.70, 5.65, 5.55],
        [6.30, 6.30, 6.25],
    ]
    rows: list[list[object]] = []
    for i, row in enumerate(rounding, start=1):
        for c, v in zip(["Round Out", "Narrow Angle", "Wide Angle"], row, strict=True):
            rows.append([f"player{i}", c, "rounding_times", v])
    x = [1.83, 0.50, 1.62, 2.48, 1.68, 1.88, 1.55, 3.06, 1.30]
    y = [0.878, 0.647, 0.598, 2.05, 1.06, 1.29, 1.06, 3.14, 1.29]
    for i, (a, b) in enumerate(zip(x, y, strict=True), start=1):
        rows += [
            [f"patient{i}", "first", "depression", a],
            [f"patient{i}", "second", "depression", b],
        ]
    return rows


PAPER_BORDA = {  # the paper's Table II
    "helpfulness": {"HV-T": 73, "V-T": 63, "HV-B": 58, "V-B": 51, "MC": 49, "H": 21},
    "intent_understanding": {"HV-T": 63, "V-T": 58, "HV-B": 45, "V-B": 40, "H": 19},
    "cooperation": {"HV-T": 57, "V-T": 55, "V-B": 48, "HV-B": 42, "H": 23},
    "overall_preference": {"HV-T": 68, "V-T": 66, "V-B": 55, "HV-B": 54, "MC": 50, "H": 22},
}
PREFERENCE_FIRSTS = {"HV-T": 6, "V-T": 3, "HV-B": 3, "MC": 3}  # the paper's text
PREFERENCE_H_LAST = 11


def ranking_cost(r: np.ndarray, criterion: str, conds: list[str], goal: np.ndarray) -> float:
    """Distance of the rankings `r` (participants x conds) from the paper's totals."""
    k = len(conds)
    err = float(np.abs((k + 1 - r).sum(axis=0) - goal).sum())
    if criterion == "overall_preference":
        firsts = (r == 1).sum(axis=0)
        for c, want in PREFERENCE_FIRSTS.items():
            err += abs(int(firsts[conds.index(c)]) - want)
        err += abs(int((r[:, conds.index("H")] == k).sum()) - PREFERENCE_H_LAST)
    return err


def rankings_matching_paper(rng: np.random.Generator) -> list[list[object]]:
    """15 rankings per criterion whose Borda totals are the paper's (local search)."""
    rows: list[list[object]] = []
    for criterion, target in PAPER_BORDA.items():
        conds = [c for c in CONDITIONS if c in target]
        k = len(conds)
        goal = np.array([target[c] for c in conds])
        ranks = np.array([rng.permutation(k) + 1 for _ in range(15)])

        current = ranking_cost(ranks, criterion, conds, goal)
        while current > 0:  # swap two ranks of one participant; sometimes accept a worse state
            i = rng.integers(15)
            a, b = rng.choice(k, 2, replace=False)
            trial = ranks.copy()
            trial[i, [a, b]] = trial[i, [b, a]]
            c = ranking_cost(trial, criterion, conds, goal)
            if c <= current or rng.random() < 0.05:
                ranks, current = trial, c
        for i in range(15):
            for j, c in enumerate(conds):
                rows.append([f"P{i + 1:02d}", criterion, c, int(ranks[i, j])])
    return rows


def main() -> None:
    rng = np.random.default_rng(20240613)
    header = ["participant", "condition", "measure", "value"]
    write("paper_like_measures.csv", header, paper_like(rng))
    write("small_n_measures.csv", header, small_n(rng))
    write("large_n_measures.csv", header, large_n(rng))
    write("r_examples_measures.csv", header, r_examples())
    write(
        "paper_rankings.csv",
        ["participant", "criterion", "condition", "rank"],
        rankings_matching_paper(rng),
    )


if __name__ == "__main__":
    main()
