"""Global alignment of a gravity-aligned cloud to a Z-up BIM without picks: 4 degrees of freedom.

A SLAM recording with an IMU (or levelled by ``level_rotation`` from its floors and ceilings) shares the
BIM's up direction, so only heading, position and (monocular SLAM) scale are unknown:

1. height: the heights of the cloud's up- and down-facing horizontal surfaces are correlated with the
   BIM's (1-D, 5 cm bins); the best few height offsets pick the storey;
2. heading: the histograms of wall directions (mod 180°) are circularly correlated; each peak gives two
   headings (θ, θ + 180°);
3. position: for every height, heading and scale, the plan view of the cloud's vertical-surface points
   (a binary raster) is cross-correlated (cv2.matchTemplate, FFT) with the BIM's walls in the same height
   band; the best local maxima are hypotheses;
4. each hypothesis is refined by point-to-plane ICP (align.icp; held level, icp_level, where it would
   tilt the cloud by more than ``MAX_TILT_DEG``) and scored by fitness (share of cloud
   points within 10 cm of the map) minus the free-space penalties: twice the share of cloud points more
   than 10 cm inside the BIM's solids (walls, columns, slabs; ``GlobalMap.inside``) and the share of
   sensor steps that pass through a solid (when the trajectory is given);
5. the best distinct hypothesis is refined at 10 cm voxels, and so are its rivals within twice
   ``AMBIGUOUS_MARGIN`` (on the probe points), each with its height searched by the score
   (``fix_height``: ICP can lock a few decimetres off, or leave the height free when no floor or ceiling
   is matched); ``confidence`` is the best score minus the second's, and the result is ``ambiguous``
   when that margin is under ``AMBIGUOUS_MARGIN``, the best fitness is under ``MIN_FITNESS``, or a
   direction of the position is not held (a repeated room, a symmetric model, or a poor match).

Frames: source = the SLAM frame (Z up up to a few degrees), target = BIM (Z up), metres. Matrices are 4x4
similarities source -> target, as in align.py.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import align
from .errors import GeometryError, InputError
from .icp_level import icp_level, tilt_deg
from .progress import CancelFn, ProgressFn, check_cancel, no_progress

WALL_NZ = 0.3  # |n_z| below this: a vertical surface (wall evidence)
FLAT_NZ = 0.9  # |n_z| above this: a horizontal surface (floor, ceiling, table top)
CELL_M = 0.15  # plan raster cell
Z_BIN_M = 0.05
AZ_BIN_DEG = 0.5
AMBIGUOUS_MARGIN = 0.05  # score units (fitness share)
MIN_FITNESS = 0.7
MAX_TILT_DEG = 1.0  # a gravity-aligned cloud's tilt an ICP result may keep; beyond it ICP is held level
HEIGHT_DROP = 0.02  # score units: fix_height's "the edges fix the height"
INSIDE_DEPTH_M = 0.1
# Elements a cloud point (or the sensor path) cannot be inside of; doors, windows and stairs can be passed.
SOLID_CLASSES = ("IfcWall", "IfcWallStandardCase", "IfcWallElementedCase", "IfcColumn",
                 "IfcColumnStandardCase", "IfcSlab", "IfcSlabStandardCase", "IfcBeam", "IfcBeamStandardCase")


@dataclass
class Hypothesis:
    matrix: np.ndarray  # (4, 4) source -> target
    score: float  # fitness - 2 * inside - path_blocked
    fitness: float
    inside: float  # share of cloud points more than INSIDE_DEPTH_M inside a solid
    path_blocked: float | None  # share of sensor steps through a solid (None: no trajectory)
    plan_score: float  # share of the cloud's wall cells on BIM walls before ICP
    rmse_m: float = 0.0

    def to_dict(self) -> dict:
        R = self.matrix[:3, :3] / np.cbrt(np.linalg.det(self.matrix[:3, :3]))
        return {"matrix": self.matrix.tolist(), "score": float(self.score), "fitness": float(self.fitness),
                "inside_share": float(self.inside),
                "path_blocked_share": None if self.path_blocked is None else float(self.path_blocked),
                "plan_score": float(self.plan_score), "rmse_m": float(self.rmse_m),
                "heading_deg": float(np.degrees(np.arctan2(R[1, 0], R[0, 0]))),
                "translation_m": self.matrix[:3, 3].tolist()}


@dataclass
class GlobalResult:
    result: align.AlignResult  # the best hypothesis, refined; carries confidence/ambiguous/hypotheses
    hypotheses: list[Hypothesis]
    timings_s: dict = field(default_factory=dict)


# --- the map side -----------------------------------------------------------------------------------------
class GlobalMap:
    """The BIM prepared for global alignment: map points with outward normals (ICP and plan/height
    evidence) and, optionally, the solids' triangles for the free-space test."""

    def __init__(self, points: np.ndarray, normals: np.ndarray, solid_vertices: np.ndarray | None = None,
                 solid_faces: np.ndarray | None = None):
        points = np.asarray(points, dtype=np.float64)
        normals = np.asarray(normals, dtype=np.float64)
        if normals.shape != points.shape:
            raise GeometryError("global alignment needs map normals (sample the BIM with normals)")
        self.levels = align.MapLevels(points, normals)
        self.points, self.normals = points, normals
        nz = normals[:, 2]
        wall = np.abs(nz) < WALL_NZ
        self.wall_xyz = points[wall]
        self.wall_az = np.mod(np.arctan2(normals[wall, 1], normals[wall, 0]), np.pi)
        self.up_z = points[nz > FLAT_NZ, 2]
        self.down_z = points[nz < -FLAT_NZ, 2]
        self.zmin, self.zmax = float(points[:, 2].min()), float(points[:, 2].max())
        self._solids = None
        self._centre = 0.5 * (points.min(axis=0) + points.max(axis=0))
        if solid_vertices is not None and solid_faces is not None and len(solid_faces):
            import open3d as o3d

            scene = o3d.t.geometry.RaycastingScene()
            local = (np.asarray(solid_vertices) - self._centre).astype(np.float32)
            scene.add_triangles(o3d.core.Tensor(local),
                                o3d.core.Tensor(np.asarray(solid_faces, dtype=np.uint32)))
            self._solids = scene
        self._fine = None

    @classmethod
    def from_model(cls, model, spacing_m: float = 0.1, seed: int = 0) -> GlobalMap:
        """Sample a BimModel (bim.model.load_model) every ``spacing_m``; its walls, columns, slabs and beams
        are the solids of the free-space test."""
        v, f, owner = model.combined()
        cls_of = {m.element.index: m.element.ifc_class for m in model.meshes}
        solid = np.array([cls_of[int(i)] in SOLID_CLASSES for i in owner])
        from .bim.sampling import orient_outward

        f = orient_outward(v, f, owner)
        pts, nrm = align.sample_mesh(v, f, spacing_m, seed=seed)
        return cls(pts, nrm, v, f[solid])

    @property
    def has_solids(self) -> bool:
        return self._solids is not None

    def depth_inside(self, points: np.ndarray) -> np.ndarray:
        """Signed distance to the solids (negative inside), m; zeros without solids. The sign is that of
        the offset along the outward normal of the nearest face (not ray parity, which coincident faces of
        stacked slabs break)."""
        import open3d as o3d

        if self._solids is None:
            return np.zeros(len(points))
        q = (np.asarray(points) - self._centre).astype(np.float32)
        r = self._solids.compute_closest_points(o3d.core.Tensor(q))
        off = q - r["points"].numpy()
        d = np.linalg.norm(off, axis=1)
        outward = np.einsum("ij,ij->i", off, r["primitive_normals"].numpy())
        return np.where(outward < 0, -d, d).astype(np.float64)

    def inside(self, points: np.ndarray, depth_m: float = INSIDE_DEPTH_M) -> np.ndarray:
        """True for points more than ``depth_m`` inside a solid: by the nearest face's outward normal
        (``depth_inside``) and confirmed by ray parity (open3d occupancy, 3 rays voting). Either test
        alone misleads on real IFCs: elements with mixed winding flip the normal (duplex.ifc's party
        wall puts the ceiling's points 0.1-0.4 m "inside" it), coincident and open faces break parity."""
        import open3d as o3d

        out = self.depth_inside(points) < -depth_m
        if out.any():
            q = (np.asarray(points)[out] - self._centre).astype(np.float32)
            out[out] = self._solids.compute_occupancy(o3d.core.Tensor(q), nsamples=3).numpy() > 0.5
        return out

    def blocked_steps(self, sensor: np.ndarray) -> np.ndarray:
        """For consecutive sensor positions, True where the straight step passes through a solid."""
        import open3d as o3d

        if self._solids is None or len(sensor) < 2:
            return np.zeros(max(len(sensor) - 1, 0), bool)
        d = np.diff(sensor, axis=0)
        length = np.linalg.norm(d, axis=1)
        ok = length > 1e-6
        dirs = np.where(ok[:, None], d / np.maximum(length, 1e-9)[:, None], [0, 0, 1.0])
        rays = np.hstack([sensor[:-1] - self._centre, dirs]).astype(np.float32)
        t = self._solids.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
        return ok & (t < length)

    def nearest(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(distance m, outward normal) of the nearest map point (map at 5 cm) to each point; distances
        over 1 m read inf (normal zero)."""
        from scipy.spatial import cKDTree

        if self._fine is None:
            level = self.levels.level(0.05)
            self._fine = cKDTree(np.asarray(level.points))
            self._fine_normals = np.vstack([np.asarray(level.normals), np.zeros((1, 3))])
        d, i = self._fine.query(points, distance_upper_bound=1.0, workers=-1)
        return d, self._fine_normals[i]

    def distance(self, points: np.ndarray) -> np.ndarray:
        return self.nearest(points)[0]


# --- the cloud side ---------------------------------------------------------------------------------------
def _down_with_normals(points: np.ndarray, voxel: float):
    import open3d as o3d

    pc = align._cloud(points).voxel_down_sample(voxel)
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=3 * voxel, max_nn=20))
    return np.asarray(pc.points).copy(), np.asarray(pc.normals).copy()


def level_rotation(points: np.ndarray, max_tilt_deg: float = 30.0, voxel_m: float = 0.1) -> np.ndarray:
    """Rotation (3x3) that turns the cloud's up direction (the mean normal of its floors and ceilings,
    surfaces within ``max_tilt_deg`` of +Z) onto +Z; for clouds not levelled by an IMU."""
    _, n = _down_with_normals(points, voxel_m)
    up = np.array([0.0, 0.0, 1.0])
    for tol in (max_tilt_deg, 5.0, 2.0):
        m = n @ up
        sel = np.abs(m) > np.cos(np.radians(tol))
        if sel.sum() < 50:
            raise GeometryError("levelling: too few horizontal surfaces (floors, ceilings) in the cloud")
        est = (n[sel] * np.sign(m[sel])[:, None]).sum(axis=0)
        up = est / np.linalg.norm(est)
    axis = np.cross(up, [0.0, 0.0, 1.0])
    s, c = np.linalg.norm(axis), up[2]
    if s < 1e-12:
        return np.eye(3)
    k = axis / s
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + s * K + (1 - c) * K @ K


@dataclass
class _CloudFeatures:
    points: np.ndarray  # downsampled (0.1 m), levelled
    normals: np.ndarray  # towards the sensor
    wall_xy: np.ndarray
    wall_z: np.ndarray
    wall_az: np.ndarray
    up_z: np.ndarray
    down_z: np.ndarray


def _features(points: np.ndarray, sensor: np.ndarray | None, voxel_m: float = 0.1) -> _CloudFeatures:
    p, n = _down_with_normals(points, voxel_m)
    if len(p) < 100:
        raise GeometryError(f"global alignment: the cloud has only {len(p)} points at {voxel_m} m voxels")
    # Normals towards the sensor: the nearest trajectory point, else the cloud's median height.
    if sensor is not None and len(sensor):
        from scipy.spatial import cKDTree

        _, i = cKDTree(sensor).query(p)
        to = sensor[i] - p
    else:
        to = np.zeros_like(p)
        to[:, 2] = np.median(p[:, 2]) - p[:, 2]
    n = np.where((np.einsum("ij,ij->i", n, to) < 0)[:, None], -n, n)
    wall = np.abs(n[:, 2]) < WALL_NZ
    return _CloudFeatures(p, n, p[wall, :2], p[wall, 2], np.mod(np.arctan2(n[wall, 1], n[wall, 0]), np.pi),
                          p[n[:, 2] > FLAT_NZ, 2], p[n[:, 2] < -FLAT_NZ, 2])


# --- searches ---------------------------------------------------------------------------------------------
def _peaks_1d(values: np.ndarray, k: int, min_sep: int, circular: bool = False) -> list[int]:
    order = np.argsort(values)[::-1]
    out: list[int] = []
    n = len(values)
    for i in order:
        if values[i] <= 0 or len(out) >= k:
            break
        d = [abs(int(i) - j) for j in out]
        if circular:
            d = [min(x, n - x) for x in d]
        if all(x >= min_sep for x in d):
            out.append(int(i))
    return out


def _smooth(h: np.ndarray, sigma_bins: float, circular: bool) -> np.ndarray:
    r = int(3 * sigma_bins) + 1
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma_bins) ** 2)
    if circular:
        return np.real(np.fft.ifft(np.fft.fft(h) * np.fft.fft(np.roll(np.pad(k, (0, len(h) - len(k))), -r))))
    return np.convolve(h, k, mode="same")


def floor_levels(gm: GlobalMap, k: int = 6, min_sep_m: float = 1.5) -> list[float]:
    """Heights of the BIM's main up-facing surfaces (floors), largest first."""
    if len(gm.up_z) < 10:
        return [gm.zmin]
    nb = max(1, int(np.ceil((gm.zmax - gm.zmin) / Z_BIN_M)) + 1)
    h = np.histogram(gm.up_z - gm.zmin, bins=nb, range=(0, nb * Z_BIN_M))[0].astype(float)
    return [gm.zmin + (i + 0.5) * Z_BIN_M for i in _peaks_1d(h, k, int(min_sep_m / Z_BIN_M))]


