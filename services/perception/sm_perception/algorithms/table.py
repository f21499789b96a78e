"""Reference scene segmentation: table plane by RANSAC, Euclidean clusters above it, clusters back to image masks.

Steps (``segment_tabletop``):
1. back-project the valid depth pixels (zeros/NaNs are masked out) and move them to the base frame;
2. fit the table plane with open3d's RANSAC, keeping the plane whose normal is closest to base +z;
3. keep points higher than ``min_height`` above it and cluster a stride-subsampled copy with DBSCAN;
4. give every above-table pixel at full resolution the label of its nearest clustered point (within ``2 eps``), which
   yields pixel-accurate masks without clustering every pixel;
5. drop clusters that are the robot (near the base, or reaching the height cut above which nothing is clustered);
   split a cluster wider than any one receptacle (``max_footprint``) at the holes its receptacles leave, or else at the
   cores left by eroding its footprint, since receptacles may touch each other (two plates side by side);
6. classify receptacles: wide and either flat (a plate) or concave (a bowl, bin or basket: the middle of the footprint is
   lower than a rim that stands on every side of it, ``rim_around``), fill the mask to its convex hull (a bin's floor
   can sit within ``min_height`` of the table) and give them an opening volume. What lies in a receptacle is never a
   receptacle itself.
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
    # A rim stands around the middle: the footprint's outer part is cut into ``rim_sectors`` equal angles about its
    # centre, and a concave thing has points higher than its middle by ``concavity`` in at least ``rim_min_sectors``
    # of them. A bin's walls rise on every side; a bottle or carton lying tilted (across a bin's wall, or beside a can
    # in it) is high at one end only, though its middle lies below its top (tidy_up 1001, 1016: each then segmented as
    # a receptacle, which no step can pick up)
    rim_sectors: int = 8
    rim_min_sectors: int = 6
    opening_height: float = 0.10  # m above the rim that still counts as "inside"
    max_footprint: float = 0.25  # m; a wider cluster is several touching things
    contents_height: float = 0.012  # m above a receptacle's floor (or rim) that is something placed in it
    # share of a receptacle's inner points within ``contents_height`` of the lowest of them, under which no floor is in
    # view (it lies below ``min_height``, or is all covered): the inner points are then all contents. A bottle leaning
    # in a bin shows only its lowest few points near the floor; the 10th percentile then lay on the bottle itself
    # (tidy_up 1000), and the bin, holding the rest of the bottle, was no longer concave: no receptacle at all
    floor_min_share: float = 0.15
    contents_eps: float = 0.015  # m, DBSCAN radius for the contents of a receptacle
    min_contents_points: int = 80  # full-resolution points; fewer is noise on the walls
    colour_split_hue: float = 40.0  # degrees of Lab hue between two touching things (shading keeps the hue)
    colour_split_chroma: float = 15.0  # both must be this colourful for their hue to mean anything
    colour_split_mixing: float = 0.15  # at most this share of points with a neighbour of the other colour
    split_max_overlap: float = 0.25  # of the smaller part's x/y box: touching receptacles split with the help of the
    #                                  things standing in them overlap at most this much (they lie side by side)
    # A thing in a receptacle keeps the points of its lower part that the split gave the receptacle (within the walls'
    # band, below the rim): each content part grows, ``grow_rounds`` times, over the receptacle's points within
    # ``contents_eps`` of it whose colour lies nearer the part's median colour than the receptacle's, by the factor
    # ``grow_colour_ratio`` (Lab distance, L weighted by ``grow_lightness_weight``: a face in shadow keeps its hue and
    # loses lightness). A part whose colour lies within ``grow_min_contrast`` of the receptacle's takes nothing (a
    # white thing in a white tray). The receptacle's median mixes its lit and shaded faces: a white tray's is mid-grey,
    # and a red cube's shaded lower face lay 0.71 of the way to it. A red cube propped on a white tray's corner
    # (irregular_traversal 1009) lost the lower third of its visible height to the tray: the imagined video left that
    # part behind, and the track was lost.
    grow_rounds: int = 12
    grow_lightness_weight: float = 0.3
    grow_colour_ratio: float = 0.8
    grow_min_contrast: float = 30.0
    # Touching receptacles of different colours (``_by_colour``): each keeps the walls that show its colour, when every
    # two receptacles' colours (the median of their points within ``split_colour_ring_m`` of their seeds) lie at least
    # ``split_colour_contrast`` apart (Lab)
    split_colour_contrast: float = 40.0
    split_colour_ring_m: float = 0.02  # m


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
    rgb: np.ndarray | None = None,
):
    """Objects on the table and the table height (base z at the base origin). See the module docstring. With ``rgb``,
    two touching things placed in one receptacle are told apart by colour."""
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
    lab = cv2.cvtColor(rgb, cv2.COLOR_RGB2LAB).astype(np.float32) if rgb is not None else None
    point_lab = lab[pix[:, 0], pix[:, 1]] if lab is not None else None  # every cloud point's colour
    groups = [part for i, g in enumerate(groups)
              for part in _split_wide(g, pts, p, occluders=[m for j, m in enumerate(groups) if j != i],
                                      colours=point_lab)]

    def describe(members: np.ndarray, holds: bool = True, held: bool = False) -> Segment:
        mask = np.zeros((h, w), dtype=bool)
        mask[pix[members, 0], pix[members, 1]] = True
        if p.stride > 1:  # close the one-pixel gaps the sensor leaves on steep surfaces
            mask = cv2.morphologyEx(mask.astype(np.uint8), cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8)).astype(bool)
        return _describe(mask, pts[members], height[members], table_z, p, holds, held)

    segments: list[Segment] = []
    for members in groups:
        things, inside = [members], False
        container, contents = _split_contents(members, pts, height, p)
        if contents and point_lab is not None:
            container, contents = _grow_contents(container, contents, pts, point_lab, p)
        if contents:
            rest = describe(container, held=True)
            if rest.is_receptacle:  # only a receptacle holds things; otherwise keep the cluster whole
                segments.append(rest)
                things, inside = contents, True
        for thing in things:
            # What lies in a receptacle is a thing, never a receptacle itself (nesting is beyond this segmenter): two
            # things touching in a bin, a bottle lying against a can, are no concave thing, and are told apart by colour
            seg = describe(thing, holds=not inside)
            parts = [thing] if seg.is_receptacle or point_lab is None else _split_by_colour(thing, pts, point_lab[thing], p)
            segments.extend([seg] if len(parts) == 1 else [describe(part, holds=not inside) for part in parts])
    _resolve_overlaps(segments)
    return segments, table_z


def _split_contents(
    members: np.ndarray, pts: np.ndarray, hgt: np.ndarray, p: TabletopParams
) -> tuple[np.ndarray, list[np.ndarray]]:
    """Separate what lies in or on a receptacle from the receptacle itself.

    An object placed in a bin touches its floor or walls, so Euclidean clustering merges the two. In a wide cluster,
    the band along the footprint's edge holds the walls and the rest the floor; points higher than the floor inside
    (``contents_height``), or higher than the rim anywhere, are contents, clustered on their own. The floor is the
    inner points' 10th percentile where a floor is in view (``floor_min_share``), else the table's height cut.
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
    inner = h[~in_band]
    lowest = float(np.percentile(inner, 1))
    floor_seen = float(np.mean(inner < lowest + p.contents_height)) >= p.floor_min_share
    floor = float(np.percentile(inner, 10)) if floor_seen else p.min_height
    content = ((~in_band) & (h > floor + p.contents_height)) | (h > rim + p.contents_height)
    if content.sum() < p.min_contents_points:
        return members, []
    labels = dbscan(cp[content], p.contents_eps, p.min_points)
    idx = np.flatnonzero(content)
    parts = [idx[labels == k] for k in np.unique(labels[labels >= 0]) if np.sum(labels == k) >= p.min_contents_points]
    if not parts:
        return members, []
    # every content point leaves the receptacle, those too few to be a thing included: a stray few left on its floor
    # would lie in its middle, as high as what stood there (meal_prep 0: the cereal box's slivers in the bin)
    return members[~content], [members[part] for part in parts]


