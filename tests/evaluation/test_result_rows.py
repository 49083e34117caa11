"""Result files that cannot lie: every row of a sweep's results.csv is checked when it is read back
(cells parse as their types, trial index, seed and sampled values are the plan's), a bad row is
reported with its line number, runs again on --resume and is never counted by the report, and
the report leaves results.csv as it was. The same for a JSON folder's trial files."""

import json
import shutil

import pytest
from test_trials import _fake_run_trial, _trial

from conftest import SCENARIOS
from lbdrake.evaluation import trials
from lbdrake.evaluation.report import write_report
from lbdrake.evaluation.sweep import SweepPlan, checked_results, parse_vary, sweep
from lbdrake.evaluation.trials import Done, InProcess, JsonFolder, run_into_folder

FILE = str(SCENARIOS / "blind_corner.yaml")
# Cheap real trials (about 0.4 s each): the oracle reference, ground-truth localization, 0.3 s.
SHORT = ("perception_source: oracle", "localization: ground_truth", "simulation.duration_s: 0.3")
VARY = ["friction_mu=uniform(0.5, 0.85)", "policy=choice(onboard, connected)"]
N = 4


def _plan():
    return SweepPlan(FILE, "condition_3", SHORT, parse_vary(VARY), N, 0)


@pytest.fixture(scope="module")
def whole(tmp_path_factory):
    """An uninterrupted sweep's folder (line 1 the header, trial i on line i + 2)."""
    out = tmp_path_factory.mktemp("whole")
    sweep(_plan(), out, executor=InProcess(), progress=False, log=lambda m: None)
    return out


def _copy(whole, tmp_path):
    out = tmp_path / "sweep"
    shutil.copytree(whole, out)
    return out


def _edit_cell(column, old, new):
    """Replaces cell ``column`` of trial 1 (line 3), checking it held ``old`` (None: any)."""

    def edit(lines):
        cols = lines[0].split(",")
        cells = lines[2].split(",")
        k = cols.index(column)
        assert old is None or cells[k] == old
        cells[k] = new(cells[k])
        lines[2] = ",".join(cells)

    return edit


