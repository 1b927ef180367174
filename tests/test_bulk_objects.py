"""Creating many objects fast, against the real bpy module: operators.id_order (Blender's own name order,
names Blender keeps as given, a creation order that puts every insertion at the second ID of its 512-ID
block, the cheap place) and convert.set_object_matrices (world matrices set per channel in bulk)."""

import random

import numpy as np
import pytest

pytestmark = pytest.mark.blender

TRICKY = ["IfcWall/Wall", "ifcwall/wall b", "IfcWall/Wall.001", "IfcWall/Wand Ä", "IfcWall/Wand", "IfcWall_x",
          "IfcWall/WALLS", "IfcWall/Wäll", "IfcWall/Wa", "IfcWall/Wall 2", "IfcWall/Wall-3", "IfcWall/Wall~",
          "IfcWall/Wall[1]", "Ifc", "IFC Slab", "Zone 12", "zone 3", "_tmp", "Ω space", "9 Door", "(x)"]


def test_order_key_sorts_as_blender_sorts(bpy_scene, addon):
    import bpy

    id_order = addon.operators.id_order
    names = TRICKY + [f"IfcBeam/B{random.Random(k).randint(0, 999)}:{k}" for k in range(60)]
    for name in random.Random(1).sample(names, len(names)):
        bpy.data.objects.new(name, None)
    in_blender = [o.name for o in bpy.data.objects]
    assert sorted(in_blender) == sorted(names)  # all kept as given
    assert in_blender == sorted(names, key=id_order.order_key)


def test_unique_names_are_kept_as_given(bpy_scene, addon):
    import bpy

    id_order = addon.operators.id_order
    bpy.data.objects.new("IfcDoor/D1", None)
    long = "IfcWall/" + "Basic Wall:Generic - 200mm " * 20 + "Ä"  # over every Blender's name limit
    wanted = ["IfcDoor/D1", "IfcDoor/D1", "IfcDoor/D2", long, long, long]
    names = id_order.unique_names(wanted, id_order.local_names(bpy.data.objects))
    assert names[:3] == ["IfcDoor/D1.001", "IfcDoor/D1.002", "IfcDoor/D2"]
    assert len(set(names)) == len(names)
    assert all(len(n.encode()) <= id_order.NAME_BYTES for n in names)
    assert names[4].endswith(".001") and names[5].endswith(".002")
    for name in names:
        assert bpy.data.objects.new(name, None).name == name


@pytest.mark.parametrize("existing", [0, 3, 700])
def test_creation_order_inserts_at_the_second_id_of_a_block(bpy_scene, addon, existing):
    """Every insertion after the descending start has 511 (mod 512) IDs after it, also when the new
    names pass existing ones."""
    import bpy

    id_order = addon.operators.id_order
    prefix = "IfcWall/Basic Wall:Generic - 200mm:"
    for k in range(existing):  # interleaved with the new names, and some after all of them
        bpy.data.objects.new(f"{prefix}{2 * k + 1:06d}" if k % 2 else f"Zz {k}", None)
    names = [f"{prefix}{2 * k:06d}" for k in range(1500)]
    random.Random(2).shuffle(names)
    order = id_order.creation_order(names, id_order.local_names(bpy.data.objects))
    assert sorted(order) == list(range(len(names)))
    descending, after = True, []
    for prev, i in zip([None, *order], order, strict=False):
        if prev is not None and id_order.order_key(names[i]) > id_order.order_key(names[prev]):
            descending = False
        obj = bpy.data.objects.new(names[i], None)
        assert obj.name == names[i]
        if not descending:
            after.append(len(bpy.data.objects) - 1 - bpy.data.objects.find(obj.name))
    assert len(after) >= len(names) - 512
    misplaced = [a for a in after if a % 512 != 511]
    # One per existing name the ascending names pass: the large name created to make up for it.
    assert len(misplaced) <= existing // 2
    assert [o.name for o in bpy.data.objects] == sorted((o.name for o in bpy.data.objects),
                                                        key=id_order.order_key)


def _random_matrices(n, seed=0):
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    R = np.stack([np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
                  np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
                  np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1)], 1)
    M = np.tile(np.eye(4), (n, 1, 1))
    M[:, :3, :3] = R * rng.uniform(0.5, 2.0, size=(n, 1, 3))  # rotation times (non-uniform) scale
    M[:, :3, 3] = rng.uniform(-500, 500, size=(n, 3))
    M[0, :3, :3] = np.diag([1.0, 1.0, -1.0])  # a mirror
    M[1, :3, :3] = [[0, 0, 1], [0, 1, 0], [-1, 0, 0]]  # gimbal lock: 90 deg about Y
    M[2, :3, :3] = [[1, 0.4, 0], [0, 1, 0], [0, 0, 1]]  # shear: set object by object
    M[3, :3, :3] = np.eye(3)
    return M


def test_set_object_matrices_matches_matrix_world(bpy_scene, addon):
    import bpy

    convert = addon.operators.convert
    M = _random_matrices(300)
    coll = bpy.data.collections.new("bulk")
    bpy_scene.collection.children.link(coll)
    mesh = bpy.data.meshes.new("m")
    for i in range(len(M)):
        coll.objects.link(bpy.data.objects.new(f"o{i:03d}", mesh))
    convert.set_object_matrices(coll.objects, M)

    def world():
        return np.array([np.array(o.matrix_world) for o in coll.objects])

    before_update = world()
    bpy.context.view_layer.update()  # from location, rotation and scale, as a saved file reloads them
    after = world()
    expected = M.copy()
    # Blender keeps rotation times scale: the sheared matrix comes back without its shear, as when set alone.
    ref = bpy.data.objects.new("reference", mesh)
    coll.objects.link(ref)
    from mathutils import Matrix
    ref.matrix_world = Matrix(M[2].tolist())
    bpy.context.view_layer.update()
    expected[2] = np.array(ref.matrix_world)
    np.testing.assert_allclose(after, expected, atol=2e-4)
    np.testing.assert_allclose(before_update[3:], M[3:], atol=2e-4)