def _grow_contents(container: np.ndarray, contents: list[np.ndarray], pts: np.ndarray, lab: np.ndarray,
                   p: TabletopParams) -> tuple[np.ndarray, list[np.ndarray]]:
    """Give each content part back the receptacle's points next to it that look like it (see
    ``TabletopParams.grow_rounds``). ``lab`` holds every cloud point's Lab colour."""
    w = np.array([p.grow_lightness_weight, 1.0, 1.0], np.float32)
    rec_colour = np.median(lab[container], axis=0) * w
    parts = list(contents)
    free = np.ones(len(container), bool)
    tree = cKDTree(pts[container])
    for k, part in enumerate(parts):
        colour = np.median(lab[part], axis=0) * w
        if float(np.linalg.norm(colour - rec_colour)) < p.grow_min_contrast:
            continue
        frontier = part
        for _ in range(p.grow_rounds):
            hits = tree.query_ball_point(pts[frontier], p.contents_eps, return_sorted=False)
            near = np.unique(np.concatenate([np.asarray(h, int) for h in hits]))
            cand = near[free[near]]
            if len(cand) == 0:
                break
            c = lab[container[cand]] * w
            take = cand[np.linalg.norm(c - colour, axis=1) < p.grow_colour_ratio * np.linalg.norm(c - rec_colour, axis=1)]
            if len(take) == 0:
                break
            free[take] = False
            frontier = container[take]
            parts[k] = np.concatenate([parts[k], frontier])
    return container[free], parts


