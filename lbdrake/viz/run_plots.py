"""plots.png of one run: what the rover did and why, against time, with the run's events.

Panels: the rover's speed (truth, and the EKF's when one runs) with the speed its controller
mode aims at; the gap to each agent; the controller mode and the commanded acceleration (its
negative part is the brake); the time until the rover's front reaches each hidden approach's
conflict point at its current speed; the V2I data age (connected policies); the localization
error (when an estimator runs). Events — each agent first observable and first reported per
channel, slow and brake onset, stop, junction cleared, collision — are vertical markers on
every panel."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from lbdrake.comms.v2i_link import V2iStats
from lbdrake.control.collision_aware_controller import Mode
from lbdrake.sim.outcome import STANDSTILL_SPEED, Outcome, RunLog
from lbdrake.viz.plot_style import pyplot

# Time to conflict is drawn up to this (s): beyond it the rover is far from the junction.
TTC_CAP_S = 10.0
_CHANNELS = (("onboard_found_s", "onboard"), ("pole_camera_found_s", "pole camera"), ("camera_found_s", "V2I"))


def run_events(outcome: Outcome, series: dict) -> list[tuple[float, str]]:
    """(time, label) of the run's events, in time order."""
    events = []
    for a in outcome.agents or []:
        if a["first_observable_s"] is not None:
            events.append((a["first_observable_s"], f"{a['name']} observable"))
        for field, channel in _CHANNELS:
            if a.get(field) is not None:
                events.append((a[field], f"{a['name']} first reported ({channel})"))
    for t, label in (
        (outcome.slow_onset_s, "slow onset"),
        (outcome.brake_onset_s, "brake onset"),
        (_stop_time(outcome, series), "stop"),
        (outcome.junction_clear_s, "junction cleared"),
    ):
        if t is not None:
            events.append((t, label))
    if outcome.collision:
        events.append((outcome.sim_time_s, f"collision with {outcome.collision_with}"))
    return sorted(events)


def _stop_time(outcome: Outcome, series: dict) -> float | None:
    """When the rover came to rest after its brake onset (a stop it made, not a collision)."""
    if not outcome.stopped or outcome.brake_onset_s is None:
        return None
    log = RunLog.of(series)
    k = log.first_at_rest(outcome.brake_onset_s)
    return float(log.t[k]) if k is not None else None


def write_run_plots(built, outcome: Outcome, series: dict, path: Path) -> list[tuple[float, str]]:
    """Writes plots.png (``path``) and returns the events it marks."""
    plt = pyplot()
    log = RunLog.of(series)
    panels = [_speed, _gaps, _mode_and_brake, _time_to_conflict]
    if "v2i_stats" in series:
        panels.append(_v2i_age)
    if "ekf_pose" in series and "truth_pose" in series:
        panels.append(_localization_error)
    fig, axes = plt.subplots(len(panels), 1, figsize=(9, 1.9 * len(panels)), sharex=True)
    for ax, panel in zip(axes, panels):
        panel(ax, built, log)
    events = run_events(outcome, series)
    _mark(fig, axes, events)
    axes[0].set_title(
        f"{outcome.scenario}: policy {outcome.policy}, perception {outcome.perception_source}, "
        f"seed {outcome.seed} — {_verdict(outcome)}",
        pad=16,
    )
    axes[-1].set_xlabel("simulated time (s)")
    axes[-1].set_xlim(0.0, max(outcome.sim_time_s, 1e-3))
    fig.savefig(path)
    plt.close(fig)
    return events


def _verdict(o: Outcome) -> str:
    return f"collision with {o.collision_with}" if o.collision else "stopped" if o.stopped else "no collision"


def _speed(ax, built, log: RunLog) -> None:
    ax.plot(log.t, log.speed, label="rover (truth)")
    if "ekf_ego_state" in log.series:
        te, xe = log.series["ekf_ego_state"]
        ax.plot(te, np.hypot(xe[3], xe[4]), "--", label="rover (EKF)")
    cruise = built.scenario.ego.cruise_speed_mps
    target = {Mode.CRUISE: cruise, Mode.SLOW: cruise * built.scenario.controller.slow_speed_fraction, Mode.STOP: 0.0}
    ax.step(
        log.ts, [target[Mode(int(m))] for m in log.status.mode], where="post", color="0.5", label="mode's speed target"
    )
    ax.set_ylabel("speed (m/s)")
    ax.legend(loc="upper right")


