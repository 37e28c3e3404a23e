"""`grasp_cell bench`'s physics-per-grasp procedure (grasp_sim_node.sim_bench: 30 scripted grasps at object centres of
the default seed-0 scene) timed in CPU time (process time) as well as wall time, so a checkout can be compared
with another on a shared machine. Prints one JSON line. Run with the checkout to measure on PYTHONPATH.
"""

import json
import math
import statistics
import time

from grasp_sim_node.cell import CellConfig, GraspCell

cell = GraspCell(CellConfig(seed=0))
cpu_ms, wall_ms, successes = [], [], 0
for i in range(30):
    obj = cell.objects[i % len(cell.objects)]
    (x, y, z), _ = cell.object_pose(obj)
    cpu, wall = time.process_time(), time.perf_counter()
    successes += cell.grasp(x, y, z + obj.scale[2] / 2, math.pi / 4 * (i % 4)).success
    cpu_ms.append(1e3 * (time.process_time() - cpu))
    wall_ms.append(1e3 * (time.perf_counter() - wall))
cell.close()
print(json.dumps({"physics_cpu_ms_per_grasp": round(statistics.median(cpu_ms), 2),
                  "physics_wall_ms_per_grasp": round(statistics.median(wall_ms), 2), "grasp_success": successes / 30}))
