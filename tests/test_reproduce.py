"""bench/reproduce.py's results: Fig. 3 keeps unfinished runs apart, and a results file alone redraws it."""

from __future__ import annotations

import json

import numpy as np
import pytest
from e2e_helpers import load_script

from goid_curriculum.runs import plots


@pytest.fixture(scope="module")
def reproduce():
    return load_script("bench/reproduce.py", "reproduce")


class TableArgs:
    """The bench's arguments that table_markdown reads."""
    env, iterations, updates_per_iteration, samples_per_update = "point_mass_multipath", 10, 5, 0
    coverage_every, coverage_rollouts, jobs = 5, 3, 1


def row(method: str, seed: int, done: int, coverage: list[float] | None) -> dict:
    curve = None if coverage is None else {"iterations": [5.0 * i for i in range(len(coverage))],
                                           "samples": [5e5 * i for i in range(len(coverage))],
                                           "coverage": coverage}
    return {"name": f"pm_{method}_training_s{seed}", "method": method, "labeling": "training", "seed": seed,
            "iterations_done": done, "iterations_asked": 10, **({"curve": curve} if curve else {})}


def test_unfinished_runs_get_their_own_entry_and_rows_without_a_curve_are_left_out(reproduce):
    rows = [row("perturbation", 0, 10, [0.1, 0.3, 0.5]), row("perturbation", 1, 10, [0.1, 0.2, 0.4]),
            row("perturbation", 2, 5, [0.1, 0.2]), row("goalgan", 0, 10, None)]
    series = reproduce.figure_series(rows)
    assert sorted(series) == ["perturbation (labeling training)", "perturbation (labeling training), unfinished"]
    complete = series["perturbation (labeling training)"]
    assert [s.coverage.tolist() for s in complete] == [[0.1, 0.3, 0.5], [0.1, 0.2, 0.4]]
    assert series["perturbation (labeling training), unfinished"][0].iterations.tolist() == [0.0, 5.0]


def test_a_results_file_alone_redraws_its_runs(reproduce, tmp_path, monkeypatch):
    # Rows written by one results file, read back by --include with no bags at all.
    path = tmp_path / "old.json"
    path.write_text(json.dumps({"rows": [row("goalgan", 0, 10, [0.2, 0.6, 0.7]),
                                         row("goalgan", 1, 5, [0.2, 0.5])]}))
    rows = reproduce.included_rows([path], present=[])
    series = reproduce.figure_series(rows)
    assert [s.coverage.tolist() for s in series["goalgan (labeling training)"]] == [[0.2, 0.6, 0.7]]

    drawn = {}
    monkeypatch.setattr(plots, "_save", lambda fig, p: drawn.setdefault("fig", fig))
    plots.coverage_figure(series, tmp_path / "fig3.png")
    lines = {line.get_label(): line for line in drawn["fig"].axes[0].get_lines()}
    finished = lines["goalgan (labeling training) (n=1)"]
    unfinished = lines["goalgan (labeling training), unfinished (n=1)"]
    assert unfinished.get_linestyle() == "--" and finished.get_linestyle() == "-"
    assert np.allclose(unfinished.get_color(), finished.get_color())  # one colour per method


def test_a_run_recorded_complete_in_an_included_file_is_not_run_again(reproduce, tmp_path, capsys):
    # The machine that ran goalgan s0 is gone with its bag; its row stays and the cell is skipped.
    path = tmp_path / "old.json"
    path.write_text(json.dumps({"rows": [row("goalgan", 0, 10, [0.2, 0.6, 0.7]), row("goalgan", 1, 5, [0.2])]}))
    assert reproduce.recorded_complete([path], iterations=10) == {"pm_goalgan_training_s0": "old.json"}

    class GridArgs:
        iterations, jobs, resume, include, root = 10, 1, True, [path], tmp_path / "runs"
    cells = [reproduce.Cell("pm", "goalgan", "training", 0, 150, tmp_path / "runs" / "pm_goalgan_training_s0")]
    reproduce.run_grid(cells, GridArgs)
    assert "skip pm_goalgan_training_s0: recorded complete in old.json" in capsys.readouterr().out
    assert not cells[0].run_dir.exists()


