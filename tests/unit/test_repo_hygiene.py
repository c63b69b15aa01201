"""The code and its docs stand on their own: no pointer to a design file the repository does
not hold, nor to issue numbers of a tracker a reader of the code does not have."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
OUTSIDE = re.compile(r"DESIGN\.md|\b[Ii]ssues? \d+|\(issue\b|shared/STYLE")


def test_no_references_outside_the_repository():
    files = subprocess.run(
        ["git", "ls-files", "*.py", "*.md", "*.toml", "Makefile", "*.yaml", "*.cfg"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
    ).stdout.split()
    bad = [
        f"{f}:{n}: {line.strip()}"
        for f in files
        if (ROOT / f).is_file()
        for n, line in enumerate((ROOT / f).read_text(errors="replace").splitlines(), 1)
        if OUTSIDE.search(line) and f != "tests/unit/test_repo_hygiene.py"
    ]
    assert bad == [], "\n".join(bad)
