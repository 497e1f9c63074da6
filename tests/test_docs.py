"""Docs that cannot rot: every Python and shell block of ``README.md`` and ``docs/`` runs here.

A page's blocks run in order, in a fresh temporary folder (the repository's ``benchmarks/``,
``experiments/`` and ``scripts/`` linked into it), Python blocks sharing one namespace, shell blocks in
``bash -euo pipefail``. An HTML comment right before a block (invisible on the rendered page) changes how
it runs::

    <!-- docs-test: slow -->                    a long block: pytest's ``slow`` mark
    <!-- docs-test: replace "20000" "300" -->   shrink it: run with the text replaced
    <!-- docs-test: skip (why) -->              not run here; only for what ``.ci/run`` runs itself

Set ``MARLSEC_DOCS_FULL=1`` to run the blocks as written, without the replacements.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import subprocess
import sys
import textwrap
from dataclasses import dataclass, field
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = sorted([ROOT / "README.md", *(ROOT / "docs").rglob("*.md")])
RUN = {
    "python": "python",
    "py": "python",
    "bash": "shell",
    "sh": "shell",
    "shell": "shell",
    "console": "shell",
}
LINKED = ("benchmarks", "experiments", "scripts")
FULL = os.environ.get("MARLSEC_DOCS_FULL") == "1"

_FENCE = re.compile(
    r"^(?P<indent> *)```(?P<lang>[\w+-]*)[^\n]*\n(?P<body>.*?)^(?P=indent)```\s*$", re.M | re.S
)
_MARK = re.compile(r"<!--\s*docs-test:(?P<text>.*?)-->", re.S)


@dataclass
class Block:
    page: Path
    line: int
    kind: str  # "python" or "shell"
    code: str
    slow: bool = False
    skip: str | None = None
    replacements: list[tuple[str, str]] = field(default_factory=list)

    def source(self) -> str:
        code = self.code
        if not FULL:
            for old, new in self.replacements:
                if old not in code:
                    raise AssertionError(f"{self.where}: replace {old!r}: not in the block")
                code = code.replace(old, new)
        return code

    @property
    def where(self) -> str:
        page = self.page.relative_to(ROOT) if self.page.is_relative_to(ROOT) else self.page.name
        return f"{page}:{self.line}"


def parse_marker(text: str, block: Block) -> None:
    """Apply one ``docs-test:`` comment's directives to ``block``."""
    text = text.strip()
    if text.startswith("skip"):
        reason = text[len("skip") :].strip().strip("()")
        if not reason:
            raise AssertionError(f"{block.where}: a skipped block must say why")
        block.skip = reason
        return
    words = shlex.split(text)
    while words:
        word = words.pop(0)
        if word in ("slow", "slow,"):
            block.slow = True
        elif word == "replace" and len(words) >= 2:
            block.replacements.append((words.pop(0), words.pop(0)))
        else:
            raise AssertionError(f"{block.where}: unknown docs-test directive {word!r} in {text!r}")


def blocks(page: Path, text: str | None = None) -> list[Block]:
    """The runnable blocks of a page (``text``: its contents, default read from ``page``)."""
    text = page.read_text() if text is None else text
    out = []
    for match in _FENCE.finditer(text):
        kind = RUN.get(match["lang"].lower())
        if kind is None:
            continue
        line = text.count("\n", 0, match.start()) + 1
        block = Block(page, line, kind, textwrap.dedent(match["body"]))
        before = text[: match.start()].rstrip()
        marker = _MARK.fullmatch(before[before.rfind("<!--") :]) if before.endswith("-->") else None
        if marker:
            parse_marker(marker["text"], block)
        out.append(block)
    return out


_DRIVER = """
import json, subprocess, sys, traceback
ns = {"__name__": "__main__"}
for where, kind, code in json.load(open(sys.argv[1])):
    if kind == "python":
        try:
            exec(compile(code, where, "exec"), ns)
        except BaseException:
            traceback.print_exc()
            print(f"FAILED {where}", file=sys.stderr)
            sys.exit(1)
    else:
        sys.stdout.flush()
        if subprocess.run(["bash", "-euo", "pipefail", "-c", code]).returncode != 0:
            print(f"FAILED {where}", file=sys.stderr)
            sys.exit(1)
"""


