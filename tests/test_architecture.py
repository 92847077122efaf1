"""The package's shape: one concept a module, no module over about 800 lines."""

from __future__ import annotations

from pathlib import Path

import hydrohaptic

SRC = Path(hydrohaptic.__file__).parent


def test_no_source_module_over_800_lines() -> None:
    sizes = {str(p.relative_to(SRC)): len(p.read_text(encoding="utf-8").splitlines())
             for p in SRC.rglob("*.py")}
    assert len(sizes) > 50  # the package was found
    too_long = {k: v for k, v in sizes.items() if v > 800}
    assert not too_long, f"split these modules by concept: {too_long}"
