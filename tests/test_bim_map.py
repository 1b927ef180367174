"""BIM → localization map: local density, outward normals, hidden faces, no ghost planes, files."""

import json

import numpy as np
import pytest

from bimloc_addon import cli
from bimloc_addon.bim.mapfile import read_map, sidecar_paths, write_map
from bimloc_addon.bim.model import load_model
from bimloc_addon.bim.sample_ifc import WALL_T_M, write_sample_ifc
from bimloc_addon.bim.sampling import (
    build_map,
    compatible_neighbours,
    orient_normals_towards,
    sample_triangles,
    triangle_normals_areas,
)
from bimloc_addon.errors import GeometryError, InputError


@pytest.fixture(scope="module")
def sample(tmp_path_factory):
    path = tmp_path_factory.mktemp("ifc") / "sample.ifc"
    truth = write_sample_ifc(path)
    return path, truth, load_model(path)


def faces_of(bim_map, min_area_m2):
    """Planar faces (element, plane) of the map's mesh with their area, and the points on each."""
    n, area = triangle_normals_areas(bim_map.mesh_vertices, bim_map.mesh_faces)
    d = np.einsum("ij,ij->i", n, bim_map.mesh_vertices[bim_map.mesh_faces[:, 0]])
    key = np.column_stack([bim_map.face_element, np.round(n * 1e3), np.round(d * 1e3)]).astype(np.int64)
    uniq, inverse = np.unique(key, axis=0, return_inverse=True)
    face_area = np.bincount(inverse.ravel(), weights=area)
    pd = np.einsum("ij,ij->i", bim_map.normals, bim_map.points)
    pkey = np.column_stack([bim_map.element, np.round(bim_map.normals * 1e3), np.round(pd * 1e3)]).astype(
        np.int64
    )
    lookup = {tuple(k): i for i, k in enumerate(uniq)}
    owner = np.array([lookup.get(tuple(k), -1) for k in pkey])
    counts = np.bincount(owner[owner >= 0], minlength=len(uniq))
    big = face_area >= min_area_m2
    return face_area[big], counts[big], (owner >= 0).mean()


@pytest.mark.parametrize("density", [25.0, 100.0])
def test_density_holds_on_every_large_face(sample, density):
    _, _, model = sample
    m = build_map(model, density_pts_per_m2=density, drop_hidden=False)
    area, counts, on_faces = faces_of(m, min_area_m2=1.0)
    assert on_faces > 0.999  # every point lies on a face of its own element
    local = counts / area
    assert len(area) >= 20 and np.all(np.abs(local / density - 1) < 0.2), (local.min(), local.max())


def test_density_on_real_model(shared_data):
    model = load_model(shared_data / "ifc" / "duplex.ifc", storeys=["Level 2"])
    m = build_map(model, "Level 2", density_pts_per_m2=50.0, drop_hidden=False)
    area, counts, _ = faces_of(m, min_area_m2=2.0)
    assert len(area) > 50
    assert np.all(np.abs(counts / area / 50.0 - 1) < 0.2)


def test_systematic_sampling_counts_per_triangle():
    rng = np.random.default_rng(1)
    v = rng.uniform(-5, 5, (300, 3))
    f = rng.integers(0, 300, (100, 3))
    f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])]
    _, area = triangle_normals_areas(v, f)
    pts, tri = sample_triangles(v, f, 40.0, rng)
    per = np.bincount(tri, minlength=len(f))
    assert np.all(np.abs(per - 40.0 * area) <= 1.0 + 1e-9)
    # Points lie inside their triangle (barycentric coordinates in [0, 1]).
    v0, v1, v2 = (v[f[tri, k]] for k in range(3))
    n = np.cross(v1 - v0, v2 - v0)
    assert np.abs(np.einsum("ij,ij->i", pts - v0, n / np.linalg.norm(n, axis=1)[:, None])).max() < 1e-9


def test_normals_point_out_of_elements(sample):
    path, truth, model = sample
    m = build_map(model, density_pts_per_m2=50.0)
    for i, el in enumerate(m.elements):  # boxes: the normal points away from the box centre
        lo, hi = truth[el["guid"]]["bounds_m"]
        sel = m.element == i
        outward = np.einsum("ij,ij->i", m.normals[sel], m.points[sel] - (lo + hi) / 2.0)
        assert sel.any() and np.all(outward > 0), el["name"]
    assert np.allclose(np.linalg.norm(m.normals, axis=1), 1.0)


def test_normals_point_out_on_real_model(shared_data):
    """Just outside each sample (along its normal) is outside every solid, just inside is inside one."""
    import open3d as o3d

    model = load_model(shared_data / "ifc" / "AC20-FZK-Haus.ifc", storeys=["Erdgeschoss"])
    m = build_map(model, "Erdgeschoss", density_pts_per_m2=20.0)
    centre = m.mesh_vertices.mean(0)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor((m.mesh_vertices - centre).astype(np.float32)),
        o3d.core.Tensor(m.mesh_faces.astype(np.uint32)),
    )

    def occupied(p):
        return (
            scene.compute_occupancy(o3d.core.Tensor((p - centre).astype(np.float32)), nsamples=3).numpy()
            > 0.5
        )

    inside = occupied(m.points - 0.005 * m.normals)
    outside = ~occupied(m.points + 0.005 * m.normals)
    assert inside.mean() > 0.95 and outside.mean() > 0.95, (inside.mean(), outside.mean())


