"""Lidar throughput: lbdrake's Lidar vs a bare Open3D cast_rays on the same rays and scene.

    .venv/bin/python bench/bench_lidar.py [--repeat N]

The scene is the blind-corner world with the RC car in view. The baseline puts every geometry
(static and the RC car at its current pose) into one RaycastingScene and casts all the rays of
one revolution in one call. Ours casts the same revolution through Lidar.cast_revolution
(sensor pose per slice, moving bodies per slice, plus the measurement model) for several
slice counts. Printed: median ms per scan, rays per second, the ratio of throughputs
(bare time / our time) and our time split into ray building + casting and the measurement model.
"""

import argparse
import statistics
import time

import numpy as np
import open3d as o3d

from lbdrake.builder import build
from lbdrake.geometry import scene_raycaster
from lbdrake.geometry.scene_raycaster import shape_to_open3d
from lbdrake.paths import DIAGRAMS_DIR
from lbdrake.scenario import load_scenario


def _median_ms(fn, repeat):
    fn()
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


def _combined_scene(built, context):
    """Every perception geometry except the rover's, posed at the context, in one scene."""
    scene = o3d.t.geometry.RaycastingScene()
    sg = built.scene_graph
    inspector = sg.model_inspector()
    query = sg.get_query_output_port().Eval(sg.GetMyContextFromRoot(context))
    ego_frame = built.plant.GetBodyFrameIdOrThrow(built.ego.body.index())
    for g in built.lidars[0]._raycaster.geometries:
        if g.frame_id == ego_frame:
            continue
        mesh = shape_to_open3d(inspector.GetShape(g.geometry_id))
        mesh.transform(query.GetPoseInWorld(g.geometry_id).GetAsMatrix4())
        scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    return scene


def run(preset: str, repeat: int, slices_list, threads: int | None = None):
    """Rows per slice count; ``threads`` sets Open3D's ray-cast threads for both sides (None: the
    LBDRAKE_RAYCAST_THREADS setting, 0 all cores; sweep workers cast on one)."""
    if threads is not None:
        saved, scene_raycaster.RAYCAST_THREADS = scene_raycaster.RAYCAST_THREADS, threads
        try:
            return run(preset, repeat, slices_list)
        finally:
            scene_raycaster.RAYCAST_THREADS = saved
    rows = []
    for slices in slices_list:
        scenario = load_scenario(
            DIAGRAMS_DIR / "blind_corner.yaml",
            "condition_1",
            [
                f"ego.lidars[0].preset: {preset}",
                f"ego.lidars[0].slices_per_revolution: {slices}",
                "agents[0].start_s_m: 3.0",
            ],
        )  # the RC car crossing in front of the rover
        built = build(scenario)
        ctx = built.diagram.CreateDefaultContext()
        built.set_initial_conditions(ctx)
        lidar = built.lidars[0]
        query = lidar.GetInputPort("query").Eval(lidar.GetMyContextFromRoot(ctx))
        X_WS = query.GetPoseInWorld(lidar._body_frame) @ lidar.X_BS
        dyn = {f: query.GetPoseInWorld(f) for f in lidar._raycaster.dynamic_frames}
        poses = np.array([X_WS.GetAsMatrix4()] * slices)
        dynamic = {f: np.array([X.GetAsMatrix4()] * slices) for f, X in dyn.items()}
        d_W = lidar.pattern.directions_S @ X_WS.rotation().matrix().T
        rays = o3d.core.Tensor(
            np.concatenate([np.broadcast_to(X_WS.translation(), d_W.shape), d_W], axis=1).astype(np.float32)
        )
        scene = _combined_scene(built, ctx)
        bare = _median_ms(lambda: scene.cast_rays(rays, nthreads=scene_raycaster.RAYCAST_THREADS), repeat)
        ours = _median_ms(lambda: lidar.cast_revolution(poses, dynamic, 0), repeat)
        # Where our time goes: the measurement model (noise, intensity, return probability);
        # the rest is building the rays per slice and casting (static scene + moving bodies).
        prepared = rays.numpy().copy()
        hits = lidar._raycaster.cast_prepared(prepared, lidar.pattern.slice_start, dynamic)
        model = _median_ms(
            lambda: lidar._measure(
                hits,
                lidar.pattern.directions_S,
                prepared[:, 3:],
                lidar.pattern.ring,
                lidar.pattern.time,
                np.random.default_rng(0),
            ),
            repeat,
        )
        n = lidar.rays_per_revolution
        rows.append((preset, slices, n, bare, ours, bare / ours, ours - model, model))
    return rows


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeat", type=int, default=30)
    args = ap.parse_args()
    print(
        f"{'preset':<10} {'slices':>6} {'rays':>7} {'bare ms':>8} {'ours ms':>8} "
        f"{'Mrays/s':>8} {'ours/bare':>10} {'rays+cast':>10} {'model':>6}"
    )
    for preset, slices_list in (("VLP-16", (1, 10, 36, 72)), ("Pandar40", (36,)), ("Livox-HAP", (10,))):
        for preset_, slices, n, bare, ours, ratio, cast, model in run(preset, args.repeat, slices_list):
            print(
                f"{preset_:<10} {slices:>6} {n:>7} {bare:>8.2f} {ours:>8.2f} {n / ours / 1e3:>8.2f} "
                f"{ratio:>10.2f} {cast:>10.2f} {model:>6.2f}"
            )


if __name__ == "__main__":
    main()
