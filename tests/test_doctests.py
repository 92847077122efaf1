"""The examples in the package's docstrings run and give what they print.

Three had gone stale unseen (a contact's start 0.35 s for 0.36 s, an excitation's condition
number under 1e3 for 1.6e3, a convergence [True, True] for [False, True]): nothing ran them.
"""

from __future__ import annotations

import doctest
import importlib
import pkgutil

import pytest

import hydrohaptic


def _modules_with_examples() -> list[str]:
    names = []
    for info in pkgutil.walk_packages(hydrohaptic.__path__, "hydrohaptic."):
        spec = importlib.util.find_spec(info.name)
        origin = getattr(spec, "origin", None) if spec is not None else None
        if origin and origin.endswith(".py"):
            with open(origin, encoding="utf-8") as f:
                if ">>> " in f.read():
                    names.append(info.name)
    return sorted(names)


MODULES = _modules_with_examples()


def test_there_are_examples_to_run() -> None:
    assert len(MODULES) >= 40  # 67 modules carry examples (2026-12-21)


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name: str) -> None:
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS, verbose=False,
                             report=True)
    assert result.failed == 0, f"{result.failed} of {result.attempted} examples of {name}"
