"""The documents say what the code does: every asciivla import they show resolves, the figures they quote
for the shipped controller and the defaults before it are those of their metrics files, and the links and
document names between them point at files in the repository."""

from __future__ import annotations

import importlib
import json
import re
from pathlib import Path
from urllib.parse import unquote

import pytest

from asciivla.evaluation.compare import wilson
from asciivla.evaluation.tables import PAPER_COLUMNS, PAPER_ROWS, fmt

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
CARD = ROOT / "models" / "smollm2-135m-ascii"

# `from asciivla.x import a, b` and `import asciivla.x`: at a line's start, in backticks or in `python -c "..."`
FROM = re.compile(r"(?:^|[;\"'`])\s*from\s+(asciivla(?:\.\w+)*)\s+import\s+\(?\s*([\w\s,]+?)\s*\)?\s*(?:#|;|\"|'|`|$)")
IMPORT = re.compile(r"(?:^|[;\"'`])\s*import\s+(asciivla(?:\.\w+)*)\s*(?:#|;|\"|'|`|$)")


def _doc_imports() -> list[tuple[str, int, str, str, tuple[str, ...]]]:
    """(file, line number, line, module, imported names) for every asciivla import in the documents."""
    found = []
    for path in DOCS:
        for no, line in enumerate(path.read_text().splitlines(), 1):
            for m in FROM.finditer(line):
                names = tuple(n.split(" as ")[0].strip() for n in m.group(2).split(",") if n.strip())
                found.append((str(path.relative_to(ROOT)), no, line.strip(), m.group(1), names))
            for m in IMPORT.finditer(line):
                found.append((str(path.relative_to(ROOT)), no, line.strip(), m.group(1), ()))
    return found


def _params():
    for f, no, _, module, names in _doc_imports():
        yield pytest.param(module, names, id=f"{f}:{no}")


def test_the_documents_show_imports():
    """The extraction finds the snippets it is meant to check (a regex that matches nothing checks nothing)."""
    found = {(f, module) for f, _, _, module, _ in _doc_imports()}
    assert {("README.md", "asciivla.env"), ("docs/data.md", "asciivla.acting.rollout"),
            ("docs/real_world.md", "asciivla.real.pipeline"), ("docs/serving.md", "asciivla.acting"),
            ("docs/serving.md", "asciivla.inference.loading")} <= found


@pytest.mark.parametrize("module,names", list(_params()))
def test_every_documented_import_resolves(module, names):
    mod = importlib.import_module(module)
    for name in names:
        if not hasattr(mod, name):  # a submodule: `from asciivla.data import dataset`
            try:
                importlib.import_module(f"{module}.{name}")
            except ModuleNotFoundError:
                pytest.fail(f"from {module} import {name}: {module} has no {name}")


# ---- figures -----------------------------------------------------------------------------------

def _first_table(text: str) -> list[list[str]]:
    """The cells of the first Markdown table in `text`, header and rows (the separator line dropped)."""
    lines = text.splitlines()
    start = next(i for i, ln in enumerate(lines) if ln.startswith("|"))
    rows = []
    for ln in lines[start:]:
        if not ln.startswith("|"):
            break
        if not set(ln) <= set("|-: "):
            rows.append([c.strip() for c in ln.strip().strip("|").split("|")])
    return rows


def _row(rows: list[list[str]], starts: str) -> list[str]:
    (row,) = [r for r in rows if r[0].startswith(starts)]
    return row


def _card_test_rows() -> dict[str, list[str]]:
    """The model card's test table (after its "## Test metrics" heading): {model: cells}."""
    text = (CARD / "README.md").read_text()
    rows = _first_table(text[text.index("## Test metrics"):])
    assert rows[0][1] == "Reachable Success (%) ↑"
    return {r[0]: r for r in rows[1:]}


def test_results_open_with_the_shipped_rows_from_the_metrics_files():
    m = json.loads((CARD / "eval_metrics.json").read_text())
    assert m["split"] == "test" and m["shield"] is False
    rows = _first_table((ROOT / "docs" / "results.md").read_text())
    assert rows[0][1] == "Reachable Success (%) [95 % CI] ↑" and rows[0][-2] == "test episodes"
    n = int(m["counts.simple"] + m["counts.complex"])  # the reachable episodes
    k = round(m["reachable.success"] * n / 100)
    lo, hi = wilson(k, n)
    raw = _row(rows, "**shipped default, raw**")
    assert raw[1] == f"{m['reachable.success']:.1f} [{lo:.1f}, {hi:.1f}]"
    assert raw[2:7] == [fmt(m[key], key) for key, _ in PAPER_COLUMNS[1:]]
    assert raw[7].startswith(f"{m['counts.episodes']} (")
    # the model card's raw row is the same file's
    card = _card_test_rows()
    assert card["smollm2-135m-ascii"][1:] == [fmt(m[key], key) for key, _ in PAPER_COLUMNS]
    # the deployed system: the card's shielded test row, on the same episodes
    shielded = next(r for name, r in card.items() if "+shield" in name)
    deployed = _row(rows, "**deployed system**")
    ks = round(float(shielded[1]) * n / 100)
    lo, hi = wilson(ks, n)
    assert deployed[1] == f"{shielded[1]} [{lo:.1f}, {hi:.1f}]"
    assert [deployed[2].split(" [")[0], *deployed[3:7]] == shielded[2:] and deployed[7] == raw[7]
    for name in ("Qwen3-0.6B", "Qwen3-VL-4B-Instruct"):
        assert _row(rows, f"paper: {name}")[1:7] == [fmt(v, key) for (key, _), v in zip(PAPER_COLUMNS, PAPER_ROWS[name])]
    assert {r[0].split(" (")[0] for r in rows[1:]} >= {"A* teacher", "random policy"}


