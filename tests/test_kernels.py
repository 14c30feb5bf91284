"""The compiled kernels (numba) compute what their Python source says, and are loaded before a run."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from dvnfc_cli import config
from dvnfc_cli.commands import kernels as kernels_cmd
from dvnfc_cli.core import formation
from dvnfc_cli.core.cost import FormationProblem
from dvnfc_cli.core.irprop import minimize_from_config
from dvnfc_cli.core.obstacles import world_geometry
from dvnfc_cli.scenario import load_scenario, resolve_scenario

# A flight controller chasing moving goals from a tilted, spinning start, a local KF over
# detections with a gap, and a fusion step with a teammate: every kernel, on non-trivial inputs.
_SCRIPT = r"""
import json, sys
import numpy as np
from dvnfc_cli.config import FusionConfig, FusionMode, KalmanConfig, TrackerConfig, UavModelConfig
from dvnfc_cli.core.flight import FlightController
from dvnfc_cli.core.fusion import Fusion
from dvnfc_cli.core.geometry import rot_x
from dvnfc_cli.core.kalman import LocalKF
from dvnfc_cli.records import Estimate, TeammateMessage

rng = np.random.default_rng(7)
out = {"thrusts": [], "refs": [], "kf": [], "fusion": []}
fc = FlightController(UavModelConfig(), TrackerConfig(), np.array([1.0, -2.0, 0.5]), 0.3)
for k in range(400):
    if k % 60 == 0:
        fc.set_goal(rng.uniform(-15.0, 15.0, 3) + [0.0, 0.0, 16.0], float(rng.uniform(-3.0, 3.0)))
    p = rng.normal(size=3)
    v = rng.normal(size=3)
    R = rot_x(0.3 * float(rng.normal()))
    w = rng.normal(size=3)
    out["thrusts"].append(fc.step(k * 10_000_000, p, v, R, w).tolist())
    ref = fc.reference
    out["refs"].append(ref.p_world_m.tolist() + ref.v_world_mps.tolist() + [ref.yaw_rad])
kf = LocalKF(KalmanConfig(), uav_id="a")
fus = {m: Fusion("a", FusionConfig(mode=m)) for m in FusionMode}
for k in range(60):
    t_ns = k * 33_000_000
    z = None if 20 <= k < 26 else np.array([0.1 * k, 1.0, 1.2]) + 0.05 * rng.normal(size=3)
    A = rng.normal(size=(3, 3))
    est = kf.step(t_ns, z, None if z is None else 0.01 * np.eye(3) + 1e-3 * A @ A.T)
    if est is not None:
        out["kf"].append(est.x.tolist() + est.P.ravel().tolist())
    mate = Estimate(t_ns=t_ns - 20_000_000, uav_id="b", x=rng.normal(size=6), P=np.eye(6) * 0.2)
    for m, f in fus.items():
        f.receive(TeammateMessage(received_ns=t_ns, estimate=mate, sender_p_world_m=np.zeros(3)))
        e = f.step(t_ns, est)
        if e is not None:
            out["fusion"].append(e.x.tolist() + e.P.ravel().tolist())