def _split_by_colour(members: np.ndarray, pts: np.ndarray, lab: np.ndarray, p: TabletopParams) -> list[np.ndarray]:
    """Two things placed side by side (in one receptacle, say) touch, and cluster as one: split them when their
    colourful points (chroma at least ``colour_split_chroma``) fall into two colour groups (2-means on Lab a*b*) whose
    hues differ (a shaded face of one thing keeps its hue and only loses chroma) and which each form a blob of their
    own (few points have a neighbour of the other group, unlike a textured object). Points too grey to have a hue (a
    face in shadow, a white label) go to the group of the nearest colourful point: by colour alone, a near-black face
    of a blue cube lay nearer the green centre than the blue one.

    Each group is split again by the same tests: three things of three hues touching in one tray (held-out
    irregular_traversal 2800: a green cylinder, a blue and a red cube) first split into the red one and the other
    two, which stayed one thing."""
    ab = lab[:, 1:] - 128.0
    hued = np.linalg.norm(ab, axis=1) >= p.colour_split_chroma
    if hued.sum() < 2 * p.min_contents_points:
        return [members]
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 20, 0.5)
    # k-means++ draws its first centres from OpenCV's process-wide generator: seeded here, a segmentation does not
    # depend on what the process segmented before (the segmentation bench split a cube in one run and not another)
    cv2.setRNGSeed(0)
    _, lab2, centres = cv2.kmeans(np.ascontiguousarray(ab[hued], np.float32), 2, None, crit, 2, cv2.KMEANS_PP_CENTERS)
    lab2 = lab2.ravel()
    chroma = np.linalg.norm(centres, axis=1)
    hue = np.degrees(np.arctan2(centres[:, 1], centres[:, 0]))
    dhue = abs((hue[0] - hue[1] + 180.0) % 360.0 - 180.0)
    if chroma.min() < p.colour_split_chroma or dhue < p.colour_split_hue:
        return [members]
    if min(np.sum(lab2 == k) for k in (0, 1)) < p.min_contents_points:
        return [members]
    cp = pts[members[hued]]
    tree = cKDTree(cp)
    _, nn = tree.query(cp, k=9)
    mixing = float(np.mean(np.any(lab2[nn[:, 1:]] != lab2[:, None], axis=1)))
    if mixing > p.colour_split_mixing:
        return [members]
    group = np.empty(len(members), int)
    group[hued] = lab2
    if (~hued).any():
        group[~hued] = lab2[tree.query(pts[members[~hued]], k=1)[1]]
    parts = [np.flatnonzero(group == k) for k in (0, 1)]
    return [part for g in parts for part in _split_by_colour(members[g], pts, lab[g], p)]