def test_the_readme_quotes_the_same_success_figures():
    m = json.loads((CARD / "eval_metrics.json").read_text())
    shielded = next(r for name, r in _card_test_rows().items() if "+shield" in name)
    readme = (ROOT / "README.md").read_text()
    assert f"{shielded[1]} % of the reachable ones with the guard and the shield ({m['reachable.success']:.1f} % raw" in readme


METRICS_LINK = re.compile(r"\(\[metrics\]\(([^)]+\.json)\)\)")


def test_first_table_rows_with_a_metrics_file_show_its_figures():
    """A first-table row that names its metrics file (`([metrics](metrics/NAME.json))`) shows that file's
    figures: the success rate with its Wilson interval over the reachable episodes, the other paper
    columns, the episode count; only the paper's rows may come without one."""
    rows = _first_table((ROOT / "docs" / "results.md").read_text())
    checked = 0
    for row in rows[1:]:
        found = METRICS_LINK.search(row[0])
        if found is None:
            assert row[0].startswith(("paper: ", "**shipped default, raw**", "**deployed system**")), \
                f"{row[0]}: a first-table row names its metrics file"
            continue
        m = json.loads((ROOT / "docs" / found.group(1)).read_text())
        n = int(m["counts.simple"] + m["counts.complex"])
        lo, hi = wilson(round(m["reachable.success"] * n / 100), n)
        assert row[1] == f"{m['reachable.success']:.1f} [{lo:.1f}, {hi:.1f}]", row[0]
        assert [c.split(" [")[0] for c in row[2:7]] == [fmt(m[key], key) for key, _ in PAPER_COLUMNS[1:]], row[0]
        assert row[7].startswith(f"{m['counts.episodes']} ("), row[0]
        assert m["split"] == "test", row[0]
        checked += 1
    assert checked >= 4  # the rule policy (templates, held-out), the teacher and random at least


def test_the_cards_wording_and_rule_rows_are_their_metrics_files():
    """The model card's held-out-wording and prompt-rule rows show the figures of the metrics files that
    results.md's first table links (the same files, the same figures)."""
    rows = _card_test_rows()
    for starts, name in (("smollm2-135m-ascii on held-out wording (", "inc23_test_held-out"),
                         ("smollm2-135m-ascii on held-out wording +shield+guard", "inc23_test_held-out_deployed"),
                         ("prompt-rule baseline (", "rule_test_templates"),
                         ("prompt-rule baseline on held-out wording", "rule_test_held-out")):
        (row,) = [r for n, r in rows.items() if n.startswith(starts)]
        m = json.loads((ROOT / "docs" / "metrics" / f"{name}.json").read_text())
        assert row[1:] == [fmt(m[key], key) for key, _ in PAPER_COLUMNS], starts


# ---- links -------------------------------------------------------------------------------------

LINKED = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")), *sorted((ROOT / "models").glob("**/README.md"))]
LINK = re.compile(r"\[[^\]]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")  # [text](target) and ![alt](target)
DOC_PATH = re.compile(r"\bdocs/[\w.-]+\.md\b")  # a document named in the text: "docs/training.md, ..."
FENCE = re.compile(r"^\s*(```|~~~)")
CODE_SPAN = re.compile(r"`[^`]*`")


def _references() -> list[tuple[str, int, Path, str]]:
    """(document, line number, the file it points to, as written) for every relative Markdown link outside
    code, and every docs/NAME.md the text names."""
    found = []
    for path in LINKED:
        doc = str(path.relative_to(ROOT))
        fenced = False
        for no, line in enumerate(path.read_text().splitlines(), 1):
            if FENCE.match(line):
                fenced = not fenced
                continue
            if fenced:
                continue
            for m in LINK.finditer(CODE_SPAN.sub("", line)):
                target = m.group(1)
                if target.startswith(("http://", "https://", "mailto:", "#")):
                    continue
                found.append((doc, no, path.parent / unquote(target.split("#", 1)[0]), target))
            for m in DOC_PATH.finditer(line):
                found.append((doc, no, ROOT / m.group(0), m.group(0)))
    return found


def test_the_links_between_the_documents_resolve():
    refs = _references()
    # the extraction finds what it is meant to check: links and named documents
    assert {("docs/results.md", "ledger.md"), ("README.md", "docs/results.md"),
            ("docs/training.md", "docs/ledger.md")} <= {(doc, written) for doc, _, _, written in refs}
    broken = [f"{doc}:{no}: {written}" for doc, no, file, written in refs if not file.exists()]
    assert broken == [], "links to files that are not in the repository:\n" + "\n".join(broken)
