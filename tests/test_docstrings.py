"""Every public name of payloadctl documents its parameters and return value in numpydoc form
(in the manner of python-control's docstring test): each parameter of the signature appears
under Parameters, and a function that returns something has a Returns section."""

from __future__ import annotations

import inspect
import re

import pytest

import payloadctl as pc

SKIP_PARAMS = {"self", "cls"}


def _sections(doc: str) -> dict:
    """Section title -> its text, for the numpydoc sections of a docstring."""
    parts = re.split(r"^\s*(\w[\w ]*)\n\s*-{3,}\s*$", doc, flags=re.M)
    return {title.strip(): text for title, text in zip(parts[1::2], parts[2::2])}


def _documented(text: str) -> set:
    names = set()
    for line in text.splitlines():
        m = re.match(r"^\s{0,8}(\*{0,2}[A-Za-z_][\w]*(?:\s*,\s*\*{0,2}[A-Za-z_]\w*)*)\s*(?::|$)", line)
        if m and not line.startswith(" " * 9):
            names.update(n.strip() for n in m.group(1).split(","))
    return names


def _check(obj, where: str, params_from=None) -> list[str]:
    doc = inspect.getdoc(obj) or ""
    problems = []
    sections = _sections(doc)
    sig = inspect.signature(params_from or obj)
    wanted = []
    for name, p in sig.parameters.items():
        if name in SKIP_PARAMS:
            continue
        wanted.append(("**" if p.kind is p.VAR_KEYWORD else "*" if p.kind is p.VAR_POSITIONAL else "") + name)
    if wanted:
        got = _documented(sections.get("Parameters", ""))
        missing = [w for w in wanted if w not in got and w.lstrip("*") not in got]
        if missing:
            problems.append(f"{where}: Parameters lacks {', '.join(missing)}")
    if params_from is None and sig.return_annotation not in (None, "None", inspect.Signature.empty) \
            and "Returns" not in sections and "Yields" not in sections:
        problems.append(f"{where}: no Returns section")
    return problems


def _public_names():
    return [n for n in pc.__all__ if n != "__version__" and not isinstance(getattr(pc, n), type(pc))]


@pytest.mark.parametrize("name", _public_names())
def test_public_docstrings(name):
    obj = getattr(pc, name)
    problems = []
    if inspect.isclass(obj):
        if issubclass(obj, BaseException) or issubclass(obj, Warning):
            assert inspect.getdoc(obj), name
            return
        problems += _check(obj, name, params_from=obj.__init__)
        for attr, member in vars(obj).items():
            if attr.startswith("_") or not callable(getattr(obj, attr)) or isinstance(member, property):
                continue
            problems += _check(getattr(obj, attr), f"{name}.{attr}")
        for base in obj.__mro__[1:]:  # methods inherited from payloadctl's own bases
            if base.__module__.startswith("payloadctl"):
                for attr in vars(base):
                    if not attr.startswith("_") and callable(getattr(base, attr)) and attr not in vars(obj):
                        problems += _check(getattr(obj, attr), f"{name}.{attr}")
    else:
        problems += _check(obj, name)
    assert not problems, "\n".join(problems)


def test_the_checker_finds_an_undocumented_parameter():
    def f(a: int, b: int) -> int:
        """Add.

        Parameters
        ----------
        a : int
            One.

        Returns
        -------
        int
        """
        return a + b

    assert _check(f, "f") == ["f: Parameters lacks b"]
