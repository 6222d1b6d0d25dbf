"""results/ holds what this release's documents cite, and nothing else: every file there is named by a
document (README.md, docs/, or a Markdown file under results/), itself or through its folder."""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _documents() -> dict[Path, str]:
    files = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")),
             *sorted((ROOT / "results").rglob("*.md"))]
    return {f: f.read_text(encoding="utf-8") for f in files}


def uncited(root: Path = ROOT) -> list[str]:
    """The files under results/ that no document other than themselves names, nor names their folder
    (below results/ itself, which every document names)."""
    documents = _documents()
    out = []
    for path in sorted(p for p in (root / "results").rglob("*") if p.is_file()):
        rel = path.relative_to(root).as_posix()
        folder = path.parent.relative_to(root).as_posix()
        names = [rel] + ([folder] if folder != "results" else [])
        if not any(name in text for doc, text in documents.items() if doc != path for name in names):
            out.append(rel)
    return out


def test_every_results_file_is_cited_by_a_document():
    assert uncited() == []


def test_a_file_no_document_names_is_reported():
    stray = ROOT / "results" / "_uncited_probe_for_the_test.json"
    stray.write_text("{}")
    try:
        assert uncited() == ["results/_uncited_probe_for_the_test.json"]
    finally:
        stray.unlink()
