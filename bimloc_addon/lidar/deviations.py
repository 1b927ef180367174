"""As-planned/as-built deviations from localized scans: points that stay far from every BIM surface.

Each localized scan's points (world frame) are measured against the BIM: distance to the nearest
surface (the map's triangles when it has them, else its points' tangent planes) and that surface's
element. Points nearer than ``far_m`` support the element where it was planned; the others are pooled
on a voxel grid (with the scans that saw each voxel), clustered, and each cluster is explained either as
a displaced BIM element (a translation of the element's planned surface fits the cluster and the planned
surface itself is hardly seen) or as clutter that the BIM does not have.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .map import BimMap


@dataclass
class DeviationConfig:
    far_m: float = 0.12  # ~4 sigma of a VLP-16's range noise plus tracking error
    voxel_m: float = 0.05  # pooling grid
    min_scans: int = 2  # a voxel seen in fewer scans is noise
    cluster_eps_m: float = 0.2
    cluster_min_points: int = 30
    candidate_radius_m: float = 1.5  # elements this close to a cluster may have moved there
    fit_inlier_m: float = 0.06  # a cluster point within this of the moved surface is explained
    min_explained: float = 0.6  # share of a cluster a moved element must explain
    max_planned_support: float = 0.5  # planned-surface voxels seen, relative to the cluster's voxels
    min_moved_area_m2: float = 0.1  # a smaller cluster is reported as clutter, never as a moved element
    max_vertical_offset_m: float = 0.3  # elements move sideways on site; a door 2.4 m down is a look-alike
    behind_m: float = 0.06  # a point this far inside a planned solid (behind a face turned away) is far
    max_points_per_scan: int = 20000
    max_range_m: float = 20.0  # farther points carry the pose's rotation error x range (0.5 deg: 17 cm)
    max_tangential_m: float = 0.2  # a flat cluster says how far its plane moved along its normal only:
    # a translation with more than this along the plane is a look-alike face (a crate's side explained
    # as a partition moved through a wall), not an observation
    structure_classes: tuple = ("IfcWall", "IfcWallStandardCase", "IfcSlab", "IfcColumn", "IfcBeam",
                                "IfcCurtainWall", "IfcRoof")  # a moved element cannot pass through these


class _Surface:
    """Nearest BIM surface: exact triangles (open3d) or the map points' tangent planes."""

    def __init__(self, bim_map: BimMap):
        self.map = bim_map
        if bim_map.mesh is not None:
            import open3d as o3d

            v, f, fe = bim_map.mesh
            self.origin = v.mean(axis=0)
            self.scene = o3d.t.geometry.RaycastingScene()
            self.scene.add_triangles(o3d.core.Tensor((v - self.origin).astype(np.float32)),
                                     o3d.core.Tensor(np.asarray(f, dtype=np.uint32)))
            self.face_element = fe
            n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
            self.face_normals = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)
        else:
            from scipy.spatial import cKDTree

            self.scene = None
            self.tree = cKDTree(bim_map.points)
            self.spacing = float(np.sqrt(_map_area_per_point(bim_map)))

    def nearest(self, points: np.ndarray, with_points: bool = False):
        """(distance m, element index, outward surface normal) per point (and the nearest surface point,
        ``with_points``)."""
        if self.scene is not None:
            import open3d as o3d

            query = o3d.core.Tensor((points - self.origin).astype(np.float32))
            ans = self.scene.compute_closest_points(query)
            closest = ans["points"].numpy().astype(np.float64) + self.origin
            prim = ans["primitive_ids"].numpy().astype(np.int64)
            out = np.linalg.norm(points - closest, axis=1), self.face_element[prim], self.face_normals[prim]
            return (*out, closest) if with_points else out
        d, idx = self.tree.query(points, k=1)
        q, n = self.map.points[idx], self.map.normals[idx]
        plane = np.abs(np.einsum("ij,ij->i", n, points - q))
        lateral = np.sqrt(np.maximum(d * d - plane * plane, 0.0))
        out = np.hypot(plane, np.maximum(lateral - 3.0 * self.spacing, 0.0)), self.map.element[idx], n
        return (*out, q) if with_points else out


def _map_area_per_point(bim_map: BimMap) -> float:
    """Rough map spacing: the area a map point stands for, from its 4 nearest neighbours."""
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(0)
    sample = bim_map.points[rng.choice(len(bim_map.points), min(2000, len(bim_map.points)), replace=False)]
    d, _ = cKDTree(bim_map.points).query(sample, k=5)
    return float(np.median(d[:, 1:]) ** 2)


