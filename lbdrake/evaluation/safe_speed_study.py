"""lbdrake safe-speed: the site's safe speed per policy along the rover's path, from the configs.

For the onboard sensors (lidar + stereo, as onboard_cautious sees the lanes) and for the
connected ones (+ the pole camera over V2I, as connected_cautious), and every agent class of
the scenario, v*(s) of analysis/safe_speed.py every ``step_m``; writes ``safe_speed.csv``,
``safe_speed.png`` (v*(s) per policy, the conflict points marked) and ``safe_speed_map.png``
(the path coloured by v* over the static scene), and returns the summary: per policy the safe
cruise speed (the smallest v* over the approach) and what bounds it."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from lbdrake.analysis.feasibility import world_boxes
from lbdrake.analysis.safe_speed import (
    MAX_SPEED_MPS,
    AgentClass,
    Coverage,
    Profile,
    body_pose,
    lane_needed_to_go,
    profile,
)
from lbdrake.analysis.visibility import Occluders, ring_count, ring_distance_intervals
from lbdrake.builder import build
from lbdrake.control.caution import camera_vouched_m
from lbdrake.errors import ScenarioError
from lbdrake.perception.occlusion_monitor import CameraCoverage, LidarCoverage
from lbdrake.scenario import load_scenario
from lbdrake.viz.plot_style import pyplot

# Each policy's sensors, as the cautious variant of it sees the hidden lanes.
POLICIES = {"onboard": "onboard_cautious", "connected": "connected_cautious"}
# The analysis starts this far before the rover's start along its path (m).
APPROACH_BEFORE_START_M = 3.0


def agent_classes(scenario, built) -> list[AgentClass]:
    """The scenario's agents as classes: model height and half width, design speed."""
    out = {}
    for i, (cfg, vehicle) in enumerate(zip(scenario.agents, built.agents)):
        if not (cfg.speed_mps > 0 and vehicle.height > 0):
            what = "speed_mps" if not cfg.speed_mps > 0 else "model"
            raise ScenarioError(
                f"safe-speed: field 'agents[{i}].{what}': an agent class needs a design speed > 0 "
                f"and a height (got {cfg.speed_mps} m/s, {vehicle.height} m)"
            )
        c = AgentClass(
            cfg.name, float(vehicle.height), float(cfg.speed_mps), float(vehicle.half_width), float(vehicle.half_length)
        )
        out.setdefault((c.height_m, c.speed_mps, c.half_width_m, c.half_length_m), c)
    if not out:
        raise ScenarioError("safe-speed: field 'agents': the scenario has no agent to be safe from")
    return list(out.values())


def _camera_age(scenario, controller) -> float:
    """How old the pole camera's data may get before connected_cautious stops trusting it: its
    v2i_fresh_s; a link whose latency alone reaches that never delivers data fresh enough."""
    fresh = controller.config.v2i_fresh_s
    return fresh if scenario.v2i.latency_s < fresh else math.inf