def _cut_last_row(lines):
    lines[-1] = lines[-1][: len(lines[-1]) // 2]  # torn, then closed by a line end


# (how results.csv is damaged, the line of the bad row, its trial, what the report says of it)
DAMAGE = {
    "garbled last row, newline-terminated": (_cut_last_row, N + 1, None, "cells"),
    "garbled trial index": (_edit_cell("trial", "1", lambda c: "1x"), 3, None, "trial '1x' is not a trial"),
    "garbled number": (_edit_cell("min_gap_m", None, lambda c: c.replace(".", "o", 1)), 3, "1", "field 'min_gap_m'"),
    "garbled flag": (_edit_cell("collision", "false", lambda c: "fals"), 3, "1", "field 'collision'"),
    "wrong seed for its index": (
        _edit_cell("seed", "1", lambda c: "7"),
        3,
        "1",
        "field 'seed' is '7', trial 1's is '1'",
    ),
    "sampled value not the plan's": (
        _edit_cell("vary:friction_mu", None, lambda c: c[:-1] + str((int(c[-1]) + 1) % 10)),
        3,
        "1",
        "field 'vary:friction_mu'",
    ),
    "empty flag of an ok trial": (_edit_cell("stopped", None, lambda c: ""), 3, "1", "field 'stopped' is empty"),
    "status without its error": (_edit_cell("status", "ok", lambda c: "error"), 3, "1", "with no error"),
}


def _damage(folder, edit):
    path = folder / "results.csv"
    lines = path.read_text().splitlines()
    edit(lines)
    path.write_text("\n".join(lines) + "\n")


def _ran(monkeypatch):
    """The keys of the trials run from here on (each still runs for real)."""
    calls, real = [], trials.run_trial

    def spy(trial):
        calls.append(trial.key)
        return real(trial)

    monkeypatch.setattr(trials, "run_trial", spy)
    return calls


@pytest.mark.parametrize("case", DAMAGE)
def test_a_bad_row_is_found_with_its_line_and_runs_again_on_resume(whole, tmp_path, monkeypatch, case):
    edit, line, trial, reason = DAMAGE[case]
    out = _copy(whole, tmp_path)
    _damage(out, edit)
    rows, bad, _ = checked_results(out)
    assert [str(b) for b in bad] == [f"{out / 'results.csv'} line {line}: {b.reason}" for b in bad]
    assert len(bad) == 1 and reason in bad[0].reason and bad[0].trial == trial
    bad_trial = line - 2
    assert [r["trial"] for r in rows] == [str(i) for i in range(N) if i != bad_trial]
    calls, log = _ran(monkeypatch), []
    sweep(_plan(), out, resume=True, executor=InProcess(), progress=False, log=log.append)
    assert calls == [str(bad_trial)]
    # Reported with its line; with its trial too, when the row still names one.
    said = [m for m in log if f"results.csv line {line}: " in m]
    assert len(said) == 1 and said[0].endswith(f"trial {bad_trial} runs again" if trial else "not counted")
    # The bad row is gone: the file is the uninterrupted sweep's, byte for byte.
    assert (out / "results.csv").read_bytes() == (whole / "results.csv").read_bytes()


def test_a_second_row_for_a_counted_trial_is_reported_and_dropped(whole, tmp_path, monkeypatch):
    out = _copy(whole, tmp_path)
    lines = (out / "results.csv").read_text().splitlines()
    (out / "results.csv").write_text("\n".join(lines + [lines[2]]) + "\n")
    _, bad, _ = checked_results(out)
    assert [str(b).split(": ", 1)[1] for b in bad] == ["trial 1 again (it counts on line 3)"]
    assert str(bad[0]).startswith(f"{out / 'results.csv'} line {N + 2}: ")
    calls = _ran(monkeypatch)
    sweep(_plan(), out, resume=True, executor=InProcess(), progress=False, log=lambda m: None)
    assert calls == []
    assert (out / "results.csv").read_bytes() == (whole / "results.csv").read_bytes()


def _report(folder):
    log = []
    write_report(folder, log=log.append)
    summary = json.loads((folder / "summary.json").read_text())
    return summary, log


@pytest.mark.parametrize("case", [*DAMAGE, "torn last line"])
def test_the_report_never_counts_a_bad_row_and_leaves_results_csv_as_it_is(whole, tmp_path, case):
    out = _copy(whole, tmp_path)
    if case == "torn last line":  # a killed sweep: no line end after the last row
        data = (out / "results.csv").read_bytes()
        (out / "results.csv").write_bytes(data[:-20])
        line, bad_trial = N + 1, N - 1
    else:
        _damage(out, DAMAGE[case][0])
        line = DAMAGE[case][1]
        bad_trial = line - 2
    before = (out / "results.csv").read_bytes()
    summary, log = _report(out)
    assert (out / "results.csv").read_bytes() == before
    # Counted: the other trials, under their own policies (none as "-").
    _, good = trials.read_rows(whole / "results.csv")
    expected = {}
    for r in good:
        if r["trial"] != str(bad_trial):
            expected[r["vary:policy"]] = expected.get(r["vary:policy"], 0) + 1
    assert {s["policy"]: s["trials"] for s in summary["summary"]} == expected
    assert len(summary["not_counted"]) == 1 and f"results.csv line {line}: " in summary["not_counted"][0]
    assert len(log) == 1 and f"results.csv line {line}: " in log[0] and log[0].endswith("not counted")
    assert f"results.csv line {line}: " in (out / "report.html").read_text()


def test_the_report_of_a_whole_sweep_counts_every_row(whole, tmp_path):
    out = _copy(whole, tmp_path)
    summary, log = _report(out)
    assert sum(s["trials"] for s in summary["summary"]) == N and summary["not_counted"] == [] and log == []
    assert (out / "results.csv").read_bytes() == (whole / "results.csv").read_bytes()


# ---------------------------------------------------------------------------------------------
# The JSON folder


@pytest.mark.parametrize(
    "content, reason",
    [
        ('{"key": "part/t1", "status": "o', "not a JSON record (JSONDecodeError"),  # truncated
        (b'{"key": "part/t1", "status": "ok", "collision": \xff}', "not a JSON record"),  # not UTF-8
        ('{"key": "part/t9", "status": "ok"}', "field 'key' is 'part/t9', the trial's is 'part/t1'"),
        ('{"key": "part/t1", "status": "okay"}', "status 'okay' is neither"),
        ('{"key": "part/t1", "status": "ok", "collision": "fals"}', "field 'collision': 'fals' is not a bool"),
        ('{"key": "part/t1", "status": "ok", "min_gap_m": NaN}', "field 'min_gap_m': nan is not a float"),
        ("[1, 2]\n", "a JSON list, not a record"),
    ],
)
def test_a_bad_json_trial_file_is_reported_and_runs_again(tmp_path, monkeypatch, content, reason):
    ts = [_trial(f"part/t{i}") for i in range(3)]
    store = JsonFolder(tmp_path)
    for t in ts:
        store.put(Done(t, dict(t.header, status="ok", collision=False, min_gap_m=1.0)))
    bad_path = store.path(ts[1])
    (bad_path.write_bytes if isinstance(content, bytes) else bad_path.write_text)(content)
    records, bad = store.check(ts)
    assert sorted(records) == ["part/t0", "part/t2"]
    assert len(bad) == 1 and bad[0].trial == "part/t1" and str(bad[0]).startswith(f"{bad_path}: ")
    assert reason in bad[0].reason
    calls, log = [], []
    monkeypatch.setattr(trials, "run_trial", _fake_run_trial(calls))
    got = run_into_folder(ts, tmp_path, InProcess(), log.append, lambda done: done.trial.key)
    assert calls == ["part/t1"] and [r["key"] for r in got] == [t.key for t in ts]
    assert log[0] == f"{bad[0]}: runs again" and "2 already on disk, 1 to run" in log[1]
    assert store.check(ts) == ({t.key: json.loads(store.path(t).read_text()) for t in ts}, [])