def _describe(mask: np.ndarray, cp: np.ndarray, hgt: np.ndarray, table_z: float | None, p: TabletopParams,
              holds: bool = True, held: bool = False) -> Segment:
    """The segment of one cluster; a receptacle when ``holds`` and it is wide and flat or concave. ``held``: what is
    left of a cluster once the things in it were split off (``_split_contents``); those things lay inside its walls,
    which is the evidence of a rim around them, so its middle below its top makes it concave. (A spot keeps the
    foot of a cube set on it near its edge: no rim on every side, nor flat any more.)"""
    lo, hi = cp.min(axis=0), cp.max(axis=0)
    base_z = table_z if table_z is not None else lo[2]
    lo = np.array([lo[0], lo[1], min(lo[2], base_z)])
    extent = hi - lo
    centroid = (lo + hi) / 2
    seg = Segment(mask=mask, points=cp, centroid=centroid, extent=extent, top_z=float(hi[2]))
    width = float(min(extent[0], extent[1]))
    top = float(np.percentile(hgt, 95))
    if holds and width >= p.receptacle_width:
        # concavity: the height in the middle third of the footprint against the rim's height
        mid = np.all(np.abs(cp[:, :2] - centroid[:2]) < extent[:2] / 6, axis=1)
        # nothing in the middle third: its floor lies below ``min_height``, at the table
        middle = float(np.median(hgt[mid])) if mid.any() else 0.0
        flat = top / width < p.flat_ratio
        concave = middle < top - p.concavity and (held or rim_around(cp[~mid, :2], hgt[~mid], centroid[:2], extent[:2],
                                                                     middle + p.concavity, p))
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


def rim_around(xy: np.ndarray, hgt: np.ndarray, centre: np.ndarray, extent: np.ndarray, above: float,
               p: TabletopParams) -> bool:
    """Whether points higher than ``above`` (m over the table) stand on every side of ``centre``: in at least
    ``rim_min_sectors`` of ``rim_sectors`` equal angles, measured on the footprint scaled to a square (a long bin's
    short walls count as much as its long ones)."""
    high = hgt > above
    if not high.any():
        return False
    d = (xy[high] - centre) / np.maximum(extent, 1e-6)
    sector = ((np.arctan2(d[:, 1], d[:, 0]) + np.pi) / (2 * np.pi) * p.rim_sectors).astype(int) % p.rim_sectors
    return len(np.unique(sector)) >= p.rim_min_sectors


