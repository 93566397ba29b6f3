"""IK: the start and the 9 targets within 1 mm tool-down, speed limits while following a
simulated trial at 60 Hz, saturation (no jumps) for unreachable targets."""

import math
import time

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from station.loop.core import StationCore, TrialSetup
from station.model.geometry import default_conditions
from station.model.participant import SimulatedParticipant, draw_population
from station.model.plant import PointMass
from station.model.trial import TrialRules
from station.robot import ArmTracker, DualArmTracker, IKSolver, home_configuration
from station.robot.ik import TOOL_DOWN, in_reach, project_into_reach, rotation_log
from station.robot.kinematics import flange_pose
from station.robot.lwr import LIMITS_RAD, MAX_SPEED_RAD_S
from station.robot.urdf import DUAL_JOINT_NAMES
from station.robot.workspace import DEFAULT_MAPPING, DEFAULT_START_XY, TaskPlaneMapping

DT = 1.0 / 60.0
START = DEFAULT_START_XY
STEP_LIMIT = MAX_SPEED_RAD_S * DT * (1 + 1e-12)


def task_points():
    """The start and the 9 default target centres (5/15/25 cm x 1/2/3 cm along +y)."""
    geoms = default_conditions(start_xy=START)
    assert len(geoms) == 9
    return [START] + [(g.target_x, g.target_y) for g in geoms]


def tool_down_angle(q) -> float:
    z = flange_pose(q)[:3, 2]
    return math.acos(max(-1.0, min(1.0, -z[2])))


def converge(solver, target, q, max_calls=600):
    """Call the solver until it is not saturated; checks every step against the limits."""
    for _ in range(max_calls):
        r = solver.solve(target, q)
        assert np.all(np.abs(r.q - q) <= solver.max_step_q * (1 + 1e-12))
        assert np.all(np.abs(r.q) <= LIMITS_RAD)
        q = r.q
        if not r.saturated:
            return r
    raise AssertionError(f"no convergence to {target}: {r}")


@pytest.mark.parametrize("xy", task_points())
def test_start_and_targets_within_1_mm_tool_down_inside_limits(xy):
    solver = IKSolver(DT)
    target = DEFAULT_MAPPING.to_base(*xy)
    r = converge(solver, target, home_configuration())
    assert r.reachable and not r.saturated
    assert np.linalg.norm(flange_pose(r.q)[:3, 3] - target) < 1e-3
    assert r.position_error_m < 1e-3
    assert tool_down_angle(r.q) < 1e-3
    assert np.all(np.abs(r.q) < LIMITS_RAD - math.radians(10))  # comfortably inside
    # converged: a further call does not move the arm
    again = solver.solve(target, r.q)
    assert again.iterations == 0 and np.array_equal(again.q, r.q)


def test_whole_task_region_is_comfortably_reachable():
    q = home_configuration()
    solver = IKSolver(1.0)  # no rate limit: jump between grid points
    for y in np.linspace(-0.135, 0.145, 8):
        for x in (-0.05, 0.0, 0.05):
            r = converge(solver, DEFAULT_MAPPING.to_base(x, y), q)
            assert r.position_error_m < 1e-4 and tool_down_angle(r.q) < 1e-3
            assert np.all(np.abs(r.q) < LIMITS_RAD - math.radians(12))
            q = r.q


def record_trials(n_people=2, seed=11):
    """Simulated trials of all 9 conditions (1 kHz samples: t, x, y in task coordinates)."""
    out = []
    for i, traits in enumerate(draw_population(n_people, seed)):
        for g in default_conditions(start_xy=START):
            plant = PointMass(2.0, 8.0)
            plant.place(g.start_x, g.start_y)
            core = StationCore(plant, 1e-3, [SimulatedParticipant(traits, seed=100 + i)])
            core.arm(TrialSetup(g, TrialRules()))
            for _ in range(40_000):
                done = core.step()
                if done is not None:
                    break
            assert done is not None
            out.append((g, np.array([(s[0], s[2], s[3]) for s in done.samples])))
    return out


def test_following_simulated_trials_at_60_hz_keeps_joint_speeds_inside_the_limits():
    lags, unsaturated_errors, n_frames, n_saturated = [], [], 0, 0
    for g, s in record_trials():
        frames = np.arange(0.0, s[-1, 0], DT)
        xy = s[np.searchsorted(s[:, 0], frames), 1:]
        arm = ArmTracker(DT)
        for x, y in xy:
            q_prev = arm.q.copy()
            r = arm.update(x, y)
            assert np.all(np.abs(r.q - q_prev) <= STEP_LIMIT)  # never above speed * dt
            assert np.all(np.abs(r.q) <= LIMITS_RAD)
            assert r.reachable
            if r.saturated:
                n_saturated += 1
            else:
                unsaturated_errors.append(r.position_error_m)
            lags.append(r.position_error_m)
            n_frames += 1
        # back at the start at the end of the trial: on target again
        r = arm.update(*xy[-1])
        assert r.position_error_m < 1e-3 and tool_down_angle(r.q) < 1e-2
    assert max(unsaturated_errors) < 1e-4
    assert np.median(lags) < 1e-4
    # fast 25 cm reaches (~1 m/s peaks) need more than the LWR's joint speeds along the
    # reach direction: the arm lags there, but only briefly and by a few cm
    assert n_saturated / n_frames < 0.15
    assert max(lags) < 0.06


