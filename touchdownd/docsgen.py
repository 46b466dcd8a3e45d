"""The generated docs pages: the configuration reference from the schema, the home page from the README.

The schema is the dataclasses of ``touchdownd.config`` (and ``touchdownd.camera_model``);
each field gives the page its type, its bounds (``touchdownd.schema`` metadata), its
meaning (the bound's ``doc``, else the comment on or above the field in the source) and
its unit (the field name's suffix, as the config module says: ``_m``, ``_s``, ``_deg``,
...). Defaults are the shipped configuration's, read by the package's own loader with
the system file left out (``$TOUCHDOWND_SYSTEM_CONFIG`` = ""), so a vehicle's
``/etc/touchdownd`` never leaks into the page; entries of the named maps (``cameras.NAME``,
...) give the dataclass's defaults, since each entry is the file's own.

The site's home page, ``docs/index.md``, is generated too: the README with its links into
``docs/`` made relative (``index_page``), so the two never drift apart.

``python -m touchdownd.docsgen`` writes both pages into the checkout this package sits in
(``--root`` another); ``--check`` writes nothing and exits 1 if either differs.
``tests/test_docs.py`` holds the committed pages to this output, so they cannot go stale.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import io
import os
import re
import sys
import textwrap
import tokenize
import types
import typing
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from touchdownd import config as config_module
from touchdownd.config import Config, load_config

# the checkout this package sits in (the pages are a checkout's, not an installed package's)
ROOT = Path(__file__).resolve().parent.parent

# unit by the field name's suffix, longest first ("as each field's name says")
_UNITS = (
    ("_deg_s", "deg/s"),
    ("_m_s", "m/s"),
    ("_per_s", "per s"),
    ("_mm", "mm"),
    ("_px", "px"),
    ("_hz", "Hz"),
    ("_pct", "%"),
    ("_deg", "deg"),
    ("_m", "m"),
    ("_s", "s"),
)


@contextmanager
def _without_system_file() -> Iterator[None]:
    """The loader without the vehicle's own file: the shipped defaults only."""
    key = config_module.SYSTEM_CONFIG_ENV
    old = os.environ.get(key)
    os.environ[key] = ""
    try:
        yield
    finally:
        if old is None:
            del os.environ[key]
        else:
            os.environ[key] = old


def shipped_config() -> Config:
    """The configuration as shipped in the package, as ``load_config`` reads it."""
    with _without_system_file():
        return load_config()


def _md(text: str) -> str:
    """reST inline literals (````x````) as Markdown code spans."""
    return re.sub(r"``(.+?)``", r"`\1`", text)


def _cell(text: str) -> str:
    return _md(text).replace("|", "\\|").replace("\n", " ")


def _comments(cls: type) -> dict[str, str]:
    """Each field's source comment: on its own line(s) or lines just above it."""
    try:
        src = textwrap.dedent(inspect.getsource(cls))
    except (OSError, TypeError):
        return {}
    lines = src.splitlines()
    notes: dict[int, str] = {}
    for tok in tokenize.generate_tokens(io.StringIO(src).readline):
        if tok.type == tokenize.COMMENT:
            notes[tok.start[0]] = tok.string.lstrip("#").strip()
    out: dict[str, str] = {}
    body = ast.parse(src).body[0]
    assert isinstance(body, ast.ClassDef)
    for node in body.body:
        if not (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)):
            continue
        above: list[str] = []
        n = node.lineno - 1
        while n in notes and lines[n - 1].lstrip().startswith("#"):
            above.insert(0, notes[n])
            n -= 1
        own = [notes[i] for i in range(node.lineno, (node.end_lineno or node.lineno) + 1) if i in notes]
        if text := " ".join(above + own):
            out[node.target.id] = text
    return out