def run_page(page_blocks: list[Block], workdir: Path) -> None:
    """Run a page's blocks in order in ``workdir`` (one process: the Python blocks share a namespace);
    the first failure raises, naming its block."""
    for name in LINKED:
        if not (workdir / name).exists():
            (workdir / name).symlink_to(ROOT / name)
    env = {**os.environ, "MPLBACKEND": "Agg", "SDL_VIDEODRIVER": "dummy", "PYTHONDONTWRITEBYTECODE": "1"}
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    todo = [(b.where, b.kind, b.source()) for b in page_blocks if not b.skip]
    (workdir / ".docs_blocks.json").write_text(json.dumps(todo))
    (workdir / ".docs_driver.py").write_text(_DRIVER)
    result = subprocess.run(
        [sys.executable, ".docs_driver.py", ".docs_blocks.json"],
        cwd=workdir,
        env=env,
        capture_output=True,
        text=True,
        timeout=1800,
    )
    if result.returncode != 0:
        failed = re.findall(r"^FAILED (.*)$", result.stderr, re.M)
        where = failed[-1] if failed else "?"
        block = next((b for b in page_blocks if b.where == where), None)
        raise AssertionError(
            f"{where}: the {block.kind if block else '?'} block failed (exit {result.returncode})\n"
            f"--- block\n{block.source() if block else ''}\n--- output\n"
            f"{result.stdout[-3000:]}{result.stderr[-3000:]}"
        )


def _params() -> list:
    params = []
    for page in PAGES:
        page_blocks = blocks(page)
        if not any(not b.skip for b in page_blocks):
            continue
        slow = any(b.slow and not b.skip for b in page_blocks)
        marks = [pytest.mark.slow] if slow else []
        params.append(pytest.param(page, id=str(page.relative_to(ROOT)), marks=marks))
    return params


@pytest.mark.parametrize("page", _params())
def test_every_block_of_the_page_runs(page, tmp_path):
    run_page(blocks(page), tmp_path)


def test_skipped_blocks_are_what_the_ci_runs_itself():
    """A block may be skipped only where ``.ci/run`` runs it (the Quickstart's make targets, the install)."""
    ci = (ROOT / ".ci" / "run").read_text() + (ROOT / "Makefile").read_text()
    for page in PAGES:
        for block in blocks(page):
            if block.skip:
                for line in block.code.splitlines():
                    command = line.split("#")[0].strip()
                    if command:
                        target = command.split()[-1] if command.startswith("make ") else command
                        assert target in ci, f"{block.where}: skipped {command!r}, which .ci/run does not run"


def test_a_broken_snippet_fails(tmp_path):
    """The runner is not a formality: a block that raises fails its page, and the error names the block."""
    page = tmp_path / "broken.md"
    text = "# A page\n\n```python\nx = 1\n```\n\nSome words.\n\n```python\nassert x == 2, 'x is 1'\n```\n"
    page.write_text(text)
    found = blocks(page)
    assert [b.kind for b in found] == ["python", "python"]
    with pytest.raises(AssertionError, match=r"broken.md:9: the python block failed"):
        run_page([Block(b.page, b.line, b.kind, b.code) for b in found], tmp_path)
    shell = tmp_path / "shell.md"
    shell.write_text("```bash\nfalse\necho never\n```\n")
    with pytest.raises(AssertionError, match="the shell block failed"):
        run_page(blocks(shell), tmp_path)


def test_markers_shrink_and_skip(tmp_path):
    page = tmp_path / "marked.md"
    page.write_text(
        '<!-- docs-test: slow replace "20000" "2" -->\n```bash\ntest $(( 20000 )) -eq 2\n```\n\n'
        "<!-- docs-test: skip (the CI runs it) -->\n```bash\nmake test\n```\n"
    )
    first, second = blocks(page)
    assert first.slow and first.replacements == [("20000", "2")] and second.skip == "the CI runs it"
    if not FULL:
        run_page([first], tmp_path)


def test_generated_pages_are_current():
    """``docs/results.md``, ``zoo.md``, ``experiments.md`` and ``guide/cli.md`` are what
    ``scripts/make_docs_pages.py`` writes from the reports, the zoo manifest, the probes' index and the
    command line itself."""
    result = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "make_docs_pages.py"), "--check"],
        capture_output=True,
        text=True,
    )
    assert result.returncode == 0, result.stderr
