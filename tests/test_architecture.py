"""The shape of the package, read from its source with `ast` (docs/architecture.md draws it).

- No import circle among asciivla's modules, counting every `import` anywhere in a module (imports
  inside functions too), relative or absolute.
- Every import follows the data's way through the layers, which are the folders: a module imports
  only from its own folder or an earlier one (training never from evaluation, inference never from training, ...).
- data/dataset.py is the only module that opens a shard or a manifest.
- acting/observation.py is the only module that builds an observation or a prompt.
"""

from __future__ import annotations

import ast
from pathlib import Path

import asciivla

ROOT = Path(asciivla.__file__).parent

# The data's way, earliest first (docs/architecture.md): each folder of src/asciivla is a layer, and a
# module imports only from its own folder and earlier ones. The package root holds only the public
# faces, `asciivla.env` (the Gymnasium IDs) and `asciivla.cli`, which sit above every folder.
FOLDERS = ("core", "acting", "data", "inference", "policies", "training", "evaluation", "apps", "real")
ENTRY = "entry points"
ROOT_MODULES = {"env", "cli"}


def _layer(mod: str) -> str:
    """A module's layer, read from its folder (the package itself is imported by all: the first)."""
    if mod == "asciivla":
        return FOLDERS[0]
    top = mod.split(".")[0]
    return top if top in FOLDERS else ENTRY if mod in ROOT_MODULES else "no layer"




def _modules() -> dict[str, Path]:
    """Short names ("policies.hf", "asciivla" for the package itself) of every module in the package."""
    out = {}
    for p in sorted(ROOT.rglob("*.py")):
        parts = p.relative_to(ROOT).with_suffix("").parts
        parts = parts[:-1] if parts[-1] == "__init__" else parts
        out[".".join(parts) or "asciivla"] = p
    return out


MODULES = _modules()
LAYERS = FOLDERS + (ENTRY,)
RANK = {m: LAYERS.index(_layer(m)) for m in MODULES if _layer(m) in LAYERS}
TREES = {m: ast.parse(p.read_text()) for m, p in MODULES.items()}


def _package(mod: str, path: Path) -> list[str]:
    parts = [] if mod == "asciivla" else mod.split(".")
    return parts if path.name == "__init__.py" else parts[:-1]


def _known(parts: list[str]) -> str | None:
    """The module that `asciivla.<parts>` is, or the nearest package above it."""
    while parts:
        if ".".join(parts) in MODULES:
            return ".".join(parts)
        parts = parts[:-1]
    return None


def _from_base(mod: str, node: ast.ImportFrom) -> list[str] | None:
    """The module path (below `asciivla`) a `from ... import` reads from, None outside the package."""
    if node.level:
        pkg = _package(mod, MODULES[mod])
        return pkg[:len(pkg) - node.level + 1] + (node.module.split(".") if node.module else [])
    if node.module and node.module.split(".")[0] == "asciivla":
        return node.module.split(".")[1:]
    return None


def imports(mod: str) -> dict[str, int]:
    """asciivla modules that `mod` imports anywhere (function bodies included), with a line number."""
    found: dict[str, int] = {}
    for node in ast.walk(TREES[mod]):
        if isinstance(node, ast.Import):
            targets = [a.name.split(".")[1:] for a in node.names if a.name.split(".")[0] == "asciivla"]
        elif isinstance(node, ast.ImportFrom) and (base := _from_base(mod, node)) is not None:
            # `from . import x` and `from .p import x` name a submodule when x is one
            targets = [base + [a.name] if ".".join(base + [a.name]) in MODULES else base for a in node.names]
        else:
            continue
        for t in targets:
            name = _known(t) or ("asciivla" if not t else None)
            if name is not None and name != mod:
                found.setdefault(name, node.lineno)
    return found


GRAPH = {m: imports(m) for m in MODULES}


