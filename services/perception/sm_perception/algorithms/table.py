"""Reference scene segmentation: table plane by RANSAC, Euclidean clusters above it, clusters back to image masks.

Steps (``segment_tabletop``):
1. back-project the valid depth pixels (zeros/NaNs are masked out) and move them to the base frame;
2. fit the table plane with open3d's RANSAC, keeping the plane whose normal is closest to base +z;
3. keep points higher than ``min_height`` above it and cluster a stride-subsampled copy with DBSCAN;
4. give every above-table pixel at full resolution the label of its nearest clustered point (within ``2 eps``), which
   yields pixel-accurate masks without clustering every pixel;
5. drop clusters that are the robot (near the base, or reaching the height cut above which nothing is clustered);
   split a cluster wider than any one receptacle (``max_footprint``) by colour (2-means in Lab, recursively), since
   receptacles may touch each other (two plates side by side);
6. classify receptacles: wide and either flat (a plate) or concave (a bowl, bin or basket: the middle of the footprint is
   lower than its rim), fill the mask to its convex hull (a bin's floor can sit within ``min_height`` of the table) and give
   them an opening volume.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.spatial import cKDTree

from .cloud import backproject, to_frame


@dataclass(frozen=True)
class TabletopParams:
    table_distance: float = 0.006  # m, RANSAC inlier distance
    min_height: float = 0.008  # m above the plane
    eps: float = 0.02  # m, DBSCAN radius; raised to 3.5 sample spacings on coarse clouds
    min_points: int = 40  # per cluster, on the subsampled cloud
    max_height: float = 0.40  # m; taller clusters are the arm
    robot_base_radius: float = 0.12  # m around the base origin, in the table plane
    stride: int = 2
    receptacle_width: float = 0.11  # m; a footprint wider than this may be a receptacle
    flat_ratio: float = 0.25  # height / width below this is a plate
    concavity: float = 0.015  # m; the middle this much below the rim is concave
    opening_height: float = 0.10  # m above the rim that still counts as "inside"
    max_footprint: float = 0.25  # m; a wider cluster is several touching things
    contents_height: float = 0.012  # m above a receptacle's floor (or rim) that is something placed in it
    contents_eps: float = 0.015  # m, DBSCAN radius for the contents of a receptacle
    min_contents_points: int = 80  # full-resolution points; fewer is noise on the walls


@dataclass
class Segment:
    """One object found on the table, all 3D quantities in the base frame."""

    mask: np.ndarray
    points: np.ndarray
    centroid: np.ndarray
    extent: np.ndarray
    top_z: float
    is_receptacle: bool = False
    opening: tuple[np.ndarray, np.ndarray] | None = None
    kind: str = field(default="object")


def fit_table_plane(points: np.ndarray, distance: float, iterations: int = 200, seed: int = 0):
    """RANSAC plane (a, b, c, d) with ax+by+cz+d=0, normal pointing to base +z, refined by least squares.

    RANSAC alone settles between the table and anything flat and low on it (a plate's floor 6 mm up): such a plane
    keeps both within ``distance``. Two least-squares refits on the inliers within ``distance / 2`` and then
    ``distance / 4`` pull it down onto the surface holding the most points, the table.
    """
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    o3d.utility.random.seed(seed)
    plane, inliers = pcd.segment_plane(distance_threshold=distance, ransac_n=3, num_iterations=iterations)
    plane = np.asarray(plane, dtype=float)
    for tol in (distance / 2, distance / 4):
        near = points[np.abs(points @ plane[:3] + plane[3]) / np.linalg.norm(plane[:3]) < tol]
        if len(near) < 3:
            break
        centre = near.mean(axis=0)
        normal = np.linalg.svd(near - centre, full_matrices=False)[2][-1]
        plane = np.append(normal, -normal @ centre)
    if plane[2] < 0:
        plane = -plane
    return plane / np.linalg.norm(plane[:3]), np.asarray(inliers)


def dbscan(points: np.ndarray, eps: float, min_points: int) -> np.ndarray:
    """Cluster labels (-1 = noise) by open3d's DBSCAN."""
    import open3d as o3d

    if len(points) == 0:
        return np.zeros(0, dtype=int)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    return np.asarray(pcd.cluster_dbscan(eps=eps, min_points=min(8, min_points), print_progress=False))


def segment_tabletop(
    depth: np.ndarray,
    K: np.ndarray,
    T_base_cam: np.ndarray,
    p: TabletopParams = TabletopParams(),
):
    """Objects on the table and the table height (base z at the base origin). See the module docstring."""
    h, w = depth.shape
    pts_cam, pix = backproject(depth, K)
    if len(pts_cam) < 100:
        return [], None
    pts = to_frame(pts_cam, T_base_cam)
    sub = np.arange(len(pts))[:: max(1, p.stride * p.stride)]
    plane, _ = fit_table_plane(pts[sub], p.table_distance)
    height = pts @ plane[:3] + plane[3]
    table_z = float(-plane[3] / plane[2]) if abs(plane[2]) > 1e-6 else None
    # the arm hangs into the view from above: what is higher than any tabletop object is not clustered at all
    above = (height > p.min_height) & (height < p.max_height)
    idx = np.flatnonzero(above)
    if len(idx) == 0:
        return [], table_z
    on_grid = (pix[idx, 0] % p.stride == 0) & (pix[idx, 1] % p.stride == 0)
    coarse = idx[on_grid]
    # thin walls (a bin's rim) break apart when the radius is under a few sample spacings of the strided cloud
    spacing = float(np.median(pts_cam[coarse, 2])) * p.stride / K[0, 0] if len(coarse) else 0.0
    eps = max(p.eps, 3.5 * spacing)
    labels = dbscan(pts[coarse], eps, p.min_points)
    keep = labels >= 0
    coarse, labels = coarse[keep], labels[keep]
    if len(coarse) == 0:
        return [], table_z
    tree = cKDTree(pts[coarse])
    dist, nn = tree.query(pts[idx], k=1, distance_upper_bound=2 * eps)
    full = np.full(len(idx), -1)
    hit = np.isfinite(dist)
    full[hit] = labels[nn[hit]]

    groups = []
    for lab in np.unique(full[full >= 0]):
        members = idx[full == lab]
        if np.sum(labels == lab) < p.min_points:
            continue
        if height[members].max() > p.max_height - 0.01:  # it reaches the cut: part of the arm
            continue
        if np.linalg.norm(np.median(pts[members, :2], axis=0)) < p.robot_base_radius:  # the arm's mount
            continue
        groups.append(members)
    groups = [part for g in groups for part in _split_wide(g, pts, p)]

    def describe(members: np.ndarray) -> Segment:
        mask = np.zeros((h, w), dtype=bool)
        mask[pix[members, 0], pix[members, 1]] = True
        if p.stride > 1:  # close the one-pixel gaps the sensor leaves on steep surfaces
            mask = cv2.morphologyEx(mask.astype(np.uint8), cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8)).astype(bool)
        return _describe(mask, pts[members], height[members], table_z, p)

    segments: list[Segment] = []
    for members in groups:
        container, contents = _split_contents(members, pts, height, p)
        if contents:
            rest = describe(container)
            if rest.is_receptacle:  # only a receptacle holds things; otherwise keep the cluster whole
                segments.append(rest)
                segments.extend(describe(c) for c in contents)
                continue
        segments.append(describe(members))
    _resolve_overlaps(segments)
    return segments, table_z


