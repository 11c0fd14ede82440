"""The house keeps its shape: layers import only downward, stages stay thin, every config
option is documented (issue 11)."""

from __future__ import annotations

import ast
import dataclasses
from pathlib import Path

import pytest

from pipeline import config as cfgmod

ROOT = Path(__file__).resolve().parents[1] / "pipeline"

#: Which top-level parts of the package each part may import (besides itself).
BASE = {"errors", "trial", "config", "progress", "parallel", "_check", "paper", "__init__"}
ALLOWED = {
    "base": {"base"},
    "io": {"base"},
    "dsp": {"base"},
    "model": {"base"},
    "synth": {"base", "io"},  # never model: synthetic data must not come from the fitted model
    "stages": {"base", "io", "dsp", "model", "synth"},
    "reporting": {"base", "io", "dsp", "model", "stages"},
    "workflows": {"base", "io", "dsp", "model", "synth", "stages", "reporting"},
    "cli": {"base", "io", "dsp", "model", "synth", "stages", "reporting", "workflows"},
}


def part_of(module: str) -> str:
    """``pipeline.stages.peaks`` -> ``stages``; base modules -> ``base``."""
    head = module.split(".")[1] if module.count(".") >= 1 else "__init__"
    return "base" if head in BASE else head


def module_name(path: Path) -> str:
    rel = path.relative_to(ROOT.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1] if len(parts) > 1 else parts
    return ".".join(parts)


