"""The README's examples run as written, and the docs state what the code and the data say.

**The README's shell blocks** (slow: they are end-to-end runs). Every ```` ```bash ```` block of
``README.md`` runs, in the README's order, as one ``bash`` script (``set -euo pipefail``) from
the root of a temporary copy of this checkout, so an example that fails as written fails here.
A block is skipped only when the line before it is ``<!-- readme-test: skip (REASON) -->``
(a display, a server, the set-up, the test suite itself), with that reason. The copy holds the
files git tracks or would track (``git ls-files --cached --others --exclude-standard``), the
rendered sample world linked in (rendered first when absent), and ``../shared/kitti`` linked
beside it, so the commands find the data where the README says; blocks that use
``../shared/kitti`` are skipped when it is absent. Annotations go to a temporary
``XDG_DATA_HOME``. After each block, ``git status`` of the copy (a throw-away repository of its
files) must be clean: the examples write only under git-ignored folders (``runs/``,
``report/``, ``recordings/`` ...) and never into tracked files. A block that depends on an
earlier one finds its outputs there: a test runs the earlier blocks first when they have not
run yet (``-k`` selects one).

**The docs** (fast): the README's length; every ``python -m`` module named in the README and
``docs/`` exists; every relative link and ``#anchor`` resolves; every ``--out``/``--save`` of a
README block is git-ignored; ``docs/architecture.md`` names every module of the tree and no
other; ``docs/benchmarks.md`` states exactly the figures of ``benchmarks/results/*.json``
(:mod:`benchmarks.summary`); the experiments table's MOTA and IDS equal its runs' ``cv.json``.
"""

from __future__ import annotations

import importlib.util
import json
import os
import re
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
README = REPO / "README.md"
DOCS = REPO / "docs"
SHARED = REPO.parent / "shared"
SKIP = re.compile(r"<!--\s*readme-test:\s*skip\s*\((?P<reason>[^)]+)\)\s*-->")
FENCE = re.compile(r"^(?P<indent>\s*)```(?P<lang>\S*)\s*$")
BLOCK_TIMEOUT_S = 900


@dataclass(frozen=True)
class Block:
    """One fenced block of the README: its first line number, language, text, skip reason."""

    line: int
    lang: str
    text: str
    skip: str | None

    @property
    def needs_kitti(self) -> bool:
        return "../shared/kitti" in self.text

    @property
    def name(self) -> str:
        first = next((ln for ln in self.text.splitlines() if ln.strip()), "")
        return f"README.md:{self.line} {first.strip()[:60]}"


def readme_blocks(text: str | None = None) -> list[Block]:
    """Every fenced block of the README, dedented to its fence."""
    lines = (README.read_text() if text is None else text).splitlines()
    blocks, i = [], 0
    while i < len(lines):
        m = FENCE.match(lines[i])
        if not m:
            i += 1
            continue
        indent, start = m["indent"], i
        body = []
        i += 1
        while i < len(lines) and lines[i].strip() != "```":
            body.append(lines[i][len(indent):] if lines[i].startswith(indent) else lines[i])
            i += 1
        previous = next((ln for ln in reversed(lines[:start]) if ln.strip()), "")
        skip = SKIP.search(previous)
        blocks.append(Block(start + 1, m["lang"], "\n".join(body) + "\n",
                            skip["reason"].strip() if skip else None))
        i += 1
    return blocks


BLOCKS = readme_blocks()
RUNNABLE = [b for b in BLOCKS if b.skip is None]


