"""CommonRoad scenarios (XML, format 2020a) through ``commonroad-io``.

``commonroad-io`` is an optional dependency (``pip install svo-infer[maps]``), imported
inside the functions, so ``import svo_infer`` does not need it.

Source conventions: ``timeStepSize`` ``dt`` [s] (the frame interval); dynamic obstacles with
an initial state and a trajectory of states (``time_step``, ``position`` = centre of the
rectangle shape in world metres, ``orientation`` [rad], ``velocity`` [m/s]); rectangle
shapes (``length``, ``width`` [m]); lanelets with left/right vertices oriented in the
direction of travel.

Canonical conversion: as for INTERACTION (:mod:`svo_infer.data.loaders.interaction`) — the
lanelets give the road frame (left edge of the leftmost lanelets, smoothed by
:func:`svo_infer.data.smoothline.smooth_reference`; arc length along the direction of travel,
offset positive to the left), lane numbers and the lane table;
positions are projected and smoothed (cubic Savitzky-Golay, ``smooth_s`` = 1.0 s) and
``vx, vy, ax, ay`` are the derivatives of the smoothed ``s, d``; ``orientation`` only gives
the direction (the file's velocities are not used: in converted recordings such as the
NGSIM US-101 scenarios they can disagree with the positions, which
:func:`svo_infer.data.describe` reports); ``frame = time_step``, ``t = time_step
* dt``, frame rate ``1 / dt``; ``vehicle_id = obstacle_id``; ``recording`` = the scenario's
benchmark id. Static obstacles are not vehicles: they are counted in
``attrs["dropped"]["static_obstacles"]`` and left out. A file without dynamic obstacles (a
planning problem only) raises :class:`~svo_infer.DataError`.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pandas as pd

from svo_infer.data.lanes import Lanelet
from svo_infer.data.loaders.frenet import world_to_canonical
from svo_infer.data.schema import DataError
from svo_infer.data.smoothline import SMOOTH_REFERENCE_M

__all__ = ["read_commonroad", "write_commonroad", "COMMONROAD_VEHICLE_TYPES"]

COMMONROAD_VEHICLE_TYPES = ("car", "truck", "bus", "taxi", "priorityVehicle")
_NOT_FOR_VEHICLES = {"sidewalk", "crosswalk", "bicycleLane"}  # lanelet types left out


def _import():
    try:
        from commonroad.common.file_reader import CommonRoadFileReader
    except ImportError as e:  # pragma: no cover - exercised only without the extra
        raise ImportError(
            "reading CommonRoad files needs commonroad-io: pip install 'svo-infer[maps]' "
            "(or pip install commonroad-io)"
        ) from e
    return CommonRoadFileReader


def _value(v, what, where, path):
    """An exact state value (CommonRoad allows intervals in planning problems)."""
    if hasattr(v, "start") and hasattr(v, "end"):
        raise DataError(f"{path}, {where}: {what} is an interval, not an exact value")
    return v


def read_commonroad(
    xml,
    *,
    direction: str = "split",
    smooth_s: float = 1.0,
    map_tolerance: float = 1.0,
    other_types: str = "error",
    vehicle_types=COMMONROAD_VEHICLE_TYPES,
    recording: str | None = None,
    check: bool = True,
    smooth_reference_m: float | None = SMOOTH_REFERENCE_M,
) -> pd.DataFrame:
    """Read a CommonRoad XML scenario's dynamic obstacles into the canonical table.

    Parameters
    ----------
    xml : the scenario file (CommonRoad XML, 2020a).
    direction, smooth_s, map_tolerance, check : as :func:`svo_infer.data.read_interaction`.
    other_types : ``"error"`` (dynamic obstacles whose type is not in ``vehicle_types``
        raise, naming the obstacle) or ``"drop"`` (counted in ``attrs["dropped"]``).
    vehicle_types : obstacle types read as vehicles (CommonRoad ``ObstacleType`` values).
    recording : recording name (default: the scenario's benchmark id, else the file stem).
    smooth_reference_m : smoothing length [m] of the lanelet reference lines
        (:func:`svo_infer.data.smoothline.smooth_reference`); None or 0: the spline through
        the bound's vertices.

    Returns
    -------
    The canonical track table at ``1 / dt`` Hz; ``attrs``: ``format = "commonroad"``,
    ``road``, ``lanes``, ``dropped`` (static obstacles, other types, short segments).
    """
    path = Path(xml)
    if not path.exists():
        raise DataError(f"{path}: no such file")
    reader = _import()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            scenario, problems = reader(str(path)).open()
    except DataError:
        raise
    except Exception as e:
        raise DataError(
            f"{path}: cannot read as a CommonRoad XML scenario ({type(e).__name__}: {e})"
        ) from e
    dt = float(scenario.dt)
    if not np.isfinite(dt) or dt <= 0:
        raise DataError(f"{path}: invalid timeStepSize {dt}")
    dyn = list(scenario.dynamic_obstacles)
    static = list(scenario.static_obstacles)
    n_pp = len(getattr(problems, "planning_problem_dict", {}) or {})
    if not dyn:
        raise DataError(
            f"{path}: no dynamic obstacles — nothing to estimate SVO from"
            + (f" (the file holds {n_pp} planning problem(s) only)" if n_pp else "")
            + (f" and {len(static)} static obstacle(s)" if static else "")
        )
    dropped: dict = {}
    if static:
        dropped["static_obstacles"] = len(static)
    rows = []
    allowed = set(vehicle_types)
    n_other = 0
    for ob in sorted(dyn, key=lambda o: o.obstacle_id):
        oid = int(ob.obstacle_id)
        kind = (
            ob.obstacle_type.value if hasattr(ob.obstacle_type, "value") else str(ob.obstacle_type)
        )
        if kind not in allowed:
            if other_types == "error":
                raise DataError(
                    f"{path}, obstacle {oid}: unknown agent type {kind!r} for a vehicle track (read: "
                    f"{', '.join(sorted(allowed))}); pass other_types='drop' to leave such obstacles out"
                )
            n_other += 1
            continue
        shape = ob.obstacle_shape
        if not (hasattr(shape, "length") and hasattr(shape, "width")):
            raise DataError(
                f"{path}, obstacle {oid}: shape {type(shape).__name__} is not a rectangle"
            )
        shift = float(getattr(shape, "origin_x_shift", 0.0) or 0.0)
        states = [ob.initial_state]
        pred = ob.prediction
        if pred is not None:
            traj = getattr(pred, "trajectory", None)
            if traj is None:
                raise DataError(
                    f"{path}, obstacle {oid}: prediction {type(pred).__name__} has no trajectory (set-based?)"
                )
            states += list(traj.state_list)
        for st in states:
            k = _value(st.time_step, "time_step", f"obstacle {oid}", path)
            where = f"obstacle {oid}, time step {k}"
            pos = _value(getattr(st, "position", None), "position", where, path)
            if pos is None or not hasattr(pos, "__len__"):
                raise DataError(f"{path}, {where}: no exact position (found {type(pos).__name__})")
            ori = getattr(st, "orientation", None)
            ori = np.nan if ori is None else float(_value(ori, "orientation", where, path))
            vel = getattr(st, "velocity", None)
            vel = np.nan if vel is None else float(_value(vel, "velocity", where, path))
            x, y = float(pos[0]), float(pos[1])
            if shift and np.isfinite(ori):  # centre of the rectangle
                x, y = x - shift * np.cos(ori), y - shift * np.sin(ori)
            rows.append(
                (oid, int(k), x, y, ori, vel, float(shape.length), float(shape.width), where)
            )
    if n_other:
        dropped["obstacles_of_other_types"] = n_other
    if not rows:
        raise DataError(f"{path}: no dynamic obstacle of the types {', '.join(sorted(allowed))}")
    raw = pd.DataFrame(
        rows,
        columns=[
            "vehicle_id",
            "frame",
            "x",
            "y",
            "heading",
            "speed_file",
            "length",
            "width",
            "where",
        ],
    )
    for c in ("x", "y"):
        bad = ~np.isfinite(raw[c].to_numpy())
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise DataError(f"{path}, {raw['where'].iloc[i]}: position {c} is NaN or infinite")
    dup = raw.duplicated(["vehicle_id", "frame"]).to_numpy()
    if dup.any():
        i = int(np.flatnonzero(dup)[0])
        raise DataError(f"{path}, {raw['where'].iloc[i]}: duplicate (obstacle, time step)")
    # orientation missing: the direction of the whole track's displacement
    miss = ~np.isfinite(raw["heading"].to_numpy())
    if miss.any():
        g = raw.groupby("vehicle_id")
        d = g[["x", "y"]].transform("last") - g[["x", "y"]].transform("first")
        raw.loc[miss, "heading"] = np.arctan2(d["y"], d["x"]).to_numpy()[miss]
    rec = recording or str(getattr(scenario, "scenario_id", "") or "") or path.stem
    raw.insert(0, "recording", rec)
    lanelets, skipped = [], []
    for ll in scenario.lanelet_network.lanelets:
        kinds = {getattr(k, "value", str(k)) for k in (getattr(ll, "lanelet_type", None) or ())}
        if kinds and kinds <= _NOT_FOR_VEHICLES:
            skipped.append(int(ll.lanelet_id))
            continue
        lanelets.append(
            Lanelet(
                int(ll.lanelet_id),
                np.asarray(ll.left_vertices, np.float64),
                np.asarray(ll.right_vertices, np.float64),
                ",".join(sorted(kinds)) or "road",
            )
        )
    if not lanelets:
        lanelets = None
    map_info = {
        "path": str(path),
        "backend": "commonroad-io",
        "n_lanelets": len(lanelets or []),
        "skipped": skipped,
    }
    return world_to_canonical(
        raw,
        source=str(path),
        fmt="commonroad",
        frame_rate=1.0 / dt,
        lanelets=lanelets,
        map_info=map_info,
        direction=direction,
        smooth_s=smooth_s,
        map_tolerance=map_tolerance,
        check=check,
        dropped=dropped,
        smooth_reference_m=smooth_reference_m,
        dt=dt,
        planning_problems=n_pp,
    )


def _rect(length, width):
    try:
        from commonroad.geometry.obstacle_shapes.rect_obstacle_shape import RectObstacleShape

        return RectObstacleShape(width=float(width), length=float(length))
    except ImportError:  # commonroad-io < 2025
        from commonroad.geometry.shape import Rectangle

        return Rectangle(float(length), float(width))


def write_commonroad(
    tracks_world: pd.DataFrame | None,
    xml_path,
    lanelets,
    dt: float = 0.1,
    *,
    static_obstacles=(),
    planning_problem: bool = False,
    scenario_id: str = "ZAM_SvoInfer-1_1_T-1",
) -> Path:
    """Write world-coordinate tracks and lanelets as a CommonRoad XML scenario with
    ``commonroad-io``'s own ``CommonRoadFileWriter``.

    Parameters
    ----------
    tracks_world : as :func:`svo_infer.data.write_interaction` (``vehicle_id, frame, x, y,
        psi, length, width``, speed from ``vx, vy``; ``agent_type`` car/truck optional), or
        None / empty for a file without dynamic obstacles. ``time_step = frame``.
    xml_path : output file.
    lanelets : list of :class:`~svo_infer.data.lanes.Lanelet`; successors, predecessors and
        same-direction neighbours are found from shared end points and bounds.
    dt : ``timeStepSize`` [s].
    static_obstacles : ``(id, x, y, orientation, length, width)`` tuples (parked vehicles).
    planning_problem : add one planning problem (start at the first lanelet's centre, goal:
        time steps 10-50), as planning-problem files have.
    scenario_id : the benchmark id (``COUNTRY_MAP-ID_CONF_T-PRED``).
    """
    from commonroad.common.file_writer import CommonRoadFileWriter, OverwriteExistingFile
    from commonroad.common.util import FileFormat, Interval
    from commonroad.planning.goal import GoalRegion
    from commonroad.planning.planning_problem import PlanningProblem, PlanningProblemSet
    from commonroad.prediction.prediction import TrajectoryPrediction
    from commonroad.scenario.lanelet import Lanelet as CRLanelet
    from commonroad.scenario.obstacle import DynamicObstacle, ObstacleType, StaticObstacle
    from commonroad.scenario.scenario import Scenario, ScenarioID
    from commonroad.scenario.state import CustomState, InitialState, KSState
    from commonroad.scenario.trajectory import Trajectory

    from svo_infer.data.lanes import lanelet_successors, same_line

    scenario = Scenario(
        dt=float(dt), scenario_id=ScenarioID.from_benchmark_id(scenario_id, "2020a")
    )
    succ = lanelet_successors(lanelets)
    pred: dict = {i: [] for i in range(len(lanelets))}
    for i, js in enumerate(succ):
        for j in js:
            pred[j].append(i)
    for i, ll in enumerate(lanelets):
        adj_l = adj_r = None
        for k, other in enumerate(lanelets):
            if k == i:
                continue
            if adj_l is None and same_line(ll.left, other.right):
                adj_l = k
            if adj_r is None and same_line(ll.right, other.left):
                adj_r = k
        left, right = np.asarray(ll.left, np.float64), np.asarray(ll.right, np.float64)
        n = max(len(left), len(right))
        from svo_infer.data.lanes import resample_polyline

        L, R = resample_polyline(left, n), resample_polyline(right, n)
        scenario.add_objects(
            CRLanelet(
                L,
                0.5 * (L + R),
                R,
                int(ll.id),
                predecessor=[int(lanelets[j].id) for j in pred[i]],
                successor=[int(lanelets[j].id) for j in succ[i]],
                adjacent_left=None if adj_l is None else int(lanelets[adj_l].id),
                adjacent_left_same_direction=None if adj_l is None else True,
                adjacent_right=None if adj_r is None else int(lanelets[adj_r].id),
                adjacent_right_same_direction=None if adj_r is None else True,
            )
        )
    types = {"car": ObstacleType.CAR, "truck": ObstacleType.TRUCK, "bus": ObstacleType.BUS}
    if tracks_world is not None and len(tracks_world):
        t = tracks_world.sort_values(["vehicle_id", "frame"], kind="stable")
        for vid, g in t.groupby("vehicle_id", sort=True):
            shape = _rect(g["length"].iloc[0], g["width"].iloc[0])
            kind = (
                str(g["agent_type"].iloc[0])
                if "agent_type" in g.columns
                else ("truck" if g["length"].iloc[0] > 6 else "car")
            )
            otype = (
                types.get(kind, ObstacleType.UNKNOWN)
                if kind in types
                else getattr(ObstacleType, kind.upper(), ObstacleType.UNKNOWN)
            )
            fr = g["frame"].to_numpy(np.int64)
            xy = g[["x", "y"]].to_numpy(np.float64)
            psi = g["psi"].to_numpy(np.float64)
            v = np.hypot(g["vx"].to_numpy(np.float64), g["vy"].to_numpy(np.float64))
            init = InitialState(
                time_step=int(fr[0]),
                position=xy[0].copy(),
                orientation=float(psi[0]),
                velocity=float(v[0]),
                acceleration=0.0,
                yaw_rate=0.0,
                slip_angle=0.0,
            )
            states = [
                KSState(
                    time_step=int(fr[i]),
                    position=xy[i].copy(),
                    orientation=float(psi[i]),
                    velocity=float(v[i]),
                )
                for i in range(1, len(fr))
            ]
            prediction = (
                TrajectoryPrediction(Trajectory(int(fr[1]), states), shape) if states else None
            )
            scenario.add_objects(DynamicObstacle(int(vid), otype, shape, init, prediction))
    for oid, x, y, ori, length, width in static_obstacles:
        init = InitialState(
            time_step=0,
            position=np.array([float(x), float(y)]),
            orientation=float(ori),
            velocity=0.0,
            acceleration=0.0,
            yaw_rate=0.0,
            slip_angle=0.0,
        )
        scenario.add_objects(
            StaticObstacle(int(oid), ObstacleType.PARKED_VEHICLE, _rect(length, width), init)
        )
    problems = []
    if planning_problem:
        c = lanelets[0].centreline()
        h = np.arctan2(*(c[1] - c[0])[::-1])
        init = InitialState(
            time_step=0,
            position=c[0].copy(),
            orientation=float(h),
            velocity=10.0,
            acceleration=0.0,
            yaw_rate=0.0,
            slip_angle=0.0,
        )
        problems.append(
            PlanningProblem(
                max(100000, 1 + max(int(ll.id) for ll in lanelets)),
                init,
                GoalRegion([CustomState(time_step=Interval(10, 50))]),
            )
        )
    path = Path(xml_path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "lanelet has no lanelet type": the writer's default
        CommonRoadFileWriter(
            scenario,
            PlanningProblemSet(problems),
            author="svo-infer",
            affiliation="svo-infer",
            source="svo_infer.sim",
            tags=set(),
            decimal_precision=6,
            file_format=FileFormat.XML,
        ).write_to_file(str(path), OverwriteExistingFile.ALWAYS)
    return path
