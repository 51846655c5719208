"""The paper's claims, held against the committed figures: ``experiments/results/claims.md``.

    python experiments/claims.py [--results experiments/results]

Reads the run JSONs ``experiments/reproduce.py`` wrote and states, claim by claim, the rule it applies
(medians over seeds; a run that missed the threshold counts as never reaching it), the numbers, and
whether the claim holds here. A folder that is not there yet makes its claims "not measured".
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
from collections.abc import Callable
from pathlib import Path
from typing import Any

Runs = dict[str, list[dict[str, Any]]]


def load(folder: Path) -> Runs:
    """The folder's runs by name (a method's, or an ablation setting's)."""
    runs: Runs = {}
    for path in sorted(folder.glob("*_seed*.json")):
        record = json.loads(path.read_text())
        runs.setdefault(record["algo"], []).append(record)
    return runs


def median(runs: Runs, name: str, key: str, missing: float = math.inf) -> float:
    """Median over seeds; a seed without the value (it missed the threshold) counts as `missing`."""
    return statistics.median(missing if r[key] is None else r[key] for r in runs[name])


def steps(runs: Runs, name: str) -> float:
    return median(runs, name, "steps_to_threshold")


def wall(runs: Runs, name: str) -> float:
    return median(runs, name, "wall_s_to_threshold")


def ratio(runs: Runs) -> float:
    """ALD's env steps to the threshold over the GTrXL's (medians)."""
    return steps(runs, "ald") / steps(runs, "vmpo-gtrxl")


def first_three(runs: Runs) -> Runs:
    """Seeds 0-2 only: what a queue of the figures' three seeds would have measured."""
    return {name: [r for r in records if r["seed"] < 3] for name, records in runs.items()}


def _m(value: float) -> str:
    return "missed" if math.isinf(value) else f"{value / 1e6:.2f}M"


def _s(value: float) -> str:
    return "missed" if math.isinf(value) else f"{value:.0f} s"


METHODS = {"ald": "ALD", "vmpo-lstm": "LSTM", "vmpo-gtrxl": "GTrXL", "asymmetric": "Asymm. AC"}


def _order(runs: Runs, measure: Callable[[Runs, str], float], show: Callable[[float], str]) -> str:
    return ", ".join(
        f"{label} {show(measure(runs, name))}" for name, label in METHODS.items() if name in runs
    )


Claim = tuple[str, str, str, str, bool | None]  # claim, where, rule, numbers, holds


