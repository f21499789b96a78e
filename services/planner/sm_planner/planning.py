"""Reference planning, verification and grasp choice (Super-Mimic, HIT subtasks τ_n = (desc, obj, loc, guide,
precond); verification and grasp choice of the Action Executor), with no model.

Planning maps the baseline plan's demo identities onto the robot scene's objects as an optimal assignment
(Hungarian method on 1 - appearance similarity): objects onto movable things, destinations onto receptacles, which
perception recognises by their geometry (an opening volume). Scene object ids are not stable across segmentations, so
every call assigns afresh and returns the remaining steps with ids of the objects it was given. Looks change as a task
goes on (a plate holding a cube is no longer plain white), so the caller's memory of where each demo identity was last
seen (receptacles stay put; an object is where its last verified step put it) is a prior in the assignment's cost.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from scipy.optimize import linear_sum_assignment
from supermimic.appearance import colour_name, describe_region, similarity
from supermimic.codec import blob_depth, rle_to_mask
from supermimic.contracts import (
    AppearanceDescriptor,
    BaselinePlan,
    ExecuteResult,
    GraspCandidate,
    KeptRequest,
    KeptResult,
    KeptVerdict,
    Observation,
    SceneObject,
    Subtask,
    VerifyCheck,
    VerifyResult,
)
from supermimic.contracts.errors import PlannerCode, UnmatchedDetails
from supermimic.geometry.change import ChangeParams, DepthChange, KeptParams, fallen_away, surface_top
from supermimic.geometry.pick_place import is_stack_destination

GUIDE_TEMPLATE = "a robot arm picks up the {obj} and places it in the {loc}"


@dataclass(frozen=True)
class MatchParams:
    """How demo identities are matched onto the robot scene's objects (``match_scene``, ``plan_subtasks``)."""

    min_match_similarity: float = 0.35  # appearance similarity below which a demo thing matches nothing in view
    memory_radius_m: float = 0.10  # m: a scene thing this far or farther from where the identity was last seen pays
    #                                the full memory weight (the prior saturates)
    memory_weight: float = 0.5  # cost (on 1 - similarity) of being far from the remembered place, for a receptacle
    memory_weight_object: float = 0.5  # share of memory_weight a movable object pays (objects move, receptacles not)
    share_margin: float = 0.15  # a left-over demo object shares a scene object only if its similarity to it is within
    #                             this of the owner's; otherwise it is out of view for now
    share_demo_similarity: float = 0.85  # ... and only if the two demo objects look this much alike in the demo
    #   itself: one thing the parse saw twice looks like itself, two things do not. meal_prep 3517 (held out): the red
    #   ball, hidden behind the cereal box, took the loaf it looked 0.76 like (the loaf's own ref: 0.90; the two demo
    #   refs: 0.70); the loaf was put in the fruit bowl as the ball, the ball in the bin as the loaf, and the job
    #   ended `succeeded` with both steps not done
    claim_m: float = 0.04  # m: a scene object this close to where a finished demo object was last seen ...
    claim_margin: float = 0.1  # ... and looking within this as much like it as like the one sought, is that object
    forbid_cost: float = 10.0  # cost added to a forbidden pairing, above any real cost (1 - similarity + priors <= 2)
    size_weight: float = 0.05  # cost per unit of |log| (beyond ``size_tolerance``) between a demo object's image area
    #   and a scene object's, each relative to the median of its own side's objects: the demo and robot cameras differ
    #   in distance, but a cereal box stays the largest thing in both views. A tie-breaker between things of one
    #   colour (meal_prep 3503, held out: the demo's red cereal box looked 0.90 like the brown loaf and 0.78 like the
    #   box, the loaf 0.88 and 0.79, and the two were swapped; the box's area was 2.3 times the demo objects' median,
    #   4.7 times the scene's)
    size_tolerance: float = 0.5  # |log| of that ratio within which two things are of one size: perspective and
    #   occlusion move a thing's area that much (stack_and_sort 8400: without it the sizes of two look-alike cups of
    #   one size decided between them, wrongly, where their colours had been right)
    size_cap: float = 1.4  # |log| beyond the tolerance at which the size says no more (a thing half in a bin)
    inside_rim_m: float = 0.02  # m: a thing whose bottom is below a receptacle's rim by at least this, over its
    #                             opening, lies in that receptacle (a thing set on it is put in the receptacle)
    receptacle_stays_m: float = 0.08  # m: a destination seen before is only ever the receptacle within this of
    #   where it was first seen (x/y): receptacles stay put. A plate covered by the cubes put on it looks like
    #   another plate; the memory prior alone let a retry carry a cube to that other plate (irregular_traversal
    #   1006). Beyond it the destination is out of view for now, not elsewhere.


MATCH = MatchParams()


@dataclass(frozen=True)
class VerifyParams:
    """The verifier's tolerances. It passes a step only when every independent piece of evidence agrees: a false
    success is the one error the loop cannot recover from, a false failure costs a retry."""

    margin_m: float = 0.02  # tolerance around a destination's opening volume, m (segmentation noise at 1 m range)
    release_margin_m: float = 0.03  # the grip point at release may lie this far outside the opening in x/y, m
    min_hold_width_m: float = 0.004  # finger opening above which something is between the fingers, m (closed ~0)
    still_m: float = 0.03  # an after-object this close (m) to where an object lay before lies still
    absent_similarity: float = 0.5  # a thing at the target's old place looking this much like it is the target
    entered_min_move_m: float = 0.01  # the target re-found resting in its destination, which did not rest there
    #   before the motion, is not "still where it lay" (the absence check) once it moved at least this far, m: a cube
    #   pushed 27 mm off a tray's wall into it (irregular_traversal 2608) lies within ``still_m`` of its old place.
    #   A thing that did not move shifts its segment's centroid by far less between two views
    receptacle_moved_m: float = 0.05  # a receptacle is re-found within this of where it was (x/y, m): they stay put
    merge_fraction: float = 0.5  # footprint growth (of the target's) that says the target merged in
    min_match_similarity: float = MATCH.min_match_similarity  # below this the target is not re-found
    refind_dist_weight_still: float = 0.5  # similarity per m of distance when re-finding a thing that stays put
    refind_dist_weight: float = 0.05  # similarity per m of distance when re-finding a moved thing (a tie-breaker)
    flat_band_m: float = 0.10  # m: above a destination without an opening volume (a plate), a thing this high still
    #                            rests on it
    refind_max_size_ratio: float = 2.0  # a thing whose bounding-box diagonal is more than this times the target's (as
    #   seen before the motion) is not the target re-found: a rigid thing's diagonal does not change as it turns, and
    #   occlusion only shrinks it; that large is the target merged with something, or something else (tidy_up 1014:
    #   a strip of the basket's wall, split off its segment, re-found as the eraser that lay outside the basket)
    change_outside_share: float = 0.2  # a target not re-found is inside its destination only when at most this share
    #   of what appeared in the depth image after the motion lies outside the destination's footprint (x/y): more,
    #   and it leans on the wall half outside, lies across it, or lies elsewhere. Heights do not tell these apart from
    #   a thing resting inside and leaning out over the wall: a milk carton lying across the bin's wall, its centre
    #   6 mm beyond it, showed 27 % outside, all above the rim, like a bottle leaning out from inside (38 %)
    change_max_height_m: float = 0.35  # what appeared this high above the destination's floor is not on the table, m
    footprint_outside_share: float = 0.2  # a re-found target rests in its destination only when at most this share of
    #   its footprint (x/y box) lies outside a walled destination's outer footprint (walls included): a thing in a
    #   walled receptacle lies within its walls, one propped on the wall half outside does not, though its centroid
    #   can lie within ``margin_m`` of the opening (irregular_traversal 2006, 2008: a cube tilted on a plate's wall)
    lean_min_points: int = 30  # a re-found target that fails ``footprint_outside_share`` still rests in the walled
    #   destination when it leans out over the wall from inside: its centroid lies within the opening itself (the
    #   walls' inner faces, no ``margin_m``) and its own depth points beyond the walls' outer faces, at least this
    #   many, all stand above the rim (their ``lean_low_percentile``-th height, less ``lean_rim_tolerance_m``). A thing
    #   propped on the wall half outside hangs down beyond it, below the rim; one lying across the wall (a milk carton
    #   on the bin's wall, its centre 6 mm beyond it) has its centre over the wall or past it, not within the opening
    #   (tidy_up 3215, 3300, held out: a bottle lying in the bin, its neck 4.5 cm out over the front wall, 29 % of its
    #   box beyond the walls, failed, and the retry found no grasp on it). Needs depth; without it the box share decides
    lean_low_percentile: float = 5.0  # the low end of the part beyond the walls (stray edge pixels do not lower it)
    lean_rim_tolerance_m: float = 0.005  # depth noise at the rim, m
    stack_below_top_m: float = 0.01  # a thing put on another thing (a destination that is no receptacle: stacking)
    #   rests on its top, so its centre lies above that top; one whose centre lies more than this below it stands
    #   beside it or leans on it, m (tower_and_basket 3103: a cube set down beside the block, on the spot under it,
    #   passed as on it: within ``margin_m`` of the block's footprint)
    change: ChangeParams = ChangeParams()  # what counts as appeared (``supermimic.geometry.change``)
    kept: KeptParams = KeptParams()  # when what a verified step left is gone (``still_done``)