def _cycles() -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in GRAPH[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in GRAPH:
        if v not in index:
            visit(v)
    return out


def test_the_walker_sees_relative_absolute_and_lazy_imports():
    assert {"core.scenes", "acting.observation", "acting.policy", "core.splits"} <= GRAPH["acting.rollout"].keys()
    assert "policies.hf" in GRAPH["policies"]  # inside load_policy
    assert "data.generate" in GRAPH["inference.loading"]  # inside _tiny_tokenizer
    assert "real.camera" in GRAPH["real.deploy"] and "core.sim" in GRAPH["real.deploy"]


def test_no_import_circle():
    assert _cycles() == []


def test_every_module_has_a_layer():
    """Every module lies in a layer folder, or is one of the root's public faces; every folder is a layer."""
    assert sorted(m for m in MODULES if m not in RANK) == [], "put a new module in a layer folder"
    folders = {p.name for p in ROOT.iterdir() if (p / "__init__.py").exists()}
    assert folders == set(FOLDERS), "a new folder is a new layer: place it in FOLDERS and docs/architecture.md"


def test_imports_follow_the_data():
    against = [f"{MODULES[m].relative_to(ROOT)}:{line} ({m}, {_layer(m)}) imports {t} ({_layer(t)})"
               for m, targets in GRAPH.items() for t, line in targets.items() if RANK[t] > RANK[m]]
    assert against == []


def _names_bound_to(tree: ast.AST, mod: str, target: str) -> set[str]:
    """Local names under which `mod`'s source binds the module `target` (`from . import prompts`)."""
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and (base := _from_base(mod, node)) is not None:
            names.update(a.asname or a.name for a in node.names if ".".join(base + [a.name]) == target)
        elif isinstance(node, ast.Import):
            names.update(a.asname for a in node.names if a.name == f"asciivla.{target}" and a.asname)
    return names


def test_only_data_opens_shards_and_manifests():
    bad = []
    for m, tree in TREES.items():
        if m == "data.dataset":
            continue
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                bad += [f"{m}:{node.lineno} imports {a.name}" for a in node.names
                        if a.name.split(".")[0] in ("pyarrow", "datasets")]
            elif isinstance(node, ast.ImportFrom) and not node.level and node.module:
                if node.module.split(".")[0] in ("pyarrow", "datasets"):
                    bad.append(f"{m}:{node.lineno} imports from {node.module}")
            elif isinstance(node, ast.Constant) and isinstance(node.value, str):
                if "manifest.json" in node.value or ".parquet" in node.value:
                    bad.append(f"{m}:{node.lineno} names a dataset file: {node.value[:60]!r}")
            elif isinstance(node, ast.Attribute) and node.attr in ("MANIFEST", "DATA_DIR", "SIDECAR_DIR"):
                bad.append(f"{m}:{node.lineno} reaches into the dataset layout ({node.attr})")
    assert bad == []


def test_only_the_builder_makes_observations_and_prompts():
    builders = ("messages", "user_message", "history_entry")
    bad = []
    for m, tree in TREES.items():
        if m in ("acting.observation", "acting.prompts"):
            continue
        prompts_names = _names_bound_to(tree, m, "acting.prompts")
        for node in ast.walk(tree):
            if isinstance(node, ast.Call):
                f = node.func
                if (isinstance(f, ast.Name) and f.id == "Observation") or (isinstance(f, ast.Attribute) and f.attr == "Observation"):
                    bad.append(f"{m}:{node.lineno} constructs an Observation (use observation.observe*)")
                if isinstance(f, ast.Attribute) and f.attr in builders and isinstance(f.value, ast.Name) \
                        and f.value.id in prompts_names:
                    bad.append(f"{m}:{node.lineno} calls prompts.{f.attr} (use observation.prompt)")
            elif isinstance(node, ast.ImportFrom) and _from_base(m, node) == ["acting", "prompts"]:
                bad += [f"{m}:{node.lineno} imports prompts.{a.name}" for a in node.names if a.name in builders]
    assert bad == []


def test_only_jsonl_reads_json_lines():
    """json.loads applied line by line (over splitlines() or an open file) is `jsonl.read_jsonl`'s job."""
    bad = []
    for m, tree in TREES.items():
        if m == "core.jsonl":
            continue
        for node in ast.walk(tree):
            loops = [g.iter for g in node.generators] if isinstance(node, (ast.ListComp, ast.GeneratorExp, ast.SetComp, ast.DictComp)) \
                else [node.iter] if isinstance(node, ast.For) else []
            for it in loops:
                src = ast.unparse(it)
                by_line = "splitlines" in src or "readlines" in src or src.startswith("open(") or src in ("f", "fh")
                loads = any(isinstance(c, ast.Call) and ast.unparse(c.func).endswith("json.loads") for c in ast.walk(node))
                if by_line and loads:
                    bad.append(f"{m}:{node.lineno} parses JSON lines itself (use jsonl.read_jsonl)")
    assert bad == []