def height_offsets(cf: _CloudFeatures, gm: GlobalMap, k: int = 6) -> list[float]:
    """Candidate height offsets dz (cloud z + dz = BIM z): the cloud's floor (the foot of its walls; the
    floor itself may be missing) on each of the BIM's floor levels."""
    return [f - wall_foot(cf.wall_z) for f in floor_levels(gm, k)]


def wall_foot(wall_z: np.ndarray, bin_m: float = 0.1) -> float:
    """Height of the cloud's floor from its walls: the lowest 10 cm band holding at least a third of
    the median band's wall points (a glimpse down a stair opening does not count)."""
    lo = float(wall_z.min())
    h = np.histogram(wall_z - lo, bins=max(1, int(np.ceil((wall_z.max() - lo) / bin_m))))[0]
    dense = np.nonzero(h >= max(1.0, np.median(h[h > 0]) / 3.0))[0]
    return lo + bin_m * float(dense[0] if len(dense) else 0)


def headings(cf: _CloudFeatures, gm: GlobalMap, k: int = 4) -> list[float]:
    """Candidate headings (rad), from the circular correlation of wall directions mod 180°."""
    nb = int(round(180 / AZ_BIN_DEG))
    hc = np.histogram(cf.wall_az, bins=nb, range=(0, np.pi))[0].astype(float)
    hb = np.histogram(gm.wall_az, bins=nb, range=(0, np.pi))[0].astype(float)
    hc, hb = np.sqrt(_smooth(hc, 1.5, True).clip(0)), np.sqrt(_smooth(hb, 1.5, True).clip(0))
    corr = np.real(np.fft.ifft(np.fft.fft(hb) * np.conj(np.fft.fft(hc))))  # corr[s] = sum hb[i+s] hc[i]
    shifts = _peaks_1d(corr, k, int(round(8 / AZ_BIN_DEG)), circular=True)
    out = []
    for s in shifts:
        a = s * np.radians(AZ_BIN_DEG)
        out += [a, a + np.pi]
    return out