@dataclass
class DeviationCollector:
    bim_map: BimMap
    config: DeviationConfig = field(default_factory=DeviationConfig)

    def __post_init__(self):
        self.surface = _Surface(self.bim_map)
        self.surface_spacing = float(np.sqrt(_map_area_per_point(self.bim_map)))
        self._far_keys, self._far_scans, self._far_points = [], [], []
        self._near_keys, self._near_elements = [], []
        self.rng = np.random.default_rng(0)
        self.n_scans = 0

    def add(self, scan_index: int, points_w: np.ndarray, sensor_xyz) -> None:
        """Measure one localized scan (world-frame points, sensor position). A near point supports its
        element only when that surface faces the sensor (a column's base is coplanar with the floor)."""
        cfg = self.config
        points_w = points_w[np.linalg.norm(points_w - np.asarray(sensor_xyz), axis=1) < cfg.max_range_m]
        if len(points_w) > cfg.max_points_per_scan:
            points_w = points_w[self.rng.choice(len(points_w), cfg.max_points_per_scan, replace=False)]
        d, el, normal, closest = self.surface.nearest(points_w, with_points=True)
        facing = np.einsum("ij,ij->i", normal, np.asarray(sensor_xyz) - points_w) > 0
        el = np.where(facing, el, -1)
        keys = _voxel_keys(points_w, cfg.voxel_m)
        # far from every surface, or inside a planned solid (behind the outward normal of its nearest face,
        # one the sensor cannot see: the face of a wall moved by less than its thickness lies nearer the
        # planned wall's back face than its front)
        inside = np.einsum("ij,ij->i", normal, points_w - closest) < -cfg.behind_m
        far = (d > cfg.far_m) | (~facing & inside)
        self._far_keys.append(keys[far])
        self._far_scans.append(np.full(int(far.sum()), scan_index, dtype=np.int32))
        self._far_points.append(points_w[far])
        near_keys, first = np.unique(keys[~far], return_index=True)  # a voxel's element: its first point's
        self._near_keys.append(near_keys)
        self._near_elements.append(el[~far][first])
        self.n_scans += 1

    def result(self, surfaces=()) -> dict:
        """{'elements': [...], 'not_in_bim': [...], 'points': (N, 3), 'labels': (N,)} where labels index
        first the elements, then the clutter clusters (-1: far but in no cluster). Far points on
        ``surfaces`` (the tracker's learned not-in-BIM floor/ceiling, ``surfaces.LearnedSurface``) are
        that surface's, reported by it, not clusters."""
        cfg = self.config
        empty = {"elements": [], "not_in_bim": [], "points": np.zeros((0, 3)), "labels": np.zeros(0, int),
                 "n_scans": self.n_scans, "far_m": cfg.far_m}
        if not self._far_keys or not sum(len(k) for k in self._far_keys):
            return empty
        keys = np.concatenate(self._far_keys)
        scans = np.concatenate(self._far_scans)
        pts = np.vstack(self._far_points)
        on_surface = np.zeros(len(pts), dtype=bool)
        for s in surfaces:
            on_surface |= np.abs(pts[:, 2] - s.z_m) < cfg.far_m
        keys, scans, pts = keys[~on_surface], scans[~on_surface], pts[~on_surface]
        if not len(pts):
            return empty
        uniq, inv = np.unique(keys, return_inverse=True)
        inv = inv.reshape(-1)
        n_vox = len(uniq)
        centre = np.zeros((n_vox, 3))
        np.add.at(centre, inv, pts)
        count = np.bincount(inv, minlength=n_vox)
        centre /= count[:, None]
        pair = np.unique(np.column_stack([inv, scans]), axis=0)
        seen_by = np.bincount(pair[:, 0], minlength=n_vox)
        keep = seen_by >= cfg.min_scans
        centre, vox_idx = centre[keep], np.nonzero(keep)[0]
        if len(centre) < cfg.cluster_min_points:
            return empty
        labels = _dbscan(centre, cfg.cluster_eps_m, cfg.cluster_min_points)
        near_support = self._planned_support()
        elements, clutter = [], []
        out_labels = np.full(len(centre), -1, dtype=int)
        for c in range(labels.max() + 1):
            members = labels == c
            cpts = centre[members]
            cluster_scans = np.unique(pair[np.isin(pair[:, 0], vox_idx[members]), 1])
            moved = self._explain_as_moved(cpts, near_support)
            if moved is not None:
                moved.update(n_points=int(members.sum()), n_scans=int(len(cluster_scans)),
                             centroid=cpts.mean(axis=0).tolist())
                elements.append((moved, members))
            else:
                d, el, _ = self.surface.nearest(cpts)
                lo, hi = cpts.min(axis=0), cpts.max(axis=0)
                nearest = (self.bim_map.element_label(int(np.bincount(el[el >= 0]).argmax()))
                           if (el >= 0).any() else None)
                clutter.append(({"centroid": cpts.mean(axis=0).tolist(), "min": lo.tolist(),
                                 "max": hi.tolist(), "extent_m": (hi - lo).tolist(),
                                 "n_points": int(members.sum()), "n_scans": int(len(cluster_scans)),
                                 "mean_distance_m": float(d.mean()), "nearest_element": nearest}, members))
        # one entry per element: merge clusters that the same element explains
        merged: dict[int, tuple[dict, np.ndarray]] = {}
        for info, members in elements:
            e = info["element"]
            if e in merged and merged[e][0]["n_points"] >= info["n_points"]:
                merged[e] = (merged[e][0], merged[e][1] | members)
            else:
                merged[e] = (info, members if e not in merged else merged[e][1] | members)
        element_list = sorted(merged.values(), key=lambda im: -im[0]["n_points"])
        for k, (_, members) in enumerate(element_list):
            out_labels[members] = k
        for k, (_, members) in enumerate(clutter):
            out_labels[members] = len(element_list) + k
        return {"elements": [im[0] for im in element_list], "not_in_bim": [c[0] for c in clutter],
                "points": centre, "labels": out_labels, "n_scans": self.n_scans, "far_m": cfg.far_m}

    def _planned_support(self) -> dict[int, int]:
        """Element -> number of voxels where scans saw its planned surface."""
        _, first = np.unique(np.concatenate(self._near_keys), return_index=True)
        el = np.concatenate(self._near_elements)[first]
        counts = np.bincount(el[el >= 0])
        return {int(i): int(c) for i, c in enumerate(counts) if c}

    def _through_structure(self, e: int, epts: np.ndarray, t: np.ndarray, margin: float = 0.05) -> bool:
        """Whether element ``e`` moved by ``t`` would cut through a wall, slab or column on its way (the
        box swept from the planned to the moved position) that it did not cut through where it was
        planned (bounding boxes, ``margin`` m inside each)."""
        m = self.bim_map
        if not hasattr(self, "_boxes"):
            order = np.argsort(m.element, kind="stable")
            el = m.element[order]
            starts = np.r_[0, np.nonzero(np.diff(el))[0] + 1]
            self._boxes = {int(el[a]): (m.points[order[a:b]].min(axis=0), m.points[order[a:b]].max(axis=0))
                           for a, b in zip(starts, np.r_[starts[1:], len(el)], strict=True) if el[a] >= 0}
        lo, hi = epts.min(axis=0), epts.max(axis=0)
        for other, (olo, ohi) in self._boxes.items():
            info = m.elements.get(other)
            if other == e or info is None or info.ifc_class not in self.config.structure_classes:
                continue
            swept_lo, swept_hi = np.minimum(lo, lo + t), np.maximum(hi, hi + t)  # on its way there too
            if (_boxes_overlap(swept_lo, swept_hi, olo, ohi, margin)
                    and not _boxes_overlap(lo, hi, olo, ohi, margin)):
                return True
        return False

    def _explain_as_moved(self, cpts: np.ndarray, near_support: dict[int, int]) -> dict | None:
        """The best element whose planned surface, translated, fits the cluster; None when none does."""
        from scipy.spatial import cKDTree

        cfg = self.config
        m = self.bim_map
        if len(cpts) * cfg.voxel_m ** 2 < cfg.min_moved_area_m2:
            return None
        plane_normal = _flat_normal(cpts, cfg.voxel_m)
        thin_axis = np.linalg.eigh(np.cov((cpts - cpts.mean(axis=0)).T))[1][:, 0] if len(cpts) >= 10 else None
        lo, hi = cpts.min(axis=0) - cfg.candidate_radius_m, cpts.max(axis=0) + cfg.candidate_radius_m
        inside = np.all((m.points >= lo) & (m.points <= hi), axis=1)
        best = None
        for e in np.unique(m.element[inside]):
            if e < 0:
                continue
            epts, enrm = m.points[m.element == e], m.normals[m.element == e]
            ext = np.ptp(epts, axis=0)
            if np.any(np.ptp(cpts, axis=0) > ext + 2 * cfg.fit_inlier_m + cfg.voxel_m):
                continue  # the cluster is larger than the element
            if near_support.get(int(e), 0) > cfg.max_planned_support * len(cpts):
                continue  # the element is seen where it was planned
            tree = cKDTree(epts)
            for t0 in _translation_starts(cpts, epts, enrm, thin_axis, cfg.candidate_radius_m):
                t, explained, rmse = _fit_translation(cpts, tree, epts, enrm, t0, cfg.fit_inlier_m,
                                                     self.surface_spacing)
                offset = float(np.linalg.norm(t))
                if (explained < cfg.min_explained or offset <= cfg.far_m or offset > cfg.candidate_radius_m
                        or abs(t[2]) > cfg.max_vertical_offset_m):
                    continue
                if self._through_structure(int(e), epts, t):
                    continue
                if plane_normal is not None and np.linalg.norm(
                        t - (t @ plane_normal) * plane_normal) > cfg.max_tangential_m:
                    continue
                # the best explanation; one within 3 % that needs a smaller move wins (the simpler one)
                if best is None or explained > best[1] + 0.03 or (
                        explained > best[1] - 0.03 and offset < np.linalg.norm(best[3])):
                    best = (int(e), explained, rmse, t)
        if best is None:
            return None
        e, explained, rmse, t = best
        d, _ = tree_dist(cpts, m.points[m.element == e])
        return {**m.element_label(e), "offset": t.tolist(), "offset_m": float(np.linalg.norm(t)),
                "mean_distance_m": float(d.mean()), "fit_rmse_m": float(rmse), "explained": float(explained),
                "planned_support_voxels": int(near_support.get(e, 0))}


