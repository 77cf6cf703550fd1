"""The documentation, run as written: every command and snippet of README.md and docs/*.md runs,
prints what the page shows, and the site builds with ``mkdocs build --strict``.

A page marks each fenced block it means to be run with an HTML comment on the line before it
(invisible on GitHub and in the site)::

    <!-- test: run -->              run it: ``python`` in a fresh interpreter, ``bash`` with bash
    <!-- test: run timeout=90 -->   the same, allowed 90 s (default 60)
    <!-- test: output -->           this block is what the run block before it prints (stdout)
    <!-- test: skip: <why> -->      not run here, and why (the whole suite, a server that runs
                                    until stopped, a benchmark of several minutes)

Every ``python``, ``bash``, ``sh``, ``shell`` and ``console`` block carries ``run`` or ``skip``.
The blocks of one page run in order in one fresh working directory, so a file one block writes
is there for the next (the checkout's top-level entries are linked into it, so
``benchmarks/...`` and ``.venv/bin/...`` resolve as from the checkout), with the interpreter's
``bin`` first on ``PATH``, as after ``source .venv/bin/activate``. Each Python block runs alone:
a snippet needs no earlier one.

HTTP examples address ``localhost:8000``: they go to an ``sdm serve`` that the test starts for
the page on a free port, on a fresh embedded Redis. It checks its model version on every decision
(``SDM_MODEL_REFRESH_SECONDS=0``), which is what a person sees who types the commands one after
the other (the default 0.1 s is shorter than any typing).

What a run prints must equal the output block, line by line, with these normalizations only:

- ``...`` in a shown output stands for any text (a timing, a time stamp, a generated id);
- spaces at the start and end of lines, and blank lines at the end, are ignored (``rich``
  centres a table's caption, which moves with the length of a timing in it);
- each command's output ends with a newline (``curl`` prints a JSON body without one, where a
  terminal puts the next prompt).

``rich`` tables are printed as in a terminal of :data:`COLUMNS` columns.
"""

from __future__ import annotations

import dataclasses
import os
import re
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from tests.servers import REPO, Service

#: The terminal width the examples' tables are shown at.
COLUMNS = 100
#: Languages of blocks that must be marked run or skip.
RUNNABLE = {"python": "python", "bash": "bash", "sh": "bash", "shell": "bash", "console": "bash"}
#: The service address the pages use.
ADDRESS = "localhost:8000"
MARKER = re.compile(r"^\s*<!--\s*test:\s*(?P<kind>run|output|skip)(?P<rest>.*?)\s*-->\s*$")
FENCE = re.compile(r"^(?P<indent>\s*)(?P<fence>`{3,}|~{3,})\s*(?P<info>[^`]*)$")
#: What a page's working directory links to from the checkout.
NOT_LINKED = {".git", "docs", "site", ".sdm"}


def pages() -> list[Path]:
    return [REPO / "README.md", *sorted((REPO / "docs").rglob("*.md"))]


def page_id(path: Path) -> str:
    return str(path.relative_to(REPO))


@dataclass
class Block:
    """A fenced code block of a page, with its marker."""

    page: Path
    line: int  # of the opening fence, from 1
    language: str
    text: str
    kind: str | None = None  # run, output, skip
    options: dict[str, str] = field(default_factory=dict)
    reason: str = ""
    output: Block | None = None  # the block showing what this one prints

    @property
    def where(self) -> str:
        return f"{page_id(self.page)}:{self.line}"


def parse(path: Path) -> list[Block]:
    """The fenced blocks of a page, each with the marker on the line before it, and each run
    block with the output block that follows it."""
    lines = path.read_text(encoding="utf-8").splitlines()
    blocks: list[Block] = []
    i = 0
    while i < len(lines):
        opening = FENCE.match(lines[i])
        if opening is None:
            i += 1
            continue
        indent, fence = opening["indent"], opening["fence"]
        info = opening["info"].strip().lstrip("{").strip().lstrip(".")
        language = info.split()[0].lower() if info else ""
        body: list[str] = []
        j = i + 1
        while j < len(lines) and not lines[j].strip().startswith(fence):
            body.append(lines[j][len(indent) :] if lines[j].startswith(indent) else lines[j])
            j += 1
        block = Block(path, i + 1, language, "\n".join(body) + "\n")
        before = next((lines[k] for k in range(i - 1, -1, -1) if lines[k].strip()), "")
        marker = MARKER.match(before)
        if marker is not None:
            block.kind = marker["kind"]
            rest = marker["rest"].strip()
            if block.kind == "skip":
                block.reason = rest.removeprefix(":").strip()
            else:
                block.options = dict(option.split("=", 1) for option in rest.split())
        blocks.append(block)
        i = j + 1
    runs: list[Block] = []
    for block in blocks:
        if block.kind == "run":
            runs.append(block)
        elif block.kind == "output":
            if not runs or runs[-1].output is not None:
                raise AssertionError(f"{block.where}: an output block with no run block before it")
            runs[-1].output = block
    return blocks


