"""The package layout follows the data flow: every import (function-local ones too) goes down it."""

import ast
import pathlib

ROOT = pathlib.Path(__file__).resolve().parents[1] / "jaxnav"

# Lowest first. A unit may import itself and the units of lower layers; units that share a
# layer (siblings) may not import each other.
LAYERS = [
    {"errors"},
    {"distributed"},
    {"files", "numerics", "transforms"},
    {"schema", "figures", "reporting"},
    {"scene"},
    {"sim"},
    {"render"},
    {"expert"},
    {"data"},
    {"models"},
    {"training"},
    {"rollout", "evaluation", "infer"},
    {"pipelines"},
    {"config"},
    {"cli"},
    {"benchmarks"},
    {"train", "generate", "dagger", "fly", "evaluate", "sweep", "predict", "export",
     "sample_frames", "benchmark", "launch"},
]
RANK = {unit: i for i, layer in enumerate(LAYERS) for unit in layer}


def unit_of(module: str) -> str | None:
  parts = module.split(".")
  return parts[1] if len(parts) > 1 and parts[0] == "jaxnav" else None


def imports(path: pathlib.Path) -> list[tuple[int, str]]:
  """(line, imported jaxnav module) of every import in a file."""
  rel = path.relative_to(ROOT.parent).with_suffix("")
  module = ".".join(rel.parts).removesuffix(".__init__")
  package = module if path.name == "__init__.py" else module.rsplit(".", 1)[0]
  out = []
  for node in ast.walk(ast.parse(path.read_text())):
    if isinstance(node, ast.Import):
      out += [(node.lineno, a.name) for a in node.names]
    elif isinstance(node, ast.ImportFrom):
      base = node.module or ""
      if node.level:
        parts = package.split(".")[: len(package.split(".")) - node.level + 1]
        base = ".".join(parts + ([base] if base else []))
      out.append((node.lineno, base))
      # `from jaxnav import config`: the names may be modules
      out += [(node.lineno, f"{base}.{a.name}") for a in node.names if base == "jaxnav"]
  return [(line, m) for line, m in out if m.startswith("jaxnav.") or m == "jaxnav"]


def test_every_unit_has_a_layer():
  units = {p.stem if p.is_file() else p.name for p in ROOT.iterdir()
           if (p.suffix == ".py" and p.stem != "__init__") or (p / "__init__.py").is_file()}
  assert units <= set(RANK), f"units without a layer in LAYERS: {sorted(units - set(RANK))}"


def test_imports_only_go_down_the_data_flow():
  wrong = []
  for path in sorted(ROOT.rglob("*.py")):
    src = unit_of(".".join(path.relative_to(ROOT.parent).with_suffix("").parts))
    if src is None:
      continue
    for line, module in imports(path):
      dst = unit_of(module)
      if dst is None or dst == src or dst not in RANK:
        continue
      if RANK[dst] >= RANK[src]:
        wrong.append(f"{path.relative_to(ROOT.parent)}:{line} imports {module} "
                     f"({src} is not above {dst})")
  assert not wrong, "imports against the data flow:\n" + "\n".join(wrong)
