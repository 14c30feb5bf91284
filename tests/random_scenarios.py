"""Random scenarios for the closed loop's general case: a worker walking a few legs of random
length, speed and bearing with stops, a tower (sometimes) and boxes off his way, one to five
UAVs started round him at random yaws, random standoff, camera pitch, comms and odometry
noise, and now and then a fault. Each is a scenario file as a user writes one; a given index
always gives the same scenario, so a test over indices 0..n is a fixed, reviewable corpus
that nobody chose. `crowded_scenario` is the other kind: four to six UAVs within 3 m of each
other, the worker 8-35 m off (beyond the camera's range as often as not, now and then behind a
wall), walking fast: every UAV searches and approaches at once."""

from __future__ import annotations

import itertools
import math
import random
from typing import Any

import yaml

WORLD_HALF_M = 12.0
"""Boxes and UAV starts lie within this of the worker's start (m)."""

# The safety bounds a run of these scenarios keeps (the paper's claims), for the suite's tests
# (tests/test_random_scenarios.py) and the fuzz script (tests/fuzz_closed_loop.py) alike.
MIN_SEPARATION_M = 1.0
"""UAVs at least this far apart."""
MIN_CLEARANCE_M = 0.5
"""UAVs at least this clear of the tower, walkways and boxes."""
MIN_WORKER_DISTANCE_M = 2.0
"""UAVs at least this far from the worker."""
MAX_RMSE_M = 0.35
"""The fused estimate's RMSE at most (random scenarios: a crowded search starts too far off,
where the depth noise alone is metres)."""


def random_scenario(index: int, *, max_duration_s: float = 25.0) -> dict[str, Any]:
    """The scenario (a dict of the scenario file's keys) of one index."""
    r = random.Random(10_000 + index)
    sc: dict[str, Any] = {"name": f"random_{index:03d}", "seed": r.randrange(1000)}
    tower = r.random() < 0.5
    tx, ty = r.uniform(6.0, 14.0) * r.choice((-1, 1)), r.uniform(-6.0, 6.0)
    world: dict[str, Any] = {}
    if tower:
        world["tower"] = {"position_m": [round(tx, 2), round(ty, 2), 0.0]}
    t, p = r.uniform(2.0, 5.0), [0.0, 0.0, 0.0]
    path = [{"t_s": 0.0, "position_m": list(p)}, {"t_s": round(t, 2), "position_m": list(p)}]
    while t < max_duration_s - 3.0:
        bearing, dist, speed = r.uniform(-math.pi, math.pi), r.uniform(2.0, 8.0), r.uniform(0.3, 1.5)
        q = [round(p[0] + dist * math.cos(bearing), 2), round(p[1] + dist * math.sin(bearing), 2), 0.0]
        if tower and math.hypot(q[0] - tx, q[1] - ty) < 4.0:
            continue  # not into the tower
        t += dist / speed
        path.append({"t_s": round(t, 2), "position_m": q})
        p = q
        if r.random() < 0.5:  # a stop
            t += r.uniform(1.0, 5.0)
            path.append({"t_s": round(t, 2), "position_m": list(p)})
    sc["duration_s"] = round(min(t, max_duration_s), 1)
    sc["human"] = {"path": path}
    boxes: list[dict[str, Any]] = []
    for _ in range(r.randint(0, 3)):
        c = [r.uniform(-WORLD_HALF_M, WORLD_HALF_M), r.uniform(-WORLD_HALF_M, WORLD_HALF_M)]
        half = [r.uniform(0.2, 2.0), r.uniform(0.2, 2.0), r.uniform(0.5, 5.0)]
        if not _clear_of_way(c, half, path, 1.5) or (tower and math.hypot(c[0] - tx, c[1] - ty) < 5.0):
            continue
        centre = [round(c[0], 2), round(c[1], 2), round(half[2], 2)]  # standing on the ground
        boxes.append({"center_m": centre, "half_size_m": [round(h, 2) for h in half]})
    if boxes:
        world["obstacles"] = boxes
    if world:
        sc["world"] = world
    uavs: list[dict[str, Any]] = []
    for k in range(r.choice((1, 2, 3, 3, 3, 4, 5))):
        for _ in range(100):
            s = [round(r.uniform(-10.0, 10.0), 2), round(r.uniform(-10.0, 10.0), 2), 0.2]
            if math.hypot(s[0], s[1]) < 3.0 or (tower and math.hypot(s[0] - tx, s[1] - ty) < 4.5):
                continue
            if any(math.hypot(s[0] - u["start_m"][0], s[1] - u["start_m"][1]) < 2.0 for u in uavs):
                continue
            if any(
                abs(s[0] - b["center_m"][0]) < b["half_size_m"][0] + 1.0
                and abs(s[1] - b["center_m"][1]) < b["half_size_m"][1] + 1.0
                for b in boxes
            ):
                continue
            uav: dict[str, Any] = {"id": f"uav{k + 1}", "start_m": s}
            if r.random() < 0.3:
                uav["yaw_deg"] = round(r.uniform(-180.0, 180.0), 1)
            uavs.append(uav)
            break
    sc["uavs"] = uavs
    if r.random() < 0.3:
        sc["controller"] = {"standoff_m": round(r.uniform(3.0, 8.0), 1)}
    if r.random() < 0.3:
        drop, latency = round(r.uniform(0.0, 0.5), 2), round(r.uniform(0.0, 0.3), 2)
        sc["fusion"] = {"comm_drop_prob": drop, "comm_latency_s": latency}
    if r.random() < 0.3:
        sc["camera"] = {"pitch_deg": round(r.uniform(0.0, 40.0), 1)}
    if r.random() < 0.3:
        sc["sim"] = {"odom_sigma_m": round(r.uniform(0.0, 0.1), 2)}
    if len(uavs) > 1 and r.random() < 0.3:
        at = round(r.uniform(3.0, max(4.0, sc["duration_s"] - 5.0)), 1)
        kind = r.choice(("camera_dropout", "uav_failure", "odom_noise"))
        fault: dict[str, Any] = {"kind": kind, "uav": f"uav{r.randint(1, len(uavs))}"}
        if kind == "uav_failure":
            fault["at_s"] = at
        else:
            fault.update({"from_s": at, "to_s": round(at + r.uniform(1.0, 8.0), 1)})
            if kind == "odom_noise":
                fault["sigma_m"] = 0.2
        sc["faults"] = [fault]
    return sc