def policy_profiles(
    file, name: str, overrides, policy: str, step_m: float, extra_classes: tuple = ()
) -> tuple[list[Profile], dict]:
    """Every agent class's profile for one policy, and the context its summary needs."""
    s = load_scenario(file, name, [*overrides, f"policy: {POLICIES[policy]}", "perception_source: sensors"])
    if not s.occlusion_approaches:
        raise ScenarioError(f"{file}: scenario '{name}': field 'occlusion_approaches': no hidden approach to analyse")
    built = build(s)
    try:
        # Its geometry, not the system: it is used after the diagram is released (below).
        monitor = built.diagram.GetSubsystemByName("occlusion_monitor").lanes
        c = built.controller
        connected = policy == "connected"
        coverage = Coverage(
            monitor,
            tuple(c.v2i_coverage_m) if connected else (),
            _camera_age(s, c) if connected else math.inf,
            c.camera_confirmation_s,
            c.channel_detection_s,
        )
        context = built.diagram.CreateDefaultContext()
        built.set_initial_conditions(context)
        z_WB = built.plant.EvalBodyPoseInWorld(built.plant.GetMyContextFromRoot(context), built.ego.body).translation()[
            2
        ]
        classes = agent_classes(s, built) + list(extra_classes)
        # From a few metres before the rover's start (its body) to its rear past the last lane.
        s0 = s.ego.start_s_m - c.rover_limits.half_length_m - APPROACH_BEFORE_START_M
        s_range = (s0, max(c.conflict_s) + c.rover_limits.half_length_m)
        profiles = [
            profile(
                policy,
                a,
                built.ego.path,
                c.conflict_s,
                z_WB,
                coverage,
                c.rover_limits,
                c.config.caution_margin_m,
                step_m,
                s_range,
            )
            for a in classes
        ]
        info = dict(
            scenario=s,
            path=built.ego.path,
            z_WB=z_WB,
            monitor=monitor,
            coverage=coverage,
            conflict_s=c.conflict_s,
            approaches=[a.name for a in s.occlusion_approaches],
            half_length=c.rover_limits.half_length_m,
            rover=c.rover_limits,
        )
        info["explain"] = [_explain(p, info) for p in profiles]
        return profiles, info
    finally:
        built.release()


def binding_approach(p: Profile, k: int) -> int:
    """The approach that limits v* at position k (several may share a conflict point, as an X
    junction's two arms do): the one its binding names, else the one with the least lane seen."""
    prefix = "stop short of approach "
    if p.binding[k].startswith(prefix):
        return int(p.binding[k][len(prefix) :])
    return int(np.argmin(p.seen_m[k]))


def _rings_above_cut(cov: LidarCoverage, mount_z: float, height_m: float) -> int:
    """The most beams of the table that land on an agent of ``height_m`` above the ground cut,
    at any distance within range: visibility.py's closed-form ring intervals, counted where one
    opens (the count is largest at an interval's start)."""
    intervals = ring_distance_intervals(cov.elevations_rad, mount_z, cov.ground_cut_m, height_m)
    starts = intervals[:, 0][(intervals[:, 0] >= cov.min_range_m) & (intervals[:, 0] <= cov.max_range_m)]
    d = np.concatenate([starts, [max(cov.min_range_m, 0.0)]])
    return int(ring_count(intervals, d).max())


def _explain(p: Profile, info: dict) -> str:
    """Why v* is what it is where it binds: each sensor's share of the lane there."""
    v, k = p.cruise_limit()
    if k < 0:
        return "no position on the approach limits the speed"
    X_WB = body_pose(info["path"], p.s[k], info["z_WB"])
    j = binding_approach(p, k)
    parts = []
    for cov in info["monitor"].coverages:
        seen = float(info["monitor"].visible_lengths_from(X_WB, p.agent.height_m, [cov])[j])
        if isinstance(cov, LidarCoverage):
            mount_z = (X_WB @ cov.X_BS).translation()[2]
            rings = _rings_above_cut(cov, mount_z, p.agent.height_m)
            parts.append(
                f"lidar {seen:.1f} m (at most {rings} of its {len(cov.elevations_rad)} rings land on "
                f"{p.agent.height_m:.2f} m above the {cov.ground_cut_m:.2f} m ground cut, {cov.min_rings} needed)"
            )
        elif isinstance(cov, CameraCoverage):
            parts.append(f"stereo {seen:.1f} m")
    if info["coverage"].camera_coverage_m:
        cov = info["coverage"]
        phantom = p.agent.phantom
        cam = camera_vouched_m(cov.camera_coverage_m[j], cov.camera_age_s, cov.camera_confirmation_s, phantom)
        parts.append(
            f"pole camera {max(cam, 0.0):.1f} m (its {cov.camera_coverage_m[j]:.1f} m less "
            f"{p.agent.speed_mps:.2f} m/s x ({cov.camera_age_s:.2f} s of data age + "
            f"{cov.camera_confirmation_s:.2f} s to confirm))"
        )
    ahead = info["conflict_s"][j] - p.s[k] - info["half_length"]
    known = ""
    if p.detection_s is not None and math.isfinite(p.detection_s[k, j]):
        known = f"; a phantom entering the onboard view is known {p.detection_s[k, j]:.2f} s later (+ its emergence)"
    return (
        f"for {p.agent.name} ({p.agent.height_m:.2f} m tall, {p.agent.speed_mps:.2f} m/s), {ahead:.2f} m before "
        f"'{info['approaches'][j]}' the lane is vouched for by: " + ", ".join(parts) + known
    )