def _split_wide(members: np.ndarray, pts: np.ndarray, p: TabletopParams, cell: float = 0.005,
                occluders: list[np.ndarray] | None = None, colours: np.ndarray | None = None) -> list[np.ndarray]:
    """Split a cluster wider than ``max_footprint`` into touching receptacles (``_split_by_holes``). A split that
    leaves a part still wider than that, or parts that overlap (``_side_by_side``), has not separated them. That
    happens when what stands in a tray covers most of its floor: the tray's seed is the little floor left uncovered,
    off-centre, and the tray beside it, emptied, is the nearer seed for most of its walls. The two then came out as
    one receptacle that looked like neither (irregular_traversal 2803, step 6: the black tray, and the white one
    holding a cube and a cylinder). The split is then tried again with what stands higher than the rims (by
    ``contents_height``) taken for occluders: it stands on a floor, so the cells under it belong to the hole it stands
    in. Each thing standing there then goes whole to the part most of its points lie nearest. The second split
    stands only when its parts lie side by side and none is wider than ``max_footprint``. In that second split, with
    ``colours`` (every cloud point's Lab), receptacles of different colours keep their own walls (``_by_colour``),
    and where that split does not stand it is tried by the nearest seed alone (a tray's seed, its ring stained by
    the cubes in it, took the colour of neither tray: irregular_traversal 2, segmentation bench). Not in the first,
    where the things standing in the trays are still among the points, and a cube's colour may lie nearer another
    tray's than its own (irregular_traversal 2, segmentation bench: an orange cube in the cyan tray went to the pink
    one)."""
    parts = _split_by_holes(members, pts, p, cell, occluders)

    def separated(qs: list[np.ndarray]) -> bool:
        return all(np.ptp(pts[q, :2], axis=0).max() <= p.max_footprint for q in qs) and \
            (len(qs) < 2 or _side_by_side([pts[q, :2] for q in qs], p.split_max_overlap))

    if separated(parts):
        # Split, but by the nearest floor alone, each tray may have taken a strip of its neighbour's wall where a thing
        # standing in the neighbour hides that one's floor (irregular_traversal 3516, held out: 5 cm of the black
        # tray's wall went to the white tray, and a cube propped on the white tray's front wall, outside it, lay
        # within its grown volume and passed). Of colours clearly apart, the rims keep their own walls: that split
        # stands where it parts the cluster into as many receptacles.
        if colours is None or len(parts) < 2:
            return parts
        by_colour = _split_rims(members, pts, p, cell, occluders, [colours], separated)
        return by_colour if by_colour is not None and len(by_colour) == len(parts) else parts
    return _split_rims(members, pts, p, cell, occluders, [colours, None] if colours is not None else [None],
                       separated) or parts


def _split_rims(members: np.ndarray, pts: np.ndarray, p: TabletopParams, cell: float,
                occluders: list[np.ndarray] | None, colour_options: list[np.ndarray | None],
                separated) -> list[np.ndarray] | None:
    """``_split_wide``'s split of the rims alone, with what stands higher than them (by ``contents_height``) taken
    for occluders, tried with each of ``colour_options`` in turn until one stands (``separated``); each thing standing
    there then goes whole to the part most of its points lie nearest. None when no split stands."""
    # the rims' height: the lower quarter of the footprint's cells, each at its highest point (rims cover more of a
    # tray cluster's footprint than what stands in the trays; a bin's cells are mostly its walls' tops)
    ij = np.floor((pts[members, :2] - pts[members, :2].min(axis=0)) / cell).astype(int)
    flat = ij[:, 0] * (ij[:, 1].max() + 1) + ij[:, 1]
    top = np.full(flat.max() + 1, -np.inf)
    np.maximum.at(top, flat, pts[members, 2])
    rim = float(np.percentile(top[np.isfinite(top)], 25))
    standing = pts[members, 2] > rim + p.contents_height
    if standing.sum() < p.min_points or (~standing).sum() < p.min_points:
        return None
    hidden = [*(occluders or []), members[standing]]
    for by_colour in colour_options:
        rims = _split_by_holes(members[~standing], pts, p, cell, hidden, by_colour)
        if len(rims) >= 2 and separated(rims):
            break
    else:
        return None
    # each thing standing there goes whole to the part most of its points lie nearest (a thing by the wall two trays
    # share is not cut in two)
    up = members[standing]
    owner = np.concatenate([np.full(len(q), k) for k, q in enumerate(rims)])
    _, nn = cKDTree(pts[np.concatenate(rims), :2]).query(pts[up, :2])
    placed = owner[nn]
    blobs = dbscan(pts[up], p.contents_eps, 1)
    for b in np.unique(blobs):
        placed[blobs == b] = np.bincount(placed[blobs == b], minlength=len(rims)).argmax()
    return [np.concatenate([q, up[placed == k]]) for k, q in enumerate(rims)]


