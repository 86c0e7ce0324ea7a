"""Griffe extension for the documentation build: reST markup in docstrings -> Markdown.

reciperl's docstrings are Google style (``Args:`` / ``Returns:`` sections, parsed by mkdocstrings),
but their prose uses a few reStructuredText constructs that Markdown would show verbatim:

- Sphinx roles, ``:func:`name```, ``:class:`~pkg.mod.Name```, ``:math:`x^2```: become code spans
  (``~a.b.C`` shows as ``C``, as in Sphinx);
- ``.. math::`` directives: become fenced TeX blocks (the site loads no math renderer, so that it
  builds and reads offline);
- a paragraph ending in ``::`` (a literal-block marker): ends in ``:``; the indented block after it
  is already a Markdown code block.

The site shows members without docstrings too (their signatures are the API: protocol methods,
distribution methods, dataclass fields, ...), except undocumented attributes that exist only on
instances (``self.x = ...`` in ``__init__``), which are implementation state: they are dropped.

Recipe fields are declared as ``name: type = _f(default, "one-line doc", choices=(...))``
(``reciperl.recipe.config``); such a field is shown with ``default`` as its value and the doc (and
choices) as its docstring, which is what ``reciperl recipe show`` prints too.

Only what mkdocstrings renders changes; the sources are left alone. Loaded from
``mkdocs.yml`` (``plugins: mkdocstrings: handlers: python: options: extensions``).
"""

from __future__ import annotations

import re
from typing import Any

import griffe

_ROLE = re.compile(r":(?:py:)?(?:func|class|meth|mod|attr|data|exc|obj|const|math):`(~?)([^`]+)`")
_MATH = re.compile(r"^(\s*)\.\. math::\s*(.*)$")


def _role(match: re.Match[str]) -> str:
    tilde, text = match.groups()
    if tilde:
        text = text.rsplit(".", 1)[-1]
    return f"`{text}`"


def _indent(line: str) -> int:
    return len(line) - len(line.lstrip())


def rst_to_markdown(text: str) -> str:
    lines = text.splitlines()
    out: list[str] = []
    i = 0
    while i < len(lines):
        line = lines[i]
        m = _MATH.match(line)
        if m:
            pad, inline = m.group(1), m.group(2).strip()
            body = [inline] if inline else []
            i += 1
            while i < len(lines) and (not lines[i].strip() or _indent(lines[i]) > len(pad)):
                body.append(lines[i])
                i += 1
            while body and not body[-1].strip():
                body.pop()
            while body and not body[0].strip():
                body.pop(0)
            cut = min((_indent(b) for b in body if b.strip()), default=0)
            if out and out[-1].strip():
                out.append("")
            out.append(f"{pad}```tex")
            out.extend(f"{pad}{b[cut:]}" if b.strip() else "" for b in body)
            out.append(f"{pad}```")
            if i < len(lines) and lines[i].strip():
                out.append("")
            continue
        if line.rstrip().endswith("::") and not line.lstrip().startswith(".."):
            stripped = line.rstrip()[:-2].rstrip()
            line = f"{stripped}:" if stripped.strip() else ""
        out.append(line)
        i += 1
    return _ROLE.sub(_role, "\n".join(out))  # on the whole text: a role may wrap across lines


class RstToMarkdown(griffe.Extension):
    """Rewrite each object's docstring before mkdocstrings parses and renders it."""

    def on_object(self, *, obj: griffe.Object, **kwargs: Any) -> None:
        if obj.docstring is not None and not obj.is_alias:
            obj.docstring.value = rst_to_markdown(obj.docstring.value)


def _literal(expr: Any) -> str:
    text = str(expr)
    return text[1:-1] if len(text) >= 2 and text[0] == text[-1] and text[0] in "'\"" else text


class RecipeFieldDocs(griffe.Extension):
    """``x: T = _f(default, "doc", choices=(...))`` -> value ``default``, docstring ``doc``."""

    def on_class(self, *, cls: griffe.Class, **kwargs: Any) -> None:
        for member in cls.members.values():
            if member.is_alias or not member.is_attribute or member.docstring is not None:
                continue
            value = member.value
            if not (isinstance(value, griffe.ExprCall) and str(value.function) == "_f"):
                continue
            args = [a for a in value.arguments if not isinstance(a, griffe.ExprKeyword)]
            kw = {a.name: a.value for a in value.arguments if isinstance(a, griffe.ExprKeyword)}
            if len(args) < 2:
                continue
            doc = _literal(args[1])
            if "choices" in kw:
                doc += "\n\nChoices: " + ", ".join(f"`{_literal(c)}`" for c in getattr(kw["choices"], "elements", [])) + "."
            member.value = args[0]
            member.docstring = griffe.Docstring(doc, parent=member)
        init = cls.members.get("__init__")
        if init is not None and not init.is_alias and init.is_function:
            for param in init.parameters:
                d = param.default
                if isinstance(d, griffe.ExprCall) and str(d.function) == "_f" and d.arguments:
                    param.default = d.arguments[0]


class HideUndocumentedInstanceAttributes(griffe.Extension):
    """Drop ``self.x = ...`` attributes that have no docstring of their own."""

    def on_class(self, *, cls: griffe.Class, **kwargs: Any) -> None:
        for name, member in list(cls.members.items()):
            if (not member.is_alias and member.is_attribute and member.docstring is None
                    and "instance-attribute" in member.labels and "class-attribute" not in member.labels):
                cls.del_member(name)
