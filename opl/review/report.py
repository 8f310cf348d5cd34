"""The run report: plain, JSON-ready figures of a `RunResult` (no I/O here).

Everything but the `timing_s` section is a deterministic function of the scene and its seed, so two runs
of the same scene give byte-identical reports once `timing_s` is set aside.
"""

from __future__ import annotations

import math

import numpy as np

from opl.review.unpainted import unpainted_section

MAX_LISTED_CONTACTS = 50


def _f(x) -> float | None:
    """A JSON-safe float (None for nan/inf)."""
    x = float(x)
    return x if math.isfinite(x) else None


def path_length_mm(positions_mm: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(positions_mm, axis=0), axis=1).sum()) if len(positions_mm) > 1 else 0.0


def thickness_section(coating, face_mask, target_mm: float, tolerance: float) -> dict:
    st = coating.statistics(face_mask, target_mm=target_mm, tolerance_mm=tolerance * target_mm)
    return {
        "target_mm": target_mm,
        "tolerance": tolerance,
        "area_mm2": _f(st.area_mm2),
        "mean_mm": _f(st.mean_mm),
        "std_mm": _f(st.std_mm),
        "min_mm": _f(st.min_mm),
        "max_mm": _f(st.max_mm),
        "within_tolerance_area_fraction": _f(st.within_fraction),
        "below_tolerance_area_fraction": _f(st.below_fraction),
        "above_tolerance_area_fraction": _f(st.above_fraction),
    }


def covered_face_mask(result) -> np.ndarray:
    """Faces to be painted that lie in a patch the plan sprayed (not skipped, with a reachable stroke)."""
    plan = result.plan
    reached = {s.patch for s in result.joint_path.strokes}
    sprayed = np.array(sorted(reached), dtype=int)
    return plan.part.paint_mask & np.isin(plan.labels, sprayed)


def placement_section(scene, placement) -> dict:
    """Where the part is: its position and turn, and whether OPL chose them (`[part] position_mm = "auto"`)."""
    section = {
        "position_mm": [_f(v) for v in scene.part.position_mm],
        "rotation_deg": [_f(math.degrees(a)) for a in scene.part.rotation_rad],
        "auto": placement is not None,
    }
    if placement is not None:
        section["reachable_area_fraction"] = _f(placement.reachable_fraction)
    return section


def joint_section(robot, trajectory) -> dict:
    """The joint limits used: from the timed velocities and accelerations, and checked independently on
    the samples themselves (`opl.robot.limits`: finite differences, as a controller runs them)."""
    from opl.robot.limits import check_limits

    vel = np.abs(trajectory.qd).max(axis=0) / robot.velocity_rad_s
    acc = np.abs(trajectory.qdd).max(axis=0) / robot.acceleration_rad_s2
    check = check_limits(robot, trajectory.time_s, trajectory.q)
    return {
        "max_velocity_fraction": _f(vel.max()),
        "max_acceleration_fraction": _f(acc.max()),
        "velocity_fraction_per_joint": [_f(v) for v in vel],
        "acceleration_fraction_per_joint": [_f(a) for a in acc],
        "sampled": {
            "max_velocity_fraction": _f(check.velocity_fraction.max()),
            "max_acceleration_fraction": _f(check.acceleration_fraction.max()),
            "samples_over_velocity_limit": int(check.velocity_over.sum()),
            "samples_over_acceleration_limit": int(check.acceleration_over.sum()),
            "samples_over_position_limit": int(check.position_over.sum()),
        },
    }


