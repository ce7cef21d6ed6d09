"""The stages share I/O through ``tsunami_io`` only: importing either stage's package, with
every one of its modules, never loads the other stage."""

from __future__ import annotations

import pkgutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _modules(package: str) -> list[str]:
    pkg_dir = ROOT / package
    return [package] + [m.name for m in
                        pkgutil.walk_packages([str(pkg_dir)], prefix=f"{package}.")]


def _loaded_after_import(modules: list[str]) -> set[str]:
    code = ("import importlib, sys\n"
            f"for m in {modules!r}:\n"
            "    importlib.import_module(m)\n"
            "print('\\n'.join(sorted(k.split('.')[0] for k in sys.modules)))\n")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                         text=True, check=True, timeout=300)
    return set(out.stdout.split())


def test_import_mps_core_does_not_import_swe_stage():
    loaded = _loaded_after_import(["mps_core"])
    assert "swe_stage" not in loaded
    assert "mps_core" in loaded


@pytest.mark.parametrize(("package", "other"), [("mps_core", "swe_stage"),
                                                ("swe_stage", "mps_core"),
                                                ("tsunami_io", "mps_core"),
                                                ("tsunami_io", "swe_stage")])
def test_no_module_of_a_package_imports_the_other_stage(package, other):
    loaded = _loaded_after_import(_modules(package))
    assert other not in loaded, f"importing {package}'s modules loads {other}"