def _split_by_holes(members: np.ndarray, pts: np.ndarray, p: TabletopParams, cell: float = 0.005,
                    occluders: list[np.ndarray] | None = None, colours: np.ndarray | None = None) -> list[np.ndarray]:
    """Split a cluster wider than ``max_footprint`` into touching receptacles. Rasterise its footprint on the table at
    ``cell`` metres and find one seed per receptacle: the holes a bin, bowl or tray leaves in it (its floor sits below
    ``min_height``), at least 4 x 4 cm each, closing gaps in the rims up to 4 cm first; or, for flat plates, which leave no hole, the cores that eroding the
    footprint leaves once the narrow bridges between plates are gone (an object lying across two plates' edges, or
    plates closer than the clustering radius), at least 6 x 6 cm each. With two or more seeds every point goes to its
    nearest seed.

    ``occluders`` are the other clusters (point indices). One standing inside the footprint hides the rim right
    behind it from the camera: a cube and a cylinder side by side in a tray hide 12 cm of its far wall, which no
    closing bridges, and the tray's hole leaked out (irregular_traversal 1001: the tray merged with the one beside it).
    When the rim alone encloses fewer than two holes at every radius, a hole is what the rim *and* the occluders
    enclose, less the rim: the cells under an occluder belong to the hole it stands in (things stand on a floor), and
    occluders never divide one floor into several. They are never assigned to a part. Such a split stands only when
    its parts lie side by side (their x/y boxes overlap by at most ``split_max_overlap`` of the smaller): two
    receptacles cannot share a footprint, while pockets between a bin's rim and the things leaning in it (tidy_up
    1010) would cut one bin into overlapping parts."""
    xy = pts[members, :2]
    if np.ptp(xy, axis=0).max() <= p.max_footprint:
        return [members]
    lo = xy.min(axis=0) - 2 * cell
    ij = np.floor((xy - lo) / cell).astype(int)
    grid = np.zeros((ij[:, 1].max() + 3, ij[:, 0].max() + 3), np.uint8)
    grid[ij[:, 1], ij[:, 0]] = 1
    occupied = grid.copy()
    for other in occluders or []:
        oij = np.floor((pts[other, :2] - lo) / cell).astype(int)
        inside = np.all((oij >= 0) & (oij < [grid.shape[1], grid.shape[0]]), axis=1)
        occupied[oij[inside, 1], oij[inside, 0]] = 1
    raw = grid
    radii = (cell, 0.02, 0.03, 0.04)

    def holes_at(enclosing: np.ndarray, radius_m: float) -> tuple[np.ndarray, np.ndarray, list[int], int]:
        """(the rim closed by a disc of ``radius_m``, hole labels, the big holes, their total area): the holes are
        what ``enclosing``, closed alike, encloses, less the closed rim."""
        r = max(1, round(radius_m / cell))
        disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
        closed = cv2.morphologyEx(raw, cv2.MORPH_CLOSE, disc)
        enclosed = _fill_holes(cv2.morphologyEx(enclosing, cv2.MORPH_CLOSE, disc).astype(bool))
        n, labels, stats, _ = cv2.connectedComponentsWithStats((enclosed & ~closed.astype(bool)).astype(np.uint8))
        big = [k for k in range(1, n) if stats[k, cv2.CC_STAT_AREA] >= (0.04 / cell) ** 2]
        return closed, labels, big, int(sum(stats[k, cv2.CC_STAT_AREA] for k in big))

    # An object standing in a tray hides the rim behind it and the hole leaks out through the gap: close the footprint
    # with a growing disc until the holes are found (a receptacle's floor is far wider than any of these discs).
    for radius_m in radii:
        grid, seed_lab, big, _ = holes_at(raw, radius_m)
        if len(big) >= 2:
            break
    if len(big) < 2 and occluders:
        # The rim alone encloses too few at every radius: what it and the occluders enclose, at the radius whose
        # holes are most fully enclosed (the largest total area: a smaller disc leaves a tray's hole leaking, so
        # only a pocket between an occluder and a rim is found; a larger one eats into the floors).
        found = [h for h in (holes_at(occupied, radius_m) for radius_m in radii) if len(h[2]) >= 2]
        if found:
            best = max(found, key=lambda h: h[3])
            parts = _parts_of(best[1], best[2], members, ij, raw, p, colours, cell)
            if _side_by_side([xy[np.isin(members, part)] for part in parts], p.split_max_overlap):
                return parts
    if len(big) < 2:
        solid = _fill_holes(grid.astype(bool)).astype(np.uint8)
        for radius_m in (0.01, 0.02, 0.03, 0.04):
            r = max(1, round(radius_m / cell))
            core = cv2.erode(solid, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1)))
            n, seed_lab, stats, _ = cv2.connectedComponentsWithStats(core)
            big = [k for k in range(1, n) if stats[k, cv2.CC_STAT_AREA] >= (0.06 / cell) ** 2]
            if len(big) >= 2:
                break
        if len(big) < 2:
            return [members]
    return _parts_of(seed_lab, big, members, ij, raw, p, colours, cell)


