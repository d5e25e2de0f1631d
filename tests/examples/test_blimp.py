"""The blimp of roverbed.examples: its dynamics against the drag ODE, its receivers in the air, its
control law in a closed loop of its own (true state → controller → vehicle), and that the example
is written against public names only."""

import ast
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from roverbed.control import Plan, start_plan
from roverbed.control.protocol import Controller, Estimate
from roverbed.examples.blimp import Blimp, BlimpController
from roverbed.igps.receiver import ReceiverConfig
from roverbed.igps.room import default_room
from roverbed.runlog import read_log
from roverbed.sim.scenario import SCENARIOS_DIR
from roverbed.sim.stage import Stage
from roverbed.vehicles import Vehicle, altitude_of

EXAMPLES = Path(__file__).parents[2] / "src" / "roverbed" / "examples"
TAU = 3.0


def _drag_ode(a, tau=TAU):
    """v̇ = a − v/τ, ṗ = v: the right-hand side for solve_ivp on y = (p (3), v (3))."""
    return lambda t, y: np.concatenate([y[3:], a - y[3:] / tau])


def _state(blimp, xyz, v):
    s = blimp.initial_state([[xyz[0], xyz[1], 0.0]])
    s[0, 3] = xyz[2]
    s[0, 4:7] = v
    return s


# --- dynamics -------------------------------------------------------------------------------------

@pytest.mark.parametrize("a, v0, t", [((0.1, -0.05, 0.03), (0.0, 0.0, 0.0), 7.0),
                                      ((0.0, 0.12, -0.02), (0.3, -0.1, 0.05), 2.5),
                                      ((-0.08, 0.0, 0.1), (0.05, 0.2, -0.1), 0.01)])
def test_motion_under_constant_thrust_is_the_drag_odes_solution(a, v0, t):
    blimp = Blimp()
    s0 = _state(blimp, (2.0, 3.0, 1.0), v0)
    s1 = blimp.move(s0, np.array([a]), t)
    # independent truth 1: a numerical integration of the ODE, tight tolerances
    sol = solve_ivp(_drag_ode(np.array(a)), (0.0, t), np.r_[2.0, 3.0, 1.0, v0], rtol=1e-11, atol=1e-13)
    np.testing.assert_allclose(s1[0, [0, 1, 3]], sol.y[:3, -1], atol=1e-9)
    np.testing.assert_allclose(s1[0, 4:7], sol.y[3:, -1], atol=1e-9)
    # independent truth 2: the closed form, v(t) = aτ + (v0 − aτ) e^(−t/τ)
    at = np.array(a) * TAU
    np.testing.assert_allclose(s1[0, 4:7], at + (np.array(v0) - at) * np.exp(-t / TAU), atol=1e-12)
    # and a step split in pieces lands where one step does (exact integration, no Euler error)
    s = s0
    for dt in np.full(10, t / 10):
        s = blimp.step(s, np.array([a]), dt)
    np.testing.assert_allclose(s, s1, atol=1e-12)


def test_per_vehicle_time_steps_and_zero_steps_leave_a_body_exactly_where_it_was():
    blimp = Blimp()
    s0 = np.vstack([_state(blimp, (1.0, 1.0, 1.2), (0.1, 0.2, 0.01)), _state(blimp, (5.0, 1.0, 0.4), (0.0, 0.3, 0.0))])
    cmd = np.array([[0.1, 0.1, 0.0], [0.0, -0.1, 0.05]])
    s1 = blimp.move(s0, cmd, np.array([0.0, 1.5]))
    assert np.array_equal(s1[0], s0[0])
    np.testing.assert_allclose(s1[1], blimp.move(s0[1:], cmd[1:], 1.5)[0], atol=0)


def test_thrust_is_clipped_to_its_limits_and_the_blimp_tends_to_its_terminal_speed():
    blimp = Blimp(max_thrust_mps2=0.2, max_vertical_thrust_mps2=0.1)
    cmd = np.array([[3.0, 4.0, 1.0], [0.1, 0.0, -5.0], [0.05, 0.05, 0.02]])
    np.testing.assert_allclose(blimp.thrust(cmd), [[0.12, 0.16, 0.1], [0.1, 0.0, -0.1], [0.05, 0.05, 0.02]],
                               atol=1e-15)
    s = np.vstack([_state(blimp, (5.0, 5.0, 30.0), (0.0, 0.0, 0.0))] * 3)   # high enough not to land
    s = blimp.move(s, cmd, 30 * TAU)                      # e^(−30): at terminal speed
    np.testing.assert_allclose(s[:, 4:7], [[0.36, 0.48, 0.3], [0.3, 0.0, -0.3], [0.15, 0.15, 0.06]], atol=1e-9)
    assert blimp.limits.max_wheel_speed_mps == pytest.approx(0.2 * TAU)


