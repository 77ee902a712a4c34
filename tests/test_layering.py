"""The house: every room of the package imports only from the rooms below it.

Floors, from the bottom: core; robot; sensing and controllers; estimators;
sim; log; fidelity, paper and campaign; the command line (the ``cli``
package and every room's ``cli.py``); the package root (``__init__``,
``__main__``). Rooms on one floor do not import each other. Imports inside
functions count too: a lazy import is still an import. Read from the source
with ``ast`` (nothing of the package is imported here).
"""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "twsbr_mj"
FLOORS = {
  "core": 0,
  "robot": 1,
  "sensing": 2,
  "controllers": 2,
  "estimators": 3,
  "sim": 4,
  "log": 5,
  "fidelity": 5,
  "paper": 6,
  "campaign": 6,
  "rl": 7,
  "cli": 8,
}
TOP = 9  # twsbr_mj/__init__.py, twsbr_mj/__main__.py


def _place(dotted: str) -> tuple[str, int]:
  """(room, floor) of a module 'twsbr_mj.ROOM.mod...' (a room's cli module: the CLI floor)."""
  parts = dotted.split(".")
  if len(parts) < 2:
    return "", TOP
  room = parts[1]
  assert room in FLOORS, f"{dotted}: room {room!r} has no floor in tests/test_layering.py"
  return room, FLOORS["cli"] if "cli" in parts[1:] else FLOORS[room]


def _module_name(path: Path) -> str:
  rel = path.relative_to(ROOT).with_suffix("")
  return ".".join(rel.parts)


def _imports(path: Path) -> list[str]:
  """Every twsbr_mj module ``path`` imports (top level and inside functions)."""
  out = []
  for node in ast.walk(ast.parse(path.read_text(), str(path))):
    if isinstance(node, ast.Import):
      out += [a.name for a in node.names if a.name.startswith("twsbr_mj")]
    elif isinstance(node, ast.ImportFrom) and node.level == 0 and (node.module or "").startswith("twsbr_mj"):
      if node.module == "twsbr_mj":
        out += [f"twsbr_mj.{a.name}" for a in node.names]
      else:
        out.append(node.module)
    elif isinstance(node, ast.ImportFrom) and node.level:
      out.append(f"<relative import at line {node.lineno}>")
  return out


def test_the_root_holds_only_the_package_entry_points():
  flat = sorted(p.name for p in PACKAGE.glob("*.py"))
  assert flat == ["__init__.py", "__main__.py"], flat
  rooms = sorted(p.name for p in PACKAGE.iterdir() if p.is_dir() and (p / "__init__.py").exists())
  assert set(rooms) == set(FLOORS), rooms


def test_no_room_imports_a_room_above_it_or_beside_it():
  offenders = []
  for path in sorted(PACKAGE.rglob("*.py")):
    name = _module_name(path)
    room, floor = _place(name) if path.parent != PACKAGE else ("", TOP)
    for target in _imports(path):
      assert not target.startswith("<"), f"{name}: {target} (the package imports absolutely)"
      t_room, t_floor = _place(target)
      if t_room == room or floor == TOP:
        continue
      if t_floor > floor or (t_floor == floor and floor != FLOORS["cli"]):
        offenders.append(f"{name} (floor {floor}) imports {target} (floor {t_floor})")
  assert offenders == []


def test_the_benchmarks_and_examples_never_import_the_command_line():
  """They are users of the library: the CLI's modules are not an API."""
  offenders = {}
  for path in sorted([*(ROOT / "benchmarks").glob("*.py"), *(ROOT / "examples").glob("*.py")]):
    cli = [t for t in _imports(path) if _place(t)[1] == FLOORS["cli"]]
    if cli:
      offenders[str(path.relative_to(ROOT))] = cli
  assert offenders == {}


def test_the_layering_test_sees_a_violation():
  """The checks above can fail: a module of core importing the runner is caught."""
  bad = ast.parse("def f():\n  from twsbr_mj.sim import runner\n")
  imported = [n.module for n in ast.walk(bad) if isinstance(n, ast.ImportFrom)]
  assert imported == ["twsbr_mj.sim"]
  assert _place(imported[0])[1] > _place("twsbr_mj.core.errors")[1]
  assert _place("twsbr_mj.paper.cli")[1] == FLOORS["cli"]
