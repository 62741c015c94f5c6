"""The README and docs/ say what runs: every Python snippet runs, every command shown has a working
``--help``, every relative link resolves, and no text points at a numbered tracker entry instead
of naming the thing.

Snippets run from the repository root, each in a fresh namespace. A snippet that cannot run here
(it needs minutes or gigabytes) is marked by an HTML comment ``<!-- no-run: reason -->`` on the
line right before its fence; the number of such snippets is pinned below, so skips cannot grow
silently.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOC_FILES = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
EXPECTED_NO_RUN = 1  # docs/methods/oracle.md: one 400x400 oracle episode (minutes, GBs)
MAX_README_LINES = 250
PROJECT_PACKAGES = ("lags_rl", "envs")  # `python -m X --help` is checked for these packages' modules

FENCE = re.compile(r"^```\s*([\w+-]*)\s*$")
NO_RUN = re.compile(r"^<!--\s*no-run:\s*(.*?)\s*-->\s*$")
MODULE = re.compile(r"\bpython3?\s+-m\s+([A-Za-z_][\w.]*)")
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")
TRACKER_REFERENCE = re.compile(r"\bissues?\s*(?:#\s*)?\d", re.IGNORECASE)


@dataclass(frozen=True)
class Block:
    path: Path
    line: int  # 1-based line of the opening fence
    lang: str
    code: str
    no_run: str | None  # the reason, when marked

    @property
    def name(self) -> str:
        return f"{self.path.relative_to(ROOT)}:{self.line}"


def code_blocks(path: Path) -> list[Block]:
    """The fenced code blocks of one Markdown file, with the no-run reason of each."""
    lines = path.read_text(encoding="utf-8").splitlines()
    blocks, i = [], 0
    while i < len(lines):
        opening = FENCE.match(lines[i])
        if not opening:
            i += 1
            continue
        end = next((j for j in range(i + 1, len(lines)) if lines[j].strip() == "```"), None)
        assert end is not None, f"{path.relative_to(ROOT)}:{i + 1}: a code fence that is never closed"
        marker = NO_RUN.match(lines[i - 1]) if i > 0 else None
        blocks.append(Block(path, i + 1, opening.group(1).lower(), "\n".join(lines[i + 1:end]) + "\n",
                            marker.group(1) if marker else None))
        i = end + 1
    return blocks


BLOCKS = [block for path in DOC_FILES for block in code_blocks(path)]
SNIPPETS = [b for b in BLOCKS if b.lang in ("python", "py")]
SHELL = [b for b in BLOCKS if b.lang in ("bash", "sh", "shell", "console")]


def shown_modules() -> list[str]:
    """The distinct project modules that ``python -m`` runs in the shell blocks."""
    found = set()
    for block in SHELL:
        for module in MODULE.findall(block.code.replace("\\\n", " ")):
            if module.split(".")[0] in PROJECT_PACKAGES:
                found.add(module)
    return sorted(found)


# ---------------------------------------------------------------------- the snippets run
@pytest.mark.parametrize("block", [b for b in SNIPPETS if b.no_run is None], ids=lambda b: b.name)
def test_python_snippet_runs(block: Block, monkeypatch) -> None:
    import matplotlib

    matplotlib.use("Agg")  # a snippet that draws must not need a display
    monkeypatch.chdir(ROOT)
    exec(compile(block.code, block.name, "exec"), {"__name__": "__main__"})


def test_no_run_snippets_are_counted_and_say_why() -> None:
    skipped = [b for b in SNIPPETS if b.no_run is not None]
    assert all(b.no_run for b in skipped), [b.name for b in skipped if not b.no_run]
    assert len(skipped) == EXPECTED_NO_RUN, (
        f"{len(skipped)} snippets are marked no-run ({', '.join(b.name for b in skipped)}), "
        f"expected {EXPECTED_NO_RUN}: make a slow snippet smaller instead of skipping it")


def test_the_docs_have_snippets_and_commands() -> None:
    """Guards the parser: a fence format it no longer reads would make the tests above vacuous."""
    assert len(SNIPPETS) >= 8, [b.name for b in SNIPPETS]
    assert {"lags_rl.train", "lags_rl.evaluate", "lags_rl.bench"} <= set(shown_modules())


# ---------------------------------------------------------------------- the commands shown exist
@pytest.mark.parametrize("module", shown_modules())
def test_shown_command_has_help(module: str) -> None:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")])),
               MPLBACKEND="Agg")
    done = subprocess.run([sys.executable, "-m", module, "--help"], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, f"python -m {module} --help exited {done.returncode}: {done.stderr[-2000:]}"
    assert "usage" in done.stdout.lower(), done.stdout[:500]


# ---------------------------------------------------------------------- the pages hold together
def slug(heading: str) -> str:
    """GitHub's anchor for a Markdown heading."""
    text = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return text.replace(" ", "-")