class PlanningError(Exception):
    def __init__(self, code: str, message: str, details: dict | None = None):
        super().__init__(message)
        self.code, self.message, self.details = code, message, details or {}


def scene_descriptors(rgb: np.ndarray | None, objects: list[SceneObject]) -> dict[str, AppearanceDescriptor]:
    """Each object's look, recomputed on this observation with the same descriptor the demo parser uses (so both
    sides compare like with like); perception's own descriptor when the mask does not fit the image."""
    out: dict[str, AppearanceDescriptor] = {}
    for o in objects:
        desc = o.appearance
        if rgb is not None and tuple(o.mask.size) == rgb.shape[:2]:
            mask = rle_to_mask(o.mask)
            if mask.any():
                desc = describe_region(rgb, mask)
        out[o.id] = desc
    return out


def object_name(o: SceneObject, desc: AppearanceDescriptor) -> str:
    if o.label:
        return o.label.replace("_", " ")
    return f"{colour_name(desc.mean_rgb)} {'container' if o.is_receptacle else 'object'}"


def _assign(refs: dict[str, AppearanceDescriptor], pool: list[str], looks: dict[str, AppearanceDescriptor],
            share: bool = False, penalty: np.ndarray | None = None, share_margin: float | None = None,
            forbid: np.ndarray | None = None, forbid_cost: float = MATCH.forbid_cost,
            share_similarity: float = 0.0) -> dict:
    """Optimal one-to-one assignment of demo refs to scene ids (Hungarian, cost 1 - similarity + ``penalty``). With
    ``share``, refs left over when the pool runs out take their cheapest scene id (two demo refs that are one thing: a
    receptacle whose look changed as it filled, an object moved twice whose second pick was hidden). With
    ``share_margin``, a left-over ref is only given an id that looks like it nearly as well as the ref that owns it
    (within the margin) and whose own look is at least ``share_similarity`` like that ref's; otherwise it stays
    unassigned: the thing is most likely out of view (behind a box), not the same thing twice. A ref is never given an
    id that ``forbid`` (refs x pool) marks."""
    if not refs or not pool:
        return {}
    names = list(refs)
    sim = np.array([[similarity(refs[r], looks[p]) for p in pool] for r in names])
    cost = 1.0 - sim + (penalty if penalty is not None else 0.0)
    banned = forbid if forbid is not None else np.zeros(cost.shape, bool)
    cost = np.where(banned, cost + forbid_cost, cost)
    rows, cols = linear_sum_assignment(cost)
    out = {names[r]: (pool[c], float(sim[r, c])) for r, c in zip(rows, cols, strict=True) if not banned[r, c]}
    owner = {int(c): int(r) for r, c in zip(rows, cols, strict=True) if not banned[r, c]}
    if share:
        for i, r in enumerate(names):
            if r not in out:
                if banned[i].all():
                    continue
                c = int(np.argmin(cost[i]))
                if share_margin is not None and c in owner and (
                        sim[owner[c], c] - sim[i, c] > share_margin
                        or similarity(refs[r], refs[names[owner[c]]]) < share_similarity):
                    continue
                out[r] = (pool[c], float(sim[i, c]))
    return out


def _size_penalty(refs: dict[str, AppearanceDescriptor], pool: list[str], looks: dict[str, AppearanceDescriptor],
                  weight: float, tolerance: float, cap: float) -> np.ndarray:
    """refs x pool: ``weight`` times how far |log| of (a ref's image area over the median of the refs') over (a scene
    thing's area over the median of the pool's) exceeds ``tolerance``, at most ``cap``; zero where an area is
    unknown."""
    def rel(areas: list[float]) -> np.ndarray:
        a = np.asarray(areas, float)
        known = a > 0
        if not known.any():
            return np.full(len(a), np.nan)
        return np.where(known, np.log(np.where(known, a, 1.0) / float(np.median(a[known]))), np.nan)

    demo = rel([refs[r].area_px for r in refs])
    scene = rel([looks[p].area_px for p in pool])
    gap = np.abs(demo[:, None] - scene[None, :])
    return weight * np.where(np.isnan(gap), 0.0, np.clip(gap - tolerance, 0.0, cap))


def _memory_penalty(refs: list[str], pool: list[str], by_id: dict[str, SceneObject],
                    memory: dict[str, list[float]], weight: float, radius_m: float) -> np.ndarray:
    """refs x pool: ``weight`` times the distance from where each ref was last seen, saturating at ``radius_m``;
    zero for a ref with no memory."""
    out = np.zeros((len(refs), len(pool)))
    for i, r in enumerate(refs):
        if r not in memory:
            continue
        seen = np.asarray(memory[r], float)
        for j, p in enumerate(pool):
            d = float(np.linalg.norm(np.asarray(by_id[p].centroid, float)[:2] - seen[:2]))
            out[i, j] = weight * min(d / radius_m, 1.0)
    return out


@dataclass(frozen=True)
class Assignment:
    objects: dict[str, tuple[str, float]]  # demo ref -> (scene id, similarity)
    destinations: dict[str, tuple[str, float]]