def test_zero_thrust_holds_altitude_and_coasts_to_rest():
    blimp = Blimp()
    s = _state(blimp, (4.0, 4.0, 1.5), (0.3, -0.1, 0.0))
    zero = np.zeros((1, 3))
    for _ in range(200):
        s = blimp.step(s, zero, 0.05)
    assert s[0, 3] == 1.5 and s[0, 6] == 0.0              # no thrust, no vertical motion: exactly held
    # coasting: the distance a first-order drag leaves is v0 τ (1 − e^(−t/τ))
    np.testing.assert_allclose(s[0, :2], np.array([4.0, 4.0]) + np.array([0.3, -0.1]) * TAU * (1 - np.exp(-10 / TAU)),
                               atol=1e-12)
    assert altitude_of(blimp, s)[0] == 1.5


def test_the_floor_stops_a_descent():
    blimp = Blimp()
    s = _state(blimp, (4.0, 4.0, 0.2), (0.0, 0.0, -0.1))
    s = blimp.move(s, np.array([[0.0, 0.0, -0.1]]), 10.0)
    assert s[0, 3] == 0.0 and s[0, 6] == 0.0
    s = blimp.move(s, np.array([[0.0, 0.0, -0.1]]), 1.0)   # pushing down on the floor: it stays
    assert s[0, 3] == 0.0


def test_heading_follows_the_horizontal_velocity_and_is_held_when_slow():
    blimp = Blimp(heading_speed_mps=0.02)
    s = blimp.initial_state([[0.0, 0.0, 0.7]])
    s = blimp.move(s, np.array([[0.0, 0.0, 0.1]]), 2.0)    # climbing only: heading held
    assert s[0, 2] == pytest.approx(0.7)
    s = blimp.move(s, np.array([[-0.1, 0.1, 0.0]]), 2.0)
    assert s[0, 2] == pytest.approx(np.arctan2(s[0, 5], s[0, 4])) and s[0, 2] == pytest.approx(3 * np.pi / 4)


def test_gusts_are_off_by_default_and_an_exact_ornstein_uhlenbeck_process_when_on():
    calm = Blimp()
    s = calm.initial_state(np.zeros((3, 3)))
    assert np.array_equal(calm.evolve(s, np.zeros((3, 3)), 1.0, None), s)   # no stream needed, nothing drawn
    gusty = Blimp(gust_mps2=0.01, gust_time_s=2.0)
    with pytest.raises(TypeError, match="rng"):
        gusty.initial_state(np.zeros((1, 3)))
    rng = np.random.default_rng(7)
    s = gusty.initial_state(np.zeros((20_000, 3)), rng)
    g0 = s[:, 7:10].copy()
    s1 = gusty.evolve(s, np.zeros((20_000, 3)), 1.0, rng)
    assert np.array_equal(s1[:, :7], s[:, :7])            # evolve touches the gusts only
    g1 = s1[:, 7:10]
    # stationary: std σ; lag-1 s correlation e^(−1/2)   (20 000 samples: ±3 % on the std, ±0.02 on ρ)
    assert g1.std() == pytest.approx(0.01, rel=0.03)
    rho = np.mean(g0 * g1) / (g0.std() * g1.std())
    assert rho == pytest.approx(np.exp(-0.5), abs=0.02)


def test_bad_parameters_are_refused():
    with pytest.raises(ValueError, match="drag_time_s"):
        Blimp(drag_time_s=0.0)
    with pytest.raises(ValueError, match="gust_mps2"):
        Blimp(gust_mps2=-1.0)
    with pytest.raises(ValueError, match="speed_mps"):
        BlimpController(speed_mps=1.0)                   # 1/3 m/s² against the drag > 0.2


# --- receivers in the air -------------------------------------------------------------------------

