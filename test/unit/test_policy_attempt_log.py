"""attempts.csv / metrics.csv tables and the Q-map picture."""

import csv
import math

import numpy as np

from policy_node.attempt_log import ATTEMPT_FIELDS, AttemptLog, SuccessTracker, metrics_rows, write_metrics_csv
from policy_node.visual import q_map_picture


def test_attempt_log_appends_and_resume_cuts_back(tmp_path):
    path = tmp_path / "attempts.csv"
    log = AttemptLog(path)
    for k in range(1, 6):
        log.write({"action": k, "attempt": k, "primitive": "grasp", "executed": True, "success": k % 2 == 1,
                   "target_shape": "", "target_hit": False, "x": 0.123456789})
    log.close()
    with open(path, "a") as handle:
        handle.write("6,6,gra")  # a torn row from a crash
    resumed = AttemptLog(path, keep_actions=3)
    assert [r["action"] for r in resumed.rows_kept] == ["1", "2", "3"]
    resumed.write({"action": 4, "attempt": 4, "primitive": "push", "executed": True, "success": False})
    resumed.close()
    with open(path, newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert tuple(rows[0]) == ATTEMPT_FIELDS
    assert [r["action"] for r in rows] == ["1", "2", "3", "4"] and rows[0]["success"] == "1"
    assert rows[0]["x"] == "0.123457"
    fresh = AttemptLog(path)  # not resuming: a new table
    fresh.close()
    assert path.read_text().count("\n") == 1


def test_success_tracker_windows_and_rebuild():
    tracker = SuccessTracker([1, 0, 1, 1])
    assert tracker.rate() == 0.75 and tracker.rate(50) == 0.75 and tracker.rate(2) == 1.0
    for _ in range(300):
        tracker.add(False)
    assert tracker.rate(200) == 0.0 and len(tracker) == 304
    assert math.isnan(SuccessTracker().rate(50))
    rows = [{"primitive": "grasp", "executed": "1", "success": "1", "target_shape": "", "target_hit": "0"},
            {"primitive": "push", "executed": "1", "success": "1", "target_shape": "", "target_hit": "0"},
            {"primitive": "grasp", "executed": "0", "success": "0", "target_shape": "", "target_hit": "0"},
            {"primitive": "grasp", "executed": "1", "success": "1", "target_shape": "cube", "target_hit": "0"}]
    assert SuccessTracker.from_rows(rows).outcomes == [1, 0]  # targeted rows count target hits


def test_metrics_csv_has_the_targeted_shape_papers_format(tmp_path):
    rows = metrics_rows("DQN-tail", [1, 0, 1, 1, 0, 0, 1], block=3)
    assert rows == [{"algo": "DQN-tail", "ts": 3, "#episodes": 3, "success": 0.6667},
                    {"algo": "DQN-tail", "ts": 6, "#episodes": 3, "success": 0.3333}]
    path = tmp_path / "metrics.csv"
    write_metrics_csv(path, "DQN", [1, 1], 1)
    assert path.read_text().splitlines() == ["algo,ts,#episodes,success", "DQN,1,1,1.0", "DQN,2,1,1.0"]


def test_q_map_picture():
    q = np.zeros((32, 40), np.float32)
    q[10, 20] = 1.0
    picture = q_map_picture(q, 10, 20, 0.0, arrow_cells=8)
    assert picture.shape == (32, 40, 3) and picture.dtype == np.uint8
    assert tuple(picture[10, 26]) == (255, 255, 255)  # the arrow points along +col for yaw 0
    assert picture[0, 0, 2] > picture[0, 0, 0]  # the minimum is blue (RGB)
    assert q_map_picture(np.full((8, 8), np.nan), 0, 0, 1.0).shape == (8, 8, 3)
