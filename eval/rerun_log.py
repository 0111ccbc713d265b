"""An evaluated episode as a rerun recording (``.rrd``): the robot in 3D over the terrain, and its time series.

Entity layout (all on the ``sim_time`` timeline, a duration in seconds since reset):

==============================  =================================================================================
``world/terrain``               static ``Mesh3D`` of the heightfield, subsampled to <= :data:`MESH_MAX_SAMPLES` a side
``world/robot/body``            ``Transform3D`` per step (body pose) and a static ``Boxes3D`` (the body frame box)
``world/robot/body/legs``       ``LineStrips3D`` per step: each arm pivot O1 to its wheel centre (body frame)
``world/robot/wheels/<leg>``    ``Transform3D`` per step (wheel centre, body orientation), static ``Cylinders3D``
``world/contact_forces``        ``Arrows3D`` per step: each wheel's load along the fork, from the ground under it
``plots/attitude/*``            ``Scalars``: pitch, roll and their bounds (deg)
``plots/wheel_force/<leg>``     ``Scalars``: wheel loads (N)
``plots/virtual_leg/<leg>``     ``Scalars``: virtual-leg flags (0/1)
``plots/cylinder_length/<leg>`` ``Scalars``: cylinder lengths (mm)
==============================  =================================================================================

The default blueprint puts a ``Spatial3DView`` of ``world`` beside ``TimeSeriesView`` s of the plots. Data go in
by columns (``send_columns``), one call per entity, so a 7000-step course writes in about a second. Open the file
with ``rerun FILE.rrd``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from wheelleg.eval.runner import EpisodeResult, EvalResult
from wheelleg_env.geometry import LEG_NAMES, RobotGeometry

#: Terrain mesh resolution cap (samples along the longer side).
MESH_MAX_SAMPLES = 400
#: Arrow length per newton of wheel load (m/N): the static load (~873 N) draws as ~0.87 m.
FORCE_ARROW_M_PER_N = 1e-3
#: Half size (m) of the ground square drawn under an in-situ (flat, no heightfield) episode.
FLAT_HALF_SIZE_M = 4.0
LEG_COLORS = ((220, 60, 60), (60, 160, 220), (80, 190, 80), (230, 170, 40))


def _quat_wxyz_to_matrix(q: np.ndarray) -> np.ndarray:
    """(..., 4) unit quaternions (w, x, y, z) -> (..., 3, 3) rotation matrices."""
    w, x, y, z = np.moveaxis(np.asarray(q, dtype=float), -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def terrain_mesh(terrain: Any, centre_xy_m: tuple[float, float] = (0.0, 0.0)) -> rr.Mesh3D:
    """A ``Mesh3D`` of a :class:`~wheelleg_env.terrain.Terrain` (None: a flat square around ``centre_xy_m``)."""
    if terrain is None:
        cx, cy = centre_xy_m
        s = FLAT_HALF_SIZE_M
        xs, ys = np.array([cx - s, cx + s]), np.array([cy - s, cy + s])
        h = np.zeros((2, 2))
    else:
        stride = max(1, int(np.ceil(max(terrain.nrow, terrain.ncol) / MESH_MAX_SAMPLES)))
        rows = np.unique(np.r_[np.arange(0, terrain.nrow, stride), terrain.nrow - 1])
        cols = np.unique(np.r_[np.arange(0, terrain.ncol, stride), terrain.ncol - 1])
        xs, ys = terrain.xs_m[cols], terrain.ys_m[rows]
        h = terrain.heights_m[np.ix_(rows, cols)]
    X, Y = np.meshgrid(xs, ys)
    verts = np.stack([X.ravel(), Y.ravel(), h.ravel()], axis=-1)
    nr, nc = h.shape
    i = (np.arange(nr - 1)[:, None] * nc + np.arange(nc - 1)[None, :]).ravel()
    tris = np.concatenate([np.stack([i, i + 1, i + nc + 1], -1), np.stack([i, i + nc + 1, i + nc], -1)])
    span = max(float(np.ptp(h)), 1e-6)
    u = ((h.ravel() - h.min()) / span)[:, None]
    colors = ((1 - u) * np.array([95, 135, 70]) + u * np.array([165, 140, 100])).astype(np.uint8)
    return rr.Mesh3D(vertex_positions=verts, triangle_indices=tris, vertex_colors=colors)


def blueprint() -> rrb.Blueprint:
    """The default layout: the 3D scene beside the attitude, wheel-load and virtual-leg plots."""
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin="world", name="robot"),
            rrb.Vertical(
                rrb.TimeSeriesView(origin="plots/attitude", name="pitch, roll and bound (deg)"),
                rrb.TimeSeriesView(origin="plots/wheel_force", name="wheel loads (N)"),
                rrb.TimeSeriesView(origin="plots/virtual_leg", name="virtual legs (0/1)"),
                rrb.TimeSeriesView(origin="plots/cylinder_length", name="cylinder lengths (mm)"),
            ),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )


def _send_series(rec: rr.RecordingStream, times: rr.TimeColumn, entity: str, values: np.ndarray) -> None:
    """One ``Scalars`` time series at ``entity``."""
    rec.send_columns(entity, indexes=[times], columns=rr.Scalars.columns(scalars=np.asarray(values, float)))


def _log_body(rec: rr.RecordingStream, times: rr.TimeColumn, tr: Any, g: RobotGeometry) -> np.ndarray:
    """The body: its static box and its pose per step. Returns the body quaternions (T, 4) in rerun's (x, y, z, w)."""
    rec.log(
        "world/robot/body",
        rr.Boxes3D(
            half_sizes=[[g.body_length_m / 2, g.body_width_m / 2, g.body_height_m / 2]],
            colors=[(40, 100, 60)],
            fill_mode="solid",
        ),
        static=True,
    )
    quat_xyzw = tr.body_quat_wxyz[:, [1, 2, 3, 0]]
    rec.send_columns(
        "world/robot/body",
        indexes=[times],
        columns=rr.Transform3D.columns(translation=tr.body_position_m, quaternion=quat_xyzw),
    )
    return quat_xyzw


