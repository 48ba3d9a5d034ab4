"""The documentation runs as written: README.md and docs/*.md.

- every ```python block runs as pasted, in a fresh interpreter, from the repository root;
- every line of a ```bash / ```sh block that starts with ``sg-bench `` parses with the real CLI parser;
- every relative markdown link points at an existing file;
- the README stays a front door (at most 260 lines).

A block is left out only by the line ``<!-- not run: REASON -->`` right before it (blank lines between are
allowed), and the reason must be given.
"""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOC_FILES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
README_MAX_LINES = 260
BLOCK_TIMEOUT_S = 300  # seconds; a block runs in seconds on an idle 2-core machine, minutes beside training jobs

FENCE = re.compile(r"^(`{3,}|~{3,})\s*([\w+-]*)")
NOT_RUN = re.compile(r"^<!--\s*not run:(.*?)-->\s*$")
LINK = re.compile(r"!?\[[^\]]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
INLINE_CODE = re.compile(r"(`+).*?\1")


@dataclass(frozen=True)
class Block:
    path: Path
    line: int  # 1-based line of the opening fence
    lang: str
    code: str
    skip_reason: str | None  # None: run it; otherwise the text of its `not run` marker

    @property
    def where(self) -> str:
        return f"{self.path.relative_to(ROOT)}:{self.line}"


def fenced_blocks(path: Path) -> list[Block]:
    """Every fenced code block of a markdown file, with the `not run` marker that precedes it, if any."""
    lines = path.read_text(encoding="utf-8").splitlines()
    blocks, i = [], 0
    while i < len(lines):
        match = FENCE.match(lines[i])
        if not match:
            i += 1
            continue
        fence, lang, start = match.group(1), match.group(2).lower(), i
        j = i + 1
        while j < len(lines) and not lines[j].startswith(fence):
            j += 1
        k = start - 1
        while k >= 0 and not lines[k].strip():
            k -= 1
        marker = NOT_RUN.match(lines[k].strip()) if k >= 0 else None
        blocks.append(Block(path, start + 1, lang, "\n".join(lines[start + 1:j]) + "\n",
                            marker.group(1).strip() if marker else None))
        i = j + 1
    return blocks


def prose_lines(path: Path) -> list[tuple[int, str]]:
    """(line number, text) of every line outside fenced code blocks, with inline code spans removed."""
    out, fence = [], None
    for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        match = FENCE.match(line)
        if fence is None and match:
            fence = match.group(1)
        elif fence is not None and line.startswith(fence):
            fence = None
        elif fence is None:
            out.append((n, INLINE_CODE.sub("", line)))
    return out


ALL_BLOCKS = [b for p in DOC_FILES for b in fenced_blocks(p)]
PYTHON_BLOCKS = [b for b in ALL_BLOCKS if b.lang in ("python", "py")]
SHELL_BLOCKS = [b for b in ALL_BLOCKS if b.lang in ("bash", "sh", "shell", "console")]


def test_docs_found():
    assert (ROOT / "README.md").is_file()
    assert PYTHON_BLOCKS, "no ```python block found in README.md or docs/*.md"
    assert SHELL_BLOCKS, "no ```bash block found in README.md or docs/*.md"


def test_readme_is_short():
    n = len((ROOT / "README.md").read_text(encoding="utf-8").splitlines())
    assert n <= README_MAX_LINES, f"README.md has {n} lines (at most {README_MAX_LINES}): move detail into docs/"


@pytest.mark.parametrize("block", [b for b in ALL_BLOCKS if b.skip_reason is not None], ids=lambda b: b.where)
def test_opt_out_gives_a_reason(block):
    assert block.skip_reason, f"{block.where}: `<!-- not run: REASON -->` needs a reason"


@pytest.mark.parametrize("block", PYTHON_BLOCKS, ids=lambda b: b.where)
def test_python_block_runs(block):
    if block.skip_reason is not None:
        pytest.skip(f"not run: {block.skip_reason}")
    env = {**os.environ, "MUJOCO_GL": "egl", "PYTHONUNBUFFERED": "1"}
    try:
        proc = subprocess.run([sys.executable, "-c", block.code], check=False, cwd=ROOT, env=env, capture_output=True,
                              text=True, timeout=BLOCK_TIMEOUT_S)
    except subprocess.TimeoutExpired as exc:
        pytest.fail(f"{block.where}: the ```python block ran past {BLOCK_TIMEOUT_S} s\n{exc.stderr or ''}")
    assert proc.returncode == 0, (f"{block.where}: the ```python block exited with {proc.returncode}\n"
                                  f"--- code ---\n{block.code}--- stdout ---\n{proc.stdout[-3000:]}\n"
                                  f"--- stderr ---\n{proc.stderr[-6000:]}")


def sg_bench_lines(block: Block) -> list[tuple[int, str]]:
    return [(block.line + 1 + n, line.strip()) for n, line in enumerate(block.code.splitlines())
            if line.strip().startswith("sg-bench ") or line.strip() == "sg-bench"]


@pytest.mark.parametrize("block", [b for b in SHELL_BLOCKS if sg_bench_lines(b)], ids=lambda b: b.where)
def test_sg_bench_lines_parse(block):
    if block.skip_reason is not None:
        pytest.skip(f"not run: {block.skip_reason}")
    from sg_bench.cli import build_parser

    for line_no, line in sg_bench_lines(block):
        where = f"{block.path.relative_to(ROOT)}:{line_no}"
        assert not line.endswith("\\"), f"{where}: keep an sg-bench command on one line: {line}"
        argv = shlex.split(line, comments=True)[1:]
        try:
            build_parser().parse_args(argv)
        except SystemExit as exc:
            pytest.fail(f"{where}: `{line}` does not parse (exit {exc.code})")


@pytest.mark.parametrize("path", DOC_FILES, ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_exist(path):
    broken = []
    for line_no, text in prose_lines(path):
        for target in LINK.findall(text):
            if re.match(r"^[a-z][a-z0-9+.-]*:", target, re.IGNORECASE) or target.startswith("#"):
                continue  # a URL (http:, mailto:, ...) or an anchor in this page
            file_part = target.split("#", 1)[0].split("?", 1)[0]
            if not (path.parent / file_part).exists():
                broken.append(f"{path.relative_to(ROOT)}:{line_no}: {target}")
    assert not broken, "relative links to missing files:\n" + "\n".join(broken)