def _verdict(v: float, p: Profile, info: dict) -> str:
    if v >= MAX_SPEED_MPS - 1e-9:
        return f"no limit up to {MAX_SPEED_MPS:.2f} m/s (it gets through before a phantom could come, everywhere)"
    if v < 0.005:
        k = p.cruise_limit()[1]
        j = binding_approach(p, k)
        D = info["conflict_s"][j] - p.s[k] - info["half_length"]
        need = lane_needed_to_go(D, info["rover"], p.agent.phantom)
        return (
            f"no safe speed into the junction: it must stop {D:.2f} m before '{info['approaches'][j]}' and can "
            f"go only once {need:.1f} m of the lane are vouched for ({p.seen_m[k, j]:.1f} m are)"
        )
    return f"safe cruise speed {v:.2f} m/s"


def write_csv(path: Path, profiles: list[Profile]) -> None:
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(
            [
                "policy",
                "agent",
                "height_m",
                "agent_speed_mps",
                "s_m",
                "x_m",
                "y_m",
                "v_star_mps",
                "through_from_mps",
                "binding",
                "seen_m",
                "room_m",
                "detection_s",
            ]
        )
        for p in profiles:
            for k in range(len(p.s)):
                w.writerow(
                    [
                        p.policy,
                        p.agent.name,
                        p.agent.height_m,
                        p.agent.speed_mps,
                        f"{p.s[k]:.3f}",
                        f"{p.xy[k, 0]:.3f}",
                        f"{p.xy[k, 1]:.3f}",
                        _num(p.v_star[k]),
                        _num(p.through_from[k]),
                        p.binding[k],
                        " ".join(f"{v:.2f}" for v in p.seen_m[k]),
                        " ".join(f"{v:.2f}" for v in p.room_m[k]),
                        " ".join(f"{v:.3f}" for v in p.detection_s[k]) if p.detection_s is not None else "",
                    ]
                )


def _num(v: float) -> str:
    return "" if not math.isfinite(v) else f"{v:.3f}"


def write_plots(out: Path, profiles: list[Profile], infos: dict) -> list[Path]:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(9, 4))
    for p in profiles:
        ax.plot(p.s, p.v_star, label=f"{p.policy}: {p.agent.name}")
    for info in list(infos.values())[:1]:  # the same path and lanes for every policy
        for s_c, name in zip(info["conflict_s"], info["approaches"]):
            ax.axvline(s_c - info["half_length"], color="0.4", ls="--", lw=0.8)
            ax.annotate(
                f"front at '{name}'",
                (s_c - info["half_length"], 1.0),
                xycoords=("data", "axes fraction"),
                rotation=90,
                va="top",
                ha="right",
                fontsize=7,
            )
        break
    ax.set_xlabel("rover body position along its path (m)")
    ax.set_ylabel("v* (m/s)")
    ax.legend(loc="upper right")
    paths = [out / "safe_speed.png"]
    fig.savefig(paths[0])
    plt.close(fig)
    paths.append(_write_map(out / "safe_speed_map.png", profiles, infos, plt))
    return paths


