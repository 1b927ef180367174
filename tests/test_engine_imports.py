"""The engine never imports Blender: importing every engine module leaves bpy out of sys.modules."""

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