def problems(blocks: list[Block]) -> list[str]:
    """What is wrong with the marking of a page's blocks."""
    found = []
    for block in blocks:
        if block.language in RUNNABLE and block.kind not in ("run", "skip"):
            found.append(f"{block.where}: a {block.language} block without <!-- test: run -->")
        if block.kind == "skip" and not block.reason:
            found.append(f"{block.where}: <!-- test: skip --> says why: skip: <reason>")
        if block.kind == "run" and block.language not in RUNNABLE:
            found.append(f"{block.where}: cannot run a {block.language or 'plain'} block")
        unknown = set(block.options) - {"timeout"}
        if unknown:
            found.append(f"{block.where}: unknown options {sorted(unknown)}")
    return found


def matches(shown: str, printed: str) -> bool:
    """Whether ``printed`` is what ``shown`` claims, ``...`` standing for any text."""
    parts = [re.escape(part) for part in normalize(shown).split("...")]
    return re.fullmatch(".*?".join(parts), normalize(printed), flags=re.DOTALL) is not None


def normalize(text: str) -> str:
    return "\n".join(line.strip() for line in text.splitlines()).strip("\n")


def commands(script: str) -> list[str]:
    """The commands of a shell block, each with its continuation lines (a ``\\`` at the end of a
    line, or a quoted string over several lines): bash itself says when one is complete."""
    found: list[str] = []
    current: list[str] = []
    for line in script.splitlines():
        current.append(line)
        if line.rstrip().endswith("\\"):
            continue
        text = "\n".join(current)
        complete = subprocess.run(["bash", "-n"], input=text, capture_output=True, text=True)
        if complete.returncode == 0:
            found.append(text)
            current = []
    assert not current, f"an unfinished command: {chr(10).join(current)}"
    return found


def shell_script(block: Block, outputs: Path) -> str:
    """The block as a bash script that ends each command's output with a newline."""
    script = [
        "set -eo pipefail",
        # the file, and a newline if it does not end with one
        'show() { cat "$1"; if [ -s "$1" ] && [ -n "$(tail -c1 "$1")" ]; then echo; fi; }',
    ]
    for number, command in enumerate(commands(block.text)):
        if not command.strip() or command.lstrip().startswith("#"):
            continue
        out = outputs / f"{block.line}-{number}"
        script += ["{", command, f"}} > {out} || {{ status=$?; cat {out}; exit $status; }}"]
        script.append(f"show {out}")
    return "\n".join(script) + "\n"


class PageRun:
    """A page's blocks run in order, in one working directory, with a service if it needs one."""

    def __init__(self, path: Path, tmp: Path) -> None:
        self.path, self.tmp = path, tmp
        self.work = tmp / "work"
        self.work.mkdir()
        for entry in REPO.iterdir():
            if entry.name not in NOT_LINKED:
                (self.work / entry.name).symlink_to(entry)
        (tmp / "outputs").mkdir()
        self.service: Service | None = None
        bin_dir = Path(sys.executable).parent
        self.env = {k: v for k, v in os.environ.items() if not k.startswith("SDM_")}
        self.env.update(
            PATH=f"{bin_dir}{os.pathsep}{os.environ.get('PATH', '')}",
            VIRTUAL_ENV=str(bin_dir.parent),
            COLUMNS=str(COLUMNS),
            PYTHONUNBUFFERED="1",
        )
        self.env.pop("PYTHONPATH", None)

    def address(self) -> str:
        if self.service is None:
            self.service = Service(self.tmp / "service", env={"SDM_MODEL_REFRESH_SECONDS": "0"})
            self.service.start()
        return f"127.0.0.1:{self.service.port}"

    def stop(self) -> None:
        if self.service is not None:
            self.service.stop()

    def run(self, block: Block) -> str:
        text = block.text
        if ADDRESS in text:
            text = text.replace(f"http://{ADDRESS}", f"http://{self.address()}")
            text = text.replace(ADDRESS, self.address())
        block = dataclasses.replace(block, text=text)
        if RUNNABLE[block.language] == "python":
            script = self.tmp / f"snippet-{block.line}.py"
            script.write_text(block.text)
            command = [sys.executable, str(script)]
        else:
            script = self.tmp / f"commands-{block.line}.sh"
            script.write_text(shell_script(block, self.tmp / "outputs"))
            command = ["bash", str(script)]
        return command_output(command, self.work, self.env, block)