def test_unreachable_target_saturates_without_jumps():
    solver = IKSolver(DT)
    q = home_configuration()
    far = np.array([3.0, 0.0, 0.5])  # 3 m away
    assert not in_reach(far)
    steps = []
    for _ in range(400):
        r = solver.solve(far, q)
        step = np.abs(r.q - q)
        assert np.all(step <= STEP_LIMIT) and np.all(np.abs(r.q) <= LIMITS_RAD)
        assert r.saturated and not r.reachable
        steps.append(step.max())
        q = r.q
    assert max(steps[:5]) > 0.99 * (MAX_SPEED_RAD_S * DT).min()  # it moved at the limit...
    assert max(steps[-50:]) < 1e-9  # ...and came to rest, stretched towards it (no chatter)
    p = flange_pose(q)[:3, 3]
    assert np.allclose(p, project_into_reach(far), atol=1e-4)
    assert tool_down_angle(q) < 1e-3


def test_a_sudden_jump_is_followed_at_the_speed_limit_then_met():
    solver = IKSolver(DT)
    q = home_configuration()
    target = DEFAULT_MAPPING.to_base(0.0, 0.13)  # 25 cm in one frame
    r = solver.solve(target, q)
    assert r.saturated and r.rate_limited and r.reachable
    assert np.isclose(np.max(np.abs(r.q - q) / (MAX_SPEED_RAD_S * DT)), 1.0)
    r = converge(solver, target, r.q)
    assert r.position_error_m < 1e-5


def test_speed_fraction_scales_the_limit():
    solver = IKSolver(DT, speed_fraction=0.5)
    q = home_configuration()
    r = solver.solve(DEFAULT_MAPPING.to_base(0.0, 0.13), q)
    assert np.max(np.abs(r.q - q) / (MAX_SPEED_RAD_S * DT)) == pytest.approx(0.5)


def test_solve_is_fast():
    solver = IKSolver(DT)
    q = home_configuration()
    times = []
    for k in range(300):
        target = DEFAULT_MAPPING.to_base(0.02 * math.sin(k / 9), -0.12 + 0.002 * k / 3)
        t0 = time.thread_time()  # CPU time: other load on the machine does not count
        r = solver.solve(target, q)
        times.append(time.thread_time() - t0)
        q = r.q
    assert np.median(times) < 1e-3  # measured ~0.13 ms (bench/bench_robot.py)


def test_rotation_log_matches_scipy_including_near_pi():
    rng = np.random.default_rng(5)
    rots = list(Rotation.random(50, random_state=1))
    for angle in (0.0, 1e-9, 1e-4, math.pi - 1e-7, math.pi):
        axis = rng.normal(size=3)
        rots.append(Rotation.from_rotvec(axis / np.linalg.norm(axis) * angle))
    for rot in rots:
        v = np.array(rotation_log(rot.as_matrix()))
        back = Rotation.from_rotvec(v).as_matrix()
        assert np.allclose(back, rot.as_matrix(), atol=1e-6)
        assert np.linalg.norm(v) <= math.pi + 1e-9


def test_bad_inputs_raise_value_errors():
    solver = IKSolver(DT)
    q = home_configuration()
    with pytest.raises(ValueError):
        solver.solve([np.nan, 0.0, 0.5], q)
    with pytest.raises(ValueError):
        solver.solve([0.5, 0.0], q)
    with pytest.raises(ValueError):
        solver.solve([0.5, 0.0, 0.5], q[:6])
    with pytest.raises(ValueError):
        solver.solve([0.5, 0.0, 0.5], np.full(7, 3.0))  # outside the joint limits
    with pytest.raises(ValueError):
        IKSolver(0.0)
    with pytest.raises(ValueError):
        IKSolver(DT, tool_rotation=np.eye(3) * 2)


def test_mapping_round_trip_and_orientation():
    m = TaskPlaneMapping()
    for x, y in task_points():
        assert m.to_task(m.to_base(x, y)) == pytest.approx((x, y), abs=1e-15)
    assert np.allclose(m.to_base_many(task_points()), [m.to_base(*p) for p in task_points()])
    # task +y is a push towards the robot (base -x), task +x the participant's right (base +y)
    d = m.to_base(0.0, 0.1) - m.to_base(0.0, 0.0)
    assert np.allclose(d, (-0.1, 0.0, 0.0))
    d = m.to_base(0.1, 0.0) - m.to_base(0.0, 0.0)
    assert np.allclose(d, (0.0, 0.1, 0.0))
    home = home_configuration()
    assert np.allclose(flange_pose(home)[:3, 3], m.to_base(*START), atol=1e-5)
    assert np.allclose(flange_pose(home)[:3, :3], TOOL_DOWN, atol=1e-3)
    with pytest.raises(ValueError):
        home_configuration(TaskPlaneMapping(reach_m=2.0))


def test_dual_tracker_configuration_order():
    t = DualArmTracker()
    res = t.update((0.0, -0.1), (0.01, -0.11))
    assert set(res) == {"left", "right"}
    q = t.configuration()
    assert q.shape == (14,) and len(DUAL_JOINT_NAMES) == 14
    assert np.array_equal(q[:7], t.arms["left"].q) and np.array_equal(q[7:], t.arms["right"].q)
    t.reset()
    assert np.allclose(t.configuration()[:7], home_configuration())