@pytest.mark.parametrize("height_m", [0.0, 0.4])
def test_an_airborne_bodys_fixes_put_its_receiver_at_its_altitude_within_their_own_sigma(height_m):
    rng = np.random.default_rng(3)
    n = 40
    blimp = Blimp(start_altitude_m=1.5)
    start = np.column_stack([rng.uniform(2.0, 9.0, n), rng.uniform(1.0, 9.0, n), np.zeros(n)])
    stage = Stage(default_room(), ReceiverConfig(), blimp, start, height_m=height_m,
                  receiver_rng=np.random.default_rng(1), vehicle_rng=np.random.default_rng(2))
    # some bodies climb, some descend: altitudes spread over 0.5–2.5 m
    stage.state[:, 3] = rng.uniform(0.5, 2.5, n)
    zs, fixes, sigmas = [], [], []
    for _ in range(5):
        stage.step(np.column_stack([np.zeros((n, 2)), rng.uniform(-0.1, 0.1, n)]), 0.5)
        _, fix = stage.sample()
        zs.append(stage.state[:, 3] + height_m)             # the simulated body: independent truth
        fixes.append(fix.position[:, 2])
        sigmas.append(np.sqrt(fix.covariance[:, 2, 2]))
        assert fix.ok.all()
    z, zf, sz = map(np.concatenate, (zs, fixes, sigmas))
    err = zf - z
    assert np.all(np.abs(err) <= 5 * sz)                     # each fix within its own 5σ
    assert np.mean((err / sz) ** 2) < 2.0                    # and its σ is honest (χ²/n ≈ 1, not ≫ 1)
    assert np.ptp(z) > 1.5                                   # they were not all at one height


def test_a_planar_vehicle_keeps_its_receivers_at_the_sensor_height():
    from roverbed.vehicles import SkidSteer

    stage = Stage(default_room(), ReceiverConfig(), SkidSteer(), [[4.0, 3.0, 0.0]], height_m=0.4,
                  receiver_rng=np.random.default_rng(1), vehicle_rng=np.random.default_rng(2))
    assert stage.altitude is None and stage.receiver_positions()[0, 2] == 0.4


# --- the control law in a loop of its own ---------------------------------------------------------

SQUARE = [(7.0, 3.0), (7.0, 7.0), (3.0, 7.0), (3.0, 3.0)]


def _fly(blimp, controller, waypoints, start, *, duration_s=90.0, dt=0.05, altitude_sigma=0.001, seed=0,
         speed=None):
    """True state → (the altitude with a fix's noise) → controller → vehicle, every dt: returns
    the true states (K, B, 10), the times (K,) and the final plan state."""
    rng = np.random.default_rng(seed)
    b = len(start)
    plan = Plan.from_lists([waypoints] * b, speed)
    state = blimp.initial_state(start, rng)
    ps = start_plan(plan, state[:, :2])
    cs = controller.initial_state(b)
    states, times = [state], [0.0]
    for k in range(int(round(duration_s / dt))):
        t = k * dt
        est = Estimate(t=np.full(b, t), position=state[:, :2].copy(), velocity=state[:, 4:6].copy(),
                       heading=state[:, 2].copy(), altitude=state[:, 3] + rng.normal(0.0, altitude_sigma, b))
        out = controller.step(plan, ps, est, cs)
        ps, cs = out.plan_state, out.state
        state = blimp.step(state, out.command, dt, rng)
        states.append(state)
        times.append(t + dt)
    return np.array(states), np.array(times), ps


@pytest.mark.parametrize("gust", [0.0, 0.005])
def test_the_blimp_flies_the_square_through_every_waypoint_and_holds_its_altitude(gust):
    blimp = Blimp(gust_mps2=gust)
    law = BlimpController(altitude_m=1.5, speed_mps=0.3, acceptance_radius_m=0.2)
    assert isinstance(blimp, Vehicle) and isinstance(law, Controller) and law.command_dim == blimp.command_dim
    states, t, ps = _fly(blimp, law, SQUARE, [[3.0, 3.0, 0.0]])     # from the floor at the square's corner
    assert ps.done.all()
    track = states[:, 0, [0, 1]]
    # each waypoint, in order, passed within the acceptance radius (from the true track)
    k = 0
    for wp in SQUARE:
        d = np.hypot(*(track[k:] - wp).T)
        assert d.min() <= 0.2, (wp, d.min())
        k += int(np.argmax(d <= 0.2))
    # climbs to 1.5 m (at ≤ 0.2 m/s and 0.1 m/s² of thrust: within 15 s), then holds it within 2 cm
    z = states[:, 0, 3]
    settled = t >= 15.0
    assert np.abs(z[settled] - 1.5).max() < 0.02
    assert np.sqrt(np.mean((z[settled] - 1.5) ** 2)) < 0.01
    # and, the plan done, it stays put within the radius of the last waypoint
    assert np.hypot(*(track[-1] - SQUARE[-1])) <= 0.2
    # never faster than it was told to cruise (plus the gusts' share)
    speed = np.hypot(states[:, 0, 4], states[:, 0, 5])
    assert speed.max() <= 0.3 + 0.02 + 40 * gust