def _raster(xy: np.ndarray, origin: np.ndarray, shape) -> np.ndarray:
    ij = np.floor((xy - origin) / CELL_M).astype(int)
    ok = (ij[:, 0] >= 0) & (ij[:, 1] >= 0) & (ij[:, 0] < shape[1]) & (ij[:, 1] < shape[0])
    img = np.zeros(shape, np.float32)
    img[ij[ok, 1], ij[ok, 0]] = 1.0
    return img


def _greedy_peaks(resp: np.ndarray, k: int, min_sep_cells: int, pool: int = 2000):
    """Rows, cols of up to ``k`` highest cells at least ``min_sep_cells`` apart (plateaus give one)."""
    flat = resp.ravel()
    top = np.argpartition(flat, -min(pool, flat.size))[-min(pool, flat.size):]
    top = top[np.argsort(flat[top])[::-1]]
    kept: list[tuple[int, int]] = []
    for i in top:
        r, c = divmod(int(i), resp.shape[1])
        if flat[i] <= 0:
            break
        if all((r - a) ** 2 + (c - b) ** 2 >= min_sep_cells ** 2 for a, b in kept):
            kept.append((r, c))
            if len(kept) >= k:
                break
    return [r for r, _ in kept], [c for _, c in kept]


def plan_hypotheses(cf: _CloudFeatures, gm: GlobalMap, dz_list, heading_list, scales=(1.0,),
                    per_search: int = 6, cancelled: CancelFn | None = None) -> list[tuple[float, np.ndarray]]:
    """(plan score, initial similarity) for the best positions at each height, heading and scale."""
    import cv2

    out = []
    zlo, zhi = cf.wall_z.min(), cf.wall_z.max()
    foot = wall_foot(cf.wall_z)
    for dz1 in dz_list:  # for scale 1; at scale s the foot s * foot + dz stays on the same floor
        for s in scales:
            dz = dz1 + foot * (1.0 - s)
            band = (gm.wall_xyz[:, 2] > s * zlo + dz) & (gm.wall_xyz[:, 2] < s * zhi + dz)
            bxy = gm.wall_xyz[band, :2]
            if len(bxy) < 20:
                continue
            for a in heading_list:
                check_cancel(cancelled)
                c, sn = np.cos(a), np.sin(a)
                cxy = s * cf.wall_xy @ np.array([[c, -sn], [sn, c]]).T
                c_lo = cxy.min(axis=0)
                tshape = tuple((np.ceil((cxy.max(axis=0) - c_lo) / CELL_M).astype(int) + 1)[::-1])
                templ = _raster(cxy, c_lo, tshape)
                n_cells = float(templ.sum())
                # BIM raster padded by the template size on every side: every partial overlap is searched.
                b_lo = bxy.min(axis=0) - np.array(tshape[::-1]) * CELL_M
                bshape = tuple((np.ceil((bxy.max(axis=0) - b_lo) / CELL_M).astype(int) + 1 +
                                np.array(tshape[::-1]))[::-1])
                img = cv2.dilate(_raster(bxy, b_lo, bshape), np.ones((3, 3), np.uint8))
                resp = cv2.matchTemplate(img, templ, cv2.TM_CCORR) / n_cells
                rows, cols = _greedy_peaks(resp, per_search, min_sep_cells=int(1.5 / CELL_M))
                for r, q in zip(rows, cols, strict=True):
                    # template cell (0, 0) (cloud point c_lo) lands on BIM cell (r, q)
                    t_xy = b_lo + np.array([q, r]) * CELL_M - c_lo
                    T = np.eye(4)
                    T[:2, :2] = s * np.array([[c, -sn], [sn, c]])
                    T[2, 2] = s
                    T[:3, 3] = [t_xy[0], t_xy[1], dz]
                    out.append((float(resp[r, q]), T))
    out.sort(key=lambda x: -x[0])
    return out


