"""MkDocs hook: the reference pages generated from the code at build time, so they cannot drift from it.

``<!-- generated: config -->`` becomes one table per config section (key, type, default, the field's
docstring), read from the dataclasses of ``hebbvision.config``; ``<!-- generated: cli -->`` becomes each
program's own options, taken from its ``--help`` (the config sections, listed on the configuration page,
left out).
"""

from __future__ import annotations

import ast
import contextlib
import dataclasses
import importlib
import inspect
import io
import itertools
import os
import re
import textwrap

PROGRAMS = [
    ("hebbvision-train", "train"),
    ("hebbvision-eval", "evaluate"),
    ("hebbvision-fly", "fly"),
    ("hebbvision-view", "view"),
    ("hebbvision-compare", "compare"),
    ("hebbvision-contrast", "contrast"),
    ("hebbvision-table", "table"),
    ("hebbvision-fault-table", "fault_table"),
]


def field_docs(cls) -> dict[str, str]:
    """Attribute docstrings (the string literal after each field) of a dataclass, by field name."""
    tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    body = tree.body[0].body
    docs = {}
    for node, following in itertools.pairwise(body):
        if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            if isinstance(following, ast.Expr) and isinstance(following.value, ast.Constant):
                docs[node.target.id] = " ".join(str(following.value.value).split())
    return docs


def _default(f: dataclasses.Field) -> str:
    if f.default is not dataclasses.MISSING:
        value = f.default
    elif f.default_factory is not dataclasses.MISSING:
        value = f.default_factory()
    else:
        return "(required)"
    return "null" if value is None else repr(value).replace("|", "\\|")


def config_reference() -> str:
    from hebbvision.config.parse import sections

    out = []
    for name, cls in sections().items():
        docs = field_docs(cls)
        out += [
            f"## `{name}`",
            "",
            " ".join((cls.__doc__ or "").split()),
            "",
            "| key | type | default | meaning |",
            "|---|---|---|---|",
        ]
        for f in dataclasses.fields(cls):
            kind = str(f.type).replace("|", "\\|")
            meaning = docs.get(f.name, "").replace("|", "\\|")
            out.append(f"| `{name}.{f.name}` | `{kind}` | `{_default(f)}` | {meaning} |")
        out.append("")
    return "\n".join(out)


def _help(module: str) -> str:
    """The program's --help text (its main prints it and exits)."""
    main = importlib.import_module(f"hebbvision.programs.{module}").main
    buffer = io.StringIO()
    os.environ["COLUMNS"] = "100"
    with contextlib.redirect_stdout(buffer), contextlib.suppress(SystemExit):
        main(["--help"])
    return buffer.getvalue()


def _own_groups(text: str, section_names) -> str:
    """The help without its usage line and without the groups of the config sections."""
    groups, current = [], None
    for line in text.splitlines():
        if re.match(r"^\S.*:$", line) and not line.startswith("usage:"):
            current = [line]
            groups.append(current)
        elif current is not None:
            current.append(line)
        elif not line.startswith(("usage:", " ")) and line.strip():
            groups.append([line])  # the description
    names = "|".join(map(re.escape, section_names))
    config_option = re.compile(rf"^\s+--({names})[. ]")
    kept = [g for g in groups if not any(config_option.match(line) for line in g)]
    return "\n".join("\n".join(g).rstrip() for g in kept).strip()


def cli_reference() -> str:
    from hebbvision.config.parse import sections

    out = []
    for prog, module in PROGRAMS:
        own = _own_groups(_help(module), list(sections()))
        out += [f"## `{prog}`", "", "```text", own, "```", ""]
    return "\n".join(out)


GENERATORS = {"<!-- generated: config -->": config_reference, "<!-- generated: cli -->": cli_reference}


def on_page_markdown(markdown: str, page, config, files) -> str:
    for marker, make in GENERATORS.items():
        if marker in markdown:
            markdown = markdown.replace(marker, make())
    return markdown