def test_the_plans_speed_is_the_cruise_where_it_gives_one():
    law = BlimpController(speed_mps=0.3)
    states, t, ps = _fly(Blimp(), law, [(12.0, 3.0)], [[3.0, 3.0, 0.0], [3.0, 6.0, 0.0], [3.0, 9.0, 0.0]],
                         duration_s=60.0, speed=[0.15, np.nan, 5.0])
    top = np.hypot(states[:, :, 4], states[:, :, 5]).max(axis=0)
    # a planner's 0.15 m/s; the law's own 0.3 where the plan has none; 5 m/s capped at what the thrust holds
    np.testing.assert_allclose(top, [0.15, 0.3, law.top_speed_mps], rtol=0.01)


def test_rows_of_the_controller_state_are_independent_so_sub_batches_agree():
    law = BlimpController()
    plan = Plan.from_lists([[(5.0, 5.0)], [(1.0, 8.0), (2.0, 2.0)], [(9.0, 1.0)]])
    rng = np.random.default_rng(5)
    pos = rng.uniform(0, 9, (3, 2))
    ps = start_plan(plan, pos)
    cs = law.initial_state(3)
    for k in range(3):
        est = Estimate(t=np.full(3, 0.2 * k), position=pos, velocity=rng.normal(0, 0.1, (3, 2)),
                       heading=np.zeros(3), altitude=rng.uniform(0.5, 1.5, 3))
        whole = law.step(plan, ps, est, cs)
        idx = np.array([0, 2])
        sub = law.step(Plan(plan.waypoints[idx], plan.count[idx]),
                       type(ps)(ps.target[idx], ps.origin[idx], ps.done[idx]),
                       Estimate(*(np.asarray(f)[idx] for f in (est.t, est.position, est.velocity, est.heading,
                                                                est.altitude))), cs[idx])
        np.testing.assert_array_equal(sub.command, whole.command[idx])
        np.testing.assert_array_equal(sub.state, whole.state[idx])
        ps, cs = whole.plan_state, whole.state


def test_without_an_estimate_the_blimp_is_commanded_nothing():
    law = BlimpController()
    plan = Plan.from_lists([[(5.0, 5.0)]])
    ps = start_plan(plan, [[1.0, 1.0]])
    nan = np.full((1, 2), np.nan)
    out = law.step(plan, ps, Estimate(np.zeros(1), nan, nan, np.zeros(1), np.full(1, np.nan)), law.initial_state(1))
    assert np.array_equal(out.command, np.zeros((1, 3))) and not out.plan_state.done[0]
    assert np.isnan(out.cross_track).all()


# --- written as a user would ----------------------------------------------------------------------

def _private_imports(tree: ast.AST) -> list[str]:
    """Every import of a roverbed name that is not public: a module path with a ``_part``, a
    ``_name``, or a name its module does not list in ``__all__``."""
    import importlib

    bad = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name.split(".")[0] == "roverbed" and any(p.startswith("_") for p in a.name.split(".")):
                    bad.append(a.name)
        elif isinstance(node, ast.ImportFrom):
            mod = node.module or ""
            if node.level:
                bad.append(f"{'.' * node.level}{mod} (relative: reaches inside roverbed)")
                continue
            if mod.split(".")[0] != "roverbed":
                continue
            if any(p.startswith("_") for p in mod.split(".")):
                bad.append(mod)
                continue
            public = set(getattr(importlib.import_module(mod), "__all__", ()))
            for a in node.names:
                if a.name.startswith("_") or a.name not in public:
                    bad.append(f"{mod}:{a.name}")
    return bad


