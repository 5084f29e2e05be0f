"""The package layering of docs/architecture.md, checked on every module's imports.

Each module under coin_warp/ and kernels/ (installed as coin_warp.kernels) is parsed, not
imported, and every ``import`` / ``from ... import`` in it, at the top or inside a function,
is an edge from the module to what it names.  A rule forbids edges from one package to
others; ``EXCEPTIONS`` lists the edges the tree has today that break a rule, each with the
reason it is still there.  Add to it only with a reason, and remove an entry once its edge
is gone.
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@dataclass(frozen=True)
class Rule:
    """Modules under ``source`` must not import anything under the ``forbidden`` packages."""

    source: str
    forbidden: tuple[str, ...]
    why: str


def _packages(*names: str) -> tuple[str, ...]:
    return tuple(f"coin_warp.{name}" for name in names)


RULES = (
    Rule(
        "coin_warp.kernels",
        _packages("body", "fit", "prior", "data", "eval", "export", "run", "bench"),
        "kernels know arrays, not body models, configs or the fitter",
    ),
    Rule(
        "coin_warp.prior",
        _packages("bench", "fit", "eval", "export", "run"),
        "the prior knows motions and tensors; the fitter and the tools around it build on it, not the reverse",
    ),
    Rule(
        "coin_warp.data",
        _packages("fit", "prior", "eval", "export", "run", "bench"),
        "observations are the only way data enters the fitter, and they know nothing of it",
    ),
    *(
        Rule(
            f"coin_warp.{package}",
            _packages("fit", "prior", "data", "eval", "export", "run"),
            "body models, geometry and the motion representation are the foundation the rest builds on",
        )
        for package in ("body", "geometry", "motion")
    ),
    Rule(
        "coin_warp.fit",
        ("coin_warp.kernels",),
        "the fitter knows loss terms, not kernels: it reaches them through coin_warp/fit/terms.py",
    ),
)

# Modules of a package that may make an edge its rule forbids: the package's one seam to it.
SEAMS = {
    ("coin_warp.fit.terms", "coin_warp.kernels"),  # the loss terms wrap the loss kernels
}

# (importer, imported package) edges that break a rule today, each with why it is still there.
EXCEPTIONS = {
    # The loss kernels' default contact joints are SMPL's ankles and toes; the fitter passes
    # them explicitly, so the default (and this edge) can go once every caller does.
    ("coin_warp.kernels.contact", "coin_warp.body.skeleton"),
    ("coin_warp.kernels.body_losses", "coin_warp.body.skeleton"),
    ("coin_warp.kernels.reference_losses", "coin_warp.body.skeleton"),  # the torch references share that default
    # The initial scene scale is a sweep of L_HSR's violation count over candidate scales
    # (kernels.scene.hsr_violations and visibility_from_pairs), run before any loss term exists.
    ("coin_warp.fit.variables", "coin_warp.kernels.scene"),
    ("coin_warp.fit.init", "coin_warp.kernels.scene"),
    # The prior's quality report names the machine it ran on with bench.common's device
    # description; that helper belongs in a module both can import.
    ("coin_warp.prior.quality", "coin_warp.bench.common"),
}


def module_name(path: Path) -> str:
    """The import name of a source file: coin_warp/a/b.py -> coin_warp.a.b, kernels/x.py -> coin_warp.kernels.x."""
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[0] == "kernels":
        parts = ["coin_warp", *parts]
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def imported_names(source: str, module: str, is_package: bool) -> list[tuple[str, int]]:
    """(dotted name, line) of everything ``source`` imports; ``from a import b`` gives a.b."""
    names = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            names += [(alias.name, node.lineno) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative: resolve against the importing module's package
                package = module.split(".") if is_package else module.split(".")[:-1]
                package = package[: len(package) - node.level + 1]
                base = ".".join(package + ([node.module] if node.module else []))
            names += [(f"{base}.{alias.name}", node.lineno) for alias in node.names]
    return names


def _under(name: str, package: str) -> bool:
    return name == package or name.startswith(package + ".")


def violations(module: str, names: list[tuple[str, int]]) -> list[str]:
    """The rule-breaking edges among ``names`` imported by ``module`` (seams and exceptions allowed)."""
    found = []
    for rule in RULES:
        if not _under(module, rule.source):
            continue
        for name, line in names:
            for package in rule.forbidden:
                if not _under(name, package) or (module, package) in SEAMS:
                    continue
                if any(module == importer and _under(name, target) for importer, target in EXCEPTIONS):
                    continue
                found.append(f"{module} (line {line}) imports {name}: {rule.why}")
    return found


def source_files() -> list[Path]:
    return sorted([*(ROOT / "coin_warp").rglob("*.py"), *(ROOT / "kernels").rglob("*.py")])


def test_every_module_keeps_to_the_layering():
    files = source_files()
    assert len(files) > 50  # the whole tree, not an empty glob
    found = []
    for path in files:
        module = module_name(path)
        names = imported_names(path.read_text(), module, path.name == "__init__.py")
        found += violations(module, names)
    assert not found, "forbidden imports:\n" + "\n".join(found)


@pytest.mark.parametrize(
    ("module", "source", "broken"),
    [
        ("coin_warp.kernels.scene", "from coin_warp.fit.terms import HSRTerm", True),
        ("coin_warp.kernels.scene", "def f():\n    import coin_warp.prior.model\n", True),  # lazy imports count
        ("coin_warp.kernels.scene", "from coin_warp import body", True),
        ("coin_warp.kernels.scene", "from coin_warp.validate import InputError", False),
        ("coin_warp.prior.quality", "from coin_warp.bench.body import run", True),  # only bench.common is excused
        ("coin_warp.prior.sds", "from ..fit import terms", True),  # relative imports resolve
        ("coin_warp.fit.fitter", "from coin_warp.kernels.contact import contact_loss", True),
        ("coin_warp.fit.terms", "from coin_warp.kernels.contact import contact_loss", False),  # the seam
        ("coin_warp.body.model", "from coin_warp.data.observations import Observations", True),
        ("coin_warp.motion.windows", "from coin_warp.body.skeleton import PARENTS", False),
    ],
)
def test_a_forbidden_edge_is_caught(module, source, broken):
    names = imported_names(source, module, is_package=False)
    assert bool(violations(module, names)) == broken


def test_module_names_follow_the_installed_layout():
    assert module_name(ROOT / "kernels" / "scene.py") == "coin_warp.kernels.scene"
    assert module_name(ROOT / "kernels" / "__init__.py") == "coin_warp.kernels"
    assert module_name(ROOT / "coin_warp" / "fit" / "terms.py") == "coin_warp.fit.terms"