# ------------------------------------------------------------------ the README's shell blocks
class Workspace:
    """A temporary copy of the checkout in which the README's blocks run, in order."""

    def __init__(self, root: Path):
        self.root = root
        self.copy = root / REPO.name
        self.outcomes: dict[int, str | None] = {}     # block line -> None (ok) or the failure
        self._make_copy()

    def _make_copy(self) -> None:
        listed = subprocess.run(["git", "ls-files", "-z", "--cached", "--others",
                                 "--exclude-standard"], cwd=REPO, capture_output=True,
                                check=True).stdout.decode().split("\0")
        for name in filter(None, listed):
            source = REPO / name
            if source.is_file():
                target = self.copy / name
                target.parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(source, target)
        if any(not b.needs_kitti for b in RUNNABLE):
            from workbench.sim.sample_data import ensure_sample_data

            (self.copy / "sample_data").mkdir(exist_ok=True)
            (self.copy / "sample_data" / "rendered").symlink_to(ensure_sample_data())
        if SHARED.is_dir():
            (self.root / "shared").symlink_to(SHARED.resolve())
        git = ["git", "-c", "user.name=readme-test", "-c", "user.email=readme-test@localhost",
               "-c", "commit.gpgsign=false"]
        subprocess.run([*git, "init", "-q"], cwd=self.copy, check=True)
        # The linked sample is a symlink, which the ignore rule for its folder does not match.
        (self.copy / ".git" / "info" / "exclude").write_text("/sample_data/rendered\n")
        subprocess.run([*git, "add", "-A"], cwd=self.copy, check=True)
        subprocess.run([*git, "commit", "-q", "-m", "the checkout"], cwd=self.copy, check=True)
        self.env = {**os.environ,
                    "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}",
                    "PYTHONPATH": str(self.copy), "XDG_DATA_HOME": str(self.root / "xdg"),
                    "MPLBACKEND": "Agg"}

    def written_outside_ignored(self) -> list[str]:
        """What the blocks wrote or changed outside the git-ignored folders: tracked files
        changed, new files git would track, and ignored files that only a file pattern
        ignores (an ``.rrd`` is ignored anywhere, but ``tracker/models/x.rrd`` is no output
        folder)."""
        status = subprocess.run(["git", "status", "--porcelain", "--ignored",
                                 "--untracked-files=all"], cwd=self.copy, capture_output=True,
                                text=True, check=True).stdout.splitlines()
        stray = [line for line in status if not line.startswith("!! ")]
        ignored = [line[3:] for line in status if line.startswith("!! ")]
        if ignored:
            rules = subprocess.run(["git", "check-ignore", "-v", "--no-index", "--stdin"],
                                   cwd=self.copy, input="\n".join(ignored) + "\n",
                                   capture_output=True, text=True).stdout.splitlines()
            for line in rules:
                rule, _, path = line.partition("\t")
                source, _, pattern = rule.split(":", 2)
                if not (pattern.endswith("/") or pattern.startswith("/sample_data/")
                        or source.endswith("info/exclude")):
                    stray.append(f"!! {path} (ignored only by the file pattern {pattern!r})")
        return stray

    def run(self, block: Block) -> str | None:
        """Run ``block``; None when it succeeded and wrote only ignored files, else why not."""
        proc = subprocess.run(["bash", "-c", "set -euo pipefail\n" + block.text],
                              cwd=self.copy, env=self.env, capture_output=True, text=True,
                              timeout=BLOCK_TIMEOUT_S)
        if proc.returncode != 0:
            return (f"{block.name} exited {proc.returncode} as written in the README\n"
                    f"--- stdout (end)\n{proc.stdout[-3000:]}\n--- stderr (end)\n"
                    f"{proc.stderr[-3000:]}")
        stray = self.written_outside_ignored()
        if stray:
            return (f"{block.name} wrote outside the git-ignored folders (git status of the "
                    f"copy):\n" + "\n".join(stray[:20]))
        return None

    def run_through(self, block: Block) -> None:
        """Run the runnable blocks before ``block`` that have not run, then ``block``."""
        for earlier in RUNNABLE:
            if earlier.line > block.line:
                break
            if earlier.needs_kitti and not SHARED.joinpath("kitti").is_dir():
                continue
            if earlier.line not in self.outcomes:
                self.outcomes[earlier.line] = self.run(earlier)
            failure = self.outcomes[earlier.line]
            if failure is not None:
                prefix = "" if earlier is block else "an earlier block failed: "
                pytest.fail(prefix + failure, pytrace=False)


@pytest.fixture(scope="module")
def workspace(tmp_path_factory) -> Workspace:
    return Workspace(tmp_path_factory.mktemp("readme"))


@pytest.mark.slow
@pytest.mark.parametrize("block", [pytest.param(b, id=f"line{b.line}") for b in RUNNABLE])
def test_readme_block_runs_as_written(block: Block, workspace: Workspace):
    if block.needs_kitti and not (SHARED / "kitti").is_dir():
        pytest.skip(f"{block.name}: real KITTI data not found at {SHARED / 'kitti'}")
    workspace.run_through(block)


@pytest.mark.parametrize("block", [pytest.param(b, id=f"line{b.line}")
                                   for b in BLOCKS if b.skip is not None])
def test_readme_block_skipped_with_its_reason(block: Block):
    pytest.skip(f"{block.name}: {block.skip}")