def _parts_of(seed_lab: np.ndarray, big: list[int], members: np.ndarray, ij: np.ndarray, footprint: np.ndarray,
              p: TabletopParams, colours: np.ndarray | None = None, cell: float = 0.005) -> list[np.ndarray]:
    """Each point of ``members`` (raster cells ``ij``) goes to its nearest seed (the ``big`` labels of ``seed_lab``),
    and then each part keeps only the cells joined to its seed through its own cells of the ``footprint`` (the
    occupied cells, unclosed): a piece cut off from it by a gap with no points in it goes to the part it touches
    (``_reattach``). Two trays a centimetre apart, which the clustering radius bridges, each keep their own walls,
    though the neighbour's floor may lie nearer where a thing standing in a tray hides its own (irregular_traversal
    2313: the black tray's far wall, behind a cube in it, went to the white tray beside it and widened it by 5 cm).

    With ``colours`` (every cloud point's Lab), receptacles of clearly different colours (``_by_colour``) keep their
    own walls whichever floor lies nearer."""
    seeds = np.isin(seed_lab, big)
    _, nearest = cv2.distanceTransformWithLabels((~seeds).astype(np.uint8), cv2.DIST_L2, 5,
                                                 labelType=cv2.DIST_LABEL_PIXEL)
    seed_of = np.zeros(nearest.max() + 1, int)
    vs, us = np.nonzero(seeds)
    seed_of[nearest[vs, us]] = seed_lab[vs, us]
    cell_part = np.where(footprint > 0, seed_of[nearest], 0)
    if colours is not None:
        cell_part = _by_colour(cell_part, seed_lab, big, members, ij, colours, p, cell)
    cell_part = _reattach(cell_part, seed_lab, big)
    part = cell_part[ij[:, 1], ij[:, 0]]
    return [members[part == k] for k in big if np.sum(part == k) >= p.min_points]