def _write_map(path: Path, profiles: list[Profile], infos: dict, plt) -> Path:
    """Top view per policy: the static scene, the lanes, the path coloured by v* (min over classes)."""
    from matplotlib.patches import Rectangle

    policies = list(infos)
    fig, axes = plt.subplots(1, len(policies), figsize=(6 * len(policies), 5), squeeze=False)
    vmax = max(float(np.nanmax(p.v_star)) if np.any(np.isfinite(p.v_star)) else 1.0 for p in profiles)
    for ax, policy in zip(axes[0], policies):
        info = infos[policy]
        occ = Occluders.of(world_boxes(info["scenario"]))
        for c, h, co, si in zip(occ.centre, occ.half, occ.cos, occ.sin):
            corner = c + np.array([-h[0] * co + h[1] * si, -h[0] * si - h[1] * co])  # c + R (-hx, -hy)
            ax.add_patch(
                Rectangle(
                    corner, 2 * h[0], 2 * h[1], angle=float(np.degrees(np.arctan2(si, co))), color="0.75", zorder=0
                )
            )
        for a in info["scenario"].occlusion_approaches:
            lane = np.asarray(a.lane)
            ax.plot(lane[:, 0], lane[:, 1], color="C3", lw=1.0, ls=":")
        mine = [p for p in profiles if p.policy == policy]
        stack = np.stack([p.v_star for p in mine])
        v = np.where(
            np.all(np.isnan(stack), axis=0), np.nan, np.nanmin(np.where(np.isnan(stack), np.inf, stack), axis=0)
        )
        sc = ax.scatter(mine[0].xy[:, 0], mine[0].xy[:, 1], c=v, cmap="viridis", vmin=0.0, vmax=vmax, s=9, zorder=2)
        ax.set_title(f"{policy}: v* along the path (m/s)")
        ax.set_aspect("equal")
        ax.set_xlim(mine[0].xy[:, 0].min() - 3, mine[0].xy[:, 0].max() + 6)
        ax.set_ylim(-7, 10)
        fig.colorbar(sc, ax=ax, shrink=0.8)
    fig.savefig(path)
    plt.close(fig)
    return path


def parse_agent_class(text: str) -> AgentClass:
    """``NAME:HEIGHT_M:SPEED_MPS[:HALF_WIDTH_M]`` (--agent-class), e.g. ``walker:1.7:1.5:0.3``; its
    half length along the lane is its half width."""
    parts = text.split(":")
    try:
        name, height, speed, *rest = parts
        values = [float(height), float(speed), float(rest[0]) if rest else 0.25]
    except ValueError:
        raise ScenarioError(f"--agent-class: expected NAME:HEIGHT_M:SPEED_MPS[:HALF_WIDTH_M], got '{text}'") from None
    if len(parts) > 4 or not name or not all(math.isfinite(v) and v > 0 for v in values):
        raise ScenarioError(f"--agent-class: expected NAME:HEIGHT_M:SPEED_MPS[:HALF_WIDTH_M] (all > 0), got '{text}'")
    return AgentClass(name, *values, values[2])  # as long along its lane as it is wide