json.dump(out, sys.stdout)
"""


def _run(disable_jit: bool) -> dict[str, list[list[float]]]:
    env = dict(os.environ, NUMBA_DISABLE_JIT="1" if disable_jit else "0")
    proc = subprocess.run(
        [sys.executable, "-c", _SCRIPT], capture_output=True, text=True, env=env, check=True, timeout=600
    )
    out: dict[str, list[list[float]]] = json.loads(proc.stdout)
    return out


@pytest.mark.slow  # two subprocess runs, one with the JIT off (about 12 s)
def test_compiled_kernels_equal_their_python_source() -> None:
    compiled = _run(disable_jit=False)
    interpreted = _run(disable_jit=True)
    for key in ("thrusts", "refs", "kf", "fusion"):
        a, b = np.array(compiled[key]), np.array(interpreted[key])
        assert a.shape == b.shape and a.shape[0] > 10, key
        # the same arithmetic; only BLAS's summation order in the 6x6 products may differ
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9, err_msg=key)
    # and the run did exercise the limits: the thrusts reach 0 and the maximum somewhere
    t = np.array(compiled["thrusts"])
    assert t.min() == 0.0 and t.max() == pytest.approx(12.0)


@pytest.mark.slow  # every kernel run twice
def test_compiled_kernels_are_deterministic() -> None:
    assert _run(disable_jit=False) == _run(disable_jit=False)


def test_slow_kernel_loading_prints_one_note_on_a_terminal(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import dvnfc_cli.core.warmup as warmup

    monkeypatch.setattr(kernels_cmd, "NOTICE_AFTER_S", 0.05)
    monkeypatch.setattr(warmup, "load_kernels", lambda: time.sleep(0.5))
    kernels_cmd.prepare_kernels(notice=True)
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "loading the onboard kernels" in err
    kernels_cmd.prepare_kernels(notice=False)  # no terminal: silent
    assert capsys.readouterr().err == ""
    monkeypatch.setattr(warmup, "load_kernels", lambda: None)
    kernels_cmd.prepare_kernels(notice=True)  # fast: silent
    time.sleep(0.1)
    assert capsys.readouterr().err == ""


@pytest.mark.parametrize("optimizer", list(config.Optimizer))
def test_compiled_formation_solve_equals_minimize_over_python_calls(
    optimizer: config.Optimizer,
) -> None:
    """formation.solve runs the DVNFC problem through a compiled loop: the same iterates as
    irprop.minimize over the cost and gradient called from Python, bit for bit, near the tower
    (clearance and line-of-sight terms active), with teammates close by (separation active)."""
    sc = load_scenario(resolve_scenario("tower_inspection"))
    geometry = world_geometry(sc.world)
    tower = np.array(sc.world.tower.position_m, dtype=float)
    rng = np.random.default_rng(3)
    for _ in range(6):
        x_h = tower + np.array([2.5, 0.0, 0.0]) + rng.normal(scale=[1.0, 1.0, 0.3]) + [0.0, 0.0, 1.0]
        start = x_h + rng.normal(scale=3.0, size=3) + [0.0, 0.0, 3.0]
        problem = FormationProblem(
            x_h_world_m=x_h,
            cov_h_m2=np.diag([0.04, 0.02, 0.03]) ** 2,
            r_prev_world_m=start,
            cov_r_m2=np.diag([0.05, 0.05, 0.08]) ** 2,
            teammates_p_world_m=start + rng.normal(scale=1.5, size=(2, 3)),
            geometry=geometry,
            camera=sc.camera,
            cfg=dataclasses.replace(sc.controller, optimizer=optimizer),
            index=0,
            n_uavs=3,
        )
        compiled = formation.solve(problem, start, 200)
        obj = formation._Objective(problem)
        python = minimize_from_config(obj.cost, obj.gradient, start, problem.cfg, 200)
        assert compiled.iterations == python.iterations > 0
        assert compiled.cost == python.cost
        np.testing.assert_array_equal(compiled.x, python.x)


_NO_COMPILE_IN_RUN = r"""
import importlib, json, pkgutil, sys, tempfile
from pathlib import Path
from numba.core.registry import CPUDispatcher
import dvnfc_cli.core
from dvnfc_cli.core.warmup import load_kernels
from dvnfc_cli.commands.simulate import SimulateRequest, run_simulation

def signatures():
    out = {}
    names = [f"dvnfc_cli.core.{mod.name}" for mod in pkgutil.iter_modules(dvnfc_cli.core.__path__)]
    for full in names + ["dvnfc_cli.sim.state_kernels"]:
        m = importlib.import_module(full)
        for name, obj in vars(m).items():
            if isinstance(obj, CPUDispatcher) and obj.__module__ == m.__name__:
                out[f"{full.rsplit('.', 1)[1]}.{name}"] = len(obj.signatures)
    return out