def _boxes_overlap(lo_a, hi_a, lo_b, hi_b, margin: float) -> bool:
    return bool(np.all(lo_a + margin < hi_b) and np.all(lo_b + margin < hi_a))


def _flat_normal(cpts: np.ndarray, voxel_m: float) -> np.ndarray | None:
    """The unit normal of a cluster that is one plane (thinner than a voxel across its smallest
    principal axis), None for a cluster with depth (a column's corner, a box)."""
    if len(cpts) < 10:
        return None
    evals, evecs = np.linalg.eigh(np.cov((cpts - cpts.mean(axis=0)).T))
    return evecs[:, 0] if np.sqrt(max(evals[0], 0.0)) < 0.5 * voxel_m else None


def _voxel_keys(points: np.ndarray, voxel_m: float) -> np.ndarray:
    """One int64 per voxel: 21 bits per axis (about +-52 km at 5 cm)."""
    k = np.floor(points / voxel_m).astype(np.int64) + (1 << 20)
    return (k[:, 0] << 42) | (k[:, 1] << 21) | k[:, 2]


def tree_dist(a: np.ndarray, b: np.ndarray):
    from scipy.spatial import cKDTree

    return cKDTree(b).query(a, k=1)


def _translation_starts(cpts: np.ndarray, epts: np.ndarray, enrm=None, plane_normal=None,
                        max_offset_m: float = 1.5) -> list[np.ndarray]:
    """Starting translations: none, the horizontal shift between the centres of cluster and element, and
    the shifts along the cluster's thinnest axis that put each parallel face of the element on it (a
    wall moved by less than its thickness: from no shift the fit finds the nearer, wrong, face)."""
    d = cpts.mean(axis=0) - epts.mean(axis=0)
    d[2] = 0.0
    box = 0.5 * (cpts.min(axis=0) + cpts.max(axis=0)) - 0.5 * (epts.min(axis=0) + epts.max(axis=0))
    box[2] = 0.0
    out = [np.zeros(3), d, box]
    if plane_normal is not None and enrm is not None:
        par = np.abs(enrm @ plane_normal) > 0.9
        if par.any():
            offs = (cpts.mean(axis=0) - epts[par]) @ plane_normal
            vals, counts = np.unique(np.round(offs / 0.05), return_counts=True)  # one start per face:
            near = np.abs(vals * 0.05) <= max_offset_m  # its offset on a 5 cm grid, the 4 largest faces
            for o in vals[near][np.argsort(-counts[near])][:4] * 0.05:
                out.append(o * plane_normal)
    return out


