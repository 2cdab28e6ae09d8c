"""Trajectory planning for flying anchors: the tying path around a bar, its waypoint sequencer and the tail winding after it."""

from flyanchor.planner.sequencer import ApproachMonitor, WaypointSequencer
from flyanchor.planner.tail_wind import TailWindConfig, TailWinder, tail_wind_velocity
from flyanchor.planner.tying import (
    N_WAYPOINTS,
    TyingPlanConfig,
    WireBudget,
    WireBudgetError,
    check_wire_budget,
    choose_mirror,
    crosses_first_wire_segment,
    distance_to_axis,
    mirror_path_target,
    path_length_m,
    path_world_to_target,
    plan_tying_path_target,
    plan_tying_path_world,
    sample_polyline,
    tube_half_side_m,
    winding_number_about_axis,
    winding_number_world,
)

__all__ = [
    "N_WAYPOINTS",
    "TailWindConfig",
    "TailWinder",
    "TyingPlanConfig",
    "ApproachMonitor",
    "WaypointSequencer",
    "WireBudget",
    "WireBudgetError",
    "check_wire_budget",
    "choose_mirror",
    "crosses_first_wire_segment",
    "distance_to_axis",
    "mirror_path_target",
    "path_length_m",
    "path_world_to_target",
    "plan_tying_path_target",
    "plan_tying_path_world",
    "sample_polyline",
    "tail_wind_velocity",
    "tube_half_side_m",
    "winding_number_about_axis",
    "winding_number_world",
]
