"""bench/reachability.py: the racing line reaches every corridor cell in time, and the k-table follows from it."""

import numpy as np
from e2e_helpers import load_script

reachability = load_script("bench/reachability.py", "reachability_bench")


def test_racing_line_reaches_every_corridor_cell_within_500_steps():
    # The goal of each cell farthest along the corridor's centre line would be the slowest; take every cell's
    # outer corner of its 0.5 m grid points, the far corner (4.75, 4.75) included.
    corridor = reachability.CORRIDOR
    goals = np.array([centre + np.sign(np.where(centre == 0, 1.0, centre)) * 0.75 for centre in corridor])
    reached = reachability.racing_line_times(500, goals)
    assert np.all(reached <= 500), dict(zip(map(tuple, goals), reached))
    # Farther along the corridor takes longer (the first cells within 100 steps, the last after 300).
    assert reached[0] < 60 and reached[-1] > 300 and np.all(np.diff(reached[[0, 4, 8, 12, 16]]) > 0)


def test_slowdown_table_counts_goals_a_slower_policy_still_reaches():
    reached = np.array([100, 200, 300, 390, 401])
    table = reachability.slowdown_table(reached, 400)
    assert table[1.0] == 0.8 and table[1.05] == 0.6 and table[2.0] == 0.4


def test_speed_ratio_per_cell_is_the_median_over_reached_goals():
    goals = np.array([[0.25, 0.25], [-0.25, 0.25], [2.0, 0.5], [4.5, 4.5]])
    racing = np.array([10, 20, 40, 380])
    policy = np.array([15, 30, 60, 401])
    rows = {row["cell"]: row for row in reachability.speed_ratio_per_cell(policy, racing, goals, 400)}
    assert rows[0]["k"] == 1.5 and rows[0]["reached"] == 1.0 and rows[0]["goals"] == 2 and rows[1]["k"] == 1.5
    assert rows[16]["reached"] == 0.0 and np.isnan(rows[16]["k"]) and set(rows) == {0, 1, 16}