def _fit_translation(cpts, tree, epts, enrm, t0, inlier_m: float, spacing: float, iterations: int = 30):
    """Translation t with cluster ≈ element + t by trimmed point-to-point ICP; (t, explained share,
    rmse), a cluster point being explained when it lies within ``inlier_m`` of the moved element's
    tangent plane at its nearest sample, and within 2 sample spacings of that sample."""
    t = np.array(t0, dtype=np.float64)
    for _ in range(iterations):
        d, idx = tree.query(cpts - t, k=1)
        w = d < max(3 * inlier_m, np.percentile(d, 70))
        if w.sum() < 3:
            break
        step = np.mean((cpts - t)[w] - epts[idx[w]], axis=0)
        t += step
        if np.linalg.norm(step) < 1e-4:
            break
    d, idx = tree.query(cpts - t, k=1)
    plane = np.abs(np.einsum("ij,ij->i", enrm[idx], cpts - t - epts[idx]))
    inl = (plane < inlier_m) & (d < 2 * spacing + inlier_m)
    rmse = float(np.sqrt(np.mean(plane[inl] ** 2))) if inl.any() else float("inf")
    return t, float(inl.mean()), rmse


def _dbscan(points: np.ndarray, eps: float, min_points: int) -> np.ndarray:
    import open3d as o3d

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    return np.asarray(pc.cluster_dbscan(eps=eps, min_points=min_points, print_progress=False))
