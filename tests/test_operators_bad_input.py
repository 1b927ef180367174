"""Every file-reading Blender operator, given a broken input, reports an ERROR (bpy.ops raises it as a
RuntimeError with the message), leaves the scene's data unchanged and replaces none of the user's files.
(import_ifc, map_objects, refine_poses and localize_lidar have their own bad-input tests beside their
feature tests; this file covers the others, with the inputs of issue 14 that once crashed or lied.)"""

from __future__ import annotations

import json

import numpy as np
import pytest

from bimloc_addon.bim.sample_ifc import write_bad_ifc_files, write_sample_ifc
from bimloc_addon.formats.trajectory import Trajectory, write_tum
from bimloc_addon.transforms import look_at

pytestmark = pytest.mark.blender

DATA = ("objects", "meshes", "cameras", "collections", "materials", "images", "pointclouds", "curves")
INTR = {"width": 64, "height": 48, "fx": 50.0, "fy": 50.0, "cx": 31.5, "cy": 23.5}


def _snapshot(scene):
    import bpy

    names = {k: sorted(b.name for b in getattr(bpy.data, k)) for k in DATA}
    props = {k: str(scene[k]) for k in scene.keys() if k.startswith("bimloc_") and k != "bimloc_steps"}
    return names, props


def _files(folder):
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.is_file()}


def _walk(n=20):
    ts = 10.0 + np.arange(n) * 0.1
    return Trajectory(
        ts, np.array([look_at([0.1 * k, 0.0, 1.5], [0.1 * k + 5.0, 1.0, 1.5]) for k in range(n)])
    )


def _expect_error(op, match, **kw):
    """The operator reported an ERROR (bpy.ops raises it as RuntimeError), not a Python exception."""
    with pytest.raises(RuntimeError, match=match) as info:
        op(**kw)
    assert "Traceback" not in str(info.value)


@pytest.fixture
def broken(tmp_path):
    """A folder of broken inputs and one existing output per kind that must keep its bytes."""
    d = tmp_path
    (d / "fx_nan.json").write_text(json.dumps(INTR).replace('50.0, "fy"', 'NaN, "fy"'))
    (d / "bad.yaml").write_text("camera_matrix: [1, 2\nfoo: : :\n")
    (d / "three_line.ply").write_bytes(b"ply\nformat ascii 1.0\ncomment\n")
    (d / "normal_y.pcd").write_bytes(
        b"VERSION .7\nFIELDS x y z normal_y\nSIZE 4 4 4 4\nTYPE F F F F\n"
        b"COUNT 1 1 1 1\nWIDTH 2\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 2\n"
        b"DATA ascii\n1 2 3 0\n4 5 6 1\n"
    )
    (d / "huge.ply").write_bytes(
        b"ply\nformat binary_little_endian 1.0\nelement vertex 400000000\n"
        b"property float x\nproperty float y\nproperty float z\nend_header\n" + b"\0" * 12
    )
    (d / "latin1.txt").write_bytes(b"10.0 0 0 0 0 0 0 1\n10.1 0 0 0 0 0 0 1 \xe9\n")
    write_tum(d / "walk.txt", _walk())
    (d / "K.json").write_text(json.dumps(INTR))
    (d / "camera_nan.json").write_text(json.dumps({**INTR, "position": [float("nan"), 0, 3]}))
    return d


def test_add_camera_bad_intrinsics(bpy_scene, broken):
    import bpy

    before = _snapshot(bpy_scene)
    for name, match in (("fx_nan.json", "fx must be a finite number"), ("bad.yaml", "readable YAML")):
        _expect_error(bpy.ops.bimloc.add_camera, match, intrinsics_path=str(broken / name))
        assert _snapshot(bpy_scene) == before


def test_import_cloud_bad_headers(bpy_scene, broken):
    import bpy

    before = _snapshot(bpy_scene)
    for name, match in (
        ("three_line.ply", "end_header"),
        ("normal_y.pcd", "normal_y without normal_x"),
        ("huge.ply", "truncated"),
    ):
        _expect_error(bpy.ops.bimloc.import_cloud, match, filepath=str(broken / name))
        assert _snapshot(bpy_scene) == before


