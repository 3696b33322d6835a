"""The package layout's rules, read from the source: no import cycle, not even one that a
function-level import would hide, and stage packages that do not reach back into the stages built on them."""

from __future__ import annotations

import ast
from pathlib import Path

import era

SRC = Path(era.__file__).parent
ROOT = SRC.parents[1]


def _modules() -> dict[str, Path]:
    out = {}
    for path in SRC.rglob("*.py"):
        parts = list(path.relative_to(SRC.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def _imports(name: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """Every ERA module that ``name`` imports, at the top or inside a function, with the packages
    that importing it runs (importing ``a.b.c`` runs ``a/__init__`` and ``a/b/__init__``)."""
    is_pkg = path.name == "__init__.py"
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        targets: list[str] = []
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = name.split(".") if is_pkg else name.split(".")[:-1]
                base = base[: len(base) - node.level + 1]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            targets = [module] + [f"{module}.{a.name}" for a in node.names]
        elif isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        for t in targets:
            parts = t.split(".")
            for i in range(1, len(parts) + 1):
                prefix = ".".join(parts[:i])
                if prefix in modules and prefix != name and not name.startswith(prefix + "."):
                    found.add(prefix)
    return found


def _graph() -> dict[str, set[str]]:
    modules = _modules()
    return {name: _imports(name, path, modules) for name, path in modules.items()}


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                return stack[stack.index(nxt):] + [nxt]
            if nxt not in state and (found := visit(nxt)):
                return found
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (found := visit(node)):
            return found
    return None


def test_no_module_imports_itself_back_through_any_path():
    assert _cycle(_graph()) is None, " -> ".join(_cycle(_graph()) or [])


def test_the_cycle_check_finds_a_cycle():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set()}) is None


#: Each stage and the stages built on it, which it never imports (not even in a function).
LATER_STAGES = {
    "era.world": ("era.artifacts", "era.forecast", "era.controllers", "era.retrieval", "era.train", "era.eval",
                  "era.reproduce", "era.cli"),
    "era.artifacts": ("era.forecast", "era.controllers", "era.retrieval", "era.train", "era.eval", "era.reproduce",
                      "era.cli"),
    "era.forecast": ("era.controllers", "era.retrieval", "era.train", "era.eval", "era.reproduce", "era.cli"),
    "era.retrieval": ("era.controllers", "era.train", "era.eval", "era.reproduce", "era.cli"),
    "era.controllers": ("era.train", "era.eval", "era.reproduce", "era.cli"),
    "era.train": ("era.reproduce", "era.cli"),
    "era.eval": ("era.reproduce", "era.cli"),
    "era.reproduce": ("era.cli",),
}


def _closure(graph: dict[str, set[str]], name: str) -> set[str]:
    """Every module that importing ``name`` imports, directly or not."""
    seen: set[str] = set()
    todo = [name]
    while todo:
        for dep in graph[todo.pop()] - seen:
            seen.add(dep)
            todo.append(dep)
    return seen


def test_no_stage_imports_a_stage_built_on_it():
    graph = _graph()
    for stage, later in LATER_STAGES.items():
        for name, deps in graph.items():
            if name == stage or name.startswith(stage + "."):
                assert not [d for d in deps if d.startswith(later)], name
    assert set(LATER_STAGES) | {"era.cli"} == {n for n in graph if n.count(".") == 1 and (SRC / n[4:]).is_dir()}


def test_the_benchmark_never_imports_training_nor_the_ablation():
    graph = _graph()
    for name in ("era.eval.protocol", "era.eval.robustness", "era.eval.metrics", "era.eval.report"):
        assert not [d for d in _closure(graph, name) if d.startswith(("era.train", "era.reproduce"))], name


def test_retrieval_imports_nothing_from_the_controllers_and_is_handed_the_coverage_fallbacks_teacher():
    """Retrieval's configs hold the search and the VPF teacher's settings from the stages below it
    (``era.forecast.config``, ``era.world.config``); the teacher's policy is handed to ``decide``."""
    graph = _graph()
    for name in (n for n in graph if n == "era.retrieval" or n.startswith("era.retrieval.")):
        assert not [d for d in _closure(graph, name) if d == "era.controllers" or d.startswith("era.controllers.")], name


def test_package_inits_import_nothing_heavy():
    """Importing a stage's config never pulls in its package's implementations."""
    for name, path in _modules().items():
        if path.name == "__init__.py" and name != "era":
            tree = ast.parse(path.read_text())
            assert not [n for n in tree.body if isinstance(n, (ast.Import, ast.ImportFrom))
                        and not (isinstance(n, ast.ImportFrom) and n.module == "__future__")], name


#: What a clone of the repository does not hold: the issue tracker and the design notes it was built from.
_OUTSIDE_REFERENCES = r"[Ii]ssue ?#?\d+|DESIGN §|shared/(?:DESIGN|STYLE|paper|notes)"


def test_no_source_or_test_file_cites_an_issue_or_a_document_outside_the_repository():
    import re

    pattern = re.compile(_OUTSIDE_REFERENCES)
    files = [*SRC.rglob("*.py"), *Path(__file__).parent.rglob("*.py"), *ROOT.glob("*.md"), *(ROOT / "docs").glob("*.md")]
    found = [f"{p.name}:{i}" for p in files for i, line in enumerate(p.read_text().splitlines(), 1)
             if pattern.search(line) and "_OUTSIDE_REFERENCES" not in line]
    assert not found, f"references a clone does not have: {found}"


def test_the_readme_is_short_and_every_docs_page_it_links_exists():
    import re

    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    assert len(readme.splitlines()) <= 250
    links = set(re.findall(r"\((docs/[\w.-]+\.md)", readme))
    assert {"docs/design.md", "docs/definitions.md", "docs/results.md", "docs/commands.md", "docs/hardening.md"} <= links
    assert all((ROOT / link).is_file() for link in links), links


def test_the_commands_page_is_what_the_cli_says():
    from era.cli.docs import commands_markdown

    page = (ROOT / "docs" / "commands.md").read_text(encoding="utf-8")
    assert page == commands_markdown(), "docs/commands.md is stale: run python -m era.cli.docs"


def _heading_anchors(text: str) -> set[str]:
    """The anchors GitHub gives a page's headings: lower case, punctuation but ``-`` and ``_`` dropped, spaces
    as ``-``; a repeated heading gets ``-1``, ``-2``, ..."""
    import re

    seen: dict[str, int] = {}
    for heading in re.findall(r"^#{1,6} (.*?)\s*$", text, re.M):
        slug = re.sub(r"[^\w\- ]", "", heading.lower()).replace(" ", "-")
        n = seen.get(slug, 0)
        seen[slug] = n + 1
        seen.setdefault(f"{slug}-{n}" if n else slug, 1)
    return set(seen)


def test_every_link_into_a_page_names_a_heading_it_has():
    import re

    pages = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    anchors = {p.resolve(): _heading_anchors(p.read_text(encoding="utf-8")) for p in pages}
    broken = []
    for page in pages:
        for target, anchor in re.findall(r"\]\(([\w./-]*\.md|)#([^)\s]+)\)", page.read_text(encoding="utf-8")):
            linked = (page.parent / target).resolve() if target else page.resolve()
            if linked in anchors and anchor not in anchors[linked]:
                broken.append(f"{page.name} -> {target or page.name}#{anchor}")
    assert not broken, f"links to headings that do not exist: {broken}"


def test_every_relative_link_and_image_in_the_docs_exists():
    import re

    pages = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    missing = [f"{page.name} -> {target}" for page in pages
               for target in re.findall(r"\]\(([^)\s#]+)(?:#[^)\s]*)?\)", page.read_text(encoding="utf-8"))
               if not re.match(r"[a-z]+:", target) and not (page.parent / target).exists()]
    assert not missing, f"links to files that do not exist (a link is relative to its page): {missing}"