def _split_contents(
    members: np.ndarray, pts: np.ndarray, hgt: np.ndarray, p: TabletopParams
) -> tuple[np.ndarray, list[np.ndarray]]:
    """Separate what lies in or on a receptacle from the receptacle itself.

    An object placed in a bin touches its floor or walls, so Euclidean clustering merges the two. In a wide cluster,
    the band along the footprint's edge holds the walls and the rest the floor; points higher than the floor inside
    (``contents_height``), or higher than the rim anywhere, are contents, clustered on their own.
    """
    cp, h = pts[members], hgt[members]
    lo, hi = cp[:, :2].min(axis=0), cp[:, :2].max(axis=0)
    ext = hi - lo
    if min(ext) < p.receptacle_width:
        return members, []
    band = np.maximum(0.12 * ext, 0.02)
    to_edge = np.minimum(cp[:, :2] - lo, hi - cp[:, :2])
    in_band = np.any(to_edge < band, axis=1)
    if in_band.sum() < p.min_points or (~in_band).sum() < p.min_points:
        return members, []
    rim = float(np.percentile(h[in_band], 75))
    floor = float(np.percentile(h[~in_band], 10))
    content = ((~in_band) & (h > floor + p.contents_height)) | (h > rim + p.contents_height)
    if content.sum() < p.min_contents_points:
        return members, []
    labels = dbscan(cp[content], p.contents_eps, p.min_points)
    idx = np.flatnonzero(content)
    parts = [idx[labels == k] for k in np.unique(labels[labels >= 0]) if np.sum(labels == k) >= p.min_contents_points]
    if not parts:
        return members, []
    taken = np.zeros(len(members), dtype=bool)
    for part in parts:
        taken[part] = True
    return members[~taken], [members[part] for part in parts]