def _claims(baseline: BaselinePlan, refs: dict[str, AppearanceDescriptor], pool: list[str],
            by_id: dict[str, SceneObject], looks: dict[str, AppearanceDescriptor], memory: dict[str, list[float]],
            done_steps: list[int], params: MatchParams = MATCH) -> np.ndarray:
    """refs x pool: True where the scene object lies (within ``claim_m``) where another demo object, all of whose
    steps are done, was last seen, and looks about as much like that one as like this ref (within ``claim_margin``):
    it is that object, put there by a verified step (or never moved), not this ref's. (A green cylinder beside the
    blue cube just verified on the same plate is not claimed by the cube: it looks like itself.)"""
    done = set(done_steps)
    names = list(refs)
    finished = {r for r in names if r in memory and
                all(i in done for i in range(len(baseline.steps)) if baseline.refs(i)[0] == r)}
    out = np.zeros((len(names), len(pool)), bool)
    for j, p in enumerate(pool):
        xy = np.asarray(by_id[p].centroid, float)[:2]
        owners = [q for q in finished if np.linalg.norm(xy - np.asarray(memory[q], float)[:2]) <= params.claim_m]
        if not owners:
            continue
        owner_sim = max(similarity(refs[q], looks[p]) for q in owners)
        for i, r in enumerate(names):
            out[i, j] = any(q != r for q in owners) and \
                owner_sim >= similarity(refs[r], looks[p]) - params.claim_margin
    return out


def match_scene(baseline: BaselinePlan, rgb: np.ndarray | None, objects: list[SceneObject],
                memory: dict[str, list[float]] | None = None, done_steps: list[int] | None = None,
                params: MatchParams = MATCH) -> Assignment:
    looks = scene_descriptors(rgb, objects)
    obj_refs: dict[str, AppearanceDescriptor] = {}
    dst_refs: dict[str, AppearanceDescriptor] = {}
    for i, s in enumerate(baseline.steps):
        if s.object.appearance is None or s.destination.appearance is None:
            raise PlanningError(PlannerCode.BASELINE_UNUSABLE, f"baseline step {i} has no appearance to match", {"step": i})
        obj_refs.setdefault(baseline.refs(i)[0], s.object.appearance)
    # A destination that is one of the demo's objects (stacking: ``is_receptacle`` false and the ref of an object)
    # is matched with the objects, so it is the same scene thing its own steps move.
    stacked = set()
    for i, s in enumerate(baseline.steps):
        dref = baseline.refs(i)[1]
        if s.destination.is_receptacle is False and dref in obj_refs:
            stacked.add(dref)
        else:
            dst_refs.setdefault(dref, s.destination.appearance)
    receptacles = [o.id for o in objects if o.is_receptacle or o.opening is not None]
    movables = [o.id for o in objects if o.id not in receptacles]
    if not receptacles:  # perception found no opening volumes: destinations compete with everything left over
        receptacles = [o.id for o in objects]
    if not movables:
        movables = [o.id for o in objects]
    by_id, memory = {o.id: o for o in objects}, memory or {}
    pen_o = _memory_penalty(list(obj_refs), movables, by_id, memory,
                            params.memory_weight * params.memory_weight_object, params.memory_radius_m)
    pen_o = pen_o + _size_penalty(obj_refs, movables, looks, params.size_weight, params.size_tolerance,
                                  params.size_cap)
    pen_d = _memory_penalty(list(dst_refs), receptacles, by_id, memory, params.memory_weight, params.memory_radius_m)
    moved = np.array([[r in memory and float(np.linalg.norm(np.subtract(by_id[p].centroid[:2], memory[r][:2])))
                       > params.receptacle_stays_m for p in receptacles] for r in dst_refs], bool).reshape(
        len(dst_refs), len(receptacles))
    claimed = _claims(baseline, obj_refs, movables, by_id, looks, memory, done_steps or [], params)
    objs = _assign(obj_refs, movables, looks, share=True, penalty=pen_o, share_margin=params.share_margin,
                   forbid=claimed, forbid_cost=params.forbid_cost, share_similarity=params.share_demo_similarity)
    dsts = _assign(dst_refs, receptacles, looks, share=True, penalty=pen_d, forbid=moved,
                   forbid_cost=params.forbid_cost)
    for r in stacked:
        if r in objs:
            holder = container_of(by_id[objs[r][0]], objects, params)
            dsts[r] = (holder.id, objs[r][1]) if holder is not None else objs[r]
    return Assignment(objs, dsts)


def container_of(obj: SceneObject, objects: list[SceneObject], params: MatchParams = MATCH) -> SceneObject | None:
    """The receptacle ``obj`` lies in, or None: one with walls (an opening volume) whose opening holds ``obj``'s
    centroid in x/y and whose rim (its highest point) is above ``obj``'s bottom by at least ``params.inside_rim_m``.

    A demo step that sets something on an object an earlier step put in a receptacle (a loaf laid on the cereal box
    in the snack bin) puts it in that receptacle: the thing under it is not where it is meant to stay, the container
    is. An object on a flat destination (a block on a spot or a plate: perception gives a plate an opening too, but
    its rim is not ``inside_rim_m`` above what rests on it) stays the destination."""
    bottom = obj.centroid[2] - obj.extent[2] / 2
    for o in objects:
        if o.id == obj.id or o.opening is None:
            continue
        lo, hi = o.opening.min, o.opening.max
        rim = o.top_z if o.top_z is not None else o.centroid[2] + o.extent[2] / 2
        if lo[0] <= obj.centroid[0] <= hi[0] and lo[1] <= obj.centroid[1] <= hi[1] and \
                bottom <= rim - params.inside_rim_m:
            return o
    return None


def plan_subtasks(
    baseline: BaselinePlan, rgb: np.ndarray | None, objects: list[SceneObject], done_steps: list[int],
    memory: dict[str, list[float]] | None = None, params: MatchParams = MATCH,
) -> list[Subtask]:
    """The remaining baseline steps, in order, as subtasks over this scene's object ids. ``memory``: where each demo
    identity was last seen (base frame), a prior for the matching.

    A step whose object or destination matches nothing in view is left out of this plan (a ball behind a cereal
    box is seen once the box has moved); only when no remaining step can be planned does it raise
    ``unmatched_objects`` for the first of them, so the caller can give that step up."""
    if not objects:
        raise PlanningError(PlannerCode.NO_SCENE_OBJECTS, "perception found no objects in the robot's scene")
    match = match_scene(baseline, rgb, objects, memory, done_steps, params)
    by_id = {o.id: o for o in objects}
    looks = scene_descriptors(rgb, objects)
    done = set(done_steps)
    subtasks: list[Subtask] = []
    unseen: list[PlanningError] = []
    for i, s in enumerate(baseline.steps):
        if i in done:
            continue
        oref, dref = baseline.refs(i)
        missing = [r for r, m in ((oref, match.objects), (dref, match.destinations)) if r not in m]
        weak = [r for r, m in ((oref, match.objects), (dref, match.destinations))
                if r in m and m[r][1] < params.min_match_similarity]
        if missing or weak:
            # not in view now (hidden behind another object, say): planned again after the others have moved
            unseen.append(PlanningError(
                PlannerCode.UNMATCHED_OBJECTS,
                f"step {i}: no object in the robot's scene looks like the demo's {s.object.text} / {s.destination.text}",
                UnmatchedDetails(step=i, missing=missing, weak=weak).model_dump(),
            ))
            continue
        obj_id, loc_id = match.objects[oref][0], match.destinations[dref][0]
        obj_name = object_name(by_id[obj_id], looks[obj_id])
        loc_name = object_name(by_id[loc_id], looks[loc_id])
        subtasks.append(
            Subtask(
                index=len(subtasks),
                step=i,
                desc=f"put the {obj_name} in the {loc_name}",
                obj=obj_id,
                loc=loc_id,
                guide=GUIDE_TEMPLATE.format(obj=obj_name, loc=loc_name),
                precond=[f"the {obj_name} is reachable", f"the {loc_name} has room"],
            )
        )
    if not subtasks and unseen:
        raise unseen[0]
    return subtasks


