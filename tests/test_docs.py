"""The README's generated parts stay in sync with the code."""

from __future__ import annotations

import re
from pathlib import Path

from lpac_physics.cli import main

ROOT = Path(__file__).resolve().parents[1]


def test_readme_schema_table_is_generated_from_the_dataclasses(capsys):
    main(["schema"])
    table = capsys.readouterr().out
    readme = (ROOT / "README.md").read_text()
    block = re.search(r"<!-- schema:begin -->\n(.*)<!-- schema:end -->", readme, re.S)
    assert block is not None, "README lost its schema markers"
    assert block.group(1) == table, "README schema is stale: paste `lpac-physics schema` output"


def test_ci_runs_the_readme_test_command_verbatim():
    readme = (ROOT / "README.md").read_text()
    commands = re.findall(r"```bash\n(python3 -m venv .*?)\n```", readme)
    test_command = next(c for c in commands if "pytest" in c)
    assert test_command in (ROOT / ".ci" / "run").read_text()