def test_import_trajectory_not_utf8(bpy_scene, broken):
    import bpy

    before = _snapshot(bpy_scene)
    _expect_error(
        bpy.ops.bimloc.import_trajectory, r"latin1.txt:2: .*not UTF-8", filepath=str(broken / "latin1.txt")
    )
    assert _snapshot(bpy_scene) == before


def test_evaluate_trajectory_bad_reference(bpy_scene, broken):
    import bpy

    assert bpy.ops.bimloc.import_trajectory(filepath=str(broken / "walk.txt")) == {"FINISHED"}
    root = next(o for o in bpy.data.objects if o.get("bimloc_trajectory_path"))
    bpy.context.view_layer.objects.active = root
    before = _snapshot(bpy_scene)
    _expect_error(bpy.ops.bimloc.evaluate_trajectory, "not UTF-8", reference_path=str(broken / "latin1.txt"))
    assert _snapshot(bpy_scene) == before and "bimloc_evaluation" not in bpy_scene
    _expect_error(
        bpy.ops.bimloc.import_keyframes, "does not exist|no .*images|cannot", source=str(broken / "nope")
    )
    assert _snapshot(bpy_scene) == before


def test_setup_fixed_camera_bad_position(bpy_scene, broken):
    import bpy

    bpy_scene.bimloc_objects.camera_path = str(broken / "camera_nan.json")
    before = _snapshot(bpy_scene)
    _expect_error(bpy.ops.bimloc.setup_fixed_camera, "'position' must hold finite numbers")
    assert _snapshot(bpy_scene) == before


def test_bim_map_bad_ifc_keeps_the_existing_map(bpy_scene, tmp_path):
    import bpy

    sample = tmp_path / "sample.ifc"
    write_sample_ifc(sample)
    bad = tmp_path / "bad"
    bad.mkdir()
    causes = write_bad_ifc_files(bad, sample)
    maps = tmp_path / "maps"
    maps.mkdir()
    for name in ("MAP.ply", "MAP.elements.json", "MAP.mesh.ply"):
        (maps / name).write_bytes(b"the user's map " + name.encode())
    files, before = _files(maps), _snapshot(bpy_scene)
    for name, cause in causes.items():
        _expect_error(bpy.ops.bimloc.bim_map, cause, filepath=str(bad / name), out=str(maps / "MAP.ply"))
        assert _files(maps) == files and _snapshot(bpy_scene) == before
    _expect_error(
        bpy.ops.bimloc.bim_map, "a BIMLoc map is a PLY file", filepath=str(sample), out=str(maps / "map.pcd")
    )
    assert _files(maps) == files and _snapshot(bpy_scene) == before


def test_render_keyframes_bad_intrinsics_keeps_the_folder(bpy_scene, broken, tmp_path):
    import bpy

    sample = tmp_path / "sample.ifc"
    write_sample_ifc(sample)
    out = tmp_path / "kf"
    out.mkdir()
    (out / "keyframes.json").write_text('{"the user\'s": "keyframes"}')
    files, before = _files(out), _snapshot(bpy_scene)
    for name, match in (("fx_nan.json", "fx must be a finite number"), ("bad.yaml", "readable YAML")):
        _expect_error(
            bpy.ops.bimloc.render_keyframes,
            match,
            model_path=str(sample),
            poses_path=str(broken / "walk.txt"),
            intrinsics_path=str(broken / name),
            out_dir=str(out),
        )
        assert _files(out) == files and _snapshot(bpy_scene) == before
    _expect_error(
        bpy.ops.bimloc.render_keyframes,
        "not UTF-8",
        model_path=str(sample),
        poses_path=str(broken / "latin1.txt"),
        intrinsics_path=str(broken / "K.json"),
        out_dir=str(out),
    )
    assert _files(out) == files and _snapshot(bpy_scene) == before