# ------------------------------------------------------------------ the docs, fast
def test_readme_is_a_short_guide():
    assert len(README.read_text().splitlines()) <= 200


def test_every_readme_block_is_a_shell_block_the_test_sees():
    """A block in another language, or a skip marker with no reason, would escape the test."""
    assert RUNNABLE, "no runnable block found"
    assert all(b.lang == "bash" for b in BLOCKS), [b.name for b in BLOCKS if b.lang != "bash"]
    markers = len(re.findall(r"<!--\s*readme-test", README.read_text()))
    assert markers == sum(b.skip is not None for b in BLOCKS), \
        "a readme-test marker that is not on the line before a block, or has no (reason)"


def test_block_extraction_dedents_list_items_and_reads_markers():
    text = ("1. step\n\n   ```bash\n   echo a \\\n       b\n   ```\n\n"
            "<!-- readme-test: skip (needs a display) -->\n```bash\nrerun x\n```\n")
    a, b = readme_blocks(text)
    assert (a.text, a.skip, a.line) == ("echo a \\\n    b\n", None, 3)
    assert (b.text, b.skip) == ("rerun x\n", "needs a display")


def _docs() -> list[Path]:
    return [README, *sorted(DOCS.glob("*.md"))]


def test_modules_named_in_the_docs_exist():
    missing = set()
    for path in _docs():
        for name in re.findall(r"python -m ([a-z_][a-z0-9_.]*)", path.read_text()):
            name = name.rstrip(".")
            if importlib.util.find_spec(name) is None:
                missing.add(f"{path.name}: {name}")
    assert not missing, sorted(missing)


def _slug(heading: str) -> str:
    """GitHub's anchor of a heading."""
    text = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return text.replace(" ", "-")


def test_relative_links_and_anchors_resolve():
    broken = []
    for path in _docs():
        for target in re.findall(r"\]\(([^)\s]+)\)", path.read_text()):
            if re.match(r"[a-z]+:", target):
                continue
            file, _, anchor = target.partition("#")
            dest = (path.parent / file).resolve() if file else path
            if not dest.exists():
                broken.append(f"{path.name}: {target} (no such file)")
            elif anchor and dest.suffix == ".md":
                headings = re.findall(r"^#+ (.+)$", dest.read_text(), flags=re.M)
                if anchor not in {_slug(h) for h in headings}:
                    broken.append(f"{path.name}: {target} (no such heading)")
    assert not broken, broken


def test_what_the_readme_writes_is_git_ignored():
    outputs = {m for b in RUNNABLE
               for m in re.findall(r"--(?:out|save)\s+(\S+)", b.text)}
    assert outputs
    proc = subprocess.run(["git", "check-ignore", "--no-index", *sorted(outputs)], cwd=REPO,
                          capture_output=True, text=True)
    ignored = set(proc.stdout.split())
    assert outputs <= ignored, sorted(outputs - ignored)


def test_architecture_names_every_module_and_no_other():
    text = (DOCS / "architecture.md").read_text()
    tree = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard",
                           "tracker/*.py", "workbench/*.py"], cwd=REPO, capture_output=True,
                          text=True, check=True).stdout.split()
    missing = [m for m in tree if f"`{m}`" not in text]
    assert not missing, f"docs/architecture.md does not name: {missing}"
    named = set(re.findall(r"`((?:tracker|workbench)/[\w/]+\.py)`", text))
    assert named <= set(tree), sorted(named - set(tree))


def test_benchmarks_page_states_the_figures_of_the_json():
    from benchmarks import summary

    text = summary.DOC.read_text()
    assert summary.rewrite(text, summary.render()) == text, \
        "docs/benchmarks.md is not what benchmarks/results/*.json say: python -m " \
        "benchmarks.summary"


def test_experiments_table_is_its_runs_cv_json():
    rows = [ln for ln in (DOCS / "experiments.md").read_text().splitlines()
            if ln.startswith("|") and "`runs/cv_" in ln]
    assert len(rows) >= 4
    for row in rows:
        run = re.search(r"`runs/(cv_\w+)`", row)[1]
        cells = [c.strip() for c in row.strip("|").split("|")]
        nested = json.loads((REPO / "benchmarks" / "cv_runs" / run / "cv.json").read_text()
                            )["nested"]
        assert cells[1] == f"{100 * nested['mota']:.2f}", (run, cells[1])
        assert cells[5] == str(int(nested["ids"])), (run, cells[5])