def test_the_pause_clock_counts_only_stops_of_the_poll_loop(reproduce):
    now = [100.0]
    clock = reproduce.PauseClock(reproduce.PAUSE_GAP_S, poll=reproduce.POLL_S, clock=lambda: now[0])

    def tick(at: float) -> float:
        now[0] = at
        return clock.tick()

    assert tick(102.1) == 0.0  # an ordinary poll
    assert tick(104.5) == 0.0  # a slow one, still running
    assert tick(404.5) == pytest.approx(300.0 - reproduce.POLL_S)  # stopped for about 5 minutes
    assert tick(406.5) == 0.0


def test_steal_is_read_from_proc_stat_and_named_in_the_table(reproduce):
    from goid_curriculum.common.cores import cpu_idle_times, cpu_times, steal_share, tick_share

    # Two /proc/stat first lines 10 s apart on 2 vCPUs (100 ticks/s), as read on a shared host.
    before = cpu_times("cpu  483163 729 26315 53210 124 0 58 30106 0 0\ncpu0 1 2 3 4 5 6 7 8 0 0\n")
    after = cpu_times("cpu  484386 729 26405 53320 124 0 58 30713 0 0\n")
    assert before == (593705, 30106)
    assert steal_share(before, after) == pytest.approx(607 / 2030)
    assert cpu_times("intr 1 2 3") is None and steal_share(None, after) is None
    real = cpu_times()  # this machine's, where there is a /proc/stat
    assert real is None or 0 <= real[1] <= real[0]
    # bench/idle_share.py's reading of the same lines: idle + iowait ticks, 110 + 0 of 2030.
    idle_before = cpu_idle_times("cpu  483163 729 26315 53210 124 0 58 30106 0 0\n")
    idle_after = cpu_idle_times("cpu  484386 729 26405 53320 124 0 58 30713 0 0\n")
    assert idle_before == (593705, 53334) and tick_share(idle_before, idle_after) == pytest.approx(110 / 2030)
    assert cpu_idle_times("") is None

    sessions = [{"wall_s": 3000.0, "cpu_steal": 0.30}, {"wall_s": 1000.0, "cpu_steal": 0.10},
                {"wall_s": 500.0}]  # a session recorded before steal was
    assert reproduce.session_steal(sessions) == pytest.approx(0.25)
    assert reproduce.session_steal([{"wall_s": 500.0}]) is None

    stolen = {**row("goalgan", 0, 10, [0.2]), "coverage": 0.2, "coverage_iteration": 10, "wall_s": 60.0,
              "s_per_iteration": 6.0, "cpu_steal": 0.25}
    quiet = {**stolen, "name": "pm_goalgan_training_s1", "seed": 1, "cpu_steal": 0.01}
    table = reproduce.table_markdown({"rows": [stolen, quiet], "figure": None}, TableArgs)
    assert "pm_goalgan_training_s0: the host took 25% of the machine's CPU time" in table
    assert "pm_goalgan_training_s1: the host" not in table


def test_a_run_stopped_before_its_first_coverage_says_so(reproduce):
    done = {**row("goalgan", 0, 10, [0.2]), "coverage": 0.2, "coverage_iteration": 10, "wall_s": 60.0,
            "s_per_iteration": 6.0}
    fresh = {**row("goalgan", 1, 0, None), "coverage": float("nan"), "coverage_iteration": 0, "wall_s": 5.0,
             "s_per_iteration": float("nan")}
    table = reproduce.table_markdown({"rows": [done, fresh], "figure": None}, TableArgs)
    assert "s0: 0.200@10, s1: no coverage yet (stopped at 0/10)" in table
    assert "nan@" not in table


@pytest.mark.parametrize("generator, store", [("perturbation", "GOID buffer"),
                                              ("trajectory", "last iteration's visited states"),
                                              ("goalgan", "GOID goals the GAN trains on")])
def test_the_curriculum_figure_names_what_each_generator_draws_from(tmp_path, monkeypatch, generator, store):
    drawn = {}
    monkeypatch.setattr(plots, "_save", lambda fig, p: drawn.setdefault("fig", fig))
    stats = {i: {"labels/easy": 200.0, "labels/goid": 50.0, "goid_buffer/size": 2000.0, "easy_buffer/size": 10.0 * i}
             for i in range(1, 4)}
    plots.curriculum_figure(stats, tmp_path / "curriculum.png", generator=generator)
    names = [line.get_label() for line in drawn["fig"].axes[1].get_lines()]
    assert names == [store, "easy buffer"]


