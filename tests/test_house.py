"""The house rules that a reader checks by eye, checked by the suite so that they stay true.

Rooms stay small (no file over 500 lines, the page's included, no function over 80, outside tests and benches),
the server's routes document what they answer, settings travel typed, and nothing cites a path outside the
repository.
"""
from __future__ import annotations

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("nwm", "server")
MAX_FILE_LINES, MAX_FUNCTION_LINES, MAX_README_LINES = 500, 80, 150


def sources(*folders: str) -> list[Path]:
    return sorted(p for folder in folders for p in (ROOT / folder).rglob("*.py"))


def test_no_file_over_500_lines():
    page = sorted((ROOT / "web").glob("*.*"))
    long = {str(p.relative_to(ROOT)): n for p in [*sources(*PACKAGES), *page]
            if (n := len(p.read_text().splitlines())) > MAX_FILE_LINES}
    assert not long, f"files over {MAX_FILE_LINES} lines: {long}"


def test_no_function_over_80_lines():
    long = {}
    for path in sources(*PACKAGES):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                lines = node.end_lineno - node.lineno + 1
                if lines > MAX_FUNCTION_LINES:
                    long[f"{path.relative_to(ROOT)}:{node.lineno} {node.name}"] = lines
    assert not long, f"functions over {MAX_FUNCTION_LINES} lines: {long}"


def test_every_route_declares_what_it_answers():
    undocumented = []
    for path in sources("server/routers"):
        for node in ast.walk(ast.parse(path.read_text())):
            if not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            for deco in node.decorator_list:
                if (isinstance(deco, ast.Call) and isinstance(deco.func, ast.Attribute)
                        and deco.func.attr in {"get", "post", "put", "patch", "delete"}):
                    keywords = {k.arg for k in deco.keywords}
                    if not keywords & {"response_model", "response_class"}:
                        undocumented.append(f"{path.name}:{node.lineno} {node.name}")
    assert not undocumented, f"routes without a response_model: {undocumented}"


def test_settings_travel_typed_in_the_server():
    reads = [f"{p.relative_to(ROOT)}:{i}" for p in sources("server")
             for i, line in enumerate(p.read_text().splitlines(), 1) if "settings.get(" in line]
    assert not reads, f"settings read from a dict with a repeated default: {reads}"


def test_nothing_cites_a_path_outside_the_repository():
    outside = re.compile(r"\.\./shared|shared/reference|reference/[\w.-]+|\b(nwm|nomad)-official\b|\bDESIGN(\.md)? §"
                         r"|(?<!#)cpu-budget|paper-notes|prototype-lessons|viser-1\.1\.1\.md|\breference §")
    texts = [*sources(*PACKAGES, "tests", "bench"), ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")),
             *sorted((ROOT / "configs").glob("*.yaml")), ROOT / "Makefile"]
    hits = [f"{p.relative_to(ROOT)}:{i}" for p in texts if p != Path(__file__)
            for i, line in enumerate(p.read_text().splitlines(), 1) if outside.search(line)]
    assert not hits, f"citations of files outside the repository (cite docs/ instead): {hits}"


def test_readme_is_an_entry():
    lines = (ROOT / "README.md").read_text().splitlines()
    assert len(lines) <= MAX_README_LINES, f"README has {len(lines)} lines"
    assert not [i for i, line in enumerate(lines, 1) if len(line) > 200]
    assert "make serve" in (ROOT / "README.md").read_text() and "make test" in (ROOT / "README.md").read_text()


def test_the_records_index_names_every_record_and_nothing_else():
    """docs/results/README.md lists each record here under the page that cites it (or as a traced lever): a new
    record goes into the index, a removed one out of it."""
    import re
    results = ROOT / "docs" / "results"
    on_disk = {p.name for p in results.iterdir() if p.is_file() and p.name != "README.md"}
    index = (results / "README.md").read_text()
    current, archive = index.split("## archive/")
    listed = set(re.findall(r"^- `([^`/]+)`", current, re.M))
    assert listed == on_disk, (sorted(on_disk - listed), sorted(listed - on_disk))
    archived = {p.name for p in (results / "archive").iterdir()}
    assert archived == set(re.findall(r"^- `([^`]+)`: ", archive, re.M))