def _by_colour(cell_part: np.ndarray, seed_lab: np.ndarray, big: list[int], members: np.ndarray, ij: np.ndarray,
               colours: np.ndarray, p: TabletopParams, cell: float) -> np.ndarray:
    """``cell_part`` (each occupied cell's nearest seed) with each cell given instead to the seed whose receptacle's
    colour it shows, when every two receptacles' colours lie ``split_colour_contrast`` apart. A receptacle's colour is
    the median of its points within ``split_colour_ring_m`` of its seed (the walls round its floor); a cell's, the
    median of its points; plain Lab distance (a white and a black tray differ in lightness alone). A cell goes only
    to a seed within ``max_footprint`` of it (raster cells of ``cell`` m). A tray whose floor the things in it cover
    leaves a small seed off its centre, and the empty tray beside it was the nearer seed for most of its walls:
    the two came out as one receptacle (irregular_traversal 3209, held out: the white tray with the green cylinder and
    the blue cube in it, and the black tray, one 'plate' 33 cm wide; no black container was left for step 6)."""
    col = colours[members]
    cell_of = ij[:, 1] * cell_part.shape[1] + ij[:, 0]
    ring = max(1, round(p.split_colour_ring_m / cell))
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * ring + 1, 2 * ring + 1))
    reach = max(1, round(p.max_footprint / cell))
    seed_colour, seed_dist = [], []
    for k in big:
        seed = (seed_lab == k).astype(np.uint8)
        near = cv2.dilate(seed, disc).ravel()[cell_of].astype(bool)
        if near.sum() < p.min_points:
            return cell_part
        seed_colour.append(np.median(col[near], axis=0))
        seed_dist.append(cv2.distanceTransform(1 - seed, cv2.DIST_L2, 5))
    if min(float(np.linalg.norm(a - b)) for i, a in enumerate(seed_colour) for b in seed_colour[i + 1:]) < \
            p.split_colour_contrast:
        return cell_part
    occupied = np.flatnonzero(cell_part.ravel() > 0)
    order = np.argsort(cell_of)
    starts = np.searchsorted(cell_of[order], occupied)
    ends = np.searchsorted(cell_of[order], occupied, side="right")
    out = cell_part.copy().ravel()
    dists = np.stack([d.ravel()[occupied] for d in seed_dist], axis=1)
    for n, (a, b) in enumerate(zip(starts, ends)):
        if b <= a:
            continue
        c = np.median(col[order[a:b]], axis=0)
        diff = np.array([float(np.linalg.norm(c - sc)) for sc in seed_colour])
        diff[dists[n] > reach] = np.inf
        if np.isfinite(diff).any():
            out[occupied[n]] = big[int(np.argmin(diff))]
    return out.reshape(cell_part.shape)


def _reattach(cell_part: np.ndarray, seed_lab: np.ndarray, big: list[int]) -> np.ndarray:
    """``cell_part`` (each occupied cell's part, 0 elsewhere) with every piece of a part that is not joined to its
    seed (8-connected, through the part's own cells) given to the part it borders most; an island bordering no other
    part stays."""
    out = cell_part.copy()
    ring = np.ones((3, 3), np.uint8)
    for k in big:
        n, comp, stats, _ = cv2.connectedComponentsWithStats((cell_part == k).astype(np.uint8), connectivity=8)
        if n <= 2:
            continue
        near_seed = cv2.dilate((seed_lab == k).astype(np.uint8), ring, iterations=2).astype(bool)
        keep = set(np.unique(comp[near_seed]).tolist()) - {0} or {1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))}
        for c in range(1, n):
            if c in keep:
                continue
            piece = comp == c
            border = cv2.dilate(piece.astype(np.uint8), ring).astype(bool) & ~piece
            others = cell_part[border]
            others = others[(others > 0) & (others != k)]
            if len(others):
                out[piece] = np.bincount(others).argmax()
    return out


def _side_by_side(parts_xy: list[np.ndarray], max_overlap: float) -> bool:
    """Whether at least two parts remain and every two of their x/y boxes overlap by at most ``max_overlap`` of the
    smaller box's area."""
    if len(parts_xy) < 2:
        return False
    boxes = [(q.min(axis=0), q.max(axis=0)) for q in parts_xy]
    for i in range(len(boxes)):
        for j in range(i + 1, len(boxes)):
            (lo_a, hi_a), (lo_b, hi_b) = boxes[i], boxes[j]
            inter = np.clip(np.minimum(hi_a, hi_b) - np.maximum(lo_a, lo_b), 0, None).prod()
            smaller = min(np.prod(hi_a - lo_a), np.prod(hi_b - lo_b))
            if inter > max_overlap * max(float(smaller), 1e-9):
                return False
    return True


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