def _log_legs(rec: rr.RecordingStream, times: rr.TimeColumn, tr: Any, g: RobotGeometry, R: np.ndarray) -> None:
    """The legs per step, in the body frame (``R`` (T, 3, 3) body to world): each arm pivot to its wheel centre."""
    n = len(tr.time_s)
    wheel_body = np.einsum("tji,tkj->tki", R, tr.wheel_centre_m - tr.body_position_m[:, None, :])
    origins = np.broadcast_to(g.leg_origins_m, wheel_body.shape)
    strips = np.stack([origins, wheel_body], axis=2).reshape(n * 4, 2, 3)
    rec.log("world/robot/body/legs", rr.LineStrips3D([], colors=list(LEG_COLORS), radii=0.02), static=True)
    rec.send_columns(
        "world/robot/body/legs",
        indexes=[times],
        columns=rr.LineStrips3D.columns(strips=list(strips)).partition([4] * n),
    )


def _log_wheels(rec: rr.RecordingStream, times: rr.TimeColumn, tr: Any, g: RobotGeometry,
                quat_xyzw: np.ndarray) -> None:
    """Each wheel: its static cylinder and its pose per step (its centre, the body's orientation)."""
    for i, leg in enumerate(LEG_NAMES):
        entity = f"world/robot/wheels/{leg}"
        rec.log(
            entity,
            rr.Cylinders3D(
                lengths=[g.wheel_width_m],
                radii=[g.wheel_radius_m],
                rotation_axis_angles=[rr.RotationAxisAngle(axis=[1.0, 0.0, 0.0], degrees=90.0)],
                colors=[LEG_COLORS[i]],
                fill_mode="solid",
            ),
            static=True,
        )
        rec.send_columns(
            entity,
            indexes=[times],
            columns=rr.Transform3D.columns(translation=tr.wheel_centre_m[:, i], quaternion=quat_xyzw),
        )


