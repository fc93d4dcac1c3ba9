"""The hand-written pages stay true to the code: links resolve and config keys exist."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from gs3lam.config import Config, iter_schema

ROOT = Path(__file__).resolve().parents[2]
PAGES = sorted((ROOT / "docs").rglob("*.md")) + [ROOT / "README.md", ROOT / "CHANGELOG.md"]
SECTIONS = "|".join(f.key for f in iter_schema(Config) if f.is_section)
KEY = re.compile(rf"(?<![\w.])((?:{SECTIONS})\.[a-z_]+)(?=[=`\s,)])")
LINK = re.compile(r"\]\(([^)\s]+)\)")
# Keys the datasets branch (issue 5) adds to DataConfig; the folder tutorial documents them.
# Empty this set once that branch is merged.
PENDING_KEYS: set[str] = set()  # keys the docs may name before the schema has them


def page_id(path: Path) -> str:
    return str(path.relative_to(ROOT))


@pytest.mark.parametrize("page", PAGES, ids=page_id)
def test_relative_links_resolve(page):
    for target in LINK.findall(page.read_text()):
        if re.match(r"[a-z]+://", target) or target.startswith("#"):
            continue
        path = (page.parent / target.split("#", 1)[0]).resolve()
        assert path.exists(), f"{page_id(page)} links to {target}, which does not exist"


@pytest.mark.parametrize("page", PAGES, ids=page_id)
def test_config_keys_named_in_pages_exist(page):
    known = {f.key for f in iter_schema(Config) if not f.is_section} | PENDING_KEYS
    named = set(KEY.findall(page.read_text()))
    unknown = sorted(named - known)
    assert not unknown, f"{page_id(page)} names config keys the schema lacks: {unknown}"


def test_the_key_pattern_finds_overrides_and_rejects_non_keys():
    text = "`tracking.iterations=40` and `mapping.use_dsr` but not gs3lam.rasterizer.reference"
    assert set(KEY.findall(text)) == {"tracking.iterations", "mapping.use_dsr"}
