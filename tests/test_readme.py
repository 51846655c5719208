"""The README's two commands are the contract: CI must run exactly the test command it shows. The README is
a front page; the docs pages hold the committed tables; every link of either points to an existing file."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def readme_commands() -> list[str]:
    """The README's install-and-run commands (its other shell blocks run things already installed)."""
    blocks = re.findall(r"```bash\n(.+?)\n```", (ROOT / "README.md").read_text())
    return [b for b in blocks if b.startswith("pip install")]


def test_readme_has_an_install_and_run_and_a_test_command():
    commands = readme_commands()
    assert len(commands) == 2
    assert all(c.startswith("pip install torch==2.13.0 && pip install -e ") for c in commands)
    assert "python -m sb3_ald" in commands[0]


def test_ci_runs_exactly_the_readme_test_command():
    test_command = readme_commands()[1]
    assert "pytest" in test_command and "ruff check" in test_command
    assert test_command in (ROOT / ".ci" / "run").read_text().splitlines()


#: the Markdown pages of the docs that hold the README's former sections (the results pages hold the tables)
DOCS_PAGES = sorted(p for p in (ROOT / "docs").rglob("*.md") if "_build" not in p.parts)
RESULTS_PAGES = [ROOT / "docs" / "results" / "paper.md", ROOT / "docs" / "results" / "external.md"]


def results_pages() -> str:
    return "\n".join(page.read_text() for page in RESULTS_PAGES)


def test_readme_is_a_front_page():
    assert len((ROOT / "README.md").read_bytes()) <= 15_000


def slug(heading: str) -> str:
    """A heading's anchor as GitHub (and MyST's myst_heading_anchors) make it."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def headings(page: Path) -> set[str]:
    text = re.sub(r"```.*?```", "", page.read_text(), flags=re.S)
    return {slug(h) for h in re.findall(r"^#+ (.+)$", text, flags=re.M)}


def relative_links(page: Path) -> list[str]:
    """The targets of the page's Markdown links and images that are not URLs or in-page anchors."""
    text = re.sub(r"```.*?```", "", page.read_text(), flags=re.S)
    text = re.sub(r"`[^`]*`", "", text)  # code spans are not links
    targets = re.findall(r"\]\(([^)\s]+)\)", text)
    return [t for t in targets if not re.match(r"[a-z]+:", t) and not t.startswith("#")]


@pytest.mark.parametrize("page", [ROOT / "README.md", *DOCS_PAGES], ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_and_picture_exists(page):
    links = relative_links(page)
    if page.name == "README.md":
        assert len(links) >= 20  # the results table's sources and the docs pages
    for link in links:
        path, _, anchor = link.partition("#")
        target = (page.parent / path).resolve()
        assert target.exists(), f"{page.relative_to(ROOT)}: {link}"
        assert ROOT in target.parents, f"{page.relative_to(ROOT)}: {link} leaves the repository"
        if anchor and target.suffix == ".md":
            assert anchor in headings(target), f"{page.relative_to(ROOT)}: {link} (no such heading)"


def test_the_docs_show_every_picture_of_the_committed_results():
    """Every figure under experiments/results/ that the README showed is on a docs page."""
    shown = {(page.parent / link).resolve() for page in DOCS_PAGES for link in relative_links(page)}
    pictures = ("IMaze-9-v0/comparison.png", "IMaze-9-v0-processes/comparison.png", "IMaze-15-v0/seeds.png")
    pictures += ("MetaFetch-4-v0/comparison.png", "IMaze-15-v0/dprl.png", "external/MiniGrid-MemoryS7-v0.png")
    for picture in pictures:
        assert (ROOT / "experiments" / "results" / picture).resolve() in shown, picture
    for env in ("IMaze-9-v0", "IMaze-15-v0", "MetaFetch-3-v0", "MetaFetch-4-v0"):
        assert (ROOT / "envs" / "images" / f"{env}.png").resolve() in shown, env


def readme_results_rows() -> list[str]:
    readme = (ROOT / "README.md").read_text()
    section = readme[readme.index("## Results") :].split("\n## ")[0]
    lines = section.splitlines()
    return [line for line in lines if line.startswith("| ") and not line.startswith("| result")]


def test_readme_results_come_from_the_files_they_link():
    """Each number of the README's results table (its ALD, LSTM, GTrXL and RecurrentPPO cells) is in a
    committed results file that its row links."""
    rows = readme_results_rows()
    assert len(rows) >= 8
    for row in rows:
        cells = [c.strip() for c in row.strip("|").split(" | ")]
        sources = [ROOT / link for link in re.findall(r"\]\((experiments/results/[^)#]+)\)", cells[-1])]
        assert sources, row
        text = "\n".join(s.read_text() for s in sources)
        for cell in cells[1:5]:
            for number in re.findall(r"-?\d+(?:[.,]\d+)*[M%]?", cell):
                assert re.search(rf"(?<![\w.,-]){re.escape(number)}(?![\w%]|[.,]\d)", text), (number, row)


def committed_tables() -> list[str]:
    """Every table experiments/reproduce.py wrote (its folders hold a summary.json)."""
    results = ROOT / "experiments" / "results"
    return sorted(
        str(p.relative_to(results)) for p in results.glob("*/*.md") if (p.parent / "summary.json").exists()
    )


def test_the_figures_tables_are_all_checked():
    tables = committed_tables()
    folders = ("IMaze-9-v0", "IMaze-9-v0-processes", "IMaze-9-v0-ray", "IMaze-15-v0", "IMaze-15-v0-processes")
    for figure in (*folders, "MetaFetch-4-v0"):
        assert f"{figure}/table.md" in tables
    for ablation in ("value_distillation", "dprl", "hogwild"):
        assert f"IMaze-15-v0/{ablation}.md" in tables
    assert "IMaze-9-v0/lag.md" in tables


@pytest.mark.parametrize("results", committed_tables())
def test_the_docs_show_the_committed_tables(results):
    table = (ROOT / "experiments" / "results" / results).read_text()
    pages = results_pages()
    assert all(line in pages for line in table.splitlines())


def test_the_docs_show_the_committed_claims_and_they_are_current():
    """claims.md is what experiments/claims.py makes of the committed runs, and the results pages show it."""
    import importlib.util
    import sys

    spec = importlib.util.spec_from_file_location("claims", ROOT / "experiments" / "claims.py")
    claims = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = claims
    spec.loader.exec_module(claims)
    committed = (ROOT / "experiments" / "results" / "claims.md").read_text()
    assert claims.markdown(claims.claims(ROOT / "experiments" / "results")) == committed
    pages = results_pages()
    assert all(line in pages for line in committed.splitlines())


def test_the_docs_show_the_external_benchmark_table_of_the_committed_runs():
    """external.md is `bench external --report`'s table of every committed run; the results pages show it."""
    import json

    from sb3_ald.bench.external import table

    results = ROOT / "experiments" / "results" / "external"
    committed = (results / "external.md").read_text()
    rows = committed.split("\n\n")[0].splitlines()[2:]  # the first table: one row per env and method
    envs = list(dict.fromkeys(line.split(" | ")[0].lstrip("| ") for line in rows))
    runs = sorted(p for p in (results / "runs").glob("*.json") if re.search(r"_seed\d+\.json$", p.name))
    records = [json.loads(p.read_text()) for p in runs]  # not a checkpoint of an unfinished run
    assert {r["env"] for r in records} == set(envs)
    records.sort(key=lambda r: envs.index(r["env"]))
    assert table(records) == committed
    pages = results_pages()
    assert all(line in pages for line in committed.splitlines())
