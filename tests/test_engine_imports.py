"""The engine never imports Blender: importing every engine module leaves bpy out of sys.modules, and no
engine module reaches the Blender layer (operators/, panels/) except the front door."""

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def test_engine_modules_import_without_bpy():
    code = f"""
import importlib, json, pkgutil, sys
sys.path.insert(0, {str(ROOT)!r})
import bimloc_addon
names = []
for m in pkgutil.walk_packages(bimloc_addon.__path__, 'bimloc_addon.'):
    if m.name.endswith(('__main__', '.batch')):
        continue
    importlib.import_module(m.name)
    names.append(m.name)
print(json.dumps({{'modules': names, 'blender': sorted(k for k in sys.modules
      if k.split('.')[0] in ('bpy', 'bmesh', 'mathutils', 'bpy_extras', 'addon_utils'))}}))
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert "bimloc_addon.camera" in result["modules"]
    assert len(result["modules"]) >= 8
    assert result["blender"] == []


# The front door: the only engine modules that may load the Blender layer (blender_layer() or the
# add-on's engine_tools()); none of bimloc_addon/ imports or names operators/ or panels/.
FRONT_DOOR = {"cli.py", "batch.py", "blender_bridge.py"}
BLENDER_LAYER = {"operators", "panels"}


def _violations(path: Path) -> list[str]:
    import ast

    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    rel = path.relative_to(ROOT / "bimloc_addon").as_posix()
    found = []
    for node in ast.walk(tree):
        where = f"bimloc_addon/{rel}:{getattr(node, 'lineno', 0)}"
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            names = [node.module or ""] + [f"{node.module or ''}.{a.name}" for a in node.names]
        elif isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant):
            func = node.func.attr if isinstance(node.func, ast.Attribute) else getattr(node.func, "id", "")
            names = [str(node.args[0].value)] if func in ("import_module", "__import__") else []
        else:
            names = []
        if any(BLENDER_LAYER & set(n.split(".")) for n in names):
            found.append(f"{where}: imports {names}")
        if isinstance(node, ast.Attribute) and node.attr in BLENDER_LAYER:
            found.append(f"{where}: names .{node.attr}")
        if isinstance(node, ast.Call) and rel not in FRONT_DOOR:
            func = node.func.attr if isinstance(node.func, ast.Attribute) else getattr(node.func, "id", "")
            if func in ("blender_layer", "engine_tools", "blender_tools"):
                found.append(f"{where}: calls {func}() below the front door")
        if isinstance(node, ast.ImportFrom) and rel not in FRONT_DOOR and any(
            a.name in ("blender_layer", "blender_tools") for a in node.names
        ):
            found.append(f"{where}: imports {[a.name for a in node.names]} below the front door")
    return found


def test_only_the_front_door_reaches_the_blender_layer():
    """Statically, over the whole engine tree: no import of operators/ or panels/ (eager, lazy or through
    importlib), no attribute of that name, and blender_layer()/blender_tools() only in the front door."""
    files = sorted((ROOT / "bimloc_addon").rglob("*.py"))
    assert len(files) > 50
    problems = [v for path in files for v in _violations(path)]
    assert problems == []


def test_the_static_check_catches_a_reach_up(tmp_path, monkeypatch):
    text = ("import importlib\nfrom ..operators import blender_render\n"
            "from ..blender_bridge import blender_layer\n"
            "x = importlib.import_module('bimloc.panels.state')\nblender_layer().operators\n")
    fake = tmp_path / "bimloc_addon" / "render" / "keyframes.py"
    fake.parent.mkdir(parents=True)
    fake.write_text(text)
    monkeypatch.setattr(sys.modules[__name__], "ROOT", tmp_path)
    found = _violations(fake)
    assert len(found) == 5, found