def _same(A: np.ndarray, B: np.ndarray, at: np.ndarray, tol_m: float = 0.3, tol_deg: float = 3.0) -> bool:
    d = np.linalg.norm(align.transform_points(A, at) - align.transform_points(B, at), axis=1).max()
    R = (A[:3, :3] @ np.linalg.inv(B[:3, :3]))
    ang = np.degrees(np.arccos(np.clip((np.trace(R / np.cbrt(np.linalg.det(R))) - 1) / 2, -1, 1)))
    return d < tol_m and ang < tol_deg


def _distinct(hyps: list[Hypothesis], at: np.ndarray) -> list[Hypothesis]:
    """The first of every group of hypotheses that place the points ``at`` alike (``_same``)."""
    out: list[Hypothesis] = []
    for h in hyps:
        if not any(_same(h.matrix, d.matrix, at) for d in out):
            out.append(h)
    return out


def score(gm: GlobalMap, T: np.ndarray, probe: np.ndarray, sensor: np.ndarray | None,
          probe_normals: np.ndarray | None = None) -> tuple:
    """(score, fitness, inside share, blocked share or None) of the similarity T for cloud points
    ``probe`` (with normals: a point fits only a map surface running the same way) and the sensor path
    (source frame)."""
    q = align.transform_points(T, probe)
    d, n = gm.nearest(q)
    if probe_normals is None:
        fitness = float(np.mean(d < 0.1))
    else:  # the map surface must run the same way as the cloud's (within 45°); not signed: IFC meshes
        # with mixed winding inside one element (duplex.ifc) leave outward normals untrustworthy
        R = T[:3, :3] / np.cbrt(np.linalg.det(T[:3, :3]))
        fitness = float(np.mean((d < 0.1) & (np.abs(np.einsum("ij,ij->i", n, probe_normals @ R.T)) > 0.7)))
    inside = float(np.mean(gm.inside(q))) if gm.has_solids else 0.0
    blocked = None
    if sensor is not None and len(sensor) > 1 and gm.has_solids:
        blocked = float(np.mean(gm.blocked_steps(align.transform_points(T, sensor))))
    return fitness - 2.0 * inside - (blocked or 0.0), fitness, inside, blocked