def test_the_examples_import_only_public_names_of_roverbed():
    files = sorted(EXAMPLES.glob("*.py"))
    assert {p.name for p in files} >= {"__init__.py", "blimp.py"}
    for p in files:
        assert _private_imports(ast.parse(p.read_text(encoding="utf-8"))) == [], p.name


def test_the_public_names_check_can_fail():
    tree = ast.parse("from roverbed.vehicles._base import as_batch\nfrom roverbed.vehicles import _need\n"
                     "from roverbed.control.guidance import wrap_angle\nimport roverbed._validate\n"
                     "from .blimp import Blimp\nfrom roverbed.vehicles import Vehicle\nimport numpy as np\n")
    assert _private_imports(tree) == ["roverbed.vehicles._base", "roverbed.vehicles:_need",
                                      "roverbed.control.guidance:wrap_angle", "roverbed._validate",
                                      ".blimp (relative: reaches inside roverbed)"]


# --- the mission --------------------------------------------------------------------------------

def test_the_blimp_missions_plugins_fly_its_plan_in_a_loop_of_our_own():
    """The mission's [vehicle] and [controller] tables build the blimp and its law, and those fly
    the mission's square (true state → controller → vehicle) within its duration."""
    import tomllib

    from roverbed.plugins import make_object
    from roverbed.schema import convert
    from roverbed.schema.mission import VehicleSpec

    data = tomllib.loads((SCENARIOS_DIR / "blimp_square.toml").read_text(encoding="utf-8"))
    blimp = convert(data["vehicle"], VehicleSpec, "blimp_square.toml").vehicle()
    c = data["controller"]   # the built-in settings a law of one's own is given, beside its params
    law = make_object(c["class"], {**c["params"], "speed_mps": c["speed_mps"],
                                   "acceptance_radius_m": c["acceptance_radius_m"]}, where="controller.class",
                      expect=Controller)
    assert isinstance(blimp, Blimp) and isinstance(law, BlimpController)
    assert data["sensor"]["height_m"] == law.receiver_height_m         # the law holds the body's altitude
    (rover,) = data["rover"]
    start = [[rover["start"][0], rover["start"][1], np.radians(rover["start"][2])]]
    states, t, ps = _fly(blimp, law, [tuple(w) for w in rover["waypoints"]], start, duration_s=data["duration_s"])
    assert ps.done.all()
    z = states[:, 0, 3]
    assert np.abs(z[t >= 15.0] - law.altitude_m).max() < 0.02


def test_roverbed_run_flies_the_blimp_mission_through_the_simulator(tmp_path, capsys):
    """The shipped mission end to end: iGPS fixes → onboard filter → BlimpController → Blimp, in
    the lockstep simulator; the log's truth (the simulated body) says it flew the square and held
    its altitude."""
    import json

    from roverbed.cli import main

    assert main(["run", "blimp_square", "--out", str(tmp_path)]) == 0
    assert "altitude_rms_m" in capsys.readouterr().out
    m = json.loads((tmp_path / "metrics.json").read_text())["rovers"]["1"]
    assert 45.0 < m["arrival_time_s"] < 70.0                  # 16 m at 0.3 m/s, four stops
    assert m["closure_error_m"] < 0.2                          # back at its start, within the radius
    assert m["altitude_settling_time_s"] < 15.0 and m["altitude_rms_m"] < 0.002
    assert (tmp_path / "altitude.png").stat().st_size > 10_000
    log = read_log(tmp_path / "run.mcap")
    tr = log.table("/rover/truth", ["time", "x", "y", "z"])
    track = np.column_stack([tr["x"][:, 0], tr["y"][:, 0]])
    for wp in SQUARE[:-1]:                                    # every corner passed within the radius
        assert np.hypot(*(track - wp).T).min() <= 0.2
    cm = log.table("/rover/command", ["command", "v"])
    assert cm["command"].shape[1:] == (1, 3) and np.isnan(cm["v"]).all()   # thrust, not wheels
    ran = np.isfinite(cm["command"][:, 0, 0])
    assert np.abs(cm["command"][ran, 0, :2]).max() <= 0.2 + 1e-9 and np.abs(cm["command"][ran, 0, 2]).max() <= 0.1
