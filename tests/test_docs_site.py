"""The documentation site's sources stay in step with the code (`make docs` builds it strictly)."""

from __future__ import annotations

import re
from pathlib import Path

from baselines import tasks

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"


def test_tasks_page_table_is_the_registry_table():
    assert tasks.markdown_table() in (DOCS / "tasks.md").read_text()


def test_every_module_has_an_api_page_entry():
    listed = set()
    for page in (DOCS / "api").glob("*.md"):
        listed |= set(re.findall(r"^::: ([\w.]+)$", page.read_text(), re.M))
    modules = set()
    for pkg in ("uavtrack_env", "baselines", "training"):
        for path in (ROOT / pkg).rglob("*.py"):
            rel = path.relative_to(ROOT).with_suffix("")
            if any(part.startswith("_") and part != "__init__" for part in rel.parts) or rel.name == "__main__":
                continue
            modules.add(".".join(rel.parts[:-1] if rel.name == "__init__" else rel.parts))
    assert not sorted(modules - listed), (
        f"modules without an API page entry (docs/api/*.md): {sorted(modules - listed)}"
    )
    assert not sorted(listed - modules), f"API entries naming no module: {sorted(listed - modules)}"


def test_every_page_is_in_the_nav():
    nav = (ROOT / "mkdocs.yml").read_text()
    pages = {p.relative_to(DOCS).as_posix() for p in DOCS.rglob("*.md")}
    assert {p for p in pages if f" {p}" not in nav} == set()