def test_hidden_faces_dropped(sample):
    """Wall bottoms stand on the slab: no sample there; the slab's top under the walls is gone too."""
    _, truth, model = sample
    kept = build_map(model, storey="Level 0", density_pts_per_m2=100.0)
    walls = [i for i, e in enumerate(kept.elements) if e["ifc_class"] == "IfcWall"]
    down = kept.normals[:, 2] < -0.99
    assert not np.any(np.isin(kept.element, walls) & down)
    full = build_map(model, storey="Level 0", density_pts_per_m2=100.0, drop_hidden=False)
    assert np.sum(np.isin(full.element, walls) & (full.normals[:, 2] < -0.99)) > 0
    slab = next(i for i, e in enumerate(kept.elements) if e["ifc_class"] == "IfcSlab")
    top = (kept.element == slab) & (kept.normals[:, 2] > 0.99)
    x, y = kept.points[top, 0], kept.points[top, 1]
    lo = truth[kept.elements[slab]["guid"]]["bounds_m"][0]
    inner = (
        (x > lo[0] + WALL_T_M + 0.01)
        & (x < lo[0] + 6 - WALL_T_M - 0.01)
        & (y > lo[1] + WALL_T_M + 0.01)
        & (y < lo[1] + 4 - WALL_T_M - 0.01)
    )
    assert inner.mean() > 0.97  # the slab top is kept only where the room can see it (minus column feet)


def test_no_ghost_planes_across_a_thin_wall(sample):
    """Scan points on the room side of the south wall, pushed 0.12 m into it (nearer its outer face):
    the plain nearest map point is on the outer face (a ghost plane); the normal-gated one never is."""
    from scipy.spatial import cKDTree

    _, truth, model = sample
    m = build_map(model, storey="Level 0", density_pts_per_m2=400.0)
    south = next(i for i, e in enumerate(m.elements) if e["name"] == "South 0")
    lo, hi = truth[m.elements[south]["guid"]]["bounds_m"]
    rng = np.random.default_rng(0)
    n = 500
    inner_face_y = hi[1]  # the wall spans y in [lo, hi]; the room is at y > hi
    scan = np.column_stack(
        [
            rng.uniform(lo[0] + 1, hi[0] - 1, n),
            np.full(n, inner_face_y - 0.12),
            rng.uniform(lo[2] + 0.5, hi[2] - 0.5, n),
        ]
    )
    sensor = np.array([(lo[0] + hi[0]) / 2, inner_face_y + 2.0, lo[2] + 1.5])
    scan_normals = orient_normals_towards(scan, np.tile([0.0, 1.0, 0.0], (n, 1)) * -1, sensor)
    _, plain = cKDTree(m.points).query(scan)
    assert np.mean(m.normals[plain, 1] < -0.9) > 0.9  # mostly the far (outer) face
    gated = compatible_neighbours(m.points, m.normals, scan, scan_normals, max_distance_m=0.3)
    assert np.all(gated >= 0)
    assert np.all(m.normals[gated, 1] > 0.99) and np.all(m.element[gated] == south)
    assert np.all(np.abs(m.points[gated, 1] - inner_face_y) < 1e-9)


def test_exclude_and_storey(sample):
    _, _, model = sample
    no_columns = build_map(model, density_pts_per_m2=10.0, exclude_classes=["IfcColumn"])
    assert "IfcColumn" not in {e["ifc_class"] for e in no_columns.elements}
    one = build_map(model, storey="Level 1", density_pts_per_m2=10.0)
    assert {e["storey"] for e in one.elements} == {"Level 1"} and one.storey == "Level 1"
    with pytest.raises(InputError, match="no storey"):
        build_map(model, storey="Attic")
    with pytest.raises(GeometryError, match="no elements"):  # subclasses go too: walls, slabs, columns
        build_map(model, exclude_classes=["IfcBuildingElement"])


def test_map_files_round_trip(sample, tmp_path):
    import open3d as o3d

    _, truth, model = sample
    m = build_map(model, density_pts_per_m2=30.0)
    ply, elements, mesh = write_map(tmp_path / "MAP.ply", m)
    assert (ply, elements, mesh) == sidecar_paths(tmp_path / "MAP.ply")
    back = read_map(ply)
    assert np.array_equal(back.points, m.points) and np.array_equal(back.element, m.element)
    assert np.abs(back.normals - m.normals).max() < 1e-6
    assert np.array_equal(back.mesh_faces, m.mesh_faces) and np.array_equal(back.face_element, m.face_element)
    meta = json.loads(elements.read_text())
    assert meta["format"] == "bimloc-map/1" and [e["index"] for e in meta["elements"]] == list(
        range(len(m.elements))
    )
    assert {e["guid"] for e in meta["elements"]} <= set(truth)
    cloud = o3d.io.read_point_cloud(str(ply))  # open3d reads positions and normals of the same file
    assert cloud.has_normals() and np.abs(np.asarray(cloud.points) - m.points).max() < 1e-9
    tri = o3d.io.read_triangle_mesh(str(mesh))
    assert len(tri.triangles) == len(m.mesh_faces)
    with pytest.raises(InputError, match="truncated"):
        data = ply.read_bytes()
        ply.write_bytes(data[: len(data) - 10])
        read_map(ply)


def test_bim_map_cli(sample, tmp_path, capsys):
    path = sample[0]
    out = tmp_path / "m" / "MAP.ply"
    assert (
        cli.main(
            [
                "bim-map",
                str(path),
                "--out",
                str(out),
                "--storey",
                "Level 0",
                "--density",
                "20",
                "--exclude",
                "IfcColumn",
            ]
        )
        == 0
    )
    back = read_map(out)
    assert {e["storey"] for e in back.elements} == {"Level 0"}
    assert "IfcColumn" not in {e["ifc_class"] for e in back.elements}
    assert "points on" in capsys.readouterr().out
    assert cli.main(["bim-map", str(tmp_path / "none.ifc"), "--out", str(out)]) == 1
    assert "none.ifc: file does not exist" in capsys.readouterr().err
