import numpy as np
import pytest



def test_wire_budget_bar_model_is_shorter_than_polyline_model_and_flags_short_wire() -> None:
    from flyanchor.frames import make_transform
    from flyanchor.planner.tying import check_wire_budget, plan_tying_path_world

    T = make_transform(np.eye(3), [2.4, 0.0, 1.6])
    path = plan_tying_path_world(T, 0.04)
    exit_ = np.array([0.2, 0.2, 0.4])
    poly = check_wire_budget(path, exit_, 5.3)
    hang = check_wire_budget(path, exit_, 5.3, p_world_bar=T[:3, 3], bar_diameter_m=0.04)
    expected = 1.1 * (np.linalg.norm(T[:3, 3] - exit_) + np.linalg.norm(path - T[:3, 3], axis=1).max() + np.pi * 0.04)
    assert hang.required_m == pytest.approx(expected)
    assert hang.required_m < poly.required_m
    short = check_wire_budget(path, exit_, 2.0, p_world_bar=T[:3, 3], bar_diameter_m=0.04)
    assert not short.ok and short.shortfall_m == pytest.approx(expected - 2.0)


def test_ground_model_budgets_the_slack_wire_lying_on_the_ground() -> None:
    """Exit 0.4 m up, bar 2 m away and 2 m up, ground at z = 0: the wire to the bar is 0.4 + 2 + 2 m."""
    from flyanchor.planner.tying import check_wire_budget

    exit_ = np.array([0.0, 0.0, 0.4])
    bar = np.array([2.0, 0.0, 2.0])
    path = bar + np.array([[0.3, 0.0, 0.3], [-0.3, 0.0, -0.3]])
    b = check_wire_budget(path, exit_, 5.3, p_world_bar=bar, bar_diameter_m=0.04, ground_z_m=0.0, slack_factor=1.1)
    expected = 4.4 + 1.1 * (np.hypot(0.3, 0.3) + np.pi * 0.04)
    assert b.required_m == pytest.approx(expected)
    hanging = check_wire_budget(path, exit_, 5.3, p_world_bar=bar, bar_diameter_m=0.04, slack_factor=1.1)
    assert hanging.required_m < b.required_m
    with pytest.raises(ValueError, match="ground_z_m"):
        check_wire_budget(path, exit_, 5.3, p_world_bar=bar, bar_diameter_m=0.04, ground_z_m=1.0)
