"""Speed of the simulated world: RGB-D rendering (both routes), physics, and the world queries.

Usage: .venv/bin/python benchmarks/bench_render.py [--scenario FILE] [--frames N] [--seconds S]

World: the default scenario (the paper's tower inspection: lattice tower, walkway, worker,
three UAVs). Rendering: each UAV's camera in turn at 320x240 (and 640x480), the UAVs placed
5 m from the worker looking at him, timed per RGB-D frame for
  - `context`: one mjr_render + one mjr_readPixels of colour and depth (dvnfc's default),
  - `renderer`: mujoco.Renderer, one render for colour and one for depth,
interleaved in one run; the median over frames and the ratio renderer / context are printed.
Physics: `World.step` at the scenario's physics rate (500 Hz) with all UAVs hovering under
constant rotor commands; it prints microseconds per physics step and the real-time factor of
physics alone. Queries: collisions(), min_clearance_m() next to the tower, line_of_sight(),
human_visible_geometric(), set_human().
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import argparse
import math
import statistics
import time
from collections.abc import Callable

import numpy as np

from dvnfc_cli.config import Scenario
from dvnfc_cli.core.geometry import yaw_to_quat
from dvnfc_cli.scenario import default_scenario_path, load_scenario
from dvnfc_cli.sim.render import Renderer
from dvnfc_cli.sim.world import World


def _median_ms(fn: Callable[[], object], n: int) -> float:
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


def _place_around_worker(world: World, t_s: float) -> None:
    world.set_human(t_s)
    torso = world.human_pose.torso_center_m
    for i, uid in enumerate(world.uav_ids):
        a = 2.0 * math.pi * i / len(world.uav_ids) + math.pi
        p = torso + np.array([5.0 * math.cos(a), 5.0 * math.sin(a), 2.0])
        world.set_uav_state(uid, p_world_m=p, q_xyzw=yaw_to_quat(a + math.pi))


def bench_render(sc: Scenario, width: int, height: int, frames: int) -> None:
    world = World(sc)
    _place_around_worker(world, 70.0)  # climbing the tower face
    with Renderer(world, width, height) as ctx, Renderer(world, width, height, route="renderer") as mjr:
        for r in (ctx, mjr):  # warm up
            for uid in world.uav_ids:
                r.render(uid)
        t_ctx: list[float] = []
        t_mjr: list[float] = []
        for k in range(frames):
            uid = world.uav_ids[k % len(world.uav_ids)]
            t_ctx.append(_median_ms(lambda uid=uid: ctx.render(uid), 1))
            t_mjr.append(_median_ms(lambda uid=uid: mjr.render(uid), 1))
        a, b = statistics.median(t_ctx), statistics.median(t_mjr)
        print(
            f"render {width}x{height} RGB-D: context {a:6.2f} ms/frame   renderer {b:6.2f} ms/frame   "
            f"ratio renderer/context {b / a:4.2f}   (median of {frames}, {world.model.ngeom} geoms)"
        )


def bench_physics(sc: Scenario, seconds: float) -> None:
    world = World(sc)
    _place_around_worker(world, 0.0)
    hover = np.full(4, sc.uav_model.mass_kg * 9.81 / 4.0)
    for uid in world.uav_ids:
        st = world.uav_state(uid)
        world.set_uav_state(uid, p_world_m=st.p_world_m, q_xyzw=st.q_xyzw, rotor_thrust_n=hover)
    cmds = {uid: hover for uid in world.uav_ids}
    n = round(seconds * sc.sim.physics_hz)
    t0 = time.perf_counter()
    for _ in range(n):
        world.step(cmds)
    wall = time.perf_counter() - t0
    print(
        f"physics {sc.sim.physics_hz:.0f} Hz, {len(world.uav_ids)} UAVs: {1e6 * wall / n:6.1f} us/step   "
        f"real-time factor (physics alone) {seconds / wall:6.1f}x   ({n} steps)"
    )
    # per-query costs (each after a step, so that the world has to refresh its derived state)
    uid = world.uav_ids[0]
    tower = sc.world.tower
    if tower is not None:
        near = np.array(tower.position_m) + np.array([-tower.base_half_width_m - 1.0, 0.0, 3.0])
        world.set_uav_state(uid, p_world_m=near, rotor_thrust_n=hover)

    def after_step(fn: Callable[[], object]) -> Callable[[], object]:
        def run() -> object:
            world.step(cmds)
            t = time.perf_counter()
            fn()
            return time.perf_counter() - t

        return run

    def query_ms(fn: Callable[[], object], reps: int = 300) -> float:
        run = after_step(fn)
        return 1e3 * statistics.median(float(run()) for _ in range(reps))  # type: ignore[arg-type]

    torso = world.human_pose.torso_center_m
    p_cam = world.camera_pose(uid)[1]
    print(
        f"  collisions()              {1e3 * query_ms(world.collisions):7.1f} us (incl. mj_forward refresh)"
    )
    print(f"  min_clearance_m()         {1e3 * query_ms(lambda: world.min_clearance_m(uid)):7.1f} us")
    print(f"  line_of_sight()           {1e3 * query_ms(lambda: world.line_of_sight(p_cam, torso)):7.1f} us")
    print(f"  human_visible_geometric() {1e3 * query_ms(lambda: world.human_visible_geometric(uid)):7.1f} us")
    print(f"  set_human()               {1e3 * query_ms(lambda: world.set_human(50.0)):7.1f} us")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default=str(default_scenario_path()))
    ap.add_argument("--frames", type=int, default=150)
    ap.add_argument("--seconds", type=float, default=10.0, help="simulated seconds of physics")
    args = ap.parse_args()
    sc = load_scenario(args.scenario)
    print(f"scenario {sc.name}, MUJOCO_GL={os.environ.get('MUJOCO_GL')}")
    bench_render(sc, 320, 240, args.frames)
    bench_render(sc, 640, 480, max(args.frames // 3, 10))
    bench_physics(sc, args.seconds)


if __name__ == "__main__":
    main()
