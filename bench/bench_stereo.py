"""Stereo frame cost at 640 x 480 in the blind-corner world, one core:

    .venv/bin/python bench/bench_stereo.py [--repeat N]

full mode: render left and right colour images (RenderEngineVtk), SGBM, back-projection;
fast mode: render the left camera's depth at the output pixels (its grid camera), disparity
noise, back-projection; beside it the whole 640 x 480 depth render it replaced. Also the share of
real time at the camera rate (10 Hz)."""

import argparse
import statistics
import time

import numpy as np
from pydrake.systems.analysis import Simulator

from lbdrake.builder import build
from lbdrake.paths import DIAGRAMS_DIR
from lbdrake.scenario import load_scenario
from lbdrake.sensors.stereo_camera import disparity_from_depth, disparity_full, fast_draws, grey


def _ms(fn, repeat):
    fn()
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(ts)


def _rig(mode: str):
    """(context, systems by name, a function making the next Eval render afresh) of condition 1
    on the sensor stack with the stereo camera in ``mode``, 10 ms in."""
    s = load_scenario(
        DIAGRAMS_DIR / "blind_corner.yaml",
        "condition_1",
        [
            "perception_source: sensors",
            "localization: ground_truth",
            "ego.cruise_speed_mps: 0.0",
            f"ego.stereo.mode: {mode}",
        ],
    )
    b = build(s)
    sim = Simulator(b.diagram)
    ctx = sim.get_mutable_context()
    b.set_initial_conditions(ctx)
    sim.AdvanceTo(0.01)
    bump = [0]

    def fresh():
        bump[0] += 1
        ctx.SetTime(0.01 + 1e-6 * bump[0])  # invalidates the cached images: a new render

    return ctx, {x.get_name(): x for x in b.diagram.GetSystems()}, fresh


def measure(repeat: int = 20) -> dict:
    """Median ms per step of a full-mode and a fast-mode stereo frame."""
    ctx, systems, fresh = _rig("full")
    left, right, stereo = systems["stereo_left"], systems["stereo_right"], systems["stereo_depth"]
    cfg = stereo.config
    lc, rc = left.GetMyContextFromRoot(ctx), right.GetMyContextFromRoot(ctx)

    def render_pair():
        fresh()
        return left.color_image_output_port().Eval(lc).data, right.color_image_output_port().Eval(rc).data

    def render_whole_depth():
        fresh()
        return left.depth_image_32F_output_port().Eval(lc).data

    l_img, r_img = render_pair()
    rng = np.random.default_rng(0)
    gl, gr = grey(l_img, cfg.image_noise_std, rng), grey(r_img, cfg.image_noise_std, rng)
    d = disparity_full(gl, gr, stereo._matcher, cfg.min_texture)
    t_render = _ms(render_pair, repeat)
    t_sgbm = _ms(lambda: disparity_full(gl, gr, stereo._matcher, cfg.min_texture), repeat)
    t_points = _ms(lambda: stereo.points_from(d, gl, 0.0, stereo.X_BC), repeat)
    t_whole_depth = _ms(render_whole_depth, repeat)

    # Fast mode as it runs: the grid camera's depth (the output pixels only), draws, disparity.
    ctx, systems, fresh = _rig("fast")
    grid, fast_stereo = systems["stereo_grid_depth"], systems["stereo_depth"]
    gc = grid.GetMyContextFromRoot(ctx)

    def render_grid_depth():
        fresh()
        return grid.depth_image_32F_output_port().Eval(gc).data

    depth = render_grid_depth()[:, :, 0].copy()
    t_render_depth = _ms(render_grid_depth, repeat)
    t_fast = _ms(lambda: disparity_from_depth(depth, *fast_draws(depth.shape, cfg, rng), cfg), repeat)
    d_grid = disparity_from_depth(depth, *fast_draws(depth.shape, cfg, rng), cfg).ravel()
    grey_at = np.full(len(d_grid), 128, np.uint8)
    t_fast_points = _ms(lambda: fast_stereo._points(d_grid, grey_at, 0.0, fast_stereo.X_BC), repeat)
    return dict(
        render_pair=t_render,
        sgbm=t_sgbm,
        points=t_points,
        render_depth=t_render_depth,
        render_whole_depth=t_whole_depth,
        fast_noise=t_fast,
        fast_points=t_fast_points,
        full=t_render + t_sgbm + t_points,
        fast=t_render_depth + t_fast + t_fast_points,
        rate_hz=cfg.rate_hz,
        num_disparities=cfg.num_disparities,
        block_size=cfg.block_size,
        point_stride=cfg.point_stride,
    )


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeat", type=int, default=20)
    args = ap.parse_args()
    m = measure(args.repeat)
    t_render, t_sgbm, t_points = m["render_pair"], m["sgbm"], m["points"]
    t_render_depth, t_fast = m["render_depth"], m["fast_noise"]

    class cfg:  # what the printout names
        rate_hz, num_disparities, block_size, point_stride = (
            m["rate_hz"],
            m["num_disparities"],
            m["block_size"],
            m["point_stride"],
        )

    full, fast = m["full"], m["fast"]
    print(f"{'step':<42} {'ms':>7}")
    print(f"{'full: render left + right colour':<42} {t_render:7.1f}")
    print(
        f"{'full: SGBM (' + str(cfg.num_disparities) + ' disparities, block ' + str(cfg.block_size) + ')':<42} {t_sgbm:7.1f}"
    )
    print(f"{'back-projection (stride ' + str(cfg.point_stride) + ')':<42} {t_points:7.1f}")
    print(f"{'full: frame':<42} {full:7.1f}   {full * cfg.rate_hz / 10:.0f} % of real time at {cfg.rate_hz:g} Hz")
    print(f"{'fast: render left depth, output pixels':<42} {t_render_depth:7.1f}")
    print(f"{'  (the whole image, as before)':<42} {m['render_whole_depth']:7.1f}")
    print(f"{'fast: disparity noise + quantisation':<42} {t_fast:7.1f}")
    print(f"{'fast: back-projection':<42} {m['fast_points']:7.1f}")
    print(f"{'fast: frame':<42} {fast:7.1f}   {fast * cfg.rate_hz / 10:.0f} % of real time at {cfg.rate_hz:g} Hz")


if __name__ == "__main__":
    main()
