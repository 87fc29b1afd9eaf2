"""The documents point at what exists.

- Links: every relative link in README.md, docs/**/*.md, train/results/README.md,
  benchmarks/RESULTS.md and every Markdown file they link to (transitively) resolves, to a file
  that exists and, for `file.md#anchor`, to a heading of that file under GitHub's anchor rules
  (`github_anchor`). Links inside code (fenced blocks, `inline code`) are not links; absolute
  URLs are not checked (the tests run offline).
- Cited paths: every repository path those documents name in prose or inline code (`cited_paths`:
  it starts with a top-level folder, `train/results/table1.md`, or is a top-level file such as
  `pyproject.toml`; paths are from the repository root wherever the document is) exists; a
  pattern with `*` matches at least one file. Skipped: fenced blocks (commands, whose outputs
  need not exist), paths with a `<placeholder>`, `commit:path` (a file of another commit, for
  `git show`), gymnasium ids (`jaxmerge/IntentMerge-v0`), paths under runs/ (no such prefix).
- No tracker numbers ("issue 18", "#18"): they mean nothing to a reader.
- `.ci/run` runs the front page's set-up and test commands."""

from __future__ import annotations

import re
from pathlib import Path
from urllib.parse import unquote

import pytest

ROOT = Path(__file__).resolve().parents[1]
ENTRY_POINTS = ("README.md", "docs", "train/results/README.md", "benchmarks/RESULTS.md")
# A cited path starts with one of these folders or is one of these top-level files.
TOP_LEVEL_FOLDERS = ("jaxmerge", "train", "tests", "parity_tests", "benchmarks", "notebooks",
                     "scripts", "docs", "results", ".ci")
TOP_LEVEL_FILES = ("pyproject.toml", "setup.cfg", "setup.py", "Makefile", "LICENSE",
                   ".gitignore")

FENCE = re.compile(r"^\s*(```|~~~)")
INLINE_CODE = re.compile(r"(`+)(?:(?!\1).)+?\1")
# [text](target) and ![alt](target); the target may carry a "title" and may be in <...>.
INLINE_LINK = re.compile(
    r"!?\[(?:[^\[\]]|\[[^\]]*\])*\]\(\s*(<[^>]*>|[^)\s]+)(?:\s+\"[^\"]*\")?\s*\)")
REFERENCE_DEFINITION = re.compile(r"^\s{0,3}\[[^\]]+\]:\s*(<[^>]*>|\S+)")
HEADING = re.compile(r"^\s{0,3}(#{1,6})\s+(.*?)\s*#*\s*$")
HTML_ANCHOR = re.compile(r"<a\s+(?:name|id)=\"([^\"]+)\"")


def _prose_lines(text: str):
    """(line number, line) outside fenced code blocks."""
    fenced = False
    for number, line in enumerate(text.splitlines(), 1):
        if FENCE.match(line):
            fenced = not fenced
            continue
        if not fenced:
            yield number, line


def github_anchor(heading: str) -> str:
    """The anchor GitHub gives a heading's text (github-slugger): the rendered text (inline
    code, emphasis and link syntax dropped), lowercased, every character that is not a letter,
    digit, underscore, hyphen or space removed, each space made a hyphen."""
    text = re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", heading)
    text = text.replace("`", "").replace("*", "")
    text = text.strip().lower()
    text = "".join(c for c in text if c.isalnum() or c in "_- ")
    return text.replace(" ", "-")


def anchors(path: Path) -> set[str]:
    """The anchors of a Markdown file: its headings' (repeats get -1, -2, ... as on GitHub) and
    explicit <a name/id> ones."""
    seen: dict[str, int] = {}
    found = set()
    for _, line in _prose_lines(path.read_text()):
        found.update(HTML_ANCHOR.findall(line))
        match = HEADING.match(line)
        if not match:
            continue
        slug = github_anchor(match.group(2))
        count = seen.get(slug, 0)
        seen[slug] = count + 1
        found.add(slug if count == 0 else f"{slug}-{count}")
    return found


def links(path: Path) -> list[tuple[int, str]]:
    """(line number, target) of every link in a Markdown file, code excluded."""
    out, after_blank = [], True
    for number, line in _prose_lines(path.read_text()):
        line = INLINE_CODE.sub("", line)
        targets = [m.group(1) for m in INLINE_LINK.finditer(line)]
        # "[label]: target" defines a link only where no paragraph goes on (CommonMark).
        definition = REFERENCE_DEFINITION.match(line) if after_blank else None
        if definition:
            targets.append(definition.group(1))
        out += [(number, t[1:-1] if t.startswith("<") else t) for t in targets]
        after_blank = not line.strip() or definition is not None
    return out