def test_each_cell_gets_the_threads_asked_for_or_its_share_of_the_cores(reproduce, tmp_path):
    cell = reproduce.Cell("pm", "perturbation", "training", 0, 120, tmp_path / "pm_perturbation_training_s0")

    class CellArgs(TableArgs):
        value_baseline, preset, param, num_envs, threads = "", "", [], 0, 0

    def threads_of(command):
        return command[command.index("--threads") + 1] if "--threads" in command else None

    CellArgs.jobs, CellArgs.threads = 1, 0
    assert threads_of(reproduce.train_command(cell, CellArgs, "new")) is None  # goid train's own default
    CellArgs.jobs, CellArgs.threads = 1, 1  # two invocations side by side, one core each
    assert threads_of(reproduce.train_command(cell, CellArgs, "new")) == "1"
    assert threads_of(reproduce.train_command(cell, CellArgs, "partial")) == "1"
    CellArgs.jobs, CellArgs.threads = 2, 0
    assert threads_of(reproduce.train_command(cell, CellArgs, "new")) == str(
        max(1, reproduce.available_cores() // 2))


def test_runs_with_other_settings_get_their_own_row_and_legend_entry(reproduce):
    assert reproduce.run_settings({"preset": "paper", "value_baseline": "mlp", "num_envs": 0, "params": []}) == ""
    assert reproduce.run_settings({"preset": "anchor", "value_baseline": "linear", "num_envs": 0,
                                   "params": []}) == "preset anchor"  # linear is the anchor preset's own
    assert reproduce.run_settings({"preset": "paper", "value_baseline": "linear", "num_envs": 100,
                                   "params": ["curriculum.noise_variance=0.25"]}) == \
        "value_baseline linear, num_envs 100, curriculum.noise_variance=0.25"
    # Today's rows beside a rerun at the anchor's noise: two rows, two bands, never one mean over both.
    noise = [{**row("perturbation", seed, 10, [0.1, 0.5, 0.7]), "settings": "curriculum.noise_variance=0.25",
              "name": f"pm_perturbation_training_s{seed}_noise"} for seed in (0, 1)]
    rows = [row("perturbation", 0, 10, [0.1, 0.3, 0.5]), row("perturbation", 1, 10, [0.1, 0.2, 0.4]), *noise]
    for r in rows:
        r["coverage"], r["coverage_iteration"] = r["curve"]["coverage"][-1], 10
        r.update(wall_s=60.0, s_per_iteration=6.0)
    table = reproduce.table_markdown({"rows": rows, "figure": None}, TableArgs)
    assert "| perturbation | training | 0.450 ± 0.071 |" in table
    assert "| perturbation (curriculum.noise_variance=0.25) | training | 0.700 ± 0.000 |" in table
    series = reproduce.figure_series(rows)
    assert sorted(series) == ["perturbation (labeling training)",
                              "perturbation, curriculum.noise_variance=0.25 (labeling training)"]


def test_a_complete_run_at_other_settings_neither_skips_a_cell_nor_hides_its_row(reproduce, tmp_path):
    path = tmp_path / "today.json"
    path.write_text(json.dumps({"rows": [row("perturbation", 0, 10, [0.1, 0.3, 0.5])]}))
    assert reproduce.recorded_complete([path], iterations=10) == {"pm_perturbation_training_s0": "today.json"}
    assert reproduce.recorded_complete([path], 10, "curriculum.noise_variance=0.25") == {}

    class NoiseArgs:
        preset, value_baseline, num_envs, param = "", "", 0, ["curriculum.noise_variance=0.25"]
    assert reproduce.invocation_settings(NoiseArgs) == "curriculum.noise_variance=0.25"
    rerun = {**row("perturbation", 0, 10, [0.1, 0.5, 0.7]), "settings": "curriculum.noise_variance=0.25"}
    assert [r.get("settings", "") for r in reproduce.included_rows([path], [rerun])] == [""]
    assert reproduce.included_rows([path], [row("perturbation", 0, 10, [0.1])]) == []