def run_safe_speed(
    file,
    name: str,
    overrides,
    out: Path,
    step_m: float = 0.1,
    meshcat=None,
    extra_classes: tuple = (),
    validate: int = 0,
    jobs: int = 2,
) -> tuple[list[str], list[Path]]:
    """Computes every policy's profiles, writes the files (safe_speed.html too with a ``meshcat``);
    with ``validate`` N, runs the closed-loop validation (safe_speed_validation.py) on ``jobs``
    workers; returns the summary lines and paths."""
    out.mkdir(parents=True, exist_ok=True)
    profiles, infos = [], {}
    for policy in POLICIES:
        p, info = policy_profiles(file, name, overrides, policy, step_m, extra_classes)
        profiles += p
        infos[policy] = info
    write_csv(out / "safe_speed.csv", profiles)
    paths = [out / "safe_speed.csv", *write_plots(out, profiles, infos)]
    if meshcat is not None:
        paths.append(write_meshcat(out / "safe_speed.html", file, name, overrides, profiles, meshcat))
    lines = []
    for policy, info in infos.items():
        mine = [p for p in profiles if p.policy == policy]
        limits = [(p.cruise_limit()[0], why, p) for p, why in zip(mine, info["explain"])]
        v, why, p = min(limits, key=lambda x: x[0])
        lines.append(f"{policy:<10} {_verdict(v, p, info)}: {why}")
        if len(mine) > 1:  # each class's own, the binding one first
            for lim, _, q in sorted(limits, key=lambda x: x[0]):
                lines.append(
                    f"{'':<10}   {q.agent.name} ({q.agent.height_m:.2f} m, {q.agent.speed_mps:.2f} m/s): "
                    f"{_verdict(lim, q, info)}"
                )
    if validate:
        from lbdrake.evaluation.safe_speed_validation import run_validation

        table, more = run_validation(file, name, overrides, profiles, infos, validate, out, jobs, progress=print)
        lines += ["closed-loop validation (physical limit, caution margin 0):", *table]
        paths += more
    return lines, paths


# Sensitivity: each parameter as --set overrides over a range of values (the scenario's own
# value among them where it has one), and the site's safe speed per policy at each.
SETBACKS_M = (0.5, 0.75, 1.0, 1.5, 2.0, 3.0)
MOUNT_HEIGHTS_M = (0.2, 0.4, 0.6, 0.8, 1.0, 1.5)
LATENCIES_S = (0.0, 0.1, 0.2, 0.3, 0.45, 0.6)
FRICTIONS = (0.3, 0.5, 0.7, 0.85, 1.0)


def sensitivity_parameters(scenario) -> list[tuple[str, str, list]]:
    """(label, unit, [(value, override)]) for the wall setback (a generated junction only), the
    first lidar's mount height and preset, the V2I latency and the tyre-road friction."""
    from lbdrake.sensors.lidar_presets import PRESETS
    from lbdrake.worlds.junction import GENERATED_WORLD

    x, y, _ = scenario.ego.lidars[0].mount.xyz
    out = []
    if scenario.world == GENERATED_WORLD:
        out.append(("wall setback", "m", [(v, f"junction.setback_m: {v}") for v in SETBACKS_M]))
    out += [
        ("lidar mount height", "m", [(v, f"ego.lidars[0].mount.xyz: [{x}, {y}, {v}]") for v in MOUNT_HEIGHTS_M]),
        ("lidar preset", "", [(p, f"ego.lidars[0].preset: {p}") for p in PRESETS]),
        ("V2I latency", "s", [(v, f"v2i.latency_s: {v}") for v in LATENCIES_S]),
        ("friction mu", "", [(v, f"friction_mu: {v}") for v in FRICTIONS]),
    ]
    return out


def _lane_at_stop_point(p: Profile, info: dict) -> tuple[float, float]:
    """At the last position from which the rover can still stop short (nearest the lane): the
    lane vouched for, and the lane it would need seen to go from a stop there."""
    ok = np.flatnonzero(np.isfinite(p.v_star))
    if not len(ok):
        return math.nan, math.nan
    k = ok[-1]
    j = binding_approach(p, k)
    D = info["conflict_s"][j] - p.s[k] - info["half_length"]
    return float(p.seen_m[k, j]), lane_needed_to_go(D, info["rover"], p.agent.phantom)