# A path: a top-level folder and what follows it (path characters, `*` for a pattern, `<>` for a
# placeholder), or a top-level file; not inside a longer path, a URL, or `commit:path`.
_FOLDER = "|".join(re.escape(f) + "/" for f in TOP_LEVEL_FOLDERS)
_FILE = "|".join(re.escape(f) for f in TOP_LEVEL_FILES)
CITED_PATH = re.compile(
    rf"(?<![\w./:~$-])((?:{_FOLDER})[\w./*<>{{}}+-]*|(?:{_FILE})(?![\w-]|\.\w))")
GYMNASIUM_ID = re.compile(r"^jaxmerge/[A-Z][\w-]*-v\d+$")
LINK_TARGET = re.compile(r"\]\(\s*(?:<[^>]*>|[^)\s]+)(?:\s+\"[^\"]*\")?\s*\)")
TRACKER = re.compile(r"\b(?:issues?|pull requests?|PRs?|tickets?)\s+#?\d+|(?<![\w&/])#\d+\b",
                     re.IGNORECASE)


def cited_paths(path: Path) -> list[tuple[int, str]]:
    """(line number, path) of every repository path a Markdown file names outside fenced code
    blocks: in prose and in inline code, link targets excluded (`broken_links` checks those)."""
    out = []
    for number, line in _prose_lines(path.read_text()):
        line = LINK_TARGET.sub("]", line)
        for match in CITED_PATH.finditer(line):
            cited = match.group(1).rstrip(".,;:")
            if cited.endswith("**"):  # bold around a path
                cited = cited.rstrip("*")
            if "<" in cited or ">" in cited or "{" in cited or GYMNASIUM_ID.match(cited):
                continue
            out.append((number, cited))
    return out


def missing_paths(files, root: Path = ROOT) -> list[str]:
    """Every cited path of `files` that names nothing in the repository: 'file:line: path'."""
    problems = []
    for path in files:
        path = Path(path).resolve()
        for number, cited in cited_paths(path):
            where = f"{path.relative_to(root)}:{number}: {cited}"
            if "*" in cited:
                if not any(root.glob(cited.rstrip("/"))):
                    problems.append(f"{where} (no file matches)")
            elif not (root / cited).exists():
                problems.append(f"{where} (no such file or folder)")
            elif cited.endswith("/") and not (root / cited).is_dir():
                problems.append(f"{where} (not a folder)")
    return problems


def tracker_references(files, root: Path = ROOT) -> list[str]:
    """Every tracker number ("issue 18", "#18") in `files`, code included: 'file:line: text'."""
    problems = []
    for path in files:
        path = Path(path).resolve()
        for number, line in enumerate(path.read_text().splitlines(), 1):
            problems += [f"{path.relative_to(root)}:{number}: {m.group(0)}"
                         for m in TRACKER.finditer(line)]
    return problems


def is_external(target: str) -> bool:
    return re.match(r"^[a-zA-Z][a-zA-Z0-9+.-]*:", target) is not None or target.startswith("//")


def broken_links(files, root: Path = ROOT) -> list[str]:
    """Every relative link of `files`, and of the Markdown files they link to, that does not
    resolve: 'file:line: target (why)'."""
    problems, queue, done = [], [Path(f).resolve() for f in files], set()
    anchor_cache: dict[Path, set[str]] = {}
    while queue:
        path = queue.pop()
        if path in done:
            continue
        done.add(path)
        for number, target in links(path):
            if is_external(target):
                continue
            file_part, _, anchor = target.partition("#")
            resolved = (path.parent / unquote(file_part)).resolve() if file_part else path
            where = f"{path.relative_to(root)}:{number}: {target}"
            if not resolved.exists():
                problems.append(f"{where} (no such file)")
                continue
            if root not in resolved.parents and resolved != root:
                problems.append(f"{where} (outside the repository)")
                continue
            if resolved.suffix == ".md":
                queue.append(resolved)
                if anchor:
                    known = anchor_cache.setdefault(resolved, anchors(resolved))
                    if unquote(anchor).lower() not in known:
                        problems.append(f"{where} (no heading with anchor #{anchor})")
    return problems


def documents(root: Path = ROOT) -> list[Path]:
    out = []
    for entry in ENTRY_POINTS:
        path = root / entry
        out += sorted(path.rglob("*.md")) if path.is_dir() else [path]
    return out


def test_every_relative_link_resolves():
    files = documents()
    assert ROOT / "README.md" in files and len(files) >= 2
    problems = broken_links(files)
    assert not problems, "broken links:\n" + "\n".join(problems)


def test_every_cited_path_exists():
    files = documents()
    assert all(f.exists() for f in files), [str(f) for f in files if not f.exists()]
    assert len(set().union(*({p for _, p in cited_paths(f)} for f in files))) > 50
    problems = missing_paths(files)
    assert not problems, "cited paths that do not exist:\n" + "\n".join(problems)


def test_no_document_cites_a_tracker_number():
    problems = tracker_references(documents())
    assert not problems, "tracker numbers (say what was meant instead):\n" + "\n".join(problems)