def _type_name(tp: Any) -> str:
    if dataclasses.is_dataclass(tp):
        return f"`{tp.__name__}`"
    simple = {float: "number", int: "integer", bool: "true/false", str: "string"}
    if tp in simple:
        return simple[tp]
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return f"list of {_type_name(args[0])}"
        return "[" + ", ".join(_type_name(a) for a in args) + "]"
    if origin is dict:
        return f"name: {_type_name(args[1])}"
    if isinstance(tp, types.UnionType) and type(None) in args:
        return " or ".join(_type_name(a) for a in args if a is not type(None)) + " or null"
    return str(tp)


def _value(v: Any) -> str:
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, tuple | list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    return repr(v)


def _choices(cls: type, name: str) -> tuple[str, ...] | None:
    """The allowed values of a string field: the class's ``NAMES`` tuple (``SPECTRA`` for ``spectrum``)."""
    up = name.upper()
    for cand in (f"{up}S", f"{up[:-2]}A" if up.endswith("UM") else ""):
        vals = getattr(cls, cand, None) if cand else None
        if isinstance(vals, tuple) and all(isinstance(x, str) for x in vals):
            return vals
    return None


def _allowed(cls: type, f: dataclasses.Field[Any], tp: Any) -> str:
    meta = f.metadata
    lo, hi = meta.get("lo"), meta.get("hi")
    parts = []
    if lo is not None or hi is not None:
        rng = f"[{'' if lo is None else lo}, {'' if hi is None else hi}]"
        parts.append(f"each in {rng}" if typing.get_origin(tp) is tuple else rng)
    if typing.get_origin(tp) is tuple and len(typing.get_args(tp)) == 2 and meta.get("ordered", True):
        if all(a is float for a in typing.get_args(tp)):
            parts.append("low <= high")
    if (ch := _choices(cls, f.name)) is not None:
        parts.append(" / ".join(f"`{c}`" for c in ch))
    return "; ".join(parts)


def _unit(name: str) -> str:
    return next((u for suffix, u in _UNITS if name.endswith(suffix)), "")


def _default(f: dataclasses.Field[Any]) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return dataclasses.MISSING


def _table(cls: type, shipped: Any | None) -> list[str]:
    """One row per field of ``cls``: key, type, default, allowed, unit, meaning."""
    hints = typing.get_type_hints(cls)
    notes = _comments(cls)
    rows = ["| key | type | default | allowed | unit | meaning |", "|---|---|---|---|---|---|"]
    for f in dataclasses.fields(cls):
        if f.name == "name":  # a named entry's key in its mapping
            continue
        tp = hints[f.name]
        if dataclasses.is_dataclass(tp) or typing.get_origin(tp) is dict:
            continue  # a section of its own
        if shipped is not None:
            default = _value(getattr(shipped, f.name))
        else:
            own = _default(f)
            default = "required" if own is dataclasses.MISSING else _value(own)
        meaning = f.metadata.get("doc") or notes.get(f.name, "")
        rows.append(
            f"| `{f.name}` | {_cell(_type_name(tp))} | {_cell(default)} | {_cell(_allowed(cls, f, tp))} "
            f"| {_unit(f.name)} | {_cell(meaning)} |"
        )
    return rows if len(rows) > 2 else []


def _doc(cls: type) -> list[str]:
    doc = cls.__doc__ or ""
    if not doc or doc.startswith(f"{cls.__name__}("):  # dataclasses' generated signature
        return []
    return [_md(inspect.cleandoc(doc)), ""]


def _section(key: str, cls: type, shipped: Any | None, depth: int) -> list[str]:
    """``key``'s heading, the class's docstring, its table, then its subsections."""
    out = [f"{'#' * depth} `{key}`", "", *_doc(cls)]
    if table := _table(cls, shipped):
        out += [*table, ""]
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        tp = hints[f.name]
        sub_shipped = getattr(shipped, f.name) if shipped is not None else None
        if dataclasses.is_dataclass(tp):
            out += _section(f"{key}.{f.name}", typing.cast(type, tp), sub_shipped, min(depth + 1, 4))
        elif typing.get_origin(tp) is tuple and dataclasses.is_dataclass(typing.get_args(tp)[0]):
            out += _section(f"{key}.{f.name}[i]", typing.get_args(tp)[0], None, min(depth + 1, 4))
    return out


