"""The architecture as a test: the import-linter contracts hold, no sub-package imports the
package root, files stay small, no ticket numbers in the code, and docs/architecture.md's
generated part is up to date with the contracts and the sub-packages' docstrings."""

from __future__ import annotations

import ast
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("svo_infer", "diffusion")
MAX_LINES = 650  # "no file over ~600 lines"


def _modules(package):
    return sorted((ROOT / package).rglob("*.py"))


def test_import_contracts_hold():
    """``lint-imports`` (import-linter) keeps every contract of ``.importlinter``."""
    exe = Path(sys.executable).with_name("lint-imports")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "importlinter.cli"]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run([*cmd, "--no-cache"], cwd=ROOT, capture_output=True, text=True, env=env, timeout=300)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "0 broken" in out.stdout and "3 kept" in out.stdout, out.stdout


def test_no_sub_package_imports_the_package_root():
    """Inside ``svo_infer``, only the root ``__init__`` and the CLI may use ``svo_infer``'s
    root names; everything else imports from the sub-package that owns a name."""
    bad = []
    for path in _modules("svo_infer"):
        rel = path.relative_to(ROOT)
        if rel.as_posix() in ("svo_infer/__init__.py", "svo_infer/cli.py", "svo_infer/__main__.py"):
            continue
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom) and node.module == "svo_infer" and node.level == 0:
                names = [a.name for a in node.names]
                if names != ["sim"]:
                    bad.append(f"{rel}:{node.lineno}: from svo_infer import {', '.join(names)}")
            elif isinstance(node, ast.Import) and any(a.name == "svo_infer" for a in node.names):
                bad.append(f"{rel}:{node.lineno}: import svo_infer")
    assert not bad, "\n".join(bad)


def test_files_stay_small():
    long = [f"{p.relative_to(ROOT)}: {n} lines" for pkg in PACKAGES for p in _modules(pkg)
            if (n := len(p.read_text(encoding="utf-8").splitlines())) > MAX_LINES]
    assert not long, "\n".join(long)


def test_no_ticket_numbers_in_code_or_docs():
    pattern = re.compile(r"\bissue\s*#?\s*\d+|\bissue\d+|#1[0-9]\b(?!\w)")
    files = [p for pkg in (*PACKAGES, "examples", "scripts", "benchmarks", "experiments", "docs", "tests")
             for p in (ROOT / pkg).rglob("*") if p.suffix in (".py", ".md") and p.is_file()]
    files += [ROOT / "README.md", ROOT / "Makefile"]
    hits = []
    for p in files:
        if p == Path(__file__):
            continue
        for i, line in enumerate(p.read_text(encoding="utf-8").splitlines(), 1):
            if pattern.search(line) and "noqa" not in line:
                hits.append(f"{p.relative_to(ROOT)}:{i}: {line.strip()[:100]}")
    assert not hits, "\n".join(hits)


def test_architecture_page_is_generated_from_the_contracts():
    sys.path.insert(0, str(ROOT / "scripts"))
    try:
        import architecture_doc
    finally:
        sys.path.pop(0)
    text = (ROOT / "docs" / "architecture.md").read_text(encoding="utf-8")
    assert architecture_doc.render(text) == text, "run: python scripts/architecture_doc.py"
    assert architecture_doc.layers()[0] == ["data"] and architecture_doc.layers()[-1] == ["cli"]


@pytest.mark.parametrize("sub", ["data", "model", "infer", "temporal", "analysis", "workflows", "sim"])
def test_each_sub_package_says_what_it_owns_and_may_import(sub):
    import importlib

    mod = importlib.import_module(f"svo_infer.{sub}")
    doc = mod.__doc__ or ""
    assert len(doc.split()) >= 15, f"svo_infer.{sub} needs a docstring saying what it owns"
    assert "import" in doc.lower(), f"svo_infer.{sub}'s docstring should say what it may import"
    for name in mod.__all__:
        assert hasattr(mod, name), f"svo_infer.{sub}.__all__ names {name!r}, which it does not define"
