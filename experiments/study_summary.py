"""A markdown summary of an rl-zoo3 hyperparameter study, to commit next to the entry it tuned.

    python experiments/study_summary.py logs/ald/report_CartPoleNoVel-v1_12-trials-100000-tpe-median_*.csv \
        --command "python -m sb3_ald.train --algo ald --env CartPoleNoVel-v1 -optimize ..." \
        > experiments/results/studies/ald_CartPoleNoVel-v1.md

rl-zoo3's ``-optimize`` writes the study's trials as a CSV (``study.trials_dataframe()``); this prints the
command, how many trials completed or were pruned, and every trial best first, with its sampled values.
"""

from __future__ import annotations

import argparse
import csv
from collections import Counter
from pathlib import Path


def _cell(value: str) -> str:
    try:
        number = float(value)
    except ValueError:
        return value
    if number.is_integer() and abs(number) < 1e6:
        return str(int(number))
    return f"{number:.3g}"


def summary(report: Path, command: str) -> str:
    """The study's trials as a markdown table, completed trials first, by value."""
    with report.open() as file:
        rows = list(csv.DictReader(file))
    if not rows:
        raise ValueError(f"the report {report} holds no trials (was the study stopped before its first?)")
    params = sorted(key for key in rows[0] if key.startswith("params_"))
    states = Counter(row["state"] for row in rows)
    failed = len(rows) - states["COMPLETE"] - states["PRUNED"]

    def order(row: dict[str, str]) -> tuple[int, float]:
        done = row["state"] == "COMPLETE" and row["value"] != ""
        return (0 if done else 1, -float(row["value"]) if done else 0.0)

    lines = [
        f"# Study `{report.stem}`",
        "",
        "```",
        command,
        "```",
        "",
        f"{len(rows)} trials: {states['COMPLETE']} completed, {states['PRUNED']} pruned, {failed} failed. "
        "The value is rl-zoo3's "
        "objective: the mean return of the trial's last evaluation (for a pruned trial, where it stopped).",
        "",
        "| "
        + " | ".join(["trial", "state", "value", "seconds", *(name[len("params_") :] for name in params)])
        + " |",
        "|---" * (4 + len(params)) + "|",
    ]
    for row in sorted(rows, key=order):
        seconds = row.get("duration", "")
        if seconds:  # pandas writes a timedelta: "0 days 00:01:52.123456"
            clock = seconds.split(" ")[-1].split(":")
            seconds = str(round(int(clock[0]) * 3600 + int(clock[1]) * 60 + float(clock[2])))
        cells = [row["number"], row["state"].lower(), _cell(row["value"]) if row["value"] else "", seconds]
        lines.append("| " + " | ".join(cells + [_cell(row[name]) for name in params]) + " |")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("report", type=Path, help="the study's report_*.csv that rl-zoo3 wrote")
    parser.add_argument("--command", required=True, help="the command that ran the study")
    args = parser.parse_args()
    try:
        print(summary(args.report, args.command), end="")
    except ValueError as error:
        parser.error(str(error))


if __name__ == "__main__":
    main()