def _clear_of_way(c: list[float], half: list[float], path: list[dict[str, Any]], margin_m: float) -> bool:
    """Is a box (centre c, half sizes) farther than margin_m from the worker's whole way?"""
    reach = math.hypot(half[0], half[1]) + margin_m
    for a, b in itertools.pairwise(path):
        (ax, ay), (bx, by) = a["position_m"][:2], b["position_m"][:2]
        dx, dy = bx - ax, by - ay
        n2 = dx * dx + dy * dy
        f = 0.0 if n2 == 0.0 else min(max(((c[0] - ax) * dx + (c[1] - ay) * dy) / n2, 0.0), 1.0)
        if math.hypot(c[0] - ax - f * dx, c[1] - ay - f * dy) <= reach:
            return False
    return True


def _worker_clear_of_walls(sc: dict[str, Any]) -> bool:
    """Does the worker's way keep out of the scenario's boxes, as a scenario file must (the
    scenario loader's rule, human.path through world.obstacles, is asked)?"""
    from dvnfc_cli.errors import InputError
    from dvnfc_cli.scenario import scenario_from_dict

    try:
        scenario_from_dict(sc)
    except InputError as err:
        if "runs through world.obstacles" in str(err) or "start is in world.obstacles" in str(err):
            return False
        raise
    return True


def crowded_scenario(index: int) -> dict[str, Any]:
    """A crowded search (see the module's docstring) of one index, 35 s."""
    r = random.Random(50_000 + index)
    n = r.randint(4, 6)
    cx, cy = r.uniform(-5.0, 5.0), r.uniform(-5.0, 5.0)
    uavs: list[dict[str, Any]] = []
    while len(uavs) < n:
        s = [round(cx + r.uniform(-3.0, 3.0), 2), round(cy + r.uniform(-3.0, 3.0), 2), 0.2]
        if any(math.hypot(s[0] - u["start_m"][0], s[1] - u["start_m"][1]) < 2.0 for u in uavs):
            continue
        uav: dict[str, Any] = {"id": f"uav{len(uavs) + 1}", "start_m": s}
        if r.random() < 0.5:
            uav["yaw_deg"] = round(r.uniform(-180.0, 180.0), 1)
        uavs.append(uav)
    dist, bearing = r.uniform(8.0, 35.0), r.uniform(-math.pi, math.pi)
    hx, hy = round(cx + dist * math.cos(bearing), 2), round(cy + dist * math.sin(bearing), 2)
    t, p = r.uniform(1.0, 4.0), [hx, hy, 0.0]
    path = [{"t_s": 0.0, "position_m": list(p)}, {"t_s": round(t, 2), "position_m": list(p)}]
    while t < 30.0:
        leg_rad, leg_m, speed = r.uniform(-math.pi, math.pi), r.uniform(2.0, 8.0), r.uniform(0.5, 1.8)
        q = [round(p[0] + leg_m * math.cos(leg_rad), 2), round(p[1] + leg_m * math.sin(leg_rad), 2), 0.0]
        t += leg_m / speed
        path.append({"t_s": round(t, 2), "position_m": q})
        p = q
    sc: dict[str, Any] = {
        "name": f"crowd_{index:03d}",
        "seed": index,
        "duration_s": 35.0,
        "human": {"path": path},
        "uavs": uavs,
    }
    if r.random() < 0.4 and dist > 12.0:  # a wall across the way, half way to him
        along_x = abs(math.cos(bearing)) > abs(math.sin(bearing))
        half = [0.3, 4.0, 4.0] if along_x else [4.0, 0.3, 4.0]
        centre = [round((cx + hx) / 2.0, 2), round((cy + hy) / 2.0, 2), 4.0]
        sc["world"] = {"obstacles": [{"center_m": centre, "half_size_m": half}]}
        if not _worker_clear_of_walls(sc):  # his way runs through it: no wall (index 69 did)
            del sc["world"]
    if r.random() < 0.3:
        sc["controller"] = {"standoff_m": round(r.uniform(3.0, 7.0), 1)}
    return sc


def random_scenario_yaml(index: int, **kw: Any) -> str:
    return yaml.safe_dump(random_scenario(index, **kw), sort_keys=False)