def _describe(mask: np.ndarray, cp: np.ndarray, hgt: np.ndarray, table_z: float | None, p: TabletopParams) -> Segment:
    lo, hi = cp.min(axis=0), cp.max(axis=0)
    base_z = table_z if table_z is not None else lo[2]
    lo = np.array([lo[0], lo[1], min(lo[2], base_z)])
    extent = hi - lo
    centroid = (lo + hi) / 2
    seg = Segment(mask=mask, points=cp, centroid=centroid, extent=extent, top_z=float(hi[2]))
    width = float(min(extent[0], extent[1]))
    top = float(np.percentile(hgt, 95))
    if width >= p.receptacle_width:
        # concavity: the height in the middle third of the footprint against the rim's height
        mid = np.all(np.abs(cp[:, :2] - centroid[:2]) < extent[:2] / 6, axis=1)
        middle = float(np.median(hgt[mid])) if mid.any() else 0.0
        flat = top / width < p.flat_ratio
        concave = not mid.any() or middle < top - p.concavity
        if flat or concave:
            seg.is_receptacle, seg.kind = True, ("plate" if flat and not concave else "container")
            wall = 0.1 * extent[:2]
            floor_z = base_z + (middle if mid.any() else 0.0)
            seg.opening = (
                np.array([lo[0] + wall[0], lo[1] + wall[1], floor_z]),
                np.array([hi[0] - wall[0], hi[1] - wall[1], hi[2] + p.opening_height]),
            )
            seg.mask = _convex_fill(mask)
    return seg


def _split_wide(members: np.ndarray, pts: np.ndarray, p: TabletopParams, cell: float = 0.005) -> list[np.ndarray]:
    """Split a cluster wider than ``max_footprint`` into touching receptacles: rasterise its footprint on the table at
    ``cell`` metres; each receptacle leaves a hole in it (its floor sits below ``min_height``), so with two or more
    holes of at least 4 x 4 cm every point goes to its nearest hole."""
    xy = pts[members, :2]
    if np.ptp(xy, axis=0).max() <= p.max_footprint:
        return [members]
    lo = xy.min(axis=0) - 2 * cell
    ij = np.floor((xy - lo) / cell).astype(int)
    grid = np.zeros((ij[:, 1].max() + 3, ij[:, 0].max() + 3), np.uint8)
    grid[ij[:, 1], ij[:, 0]] = 1
    grid = cv2.morphologyEx(grid, cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8))
    holes = (_fill_holes(grid.astype(bool)) & ~grid.astype(bool)).astype(np.uint8)
    n, hole_lab, stats, _ = cv2.connectedComponentsWithStats(holes)
    big = [k for k in range(1, n) if stats[k, cv2.CC_STAT_AREA] >= (0.04 / cell) ** 2]
    if len(big) < 2:
        return [members]
    seeds = np.isin(hole_lab, big)
    _, nearest = cv2.distanceTransformWithLabels((~seeds).astype(np.uint8), cv2.DIST_L2, 5,
                                                 labelType=cv2.DIST_LABEL_PIXEL)
    seed_of = np.zeros(nearest.max() + 1, int)
    vs, us = np.nonzero(seeds)
    seed_of[nearest[vs, us]] = hole_lab[vs, us]
    part = seed_of[nearest[ij[:, 1], ij[:, 0]]]
    return [members[part == k] for k in big if np.sum(part == k) >= p.min_points]


def _convex_fill(mask: np.ndarray) -> np.ndarray:
    """The convex hull of a receptacle's pixels: its rim may be broken where a neighbour touches it."""
    pts = cv2.findNonZero(mask.astype(np.uint8))
    filled = np.zeros(mask.shape, np.uint8)
    cv2.fillConvexPoly(filled, cv2.convexHull(pts), 1)
    return filled.astype(bool) | mask


def _fill_holes(mask: np.ndarray) -> np.ndarray:
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    filled = np.zeros(mask.shape, np.uint8)
    cv2.drawContours(filled, contours, -1, 1, thickness=cv2.FILLED)
    return filled.astype(bool)


def _resolve_overlaps(segments: list[Segment]) -> None:
    """A filled receptacle mask must not swallow an object standing inside it: objects win their pixels."""
    objects = [s for s in segments if not s.is_receptacle]
    for s in segments:
        if s.is_receptacle:
            for o in objects:
                s.mask &= ~o.mask
