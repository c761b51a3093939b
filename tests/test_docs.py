"""The README's generated parts stay in sync with the code, and its figures exist."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from lpac_physics.cli import main
from lpac_physics.config import schema_rows
from lpac_physics.schema_doc import read_block

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"


def test_readme_schema_table_is_generated_from_the_dataclasses(capsys):
    main(["schema"])
    table = capsys.readouterr().out
    block = read_block(README.read_text(encoding="utf-8"))
    assert block is not None, "README lost its <!-- schema:begin/end --> markers"
    assert block == table, "README schema is stale: run `lpac-physics schema --update README.md`"
    assert len(table.splitlines()) == len(schema_rows()) + 2


def test_schema_update_rewrites_a_stale_table_and_only_it(tmp_path, capsys):
    readme = README.read_text(encoding="utf-8")
    block = read_block(readme)
    assert block is not None
    stale = readme.replace(block, block.replace("`0.2`", "`0.25`", 1))
    assert stale != readme
    copy = tmp_path / "README.md"
    copy.write_text(stale, encoding="utf-8")
    assert main(["schema", "--update", str(copy)]) == 0
    assert "updated" in capsys.readouterr().out
    assert copy.read_text(encoding="utf-8") == readme
    assert main(["schema", "--update", str(copy)]) == 0
    assert "already current" in capsys.readouterr().out


def test_schema_update_without_markers_is_an_error(tmp_path, capsys):
    path = tmp_path / "notes.md"
    path.write_text("# notes\n", encoding="utf-8")
    assert main(["schema", "--update", str(path)]) == 2
    err = capsys.readouterr().err
    assert str(path) in err and "schema:begin" in err and err.count("\n") == 1
    assert path.read_text(encoding="utf-8") == "# notes\n"


def test_ci_runs_the_readme_test_command_verbatim():
    readme = README.read_text(encoding="utf-8")
    commands = re.findall(r"```bash\n(python3 -m venv .*?)\n```", readme)
    test_command = next(c for c in commands if "pytest" in c)
    assert test_command in (ROOT / ".ci" / "run").read_text()


@pytest.mark.parametrize(
    "image", re.findall(r"!\[[^\]]*\]\(([^)]+)\)", README.read_text(encoding="utf-8"))
)
def test_readme_images_exist(image):
    path = ROOT / image
    assert path.is_file(), image
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", image


def test_readme_has_a_picture():
    assert re.search(r"!\[[^\]]*\]\(docs/[^)]+\.png\)", README.read_text(encoding="utf-8"))


DOCUMENTS = [README, *sorted((ROOT / "docs").glob("*.md"))]


def heading_anchors(markdown: str) -> set[str]:
    """GitHub's anchors of a document's headings: lower case, punctuation dropped but - and _,
    spaces as -."""
    headings = re.findall(r"^#+ (.+)$", re.sub(r"```.*?```", "", markdown, flags=re.S), re.M)
    return {re.sub(r"[^\w\- ]", "", h.strip().lower()).replace(" ", "-") for h in headings}


@pytest.mark.parametrize("document", DOCUMENTS, ids=lambda p: p.name)
def test_relative_links_point_at_files_and_headings(document):
    text = document.read_text(encoding="utf-8")
    targets = [t for t in re.findall(r"\]\(([^)\s]+)\)", text) if not re.match(r"[a-z]+:", t)]
    broken = []
    for target in targets:
        path, _, anchor = target.partition("#")
        file = document.parent / path if path else document
        if not file.exists():
            broken.append(target)
        elif anchor and file.suffix == ".md":
            if anchor not in heading_anchors(file.read_text(encoding="utf-8")):
                broken.append(target)
    assert not broken, f"{document.name} links to what does not exist: {broken}"