def test_the_check_finds_missing_paths_and_tracker_numbers(tmp_path):
    (tmp_path / "docs").mkdir()
    (tmp_path / "train" / "results").mkdir(parents=True)
    (tmp_path / "train" / "results" / "a.json").write_text("{}")
    (tmp_path / "pyproject.toml").write_text("")
    (tmp_path / "README.md").write_text(
        "`train/results/a.json`, train/results/, **train/results/a.json**, `train/results/*.json`\n"
        "`pyproject.toml`, `train/results/<name>/`, `abc123:train/results/gone.json`\n"
        "`jaxmerge/IntentMerge-v0`, `runs/x/eval.json`, ~/.cache/jaxmerge/xla, https://x.org/docs/y\n"
        "[a link's text](train/results/not-checked-here.json), `tests/test_x.py:12`\n"
        "```\npython -m train.reproduce --out train/results/fresh\n```\n"
        "docs/missing.md and `train/results/*.csv` and train/results/a.json/ and setup.cfg.\n"
        "Issue 18 asked it; issues 3 and 4; see #12; PR #7; not: a (#) cell, 2 # 3, &#8212;\n")
    readme = tmp_path / "README.md"
    assert missing_paths([readme], root=tmp_path) == [
        "README.md:4: tests/test_x.py (no such file or folder)",
        "README.md:8: docs/missing.md (no such file or folder)",
        "README.md:8: train/results/*.csv (no file matches)",
        "README.md:8: train/results/a.json/ (not a folder)",
        "README.md:8: setup.cfg (no such file or folder)",
    ]
    assert [p.split(": ", 1)[1] for p in tracker_references([readme], root=tmp_path)] == [
        "Issue 18", "issues 3", "#12", "PR #7"]


def test_the_check_finds_broken_links_and_anchors(tmp_path):
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "a.md").write_text(
        "# A\n\n## The sender's reward\n\n## Repeated\n\n## Repeated\n")
    (tmp_path / "README.md").write_text(
        "[good](docs/a.md#the-senders-reward) [second](docs/a.md#repeated-1)\n"
        "[missing file](docs/b.md) [missing anchor](docs/a.md#the-sender-reward)\n"
        "![missing image](img.png) [self](#nowhere) [web](https://example.org/x.md)\n"
        "`[in code](docs/c.md)`\n```\n[in a fence](docs/d.md)\n```\n"
        "a paragraph that goes on\n[1, 1]: not a definition\n\n[ref]: docs/e.md\n")
    problems = broken_links([tmp_path / "README.md"], root=tmp_path)
    assert [p.split(": ", 1)[1] for p in problems] == [
        "docs/b.md (no such file)",
        "docs/a.md#the-sender-reward (no heading with anchor #the-sender-reward)",
        "img.png (no such file)",
        "#nowhere (no heading with anchor #nowhere)",
        "docs/e.md (no such file)",
    ]


@pytest.mark.parametrize("heading, anchor", [
    ("Training speed: the default learner against its targets",
     "training-speed-the-default-learner-against-its-targets"),
    ("The sender's reward", "the-senders-reward"),
    ("Is the scenario worth learning?", "is-the-scenario-worth-learning"),
    ("Whole run vs. chunks", "whole-run-vs-chunks"),
    ("The SB3-shaped DQN (presets `fast` and `paper`)",
     "the-sb3-shaped-dqn-presets-fast-and-paper"),
    ("95 % CIs, **bold** and [a link](x.md)", "95--cis-bold-and-a-link"),
    ("snake_case stays", "snake_case-stays"),
])
def test_anchors_follow_github(heading, anchor):
    assert github_anchor(heading) == anchor


def _code_block_after(text: str, heading: str) -> list[str]:
    """The lines of the first fenced code block in the section `heading` of a Markdown text."""
    section = text.split(f"\n{heading}\n", 1)[1].split("\n## ", 1)[0]
    return section.split("```", 2)[1].splitlines()[1:]


def _ci_commands_after(script: list[str], marker: str) -> list[str]:
    start = script.index(marker) + 1
    end = next((i for i in range(start, len(script)) if script[i].startswith("#")), len(script))
    return [line for line in script[start:end] if line.strip()]


def test_ci_runs_the_readme_commands():
    readme = (ROOT / "README.md").read_text()
    script = (ROOT / ".ci" / "run").read_text().splitlines()
    tests = _code_block_after(readme, "## Tests")
    assert " && ".join(_ci_commands_after(script, '# README.md, "Tests":')) == " && ".join(tests)
    setup = _code_block_after(readme, "## Set-up")[0].split(" && ")[-1]
    ci_setup = _ci_commands_after(script, '# README.md, "Set-up":')
    assert [line.replace("python -m ", "").replace(" --quiet", "") for line in ci_setup] == [setup]