def _gaps(ax, built, log: RunLog) -> None:
    names = list(built.monitor.other_names)
    for agent in built.agents:
        if agent.name in names:
            ax.plot(log.tg, log.gaps[names.index(agent.name)], label=agent.name)
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set_ylabel("gap (m)")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="upper right")
    else:
        ax.text(0.5, 0.5, "no agents", ha="center", va="center", transform=ax.transAxes, color="0.4")


def _mode_and_brake(ax, built, log: RunLog) -> None:
    ax.step(log.ts, log.status.mode, where="post", color="C3", label="mode")
    ax.set_yticks([int(m) for m in Mode], [m.name.lower() for m in Mode])
    ax.set_ylabel("controller mode")
    acc = ax.twinx()
    acc.plot(log.ts, log.cmd[0], color="C0", lw=1.0, label="commanded acceleration")
    acc.set_ylabel("command (m/s²)")
    acc.grid(False)
    lines = ax.get_lines() + acc.get_lines()
    ax.legend(lines, [line.get_label() for line in lines], loc="upper right")


def _time_to_conflict(ax, built, log: RunLog) -> None:
    ego = built.ego
    s_front = np.array([ego.path.project(p)[0] for p in log.x[:2].T]) + ego.half_length
    for a in built.scenario.occlusion_approaches:
        s_conflict = ego.path.project(a.lane[0])[0]
        ahead = s_conflict - s_front
        # Standing short of it: never (drawn at the cap); past it: no longer defined.
        ttc = np.where(log.speed > STANDSTILL_SPEED, ahead / np.maximum(log.speed, 1e-9), math.inf)
        ax.plot(log.t, np.where(ahead > 0, np.minimum(ttc, TTC_CAP_S), np.nan), label=a.name or "approach")
    ax.set_ylim(0.0, TTC_CAP_S * 1.05)
    ax.set_ylabel("time to conflict (s)")
    if built.scenario.occlusion_approaches:
        ax.legend(loc="upper right")


def _v2i_age(ax, built, log: RunLog) -> None:
    t, stats = log.series["v2i_stats"]
    age = V2iStats(stats).data_age_s
    ax.plot(t, np.where(np.isfinite(age) & (age >= 0), age, np.nan), color="C2")
    ax.axhline(built.scenario.controller.v2i_lost_s, color="C2", ls=":", lw=1.0, label="lost after")
    ax.set_ylabel("V2I data age (s)")
    ax.legend(loc="upper right")


def _localization_error(ax, built, log: RunLog) -> None:
    from lbdrake.estimation.accuracy import errors

    t, _, _, e = errors(log.series)
    ax.plot(t, 100.0 * np.hypot(e[:, 0], e[:, 1]), color="C4", label="horizontal")
    ax.set_ylabel("EKF error (cm)")
    ax.legend(loc="upper right")


def _mark(fig, axes, events: list[tuple[float, str]]) -> None:
    """Numbered dashed lines on every panel; the numbers explained under the figure (labels
    written at the lines would overlap: events come within tenths of a second)."""
    for k, (t, _) in enumerate(events, 1):
        for ax in axes:
            ax.axvline(t, color="C7", lw=0.8, ls="--")
        axes[0].annotate(
            str(k),
            (t, 1.0),
            xycoords=("data", "axes fraction"),
            xytext=(0, 2 + 8 * (k % 2)),
            textcoords="offset points",
            fontsize=7,
            ha="center",
            va="bottom",
            color="0.3",
        )
    lines = [f"{k}  {t:5.2f} s  {label}" for k, (t, label) in enumerate(events, 1)]
    half = (len(lines) + 1) // 2
    for column, chunk in enumerate((lines[:half], lines[half:])):
        axes[-1].annotate(
            "\n".join(chunk),
            (0.5 * column, 0.0),
            xycoords="axes fraction",
            xytext=(0, -32),
            textcoords="offset points",
            va="top",
            ha="left",
            fontsize=8,
            family="monospace",
        )