def build_report(result) -> dict:
    """The report.json content (module docstring)."""
    scene, plan, traj, log, coating = result.scene, result.plan, result.trajectory, result.execution, result.coating
    target, tol = scene.coating.target_mm, scene.coating.tolerance
    lengths = plan.lengths_mm()
    stroke_counts: dict[int, int] = {}
    for s in plan.toolpath.strokes:
        stroke_counts[s.patch] = stroke_counts.get(s.patch, 0) + 1
    first_last: dict[int, tuple] = {}
    for s in plan.toolpath.strokes:
        a, b = first_last.get(s.patch, (s.positions_mm[0], None))
        first_last[s.patch] = (a, s.positions_mm[-1])
    patches = []
    for r in plan.rasters:
        pid = r.patch.index
        best = r.best
        start, end = first_last.get(pid, (best.start_mm, best.end_mm))
        patches.append({
            "id": pid,
            "faces": int(len(r.patch.faces)),
            "area_mm2": _f(r.patch.area_mm2),
            "normal_deviation_deg": _f(math.degrees(r.patch.normal_deviation_rad)),
            "start_mm": [_f(v) for v in start],
            "end_mm": [_f(v) for v in end],
            "strokes": stroke_counts.get(pid, 0),
            "direction_deg": _f(math.degrees(best.direction_rad)),
            "pattern": best.pattern,
            "projection": best.projection,
            "scores": {
                "g": _f(r.scores.g[r.chosen]),
                "dc": int(best.figures.dc),
                "ps": int(best.figures.ps),
                "lm_mm": _f(best.figures.lm_mm),
                "estimated_time_s": _f(best.time_s),
                "candidates": len(r.candidates),
            },
        })
    painted = plan.part.paint_mask
    covered = covered_face_mask(result)
    report = {
        "scene": scene.name,
        "source": scene.source,
        "gun": getattr(scene.gun, "name", "custom"),
        "standoff_mm": scene.standoff_mm,
        "cycle_time_s": _f(traj.duration_s),
        "gun_on_time_s": _f(coating.gun_on_time_s),
        "path_length_mm": _f(path_length_mm(traj.tcp_position_mm)),
        "spray_length_mm": _f(lengths.get("stroke", 0.0)),
        "spacing": plan.spacing.as_dict(),
        "paint": _paint_section(coating),
        "thickness": thickness_section(coating, painted, target, tol),
        "thickness_covered": thickness_section(coating, covered, target, tol),
        "unpainted": unpainted_section(result),
        "faces": {
            "total": int(plan.part.n_faces),
            "to_paint": int(painted.sum()),
            "covered": int(covered.sum()),
            "to_paint_area_mm2": _f(plan.part.face_areas_mm2[painted].sum()),
            "covered_area_mm2": _f(plan.part.face_areas_mm2[covered].sum()),
        },
        # what loading changed in the file's mesh (opl.geometry.part.build_part)
        "mesh": {
            "degenerate_faces_dropped": int(plan.part.degenerate_faces_dropped),
            "flipped_faces": int(plan.part.flipped_faces),
        },
        "patches": patches,
        "skipped_patches": [{"patch": int(i), "reason": why} for i, why in plan.skipped],
        "sequence": [
            {"patch": int(p), "direction": "reversed" if rev else "forward"}
            for p, rev in zip(plan.sequence.order, plan.sequence.reversed)
        ],
        "sequencing": {
            "method": plan.sequence.method,
            "cost": plan.cost_kind,
            "total_cost": _f(plan.sequence.total_cost),
            "transition_length_mm": _f(lengths.get("transition", 0.0)),
            "turn_length_mm": _f(lengths.get("turn", 0.0)),
        },
        "tracking_error": _tracking_section(log),
        "placement": placement_section(result.scene, result.placement),
        "joints": joint_section(result.robot, traj),
        "unreachable_strokes": [
            {"patch": int(u.patch), "stroke": int(u.stroke), "reason": u.message}
            for u in result.joint_path.unreachable_strokes
        ],
        "skipped_strokes": [
            {"patch": int(s.patch), "stroke": int(s.stroke), "length_mm": _f(s.length_mm), "reason": s.message}
            for s in traj.skipped
        ],
        "speed_shortfalls": [
            {"patch": int(s.patch), "stroke": int(s.stroke), "start_mm": _f(s.start_mm), "end_mm": _f(s.end_mm),
             "min_speed_mm_s": _f(s.min_speed_mm_s), "commanded_mm_s": _f(s.commanded_mm_s),
             "limiting": s.limiting, "message": s.message}
            for s in traj.shortfalls
        ],
        "collisions": _collision_section(result.collisions),
        "gun_off_moves": {
            "count": len(traj.moves),
            "replanned": [m.message for m in traj.moves if m.route != "planned"],
            "in_contact": [m.message for m in traj.moves if m.contact_samples],
        },
        "samples": {"count": int(len(coating.thickness_mm)), "max_edge_mm": _f(result.samples.max_edge_mm)},
    }
    report["timing_s"] = _timing_section(result.clock, traj.duration_s)
    return report


def _collision_section(collisions) -> dict:
    contacts = collisions.contacts
    return {
        "margin_mm": _f(collisions.margin_mm),
        "checked_samples": int(len(collisions.checked_samples)),
        "summary": collisions.summary(),
        "count": len(contacts),  # contacts: one per sample, link and obstacle
        "samples_with_contact": int(len(collisions.samples)) if contacts else 0,
        "self_count": sum(1 for c in contacts if c.obstacle.startswith("self:")),
        "min_distance_mm": _f(collisions.min_distance_mm) if contacts else None,
        "contacts": [
            {"time_s": _f(c.time_s), "link": c.link, "obstacle": c.obstacle, "distance_mm": _f(c.distance_mm)}
            for c in contacts[:MAX_LISTED_CONTACTS]
        ],
    }


def _tracking_section(log) -> dict:
    return {
        "max_mm": _f(log.max_tracking_error_mm),
        "rms_mm": _f(log.rms_tracking_error_mm),
        "gun_on_max_mm": _f(log.max_tracking_error_gun_on_mm),
        "gun_on_rms_mm": _f(log.rms_tracking_error_gun_on_mm),
        "physics_rate_hz": _f(log.physics_rate_hz),
    }


def _paint_section(coating) -> dict:
    return {
        "sprayed_mm3": _f(coating.sprayed_mm3),
        "deposited_mm3": _f(coating.deposited_mm3),
        "overspray_mm3": _f(coating.sprayed_mm3 - coating.deposited_mm3),
        "transfer_efficiency": _f(coating.transfer_efficiency),
    }


def _timing_section(clock, cycle_s: float) -> dict:
    wall = clock.total_s
    return {
        "stages": {k: round(v, 3) for k, v in clock.seconds.items()},
        "total": round(wall, 3),
        "cycle_to_wall_ratio": round(cycle_s / wall, 2) if wall > 0 else None,
        "processes": int(clock.processes),
    }


def build_replay_report(result, csv_path: str) -> dict:
    """report.json of `opl play`: the replayed program's figures (no plan)."""
    scene, traj, coating = result.scene, result.trajectory, result.coating
    return {
        "scene": scene.name,
        "source": scene.source,
        "program": str(csv_path),
        "cycle_time_s": _f(traj.duration_s),
        "gun_on_time_s": _f(coating.gun_on_time_s),
        "path_length_mm": _f(path_length_mm(traj.tcp_position_mm)),
        "paint": _paint_section(coating),
        "thickness": thickness_section(coating, result.part.paint_mask, scene.coating.target_mm,
                                       scene.coating.tolerance),
        "tracking_error": _tracking_section(result.execution),
        "placement": placement_section(result.scene, result.placement),
        "joints": joint_section(result.robot, traj),
        "collisions": _collision_section(result.collisions),
        "samples": {"count": int(len(coating.thickness_mm)), "max_edge_mm": _f(result.samples.max_edge_mm)},
        "timing_s": _timing_section(result.clock, traj.duration_s),
    }