def weak_directions(gm: GlobalMap, T: np.ndarray, probe: np.ndarray, probe_normals: np.ndarray,
                    min_share: float = 0.01) -> list[str]:
    """Translation directions the matched surfaces barely constrain: the eigenvectors of the mean
    n n^T over cloud points within 10 cm of a map point of the same orientation (within 25°) whose
    eigenvalue is under ``min_share`` (e.g. 'up/down' for a cloud without floor or ceiling, the corridor
    axis for a bare corridor)."""
    d, n = gm.nearest(align.transform_points(T, probe))
    R = T[:3, :3] / np.cbrt(np.linalg.det(T[:3, :3]))
    agree = np.abs(np.einsum("ij,ij->i", n, probe_normals @ R.T)) > 0.9
    n = n[(d < 0.1) & agree]
    if len(n) < 10:
        return ["all"]
    w, V = np.linalg.eigh(n.T @ n / len(n))
    out = []
    for lam, v in zip(w, V.T, strict=True):
        if lam < min_share:
            out.append("up/down" if abs(v[2]) > 0.9 else
                       f"horizontal at {np.degrees(np.arctan2(v[1], v[0])) % 180:.0f}° (BIM frame)")
    return out


def fix_height(gm: GlobalMap, T: np.ndarray, probe: np.ndarray, probe_normals: np.ndarray,
               sensor: np.ndarray | None, free: bool, span_m: float = 0.5) -> tuple[np.ndarray, bool]:
    """The height offset within ``span_m`` that maximises the score (fitness minus the free-space
    penalty), coarse to fine (10, 2 cm; half the probe points). ICP can lock a few decimetres off (House:
    27 cm up, ceiling points on a slab's other face), and where it leaves the height ``free`` (a cloud
    with no floor or ceiling on the BIM, SmallModelIfc2x3: furniture tops pull the walk onto the slab)
    the score alone holds it: too high and wall points leave the BIM past the walls' tops, too low and
    they enter the slab; there the last centimetres (0.5 cm steps) come from the exact distance to the
    solids (truncated at 10 cm), as the score is flat within its 10 cm tolerances. Returns (T moved,
    sharp): sharp when the score falls by at least ``HEIGHT_DROP`` 20 cm either side."""
    half_probe, half_normals = probe[: len(probe) // 2], probe_normals[: len(probe) // 2]

    def at(dz):
        D = T.copy()
        D[2, 3] += dz
        return score(gm, D, half_probe, sensor, half_normals)[0]

    best, cache = 0.0, {}
    stages = ((0.1, span_m), (0.02, 0.06)) + (((0.005, 0.015),) if free and not gm.has_solids else ())
    for step, half in stages:
        for dz in best + np.arange(-half, half + 1e-9, step):
            key = round(float(dz), 4)
            if key not in cache:
                cache[key] = at(key)
        best = max(cache, key=cache.get)
    sharp = all(at(best + d) <= cache[best] - HEIGHT_DROP for d in (-0.2, 0.2))
    if free and gm.has_solids:
        q = align.transform_points(T, probe)
        fine = best + np.arange(-0.03, 0.03 + 1e-9, 0.005)
        cost = [np.minimum(np.abs(gm.depth_inside(q + [0.0, 0.0, dz])), 0.1).mean() for dz in fine]
        best = float(fine[int(np.argmin(cost))])
    D = T.copy()
    D[2, 3] += best
    return D, sharp


def global_align(source: np.ndarray, gm: GlobalMap, sensor: np.ndarray | None = None, scales=(1.0,),
                 level: bool = False, max_hypotheses: int = 8, probe_points: int = 8_000, seed: int = 0,
                 progress: ProgressFn = no_progress, cancelled: CancelFn | None = None) -> GlobalResult:
    """Align ``source`` (N, 3; SLAM frame, gravity-aligned unless ``level``) to the BIM ``gm``; ``sensor``
    (M, 3) is the trajectory's positions in the source frame (free-space test), optional. ``scales``:
    the scales searched (monocular SLAM); ICP keeps the scale of its hypothesis, so the result's scale is
    one of these values."""
    import time

    times = {}
    t0 = time.perf_counter()
    source = np.asarray(source, dtype=np.float64)
    L = np.eye(4)
    if level:
        L[:3, :3] = level_rotation(source)
    src = align.transform_points(L, source)
    sen = None if sensor is None else align.transform_points(L, np.asarray(sensor, dtype=np.float64))
    progress(0, 5, "cloud features")
    cf = _features(src, sen)
    if len(cf.wall_xy) < 50:
        raise GeometryError("global alignment: the cloud shows too few walls (vertical surfaces)")
    times["features"] = time.perf_counter() - t0
    progress(1, 5, "plan search")
    dz = height_offsets(cf, gm)
    hd = headings(cf, gm)
    cands = plan_hypotheses(cf, gm, dz, hd, scales, cancelled=cancelled)
    times["plan_search"] = time.perf_counter() - t0 - sum(times.values())
    if not cands:
        raise GeometryError("global alignment: no placement of the cloud's walls meets the BIM's walls")
    rng = np.random.default_rng(seed)
    pick = rng.choice(len(cf.points), min(probe_points, len(cf.points)), replace=False)
    probe, probe_n = cf.points[pick], cf.normals[pick]
    at = np.array([probe.min(axis=0), probe.max(axis=0), probe.mean(axis=0)])
    kept = _spread_over_heights(cands, at, max_hypotheses)
    progress(2, 5, f"ICP of {len(kept)} hypotheses")
    hyps: list[Hypothesis] = []
    for sc, T in kept:
        check_cancel(cancelled)
        try:
            r = _icp(probe[:4000], gm, T, (0.3, 0.15), 20, 1e-5)
        except Exception:  # noqa: BLE001 - a hypothesis that does not converge is dropped
            continue
        M = r.matrix
        s, fit, ins, blk = score(gm, M, probe, sen, probe_n)
        hyps.append(Hypothesis(M, s, fit, ins, blk, sc, r.rmse_m))
    hyps += _on_other_storeys(hyps, gm, cf, probe, probe_n, sen, at)
    times["icp_hypotheses"] = time.perf_counter() - t0 - sum(times.values())
    if not hyps:
        raise GeometryError("global alignment: ICP converged for no hypothesis")
    hyps.sort(key=lambda h: -h.score)
    distinct = _distinct(hyps, at)
    progress(3, 5, "refining the best")
    # The rivals close to the best are refined as the best is (at 5 cm on the probe points), so that
    # they are compared on equal terms; where ICP leaves the height free, the score fixes it.
    height_fixed = _refine_close_rivals(distinct, gm, cf, probe, probe_n, sen, cancelled)
    order = sorted(range(len(distinct)), key=lambda k: -distinct[k].score)
    sharp_height = height_fixed.get(order[0])
    distinct = _distinct([distinct[k] for k in order], at)  # refined rivals may have met
    times["refine"] = time.perf_counter() - t0 - sum(times.values())
    best = distinct[0]
    fit = best.fitness
    margin, reasons = _doubts(distinct, gm, probe, probe_n, sharp_height)
    M = distinct[0].matrix @ L
    for h in distinct:
        h.matrix = h.matrix @ L
    res = align.AlignResult(M, "global4dof+icp", best.rmse_m, fitness=fit)
    res.confidence = float(margin)
    res.ambiguous = bool(reasons)
    res.ambiguity = "; ".join(reasons)
    res.hypotheses = [h.to_dict() for h in distinct[:5]]
    progress(5, 5, "aligned")
    times["total"] = time.perf_counter() - t0
    return GlobalResult(res, distinct, times)


def _icp(points: np.ndarray, gm: GlobalMap, T: np.ndarray, voxels_m, max_iterations: int,
         tolerance: float) -> align.AlignResult:
    """Point-to-plane ICP from T; where it tilts the gravity-aligned cloud by more than MAX_TILT_DEG (to
    fit walls where the floor is missing, say), ICP held level (heading and position) instead."""
    r = align.icp(points, gm.levels, init=T, voxels_m=voxels_m, max_iterations=max_iterations,
                  tolerance=tolerance)
    if tilt_deg(r.matrix) <= MAX_TILT_DEG:
        return r
    return icp_level(points, gm.levels, T, voxels_m=voxels_m, max_iterations=max_iterations)


def _spread_over_heights(cands, at, max_hypotheses: int) -> list[tuple[float, np.ndarray]]:
    """Up to ``max_hypotheses`` distinct (plan score, transform) candidates, best first: the best two of
    every height offset first (a storey must not be crowded out by another's repeats), then the best of
    all."""
    kept: list[tuple[float, np.ndarray]] = []
    per_height: dict[float, int] = {}
    for quota, limit in ((2, max_hypotheses), (max_hypotheses, max_hypotheses)):
        for sc, T in cands:
            h = round(float(T[2, 3]), 3)
            if per_height.get(h, 0) >= quota or len(kept) >= limit:
                continue
            if not any(_same(T, K, at, 0.5, 3.0) for _, K in kept):
                kept.append((sc, T))
                per_height[h] = per_height.get(h, 0) + 1
    return kept


def _on_other_storeys(hyps, gm, cf, probe, probe_n, sen, at) -> list[Hypothesis]:
    """The best two hypotheses' placements one or more storeys up or down (identical storeys; the floor
    may be missing), each refined by ICP and scored; those already among ``hyps`` are left out."""
    out = []
    levels = np.array(floor_levels(gm, 4))
    foot = wall_foot(cf.wall_z)
    for h in sorted(hyps, key=lambda h: -h.score)[:2]:
        at_floor = np.cbrt(np.linalg.det(h.matrix[:3, :3])) * foot + h.matrix[2, 3]
        for f in levels[np.abs(levels - at_floor) > 1.0]:
            T = h.matrix.copy()
            T[2, 3] += f - levels[np.argmin(np.abs(levels - at_floor))]
            if any(_same(T, o.matrix, at) for o in hyps + out):
                continue
            try:
                r = _icp(probe[:4000], gm, T, (0.3, 0.15), 20, 1e-5)
            except Exception:  # noqa: BLE001
                continue
            s_, fit, ins, blk = score(gm, r.matrix, probe, sen, probe_n)
            out.append(Hypothesis(r.matrix, s_, fit, ins, blk, h.plan_score, r.rmse_m))
    return out


def _refine_close_rivals(distinct, gm, cf, probe, probe_n, sen, cancelled) -> dict:
    """Refine the best hypothesis and the rivals close to it (within twice ``AMBIGUOUS_MARGIN``, at most
    4) in place, as the best is (ICP at 10 cm), so that they are compared on equal terms; where ICP
    leaves the height free the score fixes it (``fix_height``). Returns {index: whether the height was
    fixed sharply} for the hypotheses whose height the score fixed."""
    top = distinct[0].score
    height_fixed = {}
    for k, h in enumerate(distinct[:4]):
        if k and h.score < top - 2 * AMBIGUOUS_MARGIN:
            break
        check_cancel(cancelled)
        try:
            fine = _icp(cf.points if k == 0 else probe, gm, h.matrix, (0.1,), 30, 1e-6)
        except Exception:  # noqa: BLE001 - keep the coarse result
            fine = align.AlignResult(h.matrix, "icp", h.rmse_m)
        M = fine.matrix
        free = "up/down" in weak_directions(gm, M, probe, probe_n)
        D, sharp = fix_height(gm, M, probe, probe_n, sen, free)
        if free:
            M, height_fixed[k] = D, sharp
        elif abs(D[2, 3] - M[2, 3]) > 0.03:  # ICP locked off in height: ICP again from the better height
            try:
                D = _icp(probe, gm, D, (0.1,), 30, 1e-6).matrix
            except Exception:  # noqa: BLE001
                pass
            if score(gm, D, probe, sen, probe_n)[0] > score(gm, M, probe, sen, probe_n)[0]:
                M = D
        s, fit, ins, blk = score(gm, M, probe, sen, probe_n)
        distinct[k] = Hypothesis(M, s, fit, ins, blk, h.plan_score, fine.rmse_m)
    return height_fixed


def _doubts(distinct, gm, probe, probe_n, sharp_height) -> tuple[float, list[str]]:
    """The margin of the best hypothesis over the second, and why the best is not to be trusted (a
    close rival, too little of the cloud on the BIM, directions no matched surface constrains); the
    height counts as constrained when ``sharp_height`` (walls' top and foot edges, free-space test)."""
    best = distinct[0]
    margin = best.score - (distinct[1].score if len(distinct) > 1 else 0.0)
    reasons = []
    if margin < AMBIGUOUS_MARGIN:
        reasons.append(f"the second-best alignment scores within {margin:.3f} of the best")
    if best.fitness < MIN_FITNESS:
        reasons.append(f"only {best.fitness * 100:.0f}% of the cloud lies on the BIM")
    weak = weak_directions(gm, best.matrix, probe, probe_n)
    if sharp_height:
        weak = [w for w in weak if w != "up/down"]
    if weak:
        reasons.append("the position is not constrained " + " and ".join(weak) +
                       " (no surfaces facing that way in the matched cloud)")
    return margin, reasons


def choose_by_pair(hypotheses: list[dict], source_point, target_point) -> int:
    """Index of the hypothesis (dicts with "matrix") that maps ``source_point`` nearest ``target_point``:
    one picked pair decides between rival alignments."""
    if not hypotheses:
        raise GeometryError("no rival alignments to choose from (run the global alignment first)")
    src = np.asarray(source_point, dtype=np.float64).reshape(1, 3)
    d = [np.linalg.norm(align.transform_points(np.asarray(h["matrix"]), src)[0] - target_point)
         for h in hypotheses]
    return int(np.argmin(d))


def load_global_map(path, spacing_m: float = 0.1):
    """align_global.GlobalMap of an IFC model (with solids for the free-space test) or of a map cloud
    with normals (no free-space test)."""
    from .formats.clouds import read_cloud

    path = Path(path)
    if path.suffix.lower() == ".ifc":
        from .bim.model import load_model

        return GlobalMap.from_model(load_model(path), spacing_m)
    cloud = read_cloud(path)
    if cloud.normals is None:
        raise InputError(f"{path}: --global needs a map with normals (a BIM map PLY, or the IFC itself)")
    return GlobalMap(cloud.points, cloud.normals)
