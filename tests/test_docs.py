"""The documentation is part of the repository and agrees with the code (issue 16).

- Nothing a user gets (package, README, docs, examples, benchmarks, tests) points to a
  path outside the repository, such as the design notes the project started from.
- Every relative link of README.md and docs/*.md, and every repository path or ``.md``
  file they or the code name, exists.
- The parameter tables of docs/parameters.md state the defaults of the code.
"""
import ast
import dataclasses
import importlib
import re
from pathlib import Path

import pytest

from lambda_exu.controllers.cases import CASES
from lambda_exu.models.parameters import ManipulatorParameters

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
#: what a user of the repository gets, besides README.md
SOURCES = ("lambda_exu", "docs", "examples", "benchmarks", "tests")
TEXT = {".py", ".md", ".toml", ".txt", ".cfg", ".json"}
#: files the toolkit writes (``lambda-exu reproduce``), named in code and docs
GENERATED = {"REPORT.md"}
# paths outside the repository: the project's former design folder, parent folders,
# the machine it was written on (character classes keep this file from matching itself)
OUTSIDE = re.compile(r"shared[/]|/work[/]|/home[/]")
#: a relative path up the tree: allowed only while it stays inside the repository
UP = re.compile(r"(?:\.\.[/\\])+[\w./\\-]*")
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")
REPO_PATH = re.compile(r"`((?:lambda_exu|tests|examples|docs|benchmarks)/[\w./-]+)`")
MD_NAME = re.compile(r"[\w./-]+\.md\b")


def _files():
    out = [ROOT / "README.md"]
    for top in SOURCES:
        out += [p for p in sorted((ROOT / top).rglob("*"))
                if p.suffix in TEXT and p.is_file() and "__pycache__" not in p.parts]
    return out


def _markdown():
    return [ROOT / "README.md"] + sorted(DOCS.glob("*.md"))


def test_nothing_points_outside_the_repository():
    bad = []
    for path in _files():
        for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            up = [m for m in UP.findall(line)
                  if not (path.parent / m).resolve().is_relative_to(ROOT)]
            if OUTSIDE.search(line) or up:
                bad.append(f"{path.relative_to(ROOT)}:{n}: {line.strip()}")
    assert not bad, "references outside the repository:\n" + "\n".join(bad)


def test_docs_exist_and_index_links_them_all():
    pages = {p.name for p in DOCS.glob("*.md")} - {"index.md"}
    assert {"parameters.md", "reduction.md", "internal-dynamics.md", "exudyn-notes.md",
            "ee-feedback.md"} <= pages
    linked = {Path(m).name for m in LINK.findall((DOCS / "index.md").read_text())}
    assert pages <= linked, f"not linked from docs/index.md: {sorted(pages - linked)}"


def _anchors(path: Path) -> set:
    """GitHub's heading anchors of a markdown file."""
    out = set()
    for line in path.read_text(encoding="utf-8").splitlines():
        if line.startswith("#"):
            title = line.lstrip("#").strip().lower()
            out.add(re.sub(r"[^\w\- ]", "", title).replace(" ", "-"))
    return out


@pytest.mark.parametrize("page", _markdown(), ids=lambda p: p.name)
def test_relative_links_resolve(page):
    text = page.read_text(encoding="utf-8")
    bad = []
    for target in LINK.findall(text):
        if re.match(r"[a-z]+:", target):  # http:, https:, mailto:
            continue
        file, _, anchor = target.partition("#")
        dest = (page.parent / file).resolve() if file else page
        if ROOT not in dest.parents and dest != ROOT:
            bad.append(f"{target}: outside the repository")
        elif not dest.exists():
            # pictures under docs/images/ are produced on another branch and merged
            # separately: a missing one is not an error of this page
            if (DOCS / "images") in dest.parents:
                continue
            bad.append(f"{target}: no such file")
        elif anchor and dest.suffix == ".md" and anchor not in _anchors(dest):
            bad.append(f"{target}: no heading #{anchor}")
    for path in REPO_PATH.findall(text):
        if not (ROOT / path).exists():
            bad.append(f"`{path}`: no such file")
    assert not bad, f"{page.relative_to(ROOT)}:\n" + "\n".join(bad)


def test_markdown_files_named_in_code_exist():
    bad = []
    for path in _files():
        # this file names the pages relative to docs/ as data
        if path.suffix != ".py" or path == Path(__file__).resolve():
            continue
        for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            for name in MD_NAME.findall(line):
                if name not in GENERATED and not (ROOT / name).is_file():
                    bad.append(f"{path.relative_to(ROOT)}:{n}: {name}")
    assert not bad, "markdown files that do not exist (name them from the " \
        "repository root, e.g. docs/parameters.md):\n" + "\n".join(bad)


def _table_rows(text: str):
    """(name, value text) of the table rows whose first cell is a code name."""
    for m in re.finditer(r"^\| `([\w.]+)` \| ([^|]+) \|", text, re.M):
        yield m.group(1), m.group(2).strip()


def _code_value(name: str, params: ManipulatorParameters):
    if name.startswith("lambda_exu."):
        module, _, attr = name.rpartition(".")
        return getattr(importlib.import_module(module), attr)
    group, field = name.split(".")
    return getattr(getattr(params, group), field)


def test_parameter_tables_state_the_code_defaults():
    params = ManipulatorParameters()
    rows = dict(_table_rows((DOCS / "parameters.md").read_text(encoding="utf-8")))
    documented = {f"{g.name}.{f.name}" for g in dataclasses.fields(params)
                  for f in dataclasses.fields(getattr(params, g.name))
                  if g.name != "reduction"}  # reduction settings: docs/reduction.md
    assert documented <= set(rows), f"undocumented: {sorted(documented - set(rows))}"
    for name, text in rows.items():
        # literals, or a power of two written out (the ADC step 10.0 / 2**15)
        doc = ast.literal_eval(text) if "*" not in text else \
            eval(text, {"__builtins__": {}})
        code = _code_value(name, params)
        assert doc == pytest.approx(code, rel=1e-12), f"{name}: docs {text}, code {code!r}"


def test_reduction_settings_named_with_their_defaults():
    text = (DOCS / "reduction.md").read_text(encoding="utf-8")
    red = ManipulatorParameters().reduction
    for f in dataclasses.fields(red):
        value = getattr(red, f.name)
        assert re.search(rf"`reduction\.{f.name}` = {value:g}\b", text), f.name


def test_table1_matches_the_cases():
    text = (DOCS / "parameters.md").read_text(encoding="utf-8")
    rows = re.findall(r"^\| ([1-4]) \| (yes|no) \| (yes|no) \| ([\d.]+) \| ([\d.]+) \| "
                      r"([\d.]+) \| (elastic|rigid) \|$", text, re.M)
    assert sorted(int(r[0]) for r in rows) == [1, 2, 3, 4]
    for n, sched, comp, Pp, Pv, Iv, ff in rows:
        case = CASES[int(n)]
        assert (case.gain_scheduling, case.friction_compensation) == \
            (sched == "yes", comp == "yes"), n
        assert (case.gains.Pp, case.gains.Pv, case.gains.Iv) == \
            (float(Pp), float(Pv), float(Iv)), n
        assert case.feedforward == ff, n