def command_output(command: list[str], cwd: Path, env: dict[str, str], block: Block) -> str:
    timeout = float(block.options.get("timeout", 60))
    try:
        result = subprocess.run(
            command, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout
        )
    except subprocess.TimeoutExpired:
        pytest.fail(f"{block.where}: still running after {timeout:.0f} s:\n{block.text}")
    if result.returncode != 0:
        pytest.fail(
            f"{block.where}: exit code {result.returncode}\n{block.text}\n"
            f"stdout:\n{result.stdout}\nstderr:\n{result.stderr}"
        )
    return result.stdout


@pytest.mark.parametrize("path", pages(), ids=page_id)
def test_every_block_is_marked(path: Path) -> None:
    assert problems(parse(path)) == []


def pages_with_examples() -> list[Path]:
    return [path for path in pages() if any(block.kind == "run" for block in parse(path))]


@pytest.mark.parametrize("path", pages_with_examples(), ids=page_id)
def test_the_examples_run_and_print_what_the_page_shows(path: Path, tmp_path: Path) -> None:
    blocks = [block for block in parse(path) if block.kind == "run"]
    page = PageRun(path, tmp_path)
    try:
        for block in blocks:
            started = time.monotonic()
            printed = page.run(block)
            if block.output is not None:
                assert matches(block.output.text, printed), (
                    f"{block.where} printed (in {time.monotonic() - started:.1f} s):\n{printed}\n"
                    f"{block.output.where} shows:\n{block.output.text}"
                )
    finally:
        page.stop()


def test_the_site_builds_strict(tmp_path: Path) -> None:
    """``mkdocs build --strict``: no broken link, no missing page, every API page renders."""
    result = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path)],
        cwd=REPO,
        env={**os.environ, "NO_MKDOCS_2_WARNING": "1"},
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr
    assert (tmp_path / "index.html").exists()


def test_the_readme_links_to_pages_that_exist() -> None:
    text = (REPO / "README.md").read_text(encoding="utf-8")
    links = re.findall(r"\]\((?!https?:|#)([^)#\s]+)", text)
    assert links, "the README links to the docs"
    assert [link for link in links if not (REPO / link).exists()] == []


def test_ci_runs_the_readmes_test_command() -> None:
    """The README's test command is the one block of its two commands that .ci/run runs."""
    readme = parse(REPO / "README.md")
    assert any(block.text.strip() == "scripts/test" for block in readme)
    assert "exec scripts/test" in (REPO / ".ci" / "run").read_text()


def test_the_marking_is_checked() -> None:
    """The parser sees markers, outputs and unmarked blocks; ``...`` matches any text."""
    page = REPO / "tests" / "data" / "docs-page.md"
    blocks = parse(page)
    assert [(b.language, b.kind) for b in blocks] == [
        ("bash", "run"),
        ("text", "output"),
        ("python", "skip"),
        ("python", None),
    ]
    assert blocks[0].output is blocks[1] and blocks[2].reason == "it never ends"
    assert problems(blocks) == [f"{page_id(page)}:17: a python block without <!-- test: run -->"]
    assert matches("simulated in ... s\nok", "simulated in 2.5 s  \nok\n\n")
    assert not matches("simulated in ... s\nok", "simulated in 2.5 s\nfailed")
    assert commands("echo a \\\n  b\ncurl -d '{\n  \"x\": 1}'\n# note\n") == [
        "echo a \\\n  b",
        "curl -d '{\n  \"x\": 1}'",
        "# note",
    ]