def claims(results: Path) -> list[Claim]:
    folders = {
        name: load(results / name)
        for name in (
            "IMaze-9-v0",
            "IMaze-9-v0-six-seeds",
            "IMaze-9-v0-processes",
            "IMaze-15-v0",
            "IMaze-15-v0-processes",
            "MetaFetch-4-v0",
        )
    }
    rows: list[Claim] = []

    def add(
        claim: str,
        where: str,
        rule: str,
        numbers: Callable[[], str],
        holds: Callable[[], bool],
        need: Runs,
        *names: str,
    ) -> None:
        """A claim is measured once every run it needs is on disk."""
        measured = all(n in need for n in names)
        rows.append((claim, where, rule, numbers() if measured else "-", holds() if measured else None))

    def recovers(runs: Runs, where: str) -> None:
        add(
            "ALD recovers the transformer's sample efficiency",
            where,
            "ALD's env steps to 0.9 <= 1.25 x GTrXL's",
            lambda: (
                f"{ratio(runs):.2f} x"
                + (f" (seeds 0-2: {ratio(first_three(runs)):.2f} x)" if len(runs["ald"]) > 3 else "")
            ),
            lambda: math.isfinite(steps(runs, "ald")) and ratio(runs) <= 1.25,
            runs,
            "ald",
            "vmpo-gtrxl",
        )

    for env, where in (
        ("IMaze-9-v0", "I-Maze 9, batched acting"),
        ("IMaze-15-v0", "I-Maze 15, batched acting"),
    ):
        runs = folders[env]
        add(
            "The transformer learns from fewer env steps than the LSTM",
            where,
            "GTrXL's env steps to 0.9 < LSTM's",
            lambda runs=runs: _order(runs, steps, _m),
            lambda runs=runs: steps(runs, "vmpo-gtrxl") < steps(runs, "vmpo-lstm"),
            runs,
            "vmpo-gtrxl",
            "vmpo-lstm",
        )
        add(
            "ALD learns from fewer env steps than the LSTM, and than Asymm. AC",
            where,
            "ALD's env steps to 0.9 < LSTM's and < Asymm. AC's",
            lambda runs=runs: _order(runs, steps, _m),
            lambda runs=runs: steps(runs, "ald") < min(steps(runs, "vmpo-lstm"), steps(runs, "asymmetric")),
            runs,
            "ald",
            "vmpo-lstm",
            "asymmetric",
        )
        recovers(runs, where)
        if env == "IMaze-9-v0":  # the same two methods again, six seeds in one queue
            recovers(folders["IMaze-9-v0-six-seeds"], "I-Maze 9, batched acting, 6 seeds (ALD and GTrXL)")
    for folder, where in (
        ("IMaze-9-v0", "I-Maze 9, batched acting"),
        ("IMaze-9-v0-processes", "I-Maze 9, 8 actor processes"),
        ("IMaze-15-v0", "I-Maze 15, batched acting"),
        ("IMaze-15-v0-processes", "I-Maze 15, 8 actor processes"),
    ):
        runs = folders[folder]
        add(
            "In wall-clock time ALD is unmatched by any other procedure",
            where,
            "ALD's wall-clock to 0.9 < every other method's that ran (at least the LSTM and the GTrXL)",
            lambda runs=runs: _order(runs, wall, _s),
            lambda runs=runs: all(
                wall(runs, "ald") < wall(runs, m) for m in METHODS if m != "ald" and m in runs
            ),
            runs,
            "ald",
            "vmpo-lstm",
            "vmpo-gtrxl",
        )
    runs = folders["IMaze-9-v0-processes"]

    def slower() -> float:
        return median(runs, "vmpo-lstm", "actor_sps") / median(runs, "vmpo-gtrxl", "actor_sps")

    def idle() -> dict[str, float]:
        return {m: median(runs, m, "learner_idle") for m in METHODS}

    add(
        "A GTrXL actor is far slower than an LSTM actor, and its learner waits for data",
        "I-Maze 9, 8 actor processes",
        "LSTM actor SPS >= 10 x GTrXL's; the GTrXL's learner idles most",
        lambda: (
            f"{slower():.1f} x; learner idle "
            + ", ".join(f"{METHODS[m]} {100 * v:.0f}%" for m, v in idle().items())
        ),
        lambda: slower() >= 10 and max(idle().items(), key=lambda item: item[1])[0] == "vmpo-gtrxl",
        runs,
        *METHODS,
    )
    runs = folders["IMaze-15-v0"]
    dprl = ("ald-dprl1", "ald-value0.1", "ald-dprl5", "ald-dprl10")  # at alpha_V 0.1: DpRL 2 is that run
    add(
        "A higher DpRL ratio gives better sample efficiency, saturating around 10",
        "I-Maze 15, batched, one distill thread",
        "env steps to 0.9 fall from DpRL 1 to 5; DpRL 10 within 10% of DpRL 5 or better",
        lambda: ", ".join(f"DpRL {d} {_m(steps(runs, n))}" for d, n in zip((1, 2, 5, 10), dprl, strict=True)),
        lambda: (
            steps(runs, "ald-dprl1") > steps(runs, "ald-value0.1") > steps(runs, "ald-dprl5")
            and steps(runs, "ald-dprl10") <= 1.1 * steps(runs, "ald-dprl5")
        ),
        runs,
        *dprl,
    )
    hogwild = ("ald-dprl5", "ald-dprl5-nd2", "ald-dprl5-nd4")
    add(
        "HOGWILD! distill workers raise the DpRL without slowing the system",
        "I-Maze 15, batched, DpRL 5",
        "N_D 2 or 4 reaches 0.9 in less wall-clock than N_D 1",
        lambda: ", ".join(
            f"N_D {n} {_s(wall(runs, name))} ({_m(steps(runs, name))})"
            for n, name in zip((1, 2, 4), hogwild, strict=True)
        ),
        lambda: min(wall(runs, "ald-dprl5-nd2"), wall(runs, "ald-dprl5-nd4")) < wall(runs, "ald-dprl5"),
        runs,
        *hogwild,
    )
    value = ("ald", "ald-value0.1", "ald-value1")  # alpha_V 0 is the preset's
    add(
        "Value distillation helps",
        "I-Maze 15, batched",
        "alpha_V 0.1 or 1 reaches 0.9 in fewer env steps than alpha_V 0",
        lambda: ", ".join(
            f"alpha_V {a} {_m(steps(runs, n))}" for a, n in zip((0, 0.1, 1), value, strict=True)
        ),
        lambda: min(steps(runs, "ald-value0.1"), steps(runs, "ald-value1")) < steps(runs, "ald"),
        runs,
        *value,
    )
    runs = folders["MetaFetch-4-v0"]

    def ret() -> dict[str, float]:
        return {m: median(runs, m, "final_return", missing=math.nan) for m in METHODS}

    add(
        "On Meta-Fetch the transformer is clearly more sample efficient than the LSTM, and ALD recovers it",
        "Meta-Fetch 4, batched, fixed budget",
        "mean return at the budget: GTrXL > LSTM, and ALD > LSTM",
        lambda: ", ".join(f"{METHODS[m]} {v:.2f}" for m, v in ret().items()),
        lambda: ret()["vmpo-gtrxl"] > ret()["vmpo-lstm"] and ret()["ald"] > ret()["vmpo-lstm"],
        runs,
        *METHODS,
    )
    return rows


def markdown(rows: list[Claim]) -> str:
    verdict = {True: "holds", False: "does not hold", None: "not measured"}
    lines = ["| claim (paper) | where | rule | here | verdict |", "|---|---|---|---|---|"]
    lines += [f"| {c} | {w} | {r} | {n} | {verdict[h]} |" for c, w, r, n, h in rows]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> str:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--results", type=Path, default=Path("experiments/results"))
    args = parser.parse_args(argv)
    table = markdown(claims(args.results))
    (args.results / "claims.md").write_text(table)
    print(table)
    return table


if __name__ == "__main__":
    main()
