"""Scan matcher and EKF cost: ours vs the bare Open3D call, in one run.

    .venv/bin/python bench/bench_localization.py [--repeat N]

For VLP-16 scans taken along the car park's aisle: the median time of ScanMatcher's
registration (crop, downsample, register, covariance, gates) against bare Open3D registration
calls doing the same steps on the same, already prepared clouds; and the EKF's cost per IMU step
(propagation, with and without a scan update)."""

import argparse
import dataclasses as dc
import statistics
import time

import numpy as np
import open3d as o3d
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator

from lbdrake.builder import build
from lbdrake.estimation.scan_matcher import register
from lbdrake.geometry.open3d_threads import one_thread
from lbdrake.paths import DIAGRAMS_DIR
from lbdrake.scenario import load_scenario

reg = o3d.pipelines.registration


def _scans(n=5):
    out = []
    for x0 in np.linspace(3.0, 30.0, n):
        s = load_scenario(
            DIAGRAMS_DIR / "parking_garage.yaml",
            "garage_drive",
            [
                "ego.cruise_speed_mps: 0.0",
                "localization: ekf_passive",
                f"ego.path: [[{x0}, -2.0], [36.0, -2.0]]",
                "ego.start_s_m: 0.3",
            ],
        )
        b = build(s)
        sim = Simulator(b.diagram)
        ctx = sim.get_mutable_context()
        b.set_initial_conditions(ctx)
        sim.AdvanceTo(0.11)
        lidar = b.lidars[0]
        scan = lidar.GetOutputPort("scan").Eval(lidar.GetMyContextFromRoot(ctx))
        X = b.plant.EvalBodyPoseInWorld(b.plant.GetMyContextFromRoot(ctx), b.ego.body)
        pts = scan.xyz.astype(float) @ lidar.X_BS.rotation().matrix().T + lidar.X_BS.translation()
        out.append((pts, X, b.localization.matcher.map_index, s.scan_matcher, b.localization.ekf))
    return out


def _median_ms(fn, repeat):
    fn()
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(ts)


def bare_call(method, src, tgt, init, cfg):
    crit = reg.ICPConvergenceCriteria(max_iteration=cfg.max_iterations)
    if method == "ndt":
        opt = reg.NormalDistributionsTransformOption()
        opt.voxel_size = cfg.ndt_resolutions_m[0]
        opt.max_iteration = cfg.max_iterations
        return reg.registration_ndt(src, tgt, opt, init)
    if method == "icp_plane":
        return reg.registration_icp(
            src, tgt, cfg.max_correspondence_m, init, reg.TransformationEstimationPointToPlane(), crit
        )
    if method == "gicp":
        return reg.registration_generalized_icp(
            src, tgt, cfg.max_correspondence_m, init, reg.TransformationEstimationForGeneralizedICP(), crit
        )
    return reg.registration_icp(
        src, tgt, cfg.max_correspondence_m, init, reg.TransformationEstimationPointToPoint(), crit
    )


def measure_matchers(scans, methods, repeat):
    """{method: (bare ms, ours ms)}, medians over the scans."""
    out = {}
    for method in methods:
        bare, ours = [], []
        for pts, X, m, cfg, _ in scans:
            guess = RigidTransform(X.rotation(), X.translation() + np.array([0.1, -0.05, 0.0]))
            src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts)).voxel_down_sample(cfg.voxel_size_m)
            tgt = m.crop(guess.translation(), cfg.crop_radius_m)
            init = guess.GetAsMatrix4()

            # The same registration steps as ours (NDT then ICP for ndt_icp; the ICP family's
            # final tight pass), so the difference is the wrapper: crop, downsampling,
            # covariance and gates.
            def bare_fn(method=method):
                with one_thread():
                    first = "ndt" if method in ("ndt", "ndt_icp") else method
                    r = bare_call(first, src, tgt, init, cfg)
                    if method == "ndt":
                        return r
                    fine = "icp_plane" if method == "ndt_icp" else method
                    tight = dc.replace(cfg, max_correspondence_m=cfg.refine_correspondence_m)
                    if method == "ndt_icp":
                        r = bare_call("icp_plane", src, tgt, np.asarray(r.transformation), cfg)
                    return bare_call(fine, src, tgt, np.asarray(r.transformation), tight)

            bare.append(_median_ms(bare_fn, repeat))
            ours.append(_median_ms(lambda: register(pts, m, guess, cfg, method), repeat))
        out[method] = (statistics.median(bare), statistics.median(ours))
    return out


def measure_ekf(ekf):
    """Median ms of one EKF step (propagation), and of one with a scan-pose update."""
    ctx = ekf.CreateDefaultContext()
    ekf.GetInputPort("imu").FixValue(ctx, [0, 0, 9.81, 0, 0, 0.01, 0.0])
    ekf.GetInputPort("gnss").FixValue(ctx, [0, 0, 0, 0, 1, 1, -1.0])
    ekf.GetInputPort("scan_covariance").FixValue(ctx, (np.eye(6) * 1e-4).ravel())
    ekf.GetInputPort("scan_pose").FixValue(ctx, [-1.0, 0, 0, 0, 0, 0, 0, 0])
    t = [0.0]

    def step():
        t[0] += 0.005
        ctx.SetTime(t[0])
        ekf.ExecuteForcedEvents(ctx)

    prop = _median_ms(step, 400)
    x = ekf.GetOutputPort("pose").Eval(ctx)

    def step_with_scan():
        t[0] += 0.005
        ctx.SetTime(t[0])
        ekf.GetInputPort("scan_pose").FixValue(ctx, [t[0], 1.0, *x])
        ekf.ExecuteForcedEvents(ctx)

    upd = _median_ms(step_with_scan, 200)
    return prop, upd


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeat", type=int, default=10)
    args = ap.parse_args()
    scans = _scans()
    print(
        f"{'matcher':<10} {'bare ms':>8} {'ours ms':>8} {'overhead':>9}   (median over {len(scans)} scans x {args.repeat})"
    )
    for method, (b, o) in measure_matchers(scans, ("ndt", "icp", "icp_plane", "gicp", "ndt_icp"), args.repeat).items():
        print(f"{method:<10} {b:8.1f} {o:8.1f} {100 * (o / b - 1):8.0f} %")
    prop, upd = measure_ekf(scans[0][4])
    print(f"EKF step (propagation + non-holonomic) {1e3 * prop:.0f} us;  with a scan-pose update {1e3 * upd:.0f} us")
    print(f"EKF at 200 Hz: {prop * 200 / 10:.1f} % of one core")


if __name__ == "__main__":
    main()
