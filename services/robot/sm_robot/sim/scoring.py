"""The benchmark's scorer, from the simulator's ground truth: each subtask's success predicate, and per executed
motion what it achieved and what it knocked about. The pipeline never sees any of this (``GET /v1/sim/evaluation``
is off unless scoring is enabled)."""

from __future__ import annotations

import numpy as np
from sm_robot.sim.scene import Scene
from supermimic.contracts import Box3D, MotionEvaluation, SubtaskEvaluation

# Scorer's collateral-damage rules (the pipeline never sees them).
DISPLACEMENT_LIMIT_M = 0.03  # an object a motion did not hold that moved more than this was knocked about
OFF_TABLE_DROP_M = 0.02  # an object whose centre is this far below the table surface has left the table
STACK_TOP_TOLERANCE_M = 0.005  # a stacked object's centre may sit this little below its support's top face (m)


class Scorer:
    """Judges the scene's task; keeps the record of where objects rested after each motion of the episode."""

    def __init__(self, scene: Scene):
        self.scene = scene
        self.task = scene.task
        self._placements: list[dict[str, str | None]] = []  # where each object rests after each motion
        self._motions: list[dict] = []  # per motion: label, held object, positions before/after

    def clear(self) -> None:
        """Forget the episode's record (a reset)."""
        self._placements = []
        self._motions = []

    def receptacle_volume(self, name: str, margin_xy: float | None = None, margin_z: float | None = None) -> Box3D:
        rec = self.task.receptacle(name)
        s = self.task.success
        mxy = s.volume_margin_xy if margin_xy is None else margin_xy
        mz = s.volume_margin_z if margin_z is None else margin_z
        c, _ = self.scene.object_pose(name)
        half = np.array([rec.size[0] / 2 + mxy, rec.size[1] / 2 + mxy])
        return Box3D(frame="base", min=[c[0] - half[0], c[1] - half[1], c[2] - 0.01],
                     max=[c[0] + half[0], c[1] + half[1], c[2] + rec.size[2] + mz])

    def top_volume(self, name: str, margin_xy: float | None = None, margin_z: float | None = None) -> Box3D:
        """The volume above an object that another is stacked on: its collision geoms' horizontal bounds (grown by the
        task's ``volume_margin_xy``), from just below its top face up to ``volume_margin_z`` above it. A stacked
        object's centre lies above the top face, so an object beside it (centre lower than the top) is not on it."""
        s = self.task.success
        mxy = s.volume_margin_xy if margin_xy is None else margin_xy
        mz = s.volume_margin_z if margin_z is None else margin_z
        pts = self.scene.collision_corners(name)
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        return Box3D(frame="base", min=[lo[0] - mxy, lo[1] - mxy, hi[2] - STACK_TOP_TOLERANCE_M],
                     max=[hi[0] + mxy, hi[1] + mxy, hi[2] + mz])

    def destination_volume(self, name: str) -> Box3D:
        """Where a step's object must rest: a receptacle's opening, or the space on top of an object (stacking)."""
        if name in self.scene.receptacle_names:
            return self.receptacle_volume(name)
        return self.top_volume(name)

    def in_destination(self, obj: str, dest: str) -> tuple[bool, str]:
        pos, _ = self.scene.object_pose(obj)
        box = self.destination_volume(dest)
        inside = box.contains(pos)
        speed = self.scene.object_speed(obj)
        at_rest = speed <= self.task.success.rest_speed
        where = "inside" if dest in self.scene.receptacle_names else "on"
        detail = (f"{obj} at {np.round(pos, 3).tolist()}, {where if inside else 'not ' + where} {dest}, "
                  f"speed {speed:.3f} m/s")
        return inside and at_rest, detail

    def placement(self, obj: str) -> str | None:
        """The object ``obj`` rests on among the sequence's object destinations, else the receptacle it rests
        inside, if any. The object first: a cube stacked on a block that stands on a spot lies in the spot's
        volume too (which reaches ``volume_margin_z`` above it), and the step asked for the block (tower_and_basket
        3104: a cube on the block was scored as on the spot, the stacking step as never done)."""
        stack_on = [d for d in dict.fromkeys(step.destination for step in self.task.sequence)
                    if d in self.scene.object_names and d != obj]
        return next((r for r in [*stack_on, *self.scene.receptacle_names] if self.in_destination(obj, r)[0]), None)

    def record_placements(self) -> None:
        """Scorer's record, taken after every motion: where each object came to rest."""
        self._placements.append({o: self.placement(o) for o in self.scene.object_names})

    def record_motion(self, label: str, moved: str | None, before: dict[str, np.ndarray],
                      after: dict[str, np.ndarray], touches: dict[str, set[str]] | None = None) -> None:
        """One executed motion: its command id, the object it moved (or aimed at), every object's position before
        and after it, and what touched each object during it (``phase: part``, from the controller)."""
        self._motions.append({"label": label, "moved": moved, "before": before, "after": after,
                              "touches": {o: sorted(t) for o, t in (touches or {}).items()}})

    def _credited(self, placements: list[dict[str, str | None]]) -> dict[int, int]:
        """Sequence index -> the motion (1-based) after which it was achieved, matched in the sequence's order: a step
        counts if its object came to rest in its destination after the object's previous credited step."""
        seq = self.task.sequence
        credited: dict[int, int] = {}
        for obj in {step.object for step in seq}:
            chain = [i for i, step in enumerate(seq) if step.object == obj]  # the last step too, for the order
            j, prev = 0, None
            for n, snap in enumerate(placements, start=1):
                rec = snap.get(obj)
                if rec == prev:  # not moved (or moved within the same receptacle): nothing new achieved
                    continue
                prev = rec
                hit = next((k for k in range(j, len(chain)) if seq[chain[k]].destination == rec), None)
                if hit is not None:
                    credited[chain[hit]] = n
                    j = hit + 1
                    if j == len(chain):
                        break
        return credited

    def _achieved(self, n: int) -> set[int]:
        """Task steps that hold right after motion ``n`` (0: before any): an object's last step must hold then, an
        earlier step of an object moved again counts once achieved at its turn."""
        if n == 0:
            return set()
        seq = self.task.sequence
        last = {step.object: i for i, step in enumerate(seq)}
        now = self._placements[n - 1]
        return {i for i in self._credited(self._placements[:n])
                if i != last[seq[i].object] or now.get(seq[i].object) == seq[i].destination}

    def motion_evaluations(self) -> list[MotionEvaluation]:
        out, before = [], set()
        for n, m in enumerate(self._motions, start=1):
            achieved = self._achieved(n)
            displaced = sorted(o for o, p in m["after"].items() if o != m["moved"] and
                               float(np.linalg.norm(p - m["before"][o])) > DISPLACEMENT_LIMIT_M)
            out.append(MotionEvaluation(command_id=m["label"], achieved=sorted(achieved),
                                        advanced=bool(achieved - before) and before <= achieved, moved=m["moved"],
                                        displaced=displaced,
                                        displaced_by={o: m["touches"].get(o, []) for o in displaced}))
            before = achieved
        return out

    def off_table(self) -> list[str]:
        s = self.scene
        return sorted(o for o in s.object_names if s.object_pose(o)[0][2] < s.table_z - OFF_TABLE_DROP_M)

    def evaluate(self) -> list[SubtaskEvaluation]:
        """Each subtask's success predicate. For the scorer ONLY.

        An object's last step in the sequence is judged on the current state: it must still be there now. An earlier
        step of an object that the sequence moves again (Irregular Traversal) cannot hold at the end, so it is judged
        on the record of where the object rested after each motion: matched in the sequence's order, a step counts if
        the object came to rest in its destination after the object's previous credited step."""
        seq = self.task.sequence
        last = {step.object: i for i, step in enumerate(seq)}
        credited = self._credited(self._placements)
        out = []
        for i, step in enumerate(seq):
            if i == last[step.object]:
                ok, detail = self.in_destination(step.object, step.destination)
            else:
                ok = i in credited
                detail = (f"{step.object} rested in {step.destination} after motion {credited[i]}" if ok
                          else f"{step.object} never rested in {step.destination} at its turn "
                               f"({len(self._placements)} motions); a later step moves it again")
            out.append(SubtaskEvaluation(index=i, object=step.object, destination=step.destination, success=ok,
                                         detail=detail))
        return out
