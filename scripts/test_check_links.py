#!/usr/bin/env python3
"""Tests of scripts/check-links.py on small repositories built in a temporary directory.

Run with `python3 -m unittest discover -s scripts -p 'test_*.py'` (CI does, next to the check).
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import unittest
from pathlib import Path

CHECKER = Path(__file__).resolve().parent / "check-links.py"


def git(root: Path, *args: str) -> None:
    subprocess.run(["git", "-C", str(root), *args], check=True, capture_output=True)


class CheckLinks(unittest.TestCase):
    def setUp(self) -> None:
        self.directory = tempfile.TemporaryDirectory()
        self.root = Path(self.directory.name)
        git(self.root, "init", "-q")
        (self.root / "docs").mkdir()
        (self.root / "docs" / "guide.md").write_text("# Guide\n\n## Set-up\n")
        (self.root / "tools").mkdir()
        (self.root / "tools" / "run.sh").write_text("true\n")
        (self.root / "tools" / ".gitignore").write_text("corpus\n")

    def tearDown(self) -> None:
        self.directory.cleanup()

    def check(self, readme: str) -> subprocess.CompletedProcess:
        (self.root / "README.md").write_text(readme)
        return subprocess.run(
            [sys.executable, str(CHECKER), "--root", str(self.root)], capture_output=True, text=True
        )

    def test_links_and_references_to_files_of_the_repository_resolve(self) -> None:
        result = self.check("See [the guide](docs/guide.md#set-up) and `tools/run.sh`.\n")
        self.assertEqual(result.returncode, 0, result.stdout + result.stderr)

    def test_a_missing_file_and_a_missing_heading_are_dead(self) -> None:
        result = self.check("[a](docs/missing.md), [b](docs/guide.md#usage), `tools/gone.sh`\n")
        self.assertEqual(result.returncode, 1)
        self.assertIn("README.md:1: dead link docs/missing.md", result.stdout)
        self.assertIn("dead link docs/guide.md#usage (no heading #usage", result.stdout)
        self.assertIn("dead file reference tools/gone.sh", result.stdout)

    def test_a_file_only_in_this_working_tree_is_dead_as_it_is_in_a_clean_clone(self) -> None:
        # An ignored file a local run left behind exists on this disk, not in a clone.
        (self.root / "docs" / ".gitignore").write_text("local.md\n")
        (self.root / "docs" / "local.md").write_text("# Local\n")
        result = self.check("[local](docs/local.md)\n")
        self.assertEqual(result.returncode, 1, result.stdout)
        self.assertIn("not in the repository, only on this disk: docs/local.md", result.stdout)

    def test_an_ignored_output_location_named_in_the_text_is_not_a_dead_reference(self) -> None:
        # Neither created nor tracked: where a tool writes, as `tools/.gitignore` says.
        result = self.check("Seed `tools/corpus/run.bin`, crashes go to `tools/corpus/`.\n")
        self.assertEqual(result.returncode, 0, result.stdout + result.stderr)


if __name__ == "__main__":
    unittest.main()