def anchors(path: Path) -> set[str]:
    lines, inside, out = path.read_text(encoding="utf-8").splitlines(), False, set()
    for line in lines:
        if line.startswith("```"):
            inside = not inside
        elif not inside and line.startswith("#"):
            out.add(slug(line.lstrip("#")))
    return out


def relative_links(path: Path) -> list[str]:
    text = re.sub(r"```.*?```", "", path.read_text(encoding="utf-8"), flags=re.S)  # not inside code
    return [t for t in LINK.findall(text) if not re.match(r"[a-z]+:", t)]


@pytest.mark.parametrize("path", DOC_FILES, ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_resolve(path: Path) -> None:
    broken = []
    for target in relative_links(path):
        file_part, _, anchor = target.partition("#")
        linked = (path.parent / file_part).resolve() if file_part else path
        if not linked.exists():
            broken.append(f"{target} (no such file)")
        elif anchor and linked.suffix == ".md" and anchor not in anchors(linked):
            broken.append(f"{target} (no heading #{anchor} in {linked.relative_to(ROOT)})")
    assert not broken, f"{path.relative_to(ROOT)}: {broken}"


def test_docs_index_links_every_page() -> None:
    index = ROOT / "docs" / "index.md"
    linked = {(index.parent / t.partition("#")[0]).resolve() for t in relative_links(index)}
    pages = {p.resolve() for p in (ROOT / "docs").rglob("*.md")} - {index.resolve()}
    missing = sorted(str(p.relative_to(ROOT)) for p in pages - linked)
    assert not missing, f"docs/index.md does not link {missing}"


def test_readme_is_a_front_page() -> None:
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    assert len(readme.splitlines()) <= MAX_README_LINES
    assert len(list((ROOT / "docs").rglob("*.md"))) >= 5
    # .ci/run runs the line after the test-command marker, inside its code block
    lines = readme.splitlines()
    marker = next(i for i, line in enumerate(lines) if "<!-- test-command" in line)
    assert lines[marker + 1].startswith("```") and "pytest" in lines[marker + 2], lines[marker:marker + 3]


# ---------------------------------------------------------------------- name things, not tickets
TEXT_SUFFIXES = {".py", ".yaml", ".yml", ".md", ".txt", ".toml", ".cfg", ".ini", ".json"}
SKIP_DIRS = {".git", ".venv", "runs", "build", "dist", "__pycache__", ".pytest_cache", "node_modules"}


def project_text_files() -> list[Path]:
    """The repository's text files, not descending into virtual environments or run folders."""
    out = []
    for folder, dirs, files in os.walk(ROOT):
        dirs[:] = [d for d in dirs if d not in SKIP_DIRS and not d.endswith(".egg-info")]
        out += [Path(folder, f) for f in files if Path(f).suffix in TEXT_SUFFIXES]
    return out


def test_no_numbered_tracker_references() -> None:
    """Code, configs, tests and docs name what a thing is, not the tracker entry it came from."""
    hits = []
    for path in project_text_files():
        for number, line in enumerate(path.read_text(encoding="utf-8", errors="replace").splitlines(), 1):
            if TRACKER_REFERENCE.search(line):
                hits.append(f"{path.relative_to(ROOT)}:{number}: {line.strip()[:100]}")
    assert not hits, "\n".join(hits)
