"""``flyanchor.bench.sim_benchmark``: keys and consistency of the breakdown (no timing asserts)."""

from __future__ import annotations

import math

import pytest

from flyanchor.bench import SIM_STEP_PHASES, sim_benchmark

pytestmark = pytest.mark.slow  # whole missions, real UDP links or long simulations: `make test-fast` skips them


def test_sim_benchmark_reports_both_loops_and_a_breakdown() -> None:
    out = sim_benchmark(sim_s=0.1, render_frames=1, repeats=1)
    for key in ("sim_real_time_factor", "sim_real_time_factor_yolo", "sim_real_time_factor_yolo_serial",
                "sim_speedup_vs_serial", "render_ms_median", "sim_detector_ms_per_frame"):
        assert math.isfinite(out[key]) and out[key] > 0.0, key
    assert out["sim_camera_rate_hz"] == pytest.approx(30.0, abs=10.0)  # 3 frames in 0.1 s at 30 Hz
    parts = [f"sim_ms_per_sim_s_{k}" for k in (*SIM_STEP_PHASES, "render", "detector")]
    assert all(out[k] >= 0.0 for k in parts)
    assert out["sim_ms_per_sim_s_wires"] > 0.0 and out["sim_ms_per_sim_s_detector"] > 0.0
    # the serial run's parts and the rest add up to its wall time
    total = sum(out[k] for k in parts) + out["sim_ms_per_sim_s_rest"]
    assert total == pytest.approx(1e3 / out["sim_real_time_factor_yolo_serial"], rel=1e-9)
    assert out["sim_speedup_vs_serial"] == pytest.approx(out["sim_real_time_factor_yolo"] / out["sim_real_time_factor_yolo_serial"])
    assert all(out[f"sim_pipelined_ms_per_sim_s_{k}"] >= 0.0 for k in ("wait", "render", "detector"))
    # 3 frames after the warm-up's read: the first rendered at the read, the next two ahead on the render thread
    assert out["sim_pipelined_frames_rendered_ahead"] == pytest.approx(2.0 / 3.0)


def test_sim_benchmark_without_detector_and_validation() -> None:
    out = sim_benchmark(sim_s=0.05, detector=False, render_frames=1, repeats=1)
    assert "sim_real_time_factor_yolo" not in out and out["sim_ms_per_sim_s_detector"] == 0.0
    with pytest.raises(ValueError, match="sim_s"):
        sim_benchmark(sim_s=0.0)
    with pytest.raises(ValueError, match="render_frames"):
        sim_benchmark(render_frames=0)
    with pytest.raises(ValueError, match="repeats"):
        sim_benchmark(repeats=0)


def test_compiled_depth_post_processing_equals_the_numpy_reference() -> None:
    """The benchmarked RGB-D frame's compiled depth path (metric depth, sky mask, D455 noise, edge
    dropout) gives the numpy reference's image bit for bit from the same random stream."""
    import copy

    import numpy as np

    from flyanchor.sim.world import SimWorld

    world = SimWorld("four_frames", 3)
    try:
        world.set_helipads(True)
        for i in range(len(world.drones)):
            world.takeoff(i)
        cam = world.camera
        for _ in range(3):
            world.advance(0.25)
            state = copy.deepcopy(cam._rng.bit_generator.state)
            frame = cam.render(world.data)
            after = copy.deepcopy(cam._rng.bit_generator.state)
            cam._rng.bit_generator.state = state
            ref = cam._depth_from_buffer_reference()
            np.testing.assert_array_equal(frame.depth_m, ref)
            assert cam._rng.bit_generator.state == after  # the same draws
            assert 0.0 < float((ref > 0).mean()) < 1.0
    finally:
        world.close()


def test_stack_frame_benchmark_times_the_whole_chain_on_a_frame_with_drones_in_view() -> None:
    from flyanchor.bench import stack_frame_benchmark

    out = stack_frame_benchmark(repeats=2)
    parts = [out[f"stack_{k}_ms"] for k in ("detector", "targets", "anchors", "control")]
    assert all(math.isfinite(p) and p >= 0.0 for p in parts)
    assert 0.0 < out["stack_ms_per_frame_median"] <= out["stack_ms_per_frame_p90"]
    assert out["stack_bar_boxes"] >= 1 and out["stack_anchor_boxes"] >= 1  # the tying view: bars and drones
    with pytest.raises(ValueError, match="repeats"):
        stack_frame_benchmark(repeats=0)
