#!/usr/bin/env python3
"""Checks that every relative link and file reference in the repository's Markdown resolves.

The README is short and the depth is one link away (docs/, BENCHMARKS.md), so a renamed file, a
moved section or a retitled heading would leave a reader at a dead end without anyone noticing.
This script is the check: CI runs it before anything is built (it needs Python 3's standard
library only and takes well under a second).

What it checks, in every Markdown file of the repository (tracked, or new and not ignored):

* **Links**: inline links and images (`[text](target)`, `![alt](target)`), reference
  definitions (`[name]: target`) and HTML `href`/`src` attributes. A relative target must name
  an existing file or directory, relative to the file that links (a target starting with `/` is
  relative to the repository root, as on GitHub). A `#anchor` into a Markdown file (or the same
  file) must name one of its headings by GitHub's slug rules (lower case, punctuation dropped,
  spaces to hyphens, `-1`, `-2`, ... for repeated headings) or an explicit `<a name>`/`id`.
  External links (`https:`, `mailto:`, ...) are not fetched.
* **File references**: a repository path written out in the text or in a code block
  (`config/service.toml`, docs/SPEC.md §7, `crates/dynamixel/tests/{emulated,kill}.rs`), i.e. a
  word that starts with one of the repository's top-level directories and a `/`. It must exist,
  relative to the repository root (or to the file that names it). Words with a placeholder
  (`<instance>`, `*`, `…`, `$VAR`) are not paths and are skipped.

"Exists" means exists *in the repository* (tracked, or new and not ignored), not merely on this
disk: a file left in a working tree by a local run would otherwise pass here and be dead in a
clean clone. A path the repository ignores (`.gitignore`) is where a tool writes its output
(`out/`, `fuzz/corpus/`), so naming it is not a dead reference.

Exit codes: 0 every link and reference resolves; 1 at least one is dead, each printed as
`FILE:LINE: dead link TARGET (why)` (or `dead file reference`); 2 usage error.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import unicodedata
from pathlib import Path
from urllib.parse import unquote

FENCE = re.compile(r"^\s*(`{3,}|~{3,})")
ATX_HEADING = re.compile(r"^ {0,3}(#{1,6})[ \t]+(.*?)(?:[ \t]+#+)?[ \t]*$")
SETEXT_UNDERLINE = re.compile(r"^ {0,3}(=+|-+)[ \t]*$")
CODE_SPAN = re.compile(r"(`+)(.+?)\1")
INLINE_LINK = re.compile(r"!?\[(?:[^\[\]]|\[[^\[\]]*\])*\]\(\s*(<[^>]*>|[^)\s]+)(?:\s+(?:\"[^\"]*\"|'[^']*'))?\s*\)")
REFERENCE_DEFINITION = re.compile(r"^ {0,3}\[[^\]]+\]:\s*(<[^>]*>|\S+)")
HTML_ATTRIBUTE = re.compile(r"""\b(?:href|src)\s*=\s*["']([^"']+)["']""")
HTML_ANCHOR = re.compile(r"""<a\b[^>]*\b(?:name|id)\s*=\s*["']([^"']+)["']""", re.IGNORECASE)
HTML_TAG = re.compile(r"<[^>]+>")
LINK_TEXT = re.compile(r"!?\[([^\]]*)\]\([^)]*\)")
URL_SCHEME = re.compile(r"^[A-Za-z][A-Za-z0-9+.-]*:")
# A path word: the characters a repository path is written with, plus brace lists.
PATH_WORD = r"[A-Za-z0-9_.\-/{},]+"
PLACEHOLDER = re.compile(r"[<>*…$]")


def github_slug(heading: str) -> str:
    """The anchor GitHub gives a heading: its rendered text, lower case, letters, marks,
    digits, `_`, `-` and spaces kept, spaces turned into hyphens."""
    text = LINK_TEXT.sub(r"\1", heading)
    text = HTML_TAG.sub("", text).strip().lower()
    kept = []
    for ch in text:
        category = unicodedata.category(ch)
        if ch in "-_ " or category[0] in "LMN":
            kept.append(ch)
    return "".join(kept).replace(" ", "-")


class Document:
    """One Markdown file: its lines, which of them are code, and its anchors."""

    def __init__(self, path: Path):
        self.path = path
        self.lines = path.read_text(encoding="utf-8").splitlines()
        self.in_code = []
        fence = None
        for line in self.lines:
            match = FENCE.match(line)
            if fence is None and match:
                fence = match.group(1)[0] * 3
                self.in_code.append(True)
            elif fence is not None:
                self.in_code.append(True)
                if line.strip().startswith(fence) and line.strip().strip(fence[0]) == "":
                    fence = None
            else:
                self.in_code.append(False)
        self._anchors = None

    def anchors(self) -> set[str]:
        if self._anchors is None:
            seen: dict[str, int] = {}
            anchors = set()
            for index, line in enumerate(self.lines):
                if self.in_code[index]:
                    continue
                anchors.update(a for a in HTML_ANCHOR.findall(line))
                heading = None
                match = ATX_HEADING.match(line)
                if match:
                    heading = match.group(2)
                elif (
                    index + 1 < len(self.lines)
                    and not self.in_code[index + 1]
                    and line.strip()
                    and not line.lstrip().startswith(("|", "-", "*", ">"))
                    and SETEXT_UNDERLINE.match(self.lines[index + 1])
                    and (index == 0 or not self.lines[index - 1].strip())
                ):
                    heading = line.strip()
                if heading is None:
                    continue
                slug = github_slug(heading)
                count = seen.get(slug, 0)
                seen[slug] = count + 1
                anchors.add(slug if count == 0 else f"{slug}-{count}")
            self._anchors = anchors
        return self._anchors


def expand_braces(word: str) -> list[str]:
    """`a/{b,c}.rs` -> `a/b.rs`, `a/c.rs` (one level of braces, as the docs write them)."""
    match = re.search(r"\{([^{}]*)\}", word)
    if not match:
        return [word]
    head, tail = word[: match.start()], word[match.end() :]
    return [w for part in match.group(1).split(",") for w in expand_braces(head + part + tail)]


def markdown_files(root: Path) -> list[Path]:
    try:
        listed = subprocess.run(
            ["git", "-C", str(root), "ls-files", "--cached", "--others", "--exclude-standard", "-z", "--", "*.md"],
            check=True,
            capture_output=True,
        ).stdout.decode()
        names = sorted({n for n in listed.split("\0") if n})
        return [root / n for n in names if (root / n).is_file()]
    except (OSError, subprocess.CalledProcessError):
        found = []
        for directory, subdirs, files in os.walk(root):
            subdirs[:] = sorted(d for d in subdirs if d not in (".git", "target"))
            found.extend(Path(directory) / f for f in sorted(files) if f.endswith(".md"))
        return found


class RepositoryFiles:
    """The files and directories of the repository as a clean clone has them (plus new files
    not yet committed), and its ignore rules. Without git, whatever is on disk."""

    def __init__(self, root: Path):
        self.root = root
        self.files: set[str] | None = None
        self.directories: set[str] = set()
        try:
            listed = subprocess.run(
                ["git", "-C", str(root), "ls-files", "--cached", "--others", "--exclude-standard", "-z"],
                check=True,
                capture_output=True,
            ).stdout.decode()
        except (OSError, subprocess.CalledProcessError):
            return
        self.files = {n for n in listed.split("\0") if n and (root / n).exists()}
        for name in self.files:
            parts = name.split("/")[:-1]
            for depth in range(1, len(parts) + 1):
                self.directories.add("/".join(parts[:depth]))

    def exists(self, path: Path) -> bool:
        relative = os.path.relpath(os.path.normpath(path), self.root)
        if self.files is None or relative.startswith(".."):
            return path.exists()
        relative = relative.replace(os.sep, "/")
        return relative == "." or relative in self.files or relative in self.directories

    def ignored(self, path: Path) -> bool:
        """Whether git ignores the path: an output location, not part of the repository."""
        if self.files is None:
            return False
        relative = os.path.relpath(os.path.normpath(path), self.root)
        if relative.startswith(".."):
            return False
        result = subprocess.run(
            ["git", "-C", str(self.root), "check-ignore", "-q", "--no-index", "--", relative],
            capture_output=True,
        )
        return result.returncode == 0


def top_level_directories(root: Path) -> set[str]:
    """The repository's top-level directories: those of its tracked files (so that a local
    `target/` or output directory is not taken for part of the repository), else those on disk."""
    try:
        listed = subprocess.run(
            ["git", "-C", str(root), "ls-files", "-z"], check=True, capture_output=True
        ).stdout.decode()
        dirs = {name.split("/", 1)[0] for name in listed.split("\0") if "/" in name}
        if dirs:
            return dirs
    except (OSError, subprocess.CalledProcessError):
        pass
    return {p.name for p in root.iterdir() if p.is_dir() and p.name not in (".git", "target")}


class Checker:
    def __init__(self, root: Path):
        self.root = root.resolve()
        self.documents: dict[Path, Document] = {}
        self.dead: list[str] = []
        self.links = 0
        self.references = 0
        self.repository = RepositoryFiles(self.root)
        top_dirs = sorted(top_level_directories(self.root), key=len, reverse=True)
        dirs = "|".join(re.escape(d) for d in top_dirs)
        self.file_reference = re.compile(r"(?<![\w./\-$~@])((?:" + dirs + r")/" + PATH_WORD + ")")

    def document(self, path: Path) -> Document:
        path = path.resolve()
        if path not in self.documents:
            self.documents[path] = Document(path)
        return self.documents[path]

    def report(self, doc: Document, line: int, target: str, why: str, kind: str = "link") -> None:
        name = doc.path.relative_to(self.root)
        self.dead.append(f"{name}:{line}: dead {kind} {target} ({why})")

    def check_link(self, doc: Document, line: int, target: str) -> None:
        target = target.strip("<>")
        if not target or URL_SCHEME.match(target) or target.startswith("//"):
            return
        self.links += 1
        path_part, _, anchor = target.partition("#")
        path_part = unquote(path_part)
        if path_part == "":
            destination = doc.path
        elif path_part.startswith("/"):
            destination = self.root / path_part.lstrip("/")
        else:
            destination = doc.path.parent / path_part
        if not self.repository.exists(destination):
            why = "no such file" if not destination.exists() else "not in the repository, only on this disk"
            self.report(doc, line, target, f"{why}: {os.path.relpath(destination, self.root)}")
            return
        if anchor and destination.is_file() and destination.suffix == ".md":
            if unquote(anchor).lower() not in self.document(destination).anchors():
                self.report(doc, line, target, f"no heading #{anchor} in {destination.resolve().relative_to(self.root)}")

    def check_reference(self, doc: Document, line: int, word: str) -> None:
        word = word.rstrip(".,")
        if PLACEHOLDER.search(word):
            return
        for path in expand_braces(word):
            self.references += 1
            candidates = (self.root / path, doc.path.parent / path)
            if any(self.repository.exists(c) or self.repository.ignored(c) for c in candidates):
                continue
            if any(c.exists() for c in candidates):
                self.report(doc, line, path, "not in the repository, only on this disk", "file reference")
            else:
                self.report(doc, line, path, "no such file or directory in the repository", "file reference")

    def check(self, path: Path) -> None:
        doc = self.document(path)
        for index, line in enumerate(doc.lines):
            number = index + 1
            prose = CODE_SPAN.sub(lambda m: " " * len(m.group(0)), line)
            links = [] if doc.in_code[index] else list(INLINE_LINK.finditer(prose))
            targets = [m.span(1) for m in links]
            for match in self.file_reference.finditer(line):
                start, end = match.span(1)
                if PLACEHOLDER.search(line[end : end + 1]) or any(a <= start < b for a, b in targets):
                    continue  # a placeholder path, or a link target (checked as a link)
                self.check_reference(doc, number, match.group(1))
            if doc.in_code[index]:
                continue
            for match in links:
                self.check_link(doc, number, match.group(1))
            match = REFERENCE_DEFINITION.match(prose)
            if match:
                self.check_link(doc, number, match.group(1))
            for target in HTML_ATTRIBUTE.findall(prose):
                self.check_link(doc, number, target)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--root",
        type=Path,
        default=Path(__file__).resolve().parent.parent,
        help="repository to check (default: the one this script is in)",
    )
    parser.add_argument("files", nargs="*", type=Path, help="Markdown files to check (default: all of the repository's)")
    args = parser.parse_args()
    if not args.root.is_dir():
        parser.error(f"--root {args.root}: not a directory")
    checker = Checker(args.root)
    files = [f.resolve() for f in args.files] or markdown_files(checker.root)
    for path in files:
        if not path.is_file():
            parser.error(f"{path}: no such file")
        checker.check(path)
    for line in checker.dead:
        print(line)
    summary = f"{checker.links} relative links and {checker.references} file references in {len(files)} Markdown files"
    if checker.dead:
        print(f"check-links: {len(checker.dead)} dead of {summary}", file=sys.stderr)
        return 1
    print(f"check-links: {summary}: all resolve")
    return 0


if __name__ == "__main__":
    sys.exit(main())
