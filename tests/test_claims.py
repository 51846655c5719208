"""experiments/claims.py: each claim's rule on hand-made runs (medians over seeds, missed seeds infinite)."""

import json
from pathlib import Path

from helpers import load_experiment


def write_runs(folder: Path, name: str, steps: list, walls: list, **extra) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    for seed, (s, w) in enumerate(zip(steps, walls, strict=True)):
        record = {"algo": name, "seed": seed, "steps_to_threshold": s, "wall_s_to_threshold": w, **extra}
        (folder / f"{name}_seed{seed}.json").write_text(json.dumps(record))


def verdicts(claims, results: Path) -> dict[tuple[str, str], bool | None]:
    return {(c, w): h for c, w, _, _, h in claims.claims(results)}


def test_claims_follow_their_rules(tmp_path):
    claims = load_experiment("claims")
    imaze15 = tmp_path / "IMaze-15-v0"
    write_runs(imaze15, "ald", [500_000, 600_000, None], [50.0, 60.0, None])  # medians 0.6M, 60 s
    write_runs(imaze15, "vmpo-gtrxl", [400_000, 400_000, 500_000], [70.0, 65.0, 90.0])
    write_runs(imaze15, "vmpo-lstm", [None, 2_000_000, 3_000_000], [None, 80.0, 100.0])
    write_runs(imaze15, "asymmetric", [900_000] * 3, [61.0] * 3)
    result = verdicts(claims, tmp_path)
    where = "I-Maze 15, batched acting"
    assert result[("The transformer learns from fewer env steps than the LSTM", where)] is True
    assert result[("ALD learns from fewer env steps than the LSTM, and than Asymm. AC", where)] is True
    assert result[("ALD recovers the transformer's sample efficiency", where)] is False  # 0.6 / 0.4 = 1.5
    assert result[("In wall-clock time ALD is unmatched by any other procedure", where)] is True  # 60 < 61
    assert result[("Value distillation helps", "I-Maze 15, batched")] is None  # no ablation runs yet
    assert result[("ALD recovers the transformer's sample efficiency", "I-Maze 9, batched acting")] is None

    write_runs(imaze15, "vmpo-gtrxl", [500_000] * 3, [59.0] * 3)  # 0.6 / 0.5 = 1.2; now faster than ALD
    result = verdicts(claims, tmp_path)
    assert result[("ALD recovers the transformer's sample efficiency", where)] is True
    assert result[("In wall-clock time ALD is unmatched by any other procedure", where)] is False

    write_runs(imaze15, "ald-value0.1", [700_000] * 3, [70.0] * 3)  # alpha_V 0 (the preset's ALD) 0.6M
    write_runs(imaze15, "ald-value1", [None] * 3, [None] * 3)
    assert verdicts(claims, tmp_path)[("Value distillation helps", "I-Maze 15, batched")] is False
    write_runs(imaze15, "ald-value1", [550_000] * 3, [55.0] * 3)
    assert verdicts(claims, tmp_path)[("Value distillation helps", "I-Maze 15, batched")] is True


def test_claims_writes_the_table(tmp_path):
    claims = load_experiment("claims")
    write_runs(tmp_path / "IMaze-9-v0", "ald", [None], [None])
    table = claims.main(["--results", str(tmp_path)])
    assert (tmp_path / "claims.md").read_text() == table
    assert table.startswith("| claim (paper) | where | rule | here | verdict |")
    assert "not measured" in table


def test_the_six_seed_queue_is_judged_on_all_six_and_shows_its_first_three(tmp_path):
    claims = load_experiment("claims")
    folder = tmp_path / "IMaze-9-v0-six-seeds"
    # seeds 0-2 alone: medians 0.40M / 0.30M = 1.33 x; all six: 0.35M / 0.30M = 1.17 x
    write_runs(folder, "ald", [400_000, 390_000, 420_000, 300_000, 310_000, 290_000], [1.0] * 6)
    write_runs(folder, "vmpo-gtrxl", [300_000] * 6, [1.0] * 6)
    rows = {w: (n, h) for c, w, _, n, h in claims.claims(tmp_path) if c.startswith("ALD recovers")}
    assert rows["I-Maze 9, batched acting, 6 seeds (ALD and GTrXL)"] == ("1.17 x (seeds 0-2: 1.33 x)", True)
    assert rows["I-Maze 9, batched acting"] == ("-", None)  # figure 4's folder is not there