load_kernels()
from dvnfc_cli.sim.state_kernels import load_kernels as load_state_kernels
load_state_kernels()
before = signatures()
with tempfile.TemporaryDirectory() as tmp:
    for variant in ("dvnfc", "paper"):
        run_simulation(SimulateRequest(out_dir=Path(tmp) / variant, duration_s=2.0, camera="geometric",
                                       images="none", overrides=(f"controller.variant={variant}",)))
json.dump({"before": before, "after": signatures()}, sys.stdout)
"""


@pytest.mark.slow  # a fresh interpreter that loads every kernel
def test_load_kernels_leaves_nothing_to_compile_in_a_run() -> None:
    """What a closed-loop run calls is compiled (or loaded) by load_kernels, before the timed
    loop: the run adds no signature to any kernel (a new one would be compiled inside it, and a
    controller step would take seconds)."""
    proc = subprocess.run(
        [sys.executable, "-c", _NO_COMPILE_IN_RUN], capture_output=True, text=True, check=True, timeout=600
    )
    out = json.loads(proc.stdout.splitlines()[-1])
    assert out["after"] == out["before"]
    loaded = {k for k, n in out["before"].items() if n > 0}
    for name in (
        "fusion._fuse_aged",
        "state_kernels.odometry_tick",
        "flight._control_tick",
        "fusion._predict_mean",
        "formation._minimize_dvnfc",
    ):
        assert name in loaded


def test_a_ctrl_c_while_kernels_compile_reaches_the_main_thread_at_once(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The kernels load on a helper thread: a signal is handled on the waiting main thread within
    a fraction of a second (it used to land inside numba's compiler, which made it a RuntimeError
    of its cache, exit 1 with a traceback), and the loading is not cut."""
    import signal
    import threading

    from dvnfc_cli.core import warmup

    done = threading.Event()

    def slow_compile() -> None:
        time.sleep(1.5)
        done.set()

    monkeypatch.setattr(warmup, "load_kernels", slow_compile)
    # Python's own Ctrl-C handler: a job started in the background (CI) inherits SIGINT ignored
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        threading.Timer(0.2, lambda: os.kill(os.getpid(), signal.SIGINT)).start()
        t0 = time.monotonic()
        with pytest.raises(KeyboardInterrupt):
            kernels_cmd.prepare_kernels(notice=False)
        assert time.monotonic() - t0 < 1.0 and not done.is_set()
    finally:
        signal.signal(signal.SIGINT, previous)
    assert done.wait(5.0)  # the helper thread carried on and finished by itself


def test_an_error_while_loading_the_kernels_is_raised_in_the_caller(monkeypatch: pytest.MonkeyPatch) -> None:
    from dvnfc_cli.core import warmup

    def broken() -> None:
        raise OSError("numba cache directory is not writable")

    monkeypatch.setattr(warmup, "load_kernels", broken)
    with pytest.raises(OSError, match="not writable"):
        kernels_cmd.prepare_kernels(notice=False)


def test_an_unwritable_cache_falls_back_to_a_private_temporary_directory(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """HOME or XDG_CACHE_HOME that cannot hold the cache (a container's HOME=/, a read-only
    install): the kernels are cached in the temporary directory, per user, not refused with
    numba's "no locator available" traceback; with no place at all they are not cached."""
    import tempfile

    from dvnfc_cli.core import jit

    root = tmp_path
    blocker = root / "a-file"
    blocker.write_text("")
    monkeypatch.setenv("XDG_CACHE_HOME", str(blocker))  # nothing can be made under a file
    monkeypatch.setattr(tempfile, "tempdir", str(root / "tmp"))
    (root / "tmp").mkdir()
    got = jit._cache_dir()
    assert got is not None and Path(got).parent == root / "tmp" / f"dvnfc-{os.getuid()}"
    os.chmod(root / "tmp" / f"dvnfc-{os.getuid()}", 0o777)  # as if someone else had made it open
    assert jit._cache_dir() is None
    monkeypatch.setattr(tempfile, "tempdir", str(blocker))
    assert jit._cache_dir() is None