def imports(path: Path) -> list[tuple[int, str]]:
    """Every ``pipeline.*`` module imported anywhere in the file (also inside functions)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    mod = module_name(path)
    pkg = mod if path.name == "__init__.py" else mod.rsplit(".", 1)[0]
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names if a.name.startswith("pipeline")]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")
                base = base[: len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if not target.startswith("pipeline"):
                continue
            for a in node.names:
                # `from .. import dsp` imports a module; `from .. import __version__` a name
                sub = f"{target}.{a.name}"
                rel = Path(*sub.split(".")[1:])
                is_module = (ROOT / rel).with_suffix(".py").exists() or (ROOT / rel).is_dir()
                out.append((node.lineno, sub if is_module else target))
    return out


SOURCES = sorted(p for p in ROOT.rglob("*.py") if "__pycache__" not in p.parts)


def test_the_rule_sees_upward_imports():
    """The checker itself: a relative import is resolved to its layer."""
    assert part_of("pipeline.stages.peaks") == "stages"
    assert part_of("pipeline.errors") == "base"
    assert part_of("pipeline.cli") == "cli"
    assert "reporting" not in ALLOWED["stages"] and "stages" not in ALLOWED["model"]


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: str(p.relative_to(ROOT)))
def test_no_module_imports_a_higher_layer(path):
    mine = part_of(module_name(path))
    bad = [f"line {n}: {target} ({part_of(target)})" for n, target in imports(path)
           if part_of(target) != mine and part_of(target) not in ALLOWED[mine]]
    assert not bad, f"{path.relative_to(ROOT)} ({mine}) imports upward: {bad}"


def test_reporting_is_imported_only_by_workflows_and_cli():
    users = {module_name(p) for p in SOURCES for _, t in imports(p)
             if part_of(t) == "reporting" and part_of(module_name(p)) != "reporting"}
    assert {part_of(u) for u in users} <= {"workflows", "cli"}, sorted(users)


def test_no_stage_uses_another_stages_private_names():
    stages = {p.stem for p in (ROOT / "stages").glob("*.py")}
    bad = []
    for path in (ROOT / "stages").glob("*.py"):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        aliases = {}
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.level == 1:
                if node.module in stages and node.module != "_common":
                    bad += [f"{path.name}: from .{node.module} import {a.name}"
                            for a in node.names if a.name.startswith("_")]
                if node.module is None:
                    aliases.update({a.asname or a.name: a.name for a in node.names
                                    if a.name in stages and a.name != "_common"})
        for node in ast.walk(tree):
            if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
                    and node.value.id in aliases and node.attr.startswith("_")):
                bad.append(f"{path.name}:{node.lineno}: {node.value.id}.{node.attr}")
    assert not bad, bad


def test_stages_are_thin():
    """No stage module over about 400 lines; stages hold under a third of the package."""
    lines = {p: len(p.read_text(encoding="utf-8").splitlines()) for p in SOURCES}
    stage_lines = {p.name: n for p, n in lines.items() if p.parent.name == "stages"}
    fat = {name: n for name, n in stage_lines.items() if n > 420}
    assert not fat, f"stage modules over ~400 lines: {fat}"
    share = sum(stage_lines.values()) / sum(lines.values())
    assert share < 1 / 3, f"pipeline/stages holds {share:.0%} of the package's lines"


#: The only broad handlers, each at a boundary where any failure is reported loudly with
#: the file named, never replaced by a default.
BROAD_EXCEPT_ALLOWED = {
    # ezc3d raises RuntimeError/ValueError/IOError/... on bad files: becomes an InputError
    # naming the file
    "io/c3d.py",
    # one bad trial never stops the batch: recorded as a failed trial with its reason
    "stages/ingest.py",
    # the reader worker process sends every exception of the reader back to the parent
    # (where it is raised as is) instead of dying, and falls back to the error's text
    # when the exception itself cannot be pickled
    "io/isolated.py",
}


def test_no_broad_except_that_hides_bugs():
    """No ``except Exception`` / bare ``except`` outside the listed reader boundaries."""
    bad = []
    for path in SOURCES:
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            reraises = isinstance(node, ast.ExceptHandler) and any(
                isinstance(n, ast.Raise) and n.exc is None for n in ast.walk(node))
            if isinstance(node, ast.ExceptHandler) and not reraises:  # cleanup-and-raise is fine
                names = ([node.type] if not isinstance(node.type, ast.Tuple)
                         else list(node.type.elts)) if node.type is not None else [None]
                for n in names:
                    rel = str(path.relative_to(ROOT))
                    if rel not in BROAD_EXCEPT_ALLOWED and (n is None or (
                            isinstance(n, ast.Name)
                            and n.id in ("Exception", "BaseException"))):
                        bad.append(f"{rel}:{node.lineno}")
    assert not bad, bad


def test_dynamic_imports_only_for_effect_plugins():
    allowed = {ROOT / "model" / "effects" / "__init__.py"}
    bad = []
    for path in SOURCES:
        text = path.read_text(encoding="utf-8")
        if path not in allowed and ("import_module" in text or "find_spec" in text
                                    or "__import__(" in text):
            bad.append(str(path.relative_to(ROOT)))
    assert not bad, f"dynamic imports outside the effect-plugin loader: {bad}"


def _config_sections():
    return [f.type if isinstance(f.type, type) else getattr(cfgmod, f.type)
            for f in dataclasses.fields(cfgmod.Config)]


def test_every_config_option_has_a_docstring():
    tree = ast.parse((ROOT / "config.py").read_text(encoding="utf-8"))
    classes = {n.name: n for n in tree.body if isinstance(n, ast.ClassDef)}
    missing = []
    for cls in _config_sections():
        body = classes[cls.__name__].body
        documented = set()
        for a, b in zip(body, body[1:]):
            if (isinstance(a, ast.AnnAssign) and isinstance(b, ast.Expr)
                    and isinstance(b.value, ast.Constant) and isinstance(b.value.value, str)
                    and b.value.value.strip()):
                documented.add(a.target.id)
        missing += [f"[{cls.__name__}] {f.name}" for f in dataclasses.fields(cls)
                    if f.name not in documented]
    assert not missing, f"config options without a docstring: {missing}"


@pytest.mark.parametrize("stage", ["ingest", "represent", "tables", "export"])
def test_light_stages_start_without_the_heavy_scipy_modules(stage):
    # every stage is its own process under `make run`; scipy.optimize (~0.3 s) and
    # scipy.signal (~0.8 s) are imported where they are called, not when a stage that
    # does not need them starts
    import subprocess
    import sys

    code = ("import sys, pipeline.workflows.run as r; r.spec(%r); "
            "print(sorted(m for m in ('scipy.optimize', 'scipy.signal', 'scipy.interpolate') "
            "if m in sys.modules))" % stage)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd=ROOT.parent)
    assert out.stdout.strip() == "[]", f"{stage} imports {out.stdout.strip()} at start"
