"""What the viewer costs the cell, for `grasp_cell bench --viewer-cost`: the same short training run (fresh cell,
default parameters, the same seed) without and with `grasp_cell view` beside it, alternated in pairs (plain then
viewed, viewed then plain, ...) so that a machine's load drifting during the bench moves both sides alike.

A viewed cell does more than the plain one: the viewer's own process decodes and logs every image, and while it
listens the heightmap node computes /camera/points and the policy publishes its Q maps. Each rate is timed from
attempts.csv after the warm-up as the cell section times it (start-up left out); each side's rate pools its legs
(grasps over wall seconds, summed), and the ratio viewed / plain is the cost's figure, the plain cell its
reference from the same run.
"""

from __future__ import annotations

import os

from .cell_speed import timed_cell_run


def leg_order(pairs: int) -> list[bool]:
    """Whether each leg runs with the viewer: plain-viewed, then viewed-plain, and so on (ABBA)."""
    order = []
    for pair in range(pairs):
        order += [False, True] if pair % 2 == 0 else [True, False]
    return order


def _rates(legs: list[dict]) -> dict:
    timed = [leg for leg in legs if not leg.get("error")]
    wall = sum(leg["wall_s"] for leg in timed)
    if not timed or wall <= 0:
        return {"grasp_attempts_per_s": None, "actions_per_s": None, "legs_timed": len(timed)}
    return {"grasp_attempts_per_s": round(sum(leg["grasps"] for leg in timed) / wall, 3),
            "actions_per_s": round(sum(leg["actions"] for leg in timed) / wall, 3), "legs_timed": len(timed)}


def _ratio(viewed: float | None, plain: float | None) -> float | None:
    return round(viewed / plain, 3) if viewed is not None and plain else None


def cost_report(legs: list[dict]) -> dict:
    """The two sides' pooled rates and their ratios from the legs ({viewer, wall_s, grasps, actions} or {viewer,
    error}), with each pair's own ratio beside (the spread one bench run shows)."""
    plain = _rates([leg for leg in legs if not leg["viewer"]])
    viewed = _rates([leg for leg in legs if leg["viewer"]])
    pairs = []
    for first, second in zip(legs[0::2], legs[1::2]):
        with_viewer, without = (first, second) if first["viewer"] else (second, first)
        one, other = _rates([with_viewer]), _rates([without])
        pairs.append({key: _ratio(one[key], other[key]) for key in ("grasp_attempts_per_s", "actions_per_s")})
    attempts_ratio = _ratio(viewed["grasp_attempts_per_s"], plain["grasp_attempts_per_s"])
    return {
        "plain": plain, "viewed": viewed,
        "viewed_over_plain_grasp_attempts_per_s": {
            "value": attempts_ratio, "reference": 1.0,
            "reference_note": "1.0 = the viewer costs nothing; the plain cell of the same run, alternated, is the "
                              "reference of the viewed one"},
        "viewed_over_plain_actions_per_s": _ratio(viewed["actions_per_s"], plain["actions_per_s"]),
        "pair_ratios": pairs,
        "errors": [leg["error"] for leg in legs if leg.get("error")],
    }


def bench_figures(attempts: int = 20, pairs: int = 2, warmup: int = 5, seed: int = 0) -> dict:
    legs = []
    for viewer in leg_order(pairs):
        load = round(os.getloadavg()[0], 2)
        span, summary, actions_run = timed_cell_run(attempts, warmup, seed, view=viewer)
        leg = {"viewer": viewer, "load_average_1min_before": load}
        if viewer and not summary.get("view"):  # start_viewer said why (the view extra missing, say)
            leg["error"] = "viewed leg: the viewer did not start, so the cell ran without it"
        elif span is None:
            leg["error"] = (f"{'viewed' if viewer else 'plain'} leg: {actions_run} actions, too few to time "
                            f"({summary.get('error')})")
        else:
            leg.update(wall_s=round(span["wall_s"], 2), grasps=span["grasps"], actions=span["actions"])
        if viewer:
            leg["viewer_exit_code"] = (summary.get("view") or {}).get("exit_code")
        legs.append(leg)
    return {"attempts_per_leg": attempts, "warmup_actions": warmup, "seed": seed, "legs": legs, **cost_report(legs)}