def _log_contact_forces(rec: rr.RecordingStream, times: rr.TimeColumn, tr: Any, R: np.ndarray) -> None:
    """Each wheel's load per step as an arrow along the body z axis (``R`` (T, 3, 3) body to world), from the
    ground under the wheel."""
    n = len(tr.time_s)
    ground = np.concatenate([tr.wheel_centre_m[..., :2], tr.ground_height_m[..., None]], axis=-1)
    vectors = R[:, None, :, 2] * (tr.wheel_force_n[..., None] * FORCE_ARROW_M_PER_N)
    rec.log("world/contact_forces", rr.Arrows3D(vectors=[], colors=list(LEG_COLORS), radii=0.015), static=True)
    rec.send_columns(
        "world/contact_forces",
        indexes=[times],
        columns=rr.Arrows3D.columns(vectors=vectors.reshape(-1, 3), origins=ground.reshape(-1, 3)).partition([4] * n),
    )


def _log_time_series(rec: rr.RecordingStream, times: rr.TimeColumn, tr: Any) -> None:
    """The plots: pitch, roll and their bounds (deg, the bounds where known), and per leg the wheel load (N), the
    virtual-leg flag and the cylinder length (mm), each leg in its colour."""
    _send_series(rec, times, "plots/attitude/pitch_deg", np.degrees(tr.pitch_rad))
    _send_series(rec, times, "plots/attitude/roll_deg", np.degrees(tr.roll_rad))
    if np.any(np.isfinite(tr.bound_pitch_rad)):
        _send_series(rec, times, "plots/attitude/pitch_bound_deg", np.degrees(tr.bound_pitch_rad))
        _send_series(rec, times, "plots/attitude/roll_bound_deg", np.degrees(tr.bound_roll_rad))
    for i, leg in enumerate(LEG_NAMES):
        _send_series(rec, times, f"plots/wheel_force/{leg}", tr.wheel_force_n[:, i])
        _send_series(rec, times, f"plots/virtual_leg/{leg}", tr.virtual_leg[:, i])
        _send_series(rec, times, f"plots/cylinder_length/{leg}", tr.cylinder_length_m[:, i] * 1e3)
        for group in ("wheel_force", "virtual_leg", "cylinder_length"):
            rec.log(f"plots/{group}/{leg}", rr.SeriesLines(colors=[LEG_COLORS[i]], names=[leg]), static=True)


def log_episode(
    episode: EpisodeResult,
    path: Path | str,
    geometry: RobotGeometry,
    title: str = "wheelleg episode",
) -> Path:
    """Write ``episode`` as a rerun recording at ``path`` (see the module docstring); returns the path."""
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    tr, g = episode.trace, geometry
    rec = rr.RecordingStream("wheelleg")
    rec.save(out, default_blueprint=blueprint())
    rec.send_recording_name(title)
    times = rr.TimeColumn("sim_time", duration=tr.time_s)

    # the scene
    start = tr.body_position_m[0]
    rec.log("world/terrain", terrain_mesh(episode.terrain, (float(start[0]), float(start[1]))), static=True)
    quat_xyzw = _log_body(rec, times, tr, g)
    R = _quat_wxyz_to_matrix(tr.body_quat_wxyz)  # (T, 3, 3) body to world
    _log_legs(rec, times, tr, g, R)
    _log_wheels(rec, times, tr, g, quat_xyzw)
    _log_contact_forces(rec, times, tr, R)

    # the time series
    _log_time_series(rec, times, tr)
    rec.flush()
    rec.disconnect()
    return out


def log_result(result: EvalResult, path: Path | str, episode: int = 0) -> Path:
    """Write episode ``episode`` of ``result`` as a rerun recording."""
    if not 0 <= episode < len(result.episodes):
        raise ValueError(f"episode index {episode} out of range; the result has {len(result.episodes)} episode(s)")
    ep = result.episodes[episode]
    title = f"{result.controller} on {result.scenario.name}: {ep.spec.name}"
    return log_episode(ep, path, result.robot.geometry, title=title)


def entity_paths(path: Path | str) -> set[str]:
    """Entity paths in a recording file (reads it back with ``rerun.chunk.RrdReader``)."""
    from rerun.chunk import RrdReader

    return {str(c.entity_path) for c in RrdReader(Path(path)).stream().to_chunks()}
