"""The documentation: the README as a front door, the site's pages and links, the generated pages.

``mkdocs build --strict`` (``make docs``, in CI) checks the site as built, anchors included;
these tests need no MkDocs and hold what it does not: the README's size and links, that the
generated pages (``touchdownd.docsgen``) are the committed ones, and that the configuration
reference names every key of the schema with what the shipped configuration sets.
"""

from __future__ import annotations

import dataclasses
import re
import typing
from pathlib import Path

import pytest
import yaml

from touchdownd import docsgen
from touchdownd.config import Config

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
README_MAX_BYTES = 12 * 1024

_FENCE = re.compile(r"^ *(```|~~~).*?^ *\1", re.S | re.M)
_CODE = re.compile(r"(`+).+?\1", re.S)
_LINK = re.compile(r"!?\[(?:[^\[\]]|\[[^\[\]]*\])*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")


def links(text: str) -> list[str]:
    """The targets of a Markdown text's inline links and images, outside code."""
    return _LINK.findall(_CODE.sub("", _FENCE.sub("", text)))


def relative(targets: list[str]) -> list[str]:
    """Links to files of the repository: no scheme, no bare anchor; the anchor dropped."""
    return [t.split("#")[0] for t in targets if not re.match(r"[a-z][a-z0-9+.-]*:", t) and not t.startswith("#")]


def doc_pages() -> list[Path]:
    return sorted(DOCS.rglob("*.md"))


def test_links_are_found_outside_code_only():
    text = "[a](x.md) `[b](y.md)` ![c](img/z.png) [d](https://e.org) [f](#g) [h](i.md#j)\n```\n[k](l.md)\n```\n"
    assert links(text) == ["x.md", "img/z.png", "https://e.org", "#g", "i.md#j"]
    assert relative(links(text)) == ["x.md", "img/z.png", "i.md"]


def test_the_readme_is_a_front_door_of_at_most_12_kb():
    size = (ROOT / "README.md").stat().st_size
    assert size <= README_MAX_BYTES, f"README.md is {size} bytes; move the detail into docs/ (limit {README_MAX_BYTES})"


def test_every_relative_link_of_the_readme_points_at_a_file():
    missing = [t for t in relative(links((ROOT / "README.md").read_text())) if not (ROOT / t).is_file()]
    assert not missing, f"README.md links to missing files: {missing}"


@pytest.mark.parametrize("page", doc_pages(), ids=lambda p: str(p.relative_to(DOCS)))
def test_every_relative_link_of_a_docs_page_points_at_a_file_in_docs(page):
    for t in relative(links(page.read_text())):
        target = (page.parent / t).resolve()
        assert target.is_relative_to(DOCS), f"{t}: outside docs/, which the site does not serve (use a code span)"
        assert target.is_file(), f"{t}: no such file"


def _nav_pages(nav: list[typing.Any]) -> list[str]:
    out: list[str] = []
    for item in nav:
        value = next(iter(item.values())) if isinstance(item, dict) else item
        out += _nav_pages(value) if isinstance(value, list) else [value]
    return out


def test_the_nav_lists_every_page_and_every_page_it_lists_exists():
    nav = _nav_pages(yaml.safe_load((ROOT / "mkdocs.yml").read_text())["nav"])
    missing = [p for p in nav if not (DOCS / p).is_file()]
    assert not missing, f"mkdocs.yml's nav names pages that do not exist: {missing}"
    # every page but the records' own READMEs (reached from records/index.md)
    pages = {str(p.relative_to(DOCS)) for p in doc_pages() if p.parent.parent != DOCS / "records"}
    assert sorted(pages - set(nav)) == [], "pages missing from mkdocs.yml's nav"


def test_the_generated_pages_are_the_committed_ones():
    for path, text in docsgen.pages(ROOT).items():
        assert path.read_text() == text, f"{path.relative_to(ROOT)} is stale: run python -m touchdownd.docsgen"


def test_the_home_page_is_the_readme_with_its_links_into_docs_made_relative():
    index = docsgen.index_page("See [install](docs/install.md) and `docs/records/`.\n")
    assert "[install](install.md)" in index and "`docs/records/`" in index


def _sections(page: str) -> dict[str, dict[str, str]]:
    """Heading key (``policy.search``) -> row key -> the row, of the configuration page."""
    out: dict[str, dict[str, str]] = {}
    section = ""
    for line in page.splitlines():
        if m := re.match(r"#+ `([^`]+)`$", line):
            section = m.group(1)
        elif line == "## Top level":
            section = ""
        elif m := re.match(r"\| `([a-z_0-9]+)` \|", line):
            out.setdefault(section, {})[m.group(1)] = line
    return out


def _schema_keys(cls: type, prefix: str) -> dict[str, set[str]]:
    """Section -> the keys a table must give, walking the schema as the loader does."""
    hints = typing.get_type_hints(cls)
    out: dict[str, set[str]] = {prefix: set()}
    for f in dataclasses.fields(cls):
        tp = hints[f.name]
        key = f"{prefix}.{f.name}" if prefix else f.name
        if dataclasses.is_dataclass(tp):
            out |= _schema_keys(typing.cast(type, tp), key)
        elif typing.get_origin(tp) is dict:
            out |= _schema_keys(typing.get_args(tp)[1], f"{key}.NAME")
        else:
            if f.name != "name":
                out[prefix].add(f.name)
            args = typing.get_args(tp)
            if typing.get_origin(tp) is tuple and args and dataclasses.is_dataclass(args[0]):
                out |= _schema_keys(args[0], f"{key}[i]")
    return {k: v for k, v in out.items() if v}


def test_the_configuration_page_gives_every_key_of_the_schema():
    page = _sections((DOCS / "configuration.md").read_text())
    want = _schema_keys(Config, "")
    assert {s: set(rows) for s, rows in page.items()} == want


def test_the_configuration_page_gives_the_configuration_s_values_the_schema_s_bounds_and_docs():
    cfg = docsgen.shipped_config()
    search = dataclasses.replace(cfg.policy.search, pan_scan_deg=45.0)
    changed = dataclasses.replace(cfg, policy=dataclasses.replace(cfg.policy, search=search))
    rows = _sections(docsgen.render(changed))
    # the configuration's value (the dataclass's own default is 0.0), the bounds, the unit
    row = rows["policy.search"]["pan_scan_deg"]
    assert row.startswith("| `pan_scan_deg` | number | 45.0 | [0.0, 90.0] | deg |")
    shipped = _sections(docsgen.render(cfg))
    assert "| number | 90.0 |" in shipped["policy.search"]["pan_scan_deg"]
    row = shipped["policy.approach"]["forward_gain"]
    assert "| [0.0, 10.0] |" in row and "forward = gain * cos(tilt to pad)" in row  # bounds and doc (metadata)
    assert "ground-station system ids whose commands are obeyed" in shipped["daemon"]["allowed_systems"]  # a comment
    assert "`touchdownd` / `precland`" in shipped["daemon"]["commit"]  # the class's choices
    assert "| required |" in shipped["cameras.NAME"]["kind"]
