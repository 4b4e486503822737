"""The parameter tables of docs/physics.md, generated from the declared ``param()`` metadata.

    .venv/bin/python docs/make_param_tables.py           # rewrite the tables in docs/physics.md
    .venv/bin/python docs/make_param_tables.py --check   # exit 1 when they are out of date

A table sits between ``<!-- params:begin NAME -->`` and ``<!-- params:end -->``, NAME being the
TOML table it documents (``simulate``, ``effects.adhesion``, ...: :func:`param_tables`); everything
outside the markers is prose and left alone.  A table without a block (a new effect) gets a heading
and a block after the last one.  tests/test_docs_params.py fails when docs/physics.md differs from
what this script writes.
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PHYSICS = ROOT / "docs" / "physics.md"
BLOCK = re.compile(r"(<!-- params:begin (\S+) -->\n)(.*?)(<!-- params:end -->)", re.S)


def effects() -> dict[str, type]:
    """Effect name -> its Params class, in registry order."""
    from stainbake.effects import EFFECTS

    return dict(EFFECTS)


def param_tables() -> list[tuple[str, type]]:
    """(TOML table name, its params dataclass) of every table a preset or scene can set: the
    preset's stages, the scene's world and look, then every registered effect in registry order."""
    from stainbake.bake import BakeSettings, LookSettings
    from stainbake.config import AccumulateSettings, WorldSettings
    from stainbake.sdf import VoxelizeSettings
    from stainbake.sim.settings import SimSettings

    return [("voxelize", VoxelizeSettings), ("simulate", SimSettings), ("accumulate", AccumulateSettings),
            ("bake", BakeSettings), ("world", WorldSettings), ("look", LookSettings),
            *((f"effects.{name}", params) for name, params in effects().items())]


def _value(value) -> str:
    """A default as it is written in TOML."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, tuple):
        return "[" + ", ".join(_value(v) for v in value) + "]"
    return str(value)


def _cell(text: str) -> str:
    return str(text).replace("|", "\\|")


def table(params: type) -> str:
    """The markdown table of a params dataclass, one row per field (:func:`stainbake.params.describe`)."""
    from stainbake.params import describe

    lines = ["| parameter | default | unit | range | meaning |", "|---|---|---|---|---|"]
    for name, default, unit, valid, doc in describe(params):
        lines.append(f"| `{name}` | {_cell(_value(default))} | {_cell(unit or '-')} | {_cell(valid)} | {_cell(doc)} |")
    return "\n".join(lines) + "\n"


def render(text: str) -> str:
    """``text`` with every parameter block regenerated, and a heading and block for each table that
    has none appended after the last block (a new effect documents itself); raises ValueError
    naming an unknown table."""
    tables = dict(param_tables())

    def block(match: re.Match) -> str:
        name = match.group(2)
        if name not in tables:
            raise ValueError(f"unknown parameter table {name!r} in a params:begin marker; "
                             f"valid: {', '.join(tables)}")
        return match.group(1) + table(tables[name]) + match.group(4)

    text = BLOCK.sub(block, text)
    present = {m.group(2) for m in BLOCK.finditer(text)}
    new = [name for name in tables if name not in present]
    if not new:
        return text
    at = max((m.end() for m in BLOCK.finditer(text)), default=len(text.rstrip("\n")))
    added = "".join(f"\n\n#### {_heading(name)}\n\n<!-- params:begin {name} -->\n{table(tables[name])}"
                    "<!-- params:end -->" for name in new)
    return text[:at] + added + text[at:]


def _heading(name: str) -> str:
    return f"effect `{name.removeprefix('effects.')}`" if name.startswith("effects.") else f"`[{name}]`"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--check", action="store_true", help="exit 1 when docs/physics.md is out of date; write nothing")
    args = p.parse_args(argv)
    if str(ROOT) not in sys.path:        # document this checkout's code, not an installed copy
        sys.path.insert(0, str(ROOT))
    text = PHYSICS.read_text(encoding="utf-8")
    new = render(text)
    if args.check:
        if new != text:
            print(f"{PHYSICS} is out of date: run `python docs/make_param_tables.py`", file=sys.stderr)
        return int(new != text)
    if new != text:
        PHYSICS.write_text(new, encoding="utf-8")
        print(f"rewrote the parameter tables in {PHYSICS}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