def render(cfg: Config | None = None) -> str:
    """The page, for ``cfg`` (default: the shipped configuration)."""
    cfg = cfg if cfg is not None else shipped_config()
    out = [
        "# Configuration reference",
        "",
        "<!-- generated by `python -m touchdownd.docsgen` from touchdownd/config.py and",
        "touchdownd/camera_model.py: do not edit; tests/test_docs.py fails when it is stale -->",
        "",
        _md(inspect.cleandoc(config_module.__doc__ or "")),
        "",
        "Each table gives a section's keys: the type, the default (the shipped configuration's",
        "value; for an entry of a named map, which a file writes whole, the schema's, or",
        "*required*), the bounds and choices the schema states (the loader checks more, on",
        "some integers and between keys: `_validate` in `touchdownd/config.py`), the unit its",
        "name states, and what it means (the field's own note, or the comment beside it).",
        "",
        "## Top level",
        "",
        *_table(Config, cfg),
        "",
    ]
    hints = typing.get_type_hints(Config)
    for f in dataclasses.fields(Config):
        tp = hints[f.name]
        if typing.get_origin(tp) is dict:
            entry = typing.get_args(tp)[1]
            names = ", ".join(f"`{n}`" for n in getattr(cfg, f.name))
            out += [
                f"## `{f.name}`",
                "",
                f"A mapping of name: `{entry.__name__}` (below, as `{f.name}.NAME`). Shipped: {names or 'none'}.",
                "",
                *_section(f"{f.name}.NAME", entry, None, 3),
            ]
        elif dataclasses.is_dataclass(tp):
            out += _section(f.name, typing.cast(type, tp), getattr(cfg, f.name), 2)
    return "\n".join(out).rstrip("\n") + "\n"


def index_page(readme: str) -> str:
    """The site's home page: the README, its links into ``docs/`` made relative to ``docs/``."""
    return "<!-- generated by `python -m touchdownd.docsgen` from README.md: edit that -->\n\n" + readme.replace(
        "](docs/", "]("
    )


def pages(root: Path = ROOT) -> dict[Path, str]:
    """Every generated page of the checkout at ``root``, by path: the configuration reference
    (from the schema and the shipped defaults) and the home page (from ``README.md``)."""
    return {
        root / "docs" / "configuration.md": render(),
        root / "docs" / "index.md": index_page((root / "README.md").read_text()),
    }


def main(argv: list[str] | None = None) -> int:
    """Write (or ``--check``) the generated pages."""
    ap = argparse.ArgumentParser(prog="python -m touchdownd.docsgen", description=__doc__.splitlines()[0])
    ap.add_argument("--root", type=Path, default=ROOT, help="the checkout (default: %(default)s)")
    ap.add_argument("--check", action="store_true", help="exit 1 if a page differs, writing nothing")
    args = ap.parse_args(argv)
    try:
        todo = pages(args.root)
    except OSError as e:
        print(f"{e.filename}: {e.strerror or e}", file=sys.stderr)
        return 1
    stale = 0
    for path, text in todo.items():
        try:
            same = path.read_text() == text
        except FileNotFoundError:
            same = False
        except OSError as e:
            print(f"{path}: {e.strerror or e}", file=sys.stderr)
            return 1
        if same:
            continue
        if args.check:
            print(f"{path}: stale; run python -m touchdownd.docsgen", file=sys.stderr)
            stale += 1
            continue
        try:
            path.write_text(text)
        except OSError as e:
            print(f"{path}: cannot write ({e.strerror or e})", file=sys.stderr)
            return 1
        print(f"wrote {path}")
    return 1 if stale else 0


if __name__ == "__main__":
    sys.exit(main())