def run_sensitivity(file, name: str, overrides, out: Path, step_m: float = 0.25, log=print) -> list[Path]:
    """sensitivity.csv and one sensitivity_<parameter>.png: the site's safe speed per policy over
    each parameter's values (a value the scenario refuses is recorded with the reason)."""
    plt = pyplot()
    rows, paths = [], []
    for label, unit, values in sensitivity_parameters(load_scenario(file, name, overrides)):
        speeds = {policy: [] for policy in POLICIES}
        lanes = {policy: [] for policy in POLICIES}
        for value, override in values:
            for policy in POLICIES:
                try:
                    profiles, info = policy_profiles(file, name, [*overrides, override], policy, step_m)
                    v, why = min(p.cruise_limit()[0] for p in profiles), ""
                    seen, need = _lane_at_stop_point(min(profiles, key=lambda p: p.cruise_limit()[0]), info)
                except ScenarioError as e:
                    v, why, seen, need = math.nan, str(e), math.nan, math.nan
                speeds[policy].append(v)
                lanes[policy].append((seen, need))
                rows.append([label, value, policy, _num(v), _num(seen), _num(need), why])
            log(f"  {label} {value}: " + ", ".join(f"{p} {speeds[p][-1]:.2f} m/s" for p in POLICIES))
        fig, (ax, ax2) = plt.subplots(1, 2, figsize=(11, 3.6))
        ticks = [str(v) for v, _ in values]
        for k, policy in enumerate(POLICIES):
            ax.plot(range(len(ticks)), speeds[policy], "o-", label=policy)
            seen, need = zip(*lanes[policy])
            ax2.plot(range(len(ticks)), seen, "o-", color=f"C{k}", label=f"{policy}: vouched for")
            ax2.plot(range(len(ticks)), need, "--", color=f"C{k}", label=f"{policy}: needed to go")
        for a in (ax, ax2):
            a.set_xticks(range(len(ticks)), ticks, rotation=30 if label == "lidar preset" else 0)
            a.set_xlabel(f"{label} ({unit})" if unit else label)
            a.legend()
        ax.set_ylabel("site's safe speed (m/s)")
        ax.set_ylim(-0.1, MAX_SPEED_MPS + 0.2)
        ax2.set_ylabel("lane at the last stop point (m)")
        paths.append(out / f"sensitivity_{label.replace(' ', '_')}.png")
        fig.savefig(paths[-1])
        plt.close(fig)
    with (out / "sensitivity.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["parameter", "value", "policy", "safe_speed_mps", "lane_seen_m", "lane_needed_m", "refused"])
        w.writerows(rows)
    return [out / "sensitivity.csv", *paths]


def write_meshcat(path: Path, file, name: str, overrides, profiles: list[Profile], meshcat) -> Path:
    """safe_speed.html: the scene in Meshcat (offline, as a run's replay.html) with the rover's
    path coloured by v* per policy (the smallest over agent classes; onboard just above the
    ground, connected above it) under /safe_speed/<policy>."""
    from matplotlib import colormaps
    from pydrake.perception import BaseField, Fields
    from pydrake.perception import PointCloud as DrakePointCloud

    s = load_scenario(file, name, [*overrides, "simulation.always_simulate_lidar: false"])
    built = build(s, meshcat=meshcat)
    try:
        context = built.diagram.CreateDefaultContext()
        built.set_initial_conditions(context)
        built.diagram.ForcedPublish(context)
        cmap = colormaps["viridis"]
        for level, policy in enumerate(POLICIES):
            mine = [p for p in profiles if p.policy == policy]
            if not mine:
                continue
            v = np.min(np.stack([np.where(np.isnan(p.v_star), np.inf, p.v_star) for p in mine]), axis=0)
            keep = np.isfinite(v)
            xyz = np.column_stack([mine[0].xy[keep], np.full(keep.sum(), 0.03 + 0.05 * level)])
            rgb = (np.asarray(cmap(np.clip(v[keep] / MAX_SPEED_MPS, 0, 1)))[:, :3] * 255).astype(np.uint8)
            cloud = DrakePointCloud(len(xyz), Fields(BaseField.kXYZs | BaseField.kRGBs))
            cloud.mutable_xyzs()[:] = xyz.T
            cloud.mutable_rgbs()[:] = rgb.T
            meshcat.SetObject(f"/safe_speed/{policy}", cloud, 0.06)
        path.write_text(meshcat.StaticHtml())
        return path
    finally:
        built.release()