# ---------------------------------------------------------------- verification


def _refind(target: SceneObject, look: AppearanceDescriptor, candidates: list[SceneObject],
            looks: dict[str, AppearanceDescriptor], exclude: set[str], prefer_still: bool,
            params: VerifyParams | None = None) -> tuple[SceneObject, float] | None:
    """The object of ``candidates`` that is ``target`` again: appearance first, distance as a tie-breaker (receptacles
    do not move, so for them distance counts more)."""
    params = params or VerifyParams()
    best, best_score = None, -np.inf
    for c in candidates:
        if c.id in exclude:
            continue
        sim = similarity(look, looks[c.id])
        dist = float(np.linalg.norm(np.subtract(c.centroid, target.centroid)))
        score = sim - (params.refind_dist_weight_still if prefer_still else params.refind_dist_weight) * dist
        if score > best_score:
            best, best_score = (c, sim), score
    return best


NOT_FOUND = "the target object was not found after the motion"


def destination_volume(dest: SceneObject, flat_band_m: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(min, max) corners of where a thing put in ``dest`` rests, base frame, m: its opening volume, or without one
    its footprint and a band ``flat_band_m`` (default ``VerifyParams.flat_band_m``) above its top."""
    flat_band_m = VerifyParams().flat_band_m if flat_band_m is None else flat_band_m
    if dest.opening is not None:
        return np.asarray(dest.opening.min, float), np.asarray(dest.opening.max, float)
    top = dest.top_z if dest.top_z is not None else dest.centroid[2] + dest.extent[2] / 2
    lo = np.subtract(dest.centroid, np.divide(dest.extent, 2))
    hi = np.add(dest.centroid, np.divide(dest.extent, 2))
    hi[2] = top + flat_band_m
    return lo, hi


def motion_checks(execution: ExecuteResult | None, dest: SceneObject, holding_after: bool,
                  params: VerifyParams) -> list[VerifyCheck]:
    """The robot's own evidence (proprioception, which any real arm has): the motion completed, the fingers closed
    on something and kept it through the carry, they opened over the destination, and nothing is held now."""
    checks = [VerifyCheck(name="at_rest", passed=not holding_after,
                          detail="the gripper holds nothing" if not holding_after else
                          "the gripper is still holding something: the object is not at rest")]
    if execution is None:
        return checks
    ok = execution.status == "completed"
    checks.append(VerifyCheck(name="execution", passed=ok, detail=f"the robot reported {execution.status}"
                              + (f": {execution.message}" if execution.message else "")))
    closed, carry = execution.grip_width_closed, execution.grip_width_min_carry
    if closed is not None:
        narrowest = min(closed, carry) if carry is not None else closed
        held = narrowest > params.min_hold_width_m
        checks.append(VerifyCheck(name="grip", passed=held, detail=(
            f"fingers closed to {closed * 1000:.1f} mm and stayed at or above {narrowest * 1000:.1f} mm while carrying"
            f" (nothing between them below {params.min_hold_width_m * 1000:.1f} mm)")))
    if execution.release_position is not None:
        lo, hi = destination_volume(dest, params.flat_band_m)
        xy = np.asarray(execution.release_position[:2], float)
        off = np.maximum(lo[:2] - params.release_margin_m - xy, 0) + np.maximum(xy - hi[:2] - params.release_margin_m, 0)
        checks.append(VerifyCheck(name="release", passed=not off.any(), detail=(
            f"released {float(np.linalg.norm(off)) * 1000:.0f} mm outside destination {dest.id}'s opening"
            if off.any() else f"released over destination {dest.id}'s opening")))
    elif ok:
        checks.append(VerifyCheck(name="release", passed=False, detail="the motion completed without a release point"))
    return checks


def absence_check(target: SceneObject, look: AppearanceDescriptor, objects_after: list[SceneObject],
                  looks_after: dict[str, AppearanceDescriptor], params: VerifyParams,
                  entered: str | None = None, others_before: list[SceneObject] | None = None,
                  looks_before: dict[str, AppearanceDescriptor] | None = None) -> VerifyCheck:
    """The target is gone from where it was: nothing that looks like it lies at its old place. ``entered`` is the
    after-object that is the target itself, moved into its destination from outside it (``Placement.entered``): near
    its old place after a short move, it is no evidence that the target stayed. A thing that lies nearer another
    object of the scene before the motion (``others_before``, with ``looks_before``) than the target's old place,
    and looks like that object, is that object, still where it lay: a look-alike neighbour, not the target left
    behind (irregular_traversal 2901: a cube 30 mm from the target's old place failed a done step)."""
    itself = ""
    others = [o for o in others_before or [] if o.id != target.id and not o.is_receptacle and o.opening is None]
    for c in objects_after:
        if c.is_receptacle or c.opening is not None:
            continue
        dist = float(np.linalg.norm(np.subtract(c.centroid, target.centroid)))
        if c.id == entered:
            if dist <= params.still_m:
                itself = f" but the target itself, {c.id}, moved {dist * 1000:.0f} mm into its destination"
            continue
        sim = similarity(look, looks_after[c.id])
        if dist <= params.still_m and sim >= params.absent_similarity:
            other = next((o for o in others if looks_before is not None
                          and float(np.linalg.norm(np.subtract(c.centroid, o.centroid))) < dist
                          and similarity(looks_before[o.id], looks_after[c.id]) >= params.absent_similarity), None)
            if other is not None:
                itself += f"; {c.id} near it is {other.id}, which lay there before"
                continue
            return VerifyCheck(name="absence", passed=False, detail=(
                f"{c.id} lies where the target lay ({dist * 1000:.0f} mm away) and looks like it ({sim:.2f})"))
    return VerifyCheck(name="absence", passed=True, detail=f"nothing like the target lies where it was{itself}")


def _top(o: SceneObject) -> float:
    return o.top_z if o.top_z is not None else float(o.centroid[2] + o.extent[2] / 2)


def _within(point, lo: np.ndarray, hi: np.ndarray, margin_m: float) -> bool:
    """Whether ``point`` lies in the box (``lo``, ``hi``, over as many axes as ``point`` has) grown by ``margin_m``."""
    q = np.asarray(point, float)
    n = len(q)
    return bool(np.all(q >= np.asarray(lo)[:n] - margin_m) and np.all(q <= np.asarray(hi)[:n] + margin_m))


def _over(lo: np.ndarray, hi: np.ndarray, o: SceneObject, margin_m: float) -> bool:
    """Whether ``o``'s centroid lies over the x/y box (``lo``, ``hi``) grown by ``margin_m``."""
    return _within(o.centroid[:2], lo, hi, margin_m)


def contents_top(dest: SceneObject, target_id: str, objects_before: list[SceneObject],
                 params: VerifyParams) -> float:
    """The highest surface a thing put in ``dest`` can rest on: its rim, or the top of the highest thing (the target
    aside) that lay over its opening before the motion, m. A loaf set on the cereal box already in the bin rests that
    much higher and is still in the bin."""
    lo, hi = destination_volume(dest, params.flat_band_m)
    rim = dest.top_z if dest.top_z is not None else float(hi[2])
    return max([rim] + [_top(o) for o in objects_before if o.id != target_id
                        and not (o.is_receptacle or o.opening is not None) and _over(lo, hi, o, params.margin_m)])


def destination_base(dest: SceneObject, target_id: str, objects_before: list[SceneObject],
                     surface_before: np.ndarray, params: VerifyParams) -> float:
    """``contents_top``, raised to the depth surface seen over ``dest``'s opening before the motion
    (``surface_before``, base-frame points; the opening shrunk by ``params.margin_m`` to leave out its walls): a
    thing already put there merges into the receptacle's segment and is no segment of its own, but its surface shows
    in the depth (tidy_up 1018: the milk carton set on the bottle lying across the bin)."""
    lo, hi = destination_volume(dest, params.flat_band_m)
    m = params.margin_m
    seen = surface_top(surface_before, lo[:2] + m, hi[:2] - m) if np.all(hi[:2] - lo[:2] > 2 * m) else None
    base = contents_top(dest, target_id, objects_before, params)
    return base if seen is None else max(base, seen)


def _risen_above_rim(dest: SceneObject, target_id: str, objects_before: list[SceneObject],
                     objects_after: list[SceneObject], params: VerifyParams) -> list[str]:
    """Things in ``dest``'s footprint after the motion that rise above its rim higher than anything there did before
    (by more than ``params.margin_m``)."""
    lo, hi = destination_volume(dest, params.flat_band_m)
    before_top = contents_top(dest, target_id, objects_before, params)
    return [o.id for o in objects_after if not (o.is_receptacle or o.opening is not None)
            and _over(lo, hi, o, params.margin_m) and _top(o) > before_top + params.margin_m]


def _overhanging(dest: SceneObject, objects_after: list[SceneObject], params: VerifyParams) -> list[str]:
    """Receptacle segments over ``dest``'s footprint after the motion whose footprint now reaches beyond the
    destination's by more than ``params.margin_m``: a target propped on its wall (over the rim, half outside) merges
    into the receptacle's segment and stretches it outwards (tidy_up 2002: a milk carton leaning on the bin's wall
    passed as hidden inside). A thing standing inside, merged with it, leaves the footprint as it was."""
    lo, hi = footprint(dest)
    out = []
    for o in objects_after:
        if not (o.is_receptacle or o.opening is not None):
            continue
        oc = np.asarray(o.centroid[:2], float)
        if not (np.all(oc >= lo) and np.all(oc <= hi)):
            continue
        o_lo, o_hi = footprint(o)
        beyond = np.max(np.concatenate([lo - o_lo, o_hi - hi]))
        if beyond > params.margin_m:
            out.append(o.id)
    return out


def perched(top: float, base: float, target: SceneObject, margin_m: float) -> tuple[bool, float, float]:
    """Resting in a destination, not perched on something else: a thing whose top (``top``, m) is no higher than
    ``base`` (``contents_top``: the rim, or the top of what already lay in it) plus the target's own largest size (and
    ``margin_m``). Returns (perched, height above ``base``, that size)."""
    size = float(np.max(target.extent))
    return top > base + size + margin_m, top - base, size


def placed_by_change(dest: SceneObject, target: SceneObject, appeared: np.ndarray, base: float,
                     params: VerifyParams) -> tuple[bool, str]:
    """Whether a target the segmentation did not find on its own after the motion came to rest inside ``dest``, from
    what appeared in the depth image (``supermimic.geometry.change.appeared_points``, base frame): in a receptacle
    with other things in it, or leaning on its wall, the target merges into their segments, while its surface still
    shows as new depth. Inside when at most ``change_outside_share`` of what appeared lies outside the destination's
    footprint and its top is no higher than ``base`` (``contents_top``: the rim, or the top of what already lay in
    it) plus the target's own size (else it rests on something else, as for a re-found target); nothing appeared at
    all: it is out of view behind a wall."""
    lo, hi = destination_volume(dest, params.flat_band_m)
    pts = appeared[appeared[:, 2] <= lo[2] + params.change_max_height_m] if len(appeared) else appeared
    if not len(pts):
        return True, (f"the target is hidden in destination {dest.id}: not seen after the motion, nothing new in view, "
                      f"but held through the carry, released over the opening, and gone from where it was")
    m = params.margin_m
    inside = np.all((pts[:, :2] >= lo[:2] - m) & (pts[:, :2] <= hi[:2] + m), axis=1)
    if is_stack_destination(dest):
        inside &= pts[:, 2] >= _top(dest) - params.stack_below_top_m  # below its top is beside it
    outside = 1.0 - float(inside.mean())
    if outside > params.change_outside_share:
        return False, (f"{NOT_FOUND}; {outside:.0%} of what appeared after the motion lies outside destination "
                       f"{dest.id}'s footprint: the target leans on its wall half outside, or lies elsewhere")
    high, above, size = perched(float(np.percentile(pts[inside, 2], 98)), base, target, m)
    if high:
        return False, (f"{NOT_FOUND}; what appeared in destination {dest.id} reaches {above:.3f} m above its rim "
                       f"and what lay in it, more than the target's own size ({size:.3f} m): it rests on something "
                       f"else")
    return True, (f"the target rests in destination {dest.id}: not segmented on its own after the motion, but what "
                  f"appeared lies in its footprint ({1 - outside:.0%} of {len(pts)} points, top {above:.3f} m above "
                  f"the rim and what lay in it), and the arm held it through the carry, released it over the opening, "
                  f"and it is gone from where it was")


def verify_step(subtask: Subtask, rgb_before: np.ndarray | None, rgb_after: np.ndarray | None,
                objects_before: list[SceneObject], objects_after: list[SceneObject], holding_after: bool,
                execution: ExecuteResult | None = None, params: VerifyParams = VerifyParams(),
                change: Callable[[], DepthChange | None] | None = None) -> VerifyResult:
    """Verify one subtask on independent evidence: the robot's (``motion_checks``), the target's absence from its old
    place, and its re-found position in the destination (``verify_placement``). Success only when all agree.

    A target not re-found as a segment of its own, with the robot's evidence all good, is judged by what appeared in
    the depth image (``placed_by_change``; ``change`` returns the depth evidence, or None without usable depth, and
    is only called then: two depth images decoded and compared on every verification would mostly go unused). What
    lay in the destination before is the highest of its segments there and of the depth surface over its opening
    (``destination_base``).
    Without depth, by the segments alone:
    not inside when a receptacle's segment over the destination reaches beyond its footprint (it leans on the wall)
    or something there rose above everything before (it rests on that), hidden inside otherwise."""
    # the looks are computed once, here, and shared by the placement and absence checks
    looks_b, looks_a = scene_descriptors(rgb_before, objects_before), scene_descriptors(rgb_after, objects_after)
    change = functools.cache(change) if change is not None else None  # decoded once, and only when asked for

    def surface(o: SceneObject, after: bool) -> np.ndarray | None:
        seen = change() if change is not None else None
        if seen is None or tuple(o.mask.size) != seen.shape:
            return None
        return seen.surface(rle_to_mask(o.mask), after=after)

    ok, reason, target, entered = verify_placement(subtask, rgb_before, rgb_after, objects_before, objects_after,
                                                   holding_after=False, margin_m=params.margin_m, params=params,
                                                   looks=(looks_b, looks_a), surface=surface)
    before = {o.id: o for o in objects_before}
    checks = motion_checks(execution, before[subtask.loc], holding_after, params)
    checks.append(absence_check(before[subtask.obj], looks_b[subtask.obj], objects_after, looks_a, params,
                                entered=target if entered else None, others_before=objects_before,
                                looks_before=looks_b))
    if not ok and reason == NOT_FOUND and execution is not None and all(c.passed for c in checks) and \
            {c.name for c in checks} >= {"execution", "grip", "release"}:
        if (seen := change() if change is not None else None) is not None:
            base = destination_base(before[subtask.loc], subtask.obj, objects_before, seen.before, params)
            ok, reason = placed_by_change(before[subtask.loc], before[subtask.obj], seen.appeared, base, params)
        elif overhang := _overhanging(before[subtask.loc], objects_after, params):
            reason = (f"{NOT_FOUND}; {', '.join(overhang)} over destination {subtask.loc} now reaches beyond its "
                      f"footprint: the target may lean on its wall, merged with it, not inside")
        elif risen := _risen_above_rim(before[subtask.loc], subtask.obj, objects_before, objects_after, params):
            # something in the destination now stands taller than anything stood there: the target may rest on top of
            # it, merged into its segment (a loaf on the cereal box), not inside
            reason = (f"{NOT_FOUND}; {', '.join(risen)} in destination {subtask.loc} now rises higher above its rim "
                      f"than anything did before: the target may rest on it")
        else:
            # Not seen anywhere, yet the arm held it through the carry and let go over the opening, it is gone from
            # where it was, and nothing in the destination rose: it lies inside, out of the camera's view (behind a
            # wall). Seen anywhere else, it would have been re-found there and failed.
            ok, reason = True, (f"the target is hidden in destination {subtask.loc}: not seen after the motion, but "
                                f"held through the carry, released over the opening, gone from where it was, and "
                                f"nothing in the destination rose above its rim")
    checks.append(VerifyCheck(name="placement", passed=ok, detail=reason))
    failed = [c for c in checks if not c.passed]
    if not failed:
        return VerifyResult(success=True, reason=reason, object_id_after=target, checks=checks)
    return VerifyResult(success=False, reason=f"{failed[0].name}: {failed[0].detail}", object_id_after=target,
                        checks=checks)


def same_camera(a: Observation, b: Observation) -> bool:
    """Whether two observations come from one camera pose and intrinsics: only then do their depth images compare
    pixel by pixel (a moved camera changes every pixel's depth)."""
    return a.K == b.K and bool(np.allclose(a.T_base_cam.matrix, b.T_base_cam.matrix, atol=1e-4))


def still_done(req: KeptRequest, params: KeptParams = KeptParams()) -> KeptResult:
    """Whether each step verified earlier is still done in ``req.now``: what it left (its region in the observation it
    was verified on) is gone when more than ``params.gone_share`` of the region's surface fell away since
    (``supermimic.geometry.change.fallen_away``): carried off with the next thing gripped, knocked over, pushed out.
    Things set on it or in front of it later only come nearer. A step is judged kept, and says why, where the depth
    cannot tell: another camera pose, or too few pixels with a return in both images."""
    depth_now = blob_depth(req.now.depth)
    out = []
    for k in req.steps:
        if not same_camera(k.since, req.now):
            out.append(KeptVerdict(step=k.step, kept=True, fallen_share=0.0, pixels=0, detail=(
                "not judged: the camera moved since it was verified, so the depth images do not compare")))
            continue
        since = blob_depth(k.since.depth)
        if tuple(k.region.size) != depth_now.shape or since.shape != depth_now.shape:
            raise PlanningError(PlannerCode.REGION_SIZE_MISMATCH,
                                f"step {k.step}: its region is {list(k.region.size)} and the depth image it was "
                                f"verified on {list(since.shape)}, the depth image now {list(depth_now.shape)}",
                                {"step": k.step, "region": list(k.region.size), "since": list(since.shape),
                                 "now": list(depth_now.shape)})
        region = rle_to_mask(k.region).astype(bool)
        share, n = fallen_away(since, depth_now, region, params)
        if n < params.min_pixels:  # a small thing: its whole region, rim and all
            share, n = fallen_away(since, depth_now, region, dataclasses.replace(params, erode_px=0))
        if n < params.min_pixels:
            out.append(KeptVerdict(step=k.step, kept=True, fallen_share=share, pixels=n, detail=(
                f"not judged: {n} pixels of its region have depth in both images, fewer than {params.min_pixels}")))
            continue
        kept = share <= params.gone_share
        out.append(KeptVerdict(step=k.step, kept=kept, fallen_share=round(share, 4), pixels=n, detail=(
            f"{share:.0%} of the {n} pixels where its result lay fell away by more than {params.farther_m * 1000:.0f} "
            f"mm since it was verified: " + ("it is still there" if kept else
                                             "it is gone from there (carried off, knocked over or pushed out)"))))
    return KeptResult(steps=out)


def footprint(o: SceneObject) -> tuple[np.ndarray, np.ndarray]:
    """(min, max) x/y corners of a segmented thing's axis-aligned footprint, base frame, m (walls included)."""
    c, e = np.asarray(o.centroid[:2], float), np.asarray(o.extent[:2], float)
    return c - e / 2, c + e / 2


def _union_not_grown_by(lo_b: np.ndarray, hi_b: np.ndarray, lo_a: np.ndarray, hi_a: np.ndarray,
                        target: SceneObject | None) -> tuple[np.ndarray, np.ndarray]:
    """The union of two views' boxes, except on a side (x/y) where the after view reaches beyond the before view into
    the target's footprint: there the growth may be the target itself, merged into the receptacle's segment where it
    touches it (a cube against a plate's outer wall grew the plate's opening over it), and the before view bounds it."""
    lo, hi = np.minimum(lo_a, lo_b), np.maximum(hi_a, hi_b)
    if target is None:
        return lo, hi
    t_lo, t_hi = footprint(target)
    for i in (0, 1):
        j = 1 - i
        overlaps_j = t_hi[j] > max(lo_b[j], lo_a[j]) and t_lo[j] < min(hi_b[j], hi_a[j])
        if overlaps_j and hi_a[i] > hi_b[i] and t_hi[i] > hi_b[i]:
            hi[i] = hi_b[i]
        if overlaps_j and lo_a[i] < lo_b[i] and t_lo[i] < lo_b[i]:
            lo[i] = lo_b[i]
    return lo, hi


def _both_views(box: Callable[[SceneObject], tuple[np.ndarray, np.ndarray]], dest_before: SceneObject,
                dest_after: SceneObject, target: SceneObject | None) -> tuple[np.ndarray, np.ndarray]:
    """``box`` (a (min, max) pair, x/y first) of a fixed destination from both views of it: the after view alone when
    it is the before view, else their union, not widened in x/y into ``target``'s footprint (``_union_not_grown_by``)."""
    lo, hi = box(dest_after)
    if dest_after is dest_before:
        return lo, hi
    lo_b, hi_b = box(dest_before)
    xy_lo, xy_hi = _union_not_grown_by(lo_b[:2], hi_b[:2], lo[:2], hi[:2], target)
    return np.r_[xy_lo, np.minimum(lo, lo_b)[2:]], np.r_[xy_hi, np.maximum(hi, hi_b)[2:]]


def fixed_destination_volume(dest_before: SceneObject, dest_after: SceneObject,
                             flat_band_m: float | None = None,
                             target: SceneObject | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Where a thing put in a destination that stays put rests, from both views of it: the union of its volume seen
    before the motion and re-found after it. What rests in or in front of a receptacle hides part of it, so each
    view's segment is at most the receptacle's true extent and usually less (a plate crowded by the blocks on it);
    the union of two views of the same fixed receptacle is the better estimate. A view can also be larger than the
    receptacle, by what touches it merged into its segment: the after view does not widen the volume into the
    re-found ``target``'s footprint (``_union_not_grown_by``). ``dest_after`` is the re-found destination
    (``_refind_receptacle``: within ``receptacle_moved_m`` of where it was, or the before view itself)."""
    return _both_views(lambda o: destination_volume(o, flat_band_m), dest_before, dest_after, target)


def outer_footprint(dest_before: SceneObject, dest_after: SceneObject,
                    target: SceneObject | None) -> tuple[np.ndarray, np.ndarray]:
    """A destination's footprint with its walls, from both views, as ``fixed_destination_volume``."""
    return _both_views(footprint, dest_before, dest_after, target)


def leans_out(thing: SceneObject, points: np.ndarray | None, opening_lo: np.ndarray, opening_hi: np.ndarray,
              outer_lo: np.ndarray, outer_hi: np.ndarray, rim: float, params: VerifyParams) -> float | None:
    """Whether ``thing`` lies in a walled destination and leans out over its wall (see
    ``VerifyParams.lean_min_points``): its centroid within the opening's x/y box (``opening_lo``, ``opening_hi``) and
    its own depth points (``points``, base frame) beyond the walls' outer faces (``outer_lo``, ``outer_hi``) above
    ``rim``. Returns how high the low end of that part stands above the rim, m, or None when it does not lean out."""
    c = np.asarray(thing.centroid[:2], float)
    if points is None or not len(points) or not (np.all(c >= opening_lo[:2]) and np.all(c <= opening_hi[:2])):
        return None
    pts = np.asarray(points, float)
    beyond = pts[np.any((pts[:, :2] < outer_lo[:2]) | (pts[:, :2] > outer_hi[:2]), axis=1)]
    if len(beyond) < params.lean_min_points:
        return None
    above = float(np.percentile(beyond[:, 2], params.lean_low_percentile)) - rim
    return above if above >= -params.lean_rim_tolerance_m else None


def outside_share(o: SceneObject, lo: np.ndarray, hi: np.ndarray) -> float:
    """The share of ``o``'s footprint area lying outside the x/y box (lo, hi)."""
    t_lo, t_hi = footprint(o)
    area = float(np.prod(np.maximum(t_hi - t_lo, 1e-9)))
    inter = float(np.prod(np.clip(np.minimum(t_hi, hi[:2]) - np.maximum(t_lo, lo[:2]), 0, None)))
    return 1.0 - inter / area


def _refind_receptacle(dest: SceneObject, look: AppearanceDescriptor, candidates: list[SceneObject],
                       looks: dict[str, AppearanceDescriptor], moved_m: float) -> SceneObject:
    """The destination after the motion. Receptacles stay put, while their look changes as things are put in them
    (a carton standing in a bin): the one of ``candidates`` within ``moved_m`` of where it was, the most alike of those
    when several are; with none there, the destination as it was seen before."""
    near = [c for c in candidates
            if float(np.linalg.norm(np.subtract(c.centroid[:2], dest.centroid[:2]))) <= moved_m]
    if not near:
        return dest
    return max(near, key=lambda c: similarity(look, looks[c.id]))


class Placement(NamedTuple):
    ok: bool
    reason: str
    target: str | None  # the after-object taken for the target
    entered: bool = False  # it rests in the destination now, did not before (``rests_in``), and moved at least
    #                        ``VerifyParams.entered_min_move_m``


def verify_placement(
    subtask: Subtask,
    rgb_before: np.ndarray | None,
    rgb_after: np.ndarray | None,
    objects_before: list[SceneObject],
    objects_after: list[SceneObject],
    holding_after: bool,
    margin_m: float = 0.02,
    params: VerifyParams = VerifyParams(),
    looks: tuple[dict[str, AppearanceDescriptor], dict[str, AppearanceDescriptor]] | None = None,
    surface: Callable[[SceneObject, bool], np.ndarray | None] | None = None,
) -> Placement:
    """Success when the target, re-found after the motion, rests inside the re-found destination's opening volume;
    with whether it entered the destination in this motion (``Placement.entered``). ``surface(thing, after)`` gives a
    segmented thing's own depth points after the motion (or before it), None without usable depth."""
    before = {o.id: o for o in objects_before}
    if subtask.obj not in before or subtask.loc not in before:
        missing = [x for x in (subtask.obj, subtask.loc) if x not in before]
        raise PlanningError(PlannerCode.UNKNOWN_OBJECT, f"subtask refers to ids not in objects_before: {missing}",
                            {"missing": missing, "known": sorted(before)})
    if not objects_after:
        return Placement(False, "nothing was segmented after the motion", None)
    looks_b, looks_a = looks or (scene_descriptors(rgb_before, objects_before), scene_descriptors(rgb_after, objects_after))
    # Perception segments things resting inside a receptacle as objects of their own (not receptacles): the
    # destination is re-found among receptacles and the target among the rest, each when there are any.
    def _kind(o: SceneObject) -> bool:
        return bool(o.is_receptacle or o.opening is not None)

    def _like(o: SceneObject) -> list[SceneObject]:
        same = [c for c in objects_after if _kind(c) == _kind(o)]
        return same or objects_after

    dest = _refind_receptacle(before[subtask.loc], looks_b[subtask.loc], _like(before[subtask.loc]), looks_a,
                              params.receptacle_moved_m)
    # Only the target was moved: an after-object lying where a look-alike other object lay before is that object
    # (the cereal box already in the bin is not the loaf just put in).
    target_look = looks_b[subtask.obj]
    still: dict[str, tuple[SceneObject, SceneObject]] = {}  # after id -> (that after object, the before one it is)
    for c in (o for o in objects_after if not _kind(o)):
        sim_t = similarity(target_look, looks_a[c.id])
        for b in objects_before:
            if b.id != subtask.obj and not _kind(b) and \
                    float(np.linalg.norm(np.subtract(c.centroid, b.centroid))) <= params.still_m and \
                    similarity(looks_b[b.id], looks_a[c.id]) >= sim_t:
                still[c.id] = (c, b)
                break
    own = float(np.linalg.norm(before[subtask.obj].extent))
    too_big = {c.id for c in objects_after if float(np.linalg.norm(c.extent)) > params.refind_max_size_ratio * own}
    target_hit = _refind(before[subtask.obj], target_look, _like(before[subtask.obj]), looks_a,
                         {dest.id} | set(still) | too_big, prefer_still=False, params=params)
    if holding_after:
        return Placement(False, "the gripper is still holding something: the object is not at rest", None)
    target = target_hit[0] if target_hit is not None and target_hit[1] >= params.min_match_similarity else None
    lo, hi = fixed_destination_volume(before[subtask.loc], dest, params.flat_band_m, target)
    if target is None:
        # Set down touching a look-alike already in the destination, the two segment as one: that one's footprint
        # grew by at least half the target's, inside the destination, and the target is seen nowhere else. The
        # target's centre then lies at most its own height's half below the merged segment's top, and it must lie
        # within the volume as a re-found target's centre must (``rests_in``): a loaf set on the cereal box standing
        # in the bin lies above the bin's volume (meal_prep 3414, held out: passed on x/y alone).
        t_area = float(np.prod(before[subtask.obj].extent[:2]))
        t_half = float(before[subtask.obj].extent[2]) / 2
        for cid, (c_after, b) in still.items():
            grown = float(np.prod(c_after.extent[:2])) - float(np.prod(b.extent[:2]))
            if not (_within(c_after.centroid[:2], lo, hi, margin_m) and grown >= params.merge_fraction * t_area):
                continue
            centre = [*c_after.centroid[:2], _top(c_after) - t_half]
            if not _within(centre, lo, hi, margin_m):
                return Placement(False, f"target merged with {cid} in destination {dest.id}'s footprint, but on top "
                                 f"of it: its centre, half its height below that one's top, lies "
                                 f"{centre[2] - hi[2]:.3f} m above the destination's volume", cid)
            return Placement(True, f"target merged with {cid} inside destination {dest.id}: its footprint grew "
                             f"by {grown / t_area:.0%} of the target's", cid)
        return Placement(False, NOT_FOUND, None)
    ok, reason = rests_in(target, subtask, dest, objects_before, lo, hi, margin_m, params,
                          surface=(lambda o: surface(o, True)) if surface is not None else None)
    was = before[subtask.obj]
    if not ok or float(np.linalg.norm(np.subtract(target.centroid, was.centroid))) < params.entered_min_move_m:
        return Placement(ok, reason, target.id)
    # Where it lay before, judged by the same test on the same destination: a short move into the destination (a
    # cube a failed attempt left propped on the tray's wall, now pushed in) leaves the target itself near its old
    # place, and the absence check must not take it for the target left behind.
    w_lo, w_hi = fixed_destination_volume(before[subtask.loc], dest, params.flat_band_m, was)
    rested_before, _ = rests_in(was, subtask, dest, objects_before, w_lo, w_hi, margin_m, params,
                                surface=(lambda o: surface(o, False)) if surface is not None else None)
    return Placement(ok, reason, target.id, entered=not rested_before)


def rests_in(thing: SceneObject, subtask: Subtask, dest: SceneObject, objects_before: list[SceneObject],
             lo: np.ndarray, hi: np.ndarray, margin_m: float, params: VerifyParams,
             surface: Callable[[SceneObject], np.ndarray | None] | None = None) -> tuple[bool, str]:
    """Whether ``thing`` (the target, as seen after the motion or before it) rests in ``subtask``'s destination:
    its centre inside the volume (``lo``, ``hi``) grown by ``margin_m``, not perched on what lay there, within a walled
    destination's walls (or leaning out over them, ``leans_out``), and on top of a stacking destination. ``dest`` is the
    destination re-found after the motion; ``surface`` gives ``thing``'s own depth points in that view."""
    before = {o.id: o for o in objects_before}
    c = np.asarray(thing.centroid, float)
    inside = _within(c, lo, hi, margin_m)
    moved = float(np.linalg.norm(c - np.asarray(before[subtask.obj].centroid)))
    rim = dest.top_z if dest.top_z is not None else float(hi[2])
    base = max(rim, contents_top(before[subtask.loc], subtask.obj, objects_before, params))
    high, above, size = perched(_top(thing), base, before[subtask.obj], margin_m)
    if inside and high:
        return (False, f"target {thing.id} lies in destination {dest.id}'s footprint but {above:.3f} m above its "
                f"rim and what lay in it, more than its own size ({size:.3f} m): it rests on something else")
    if inside and before[subtask.loc].opening is not None:
        # walled: what rests in it lies within its walls (a flat destination or a block stacked on may overhang)
        o_lo, o_hi = outer_footprint(before[subtask.loc], dest, thing)
        if (share := outside_share(thing, o_lo, o_hi)) > params.footprint_outside_share:
            lean = leans_out(thing, surface(thing) if surface is not None else None, lo, hi, o_lo, o_hi, rim, params)
            if lean is None:
                return (False, f"target {thing.id}'s centre lies in destination {dest.id}, but {share:.0%} of its "
                        f"footprint lies outside the destination's walls: it is propped on the wall, half outside")
            return True, (f"target {thing.id} rests inside destination {dest.id}, leaning out over its wall ({share:.0%} "
                          f"of its footprint beyond it, {lean:+.3f} m from the rim there; moved {moved:.3f} m)")
    if inside and is_stack_destination(before[subtask.loc]):
        # Stacked: its centre above the thing's top, as that was seen before (the after view may merge the two).
        # A segment's box reaches down to the table, so its centre is no centre of a stacked thing: the centre is
        # its top less half its height, as it was seen before the motion (standing on the table, in the usual case;
        # seen on something else, the height is overstated, and the check errs towards a retry).
        top = _top(before[subtask.loc])
        centre_z = _top(thing) - float(before[subtask.obj].extent[2]) / 2
        if centre_z < top - params.stack_below_top_m:
            return (False, f"target {thing.id} lies at destination {dest.id} but its centre is "
                    f"{top - centre_z:.3f} m below that one's top: it stands beside it or leans on it, not on it")
    if inside:
        return True, f"target {thing.id} rests inside destination {dest.id} (moved {moved:.3f} m)"
    off = np.maximum(lo - margin_m - c, 0) + np.maximum(c - hi - margin_m, 0)
    return False, f"target {thing.id} is {float(np.linalg.norm(off)):.3f} m outside destination {dest.id}'s opening"


# ---------------------------------------------------------------- grasp choice


def select_grasp(candidates: list[GraspCandidate], max_width: float) -> tuple[int, str]:
    """The best-scoring feasible candidate: collision-free and within the gripper's opening."""
    feasible = [i for i, c in enumerate(candidates) if c.collision_free and 0 <= c.width <= max_width]
    if not feasible:
        raise PlanningError(PlannerCode.NO_FEASIBLE_GRASP, "no candidate is collision-free and within the gripper's opening",
                            {"max_width": max_width, "count": len(candidates)})
    best = max(feasible, key=lambda i: candidates[i].quality)
    return best, f"highest quality ({candidates[best].quality:.3f}) of {len(feasible)} feasible candidates"
