"""The LWR URDFs: generated from the constants, parse with yourdfpy, agree with our FK."""

import importlib.util
import math

import numpy as np
import pytest
import yourdfpy

from station.robot import cell, kinematics, lwr
from station.robot.urdf import PACKAGE_ASSET_DIR, REPO_ASSET_DIR
from station.robot.urdf import ASSET_DIR, DUAL_JOINT_NAMES, DUAL_URDF, SINGLE_URDF, load_urdf


def _generator():
    spec = importlib.util.spec_from_file_location("lwr_generate", ASSET_DIR / "generate.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def single():
    return yourdfpy.URDF.load(str(SINGLE_URDF), build_scene_graph=True, load_meshes=False)


@pytest.fixture(scope="module")
def dual():
    return yourdfpy.URDF.load(str(DUAL_URDF), build_scene_graph=True, load_meshes=False)


def test_a_checkout_reads_its_own_assets_folder():
    assert ASSET_DIR == REPO_ASSET_DIR and DUAL_URDF.parent == REPO_ASSET_DIR


def test_committed_files_equal_the_generator_output():
    gen = _generator()
    for name, text in gen.outputs().items():
        assert (ASSET_DIR / name).read_text() == text, f"{name} is stale: run generate.py"
        # one copy: assets/lwr_urdf/*.urdf are relative symlinks to the package's files
        link = REPO_ASSET_DIR / name
        assert link.is_symlink() and not link.readlink().is_absolute(), name
        assert link.resolve() == (PACKAGE_ASSET_DIR / name).resolve(), name
    assert sorted(p.name for p in PACKAGE_ASSET_DIR.glob("*.urdf")) == sorted(gen.outputs())
    assert gen.main(["--check"]) == 0


def test_single_arm_joints_axes_limits(single):
    assert single.actuated_joint_names == list(lwr.JOINT_NAMES)
    for i, name in enumerate(lwr.JOINT_NAMES):
        j = single.joint_map[name]
        assert j.type == "revolute"
        assert np.allclose(j.axis, lwr.AXES[i])
        assert np.allclose(j.origin[:3, 3], (0, 0, lwr.OFFSETS_M[i]))
        assert j.limit.lower == pytest.approx(-math.radians(lwr.LIMITS_DEG[i]), abs=1e-12)
        assert j.limit.upper == pytest.approx(math.radians(lwr.LIMITS_DEG[i]), abs=1e-12)
        assert j.limit.velocity == pytest.approx(math.radians(lwr.MAX_SPEED_DEG_S[i]), abs=1e-12)
    assert "flange" in single.link_map and single.joint_map["flange_joint"].type == "fixed"
    assert single.base_link == "base_link"


def test_dual_setup_has_14_actuated_joints_in_the_documented_order(dual):
    assert len(dual.actuated_joints) == 14
    assert tuple(dual.actuated_joint_names) == DUAL_JOINT_NAMES
    for link in ("table", "monitor", "monitor_screen", "left_flange", "right_flange"):
        assert link in dual.link_map
    assert dual.base_link == "table"


def test_flange_at_zero_is_1_1785_m_above_its_base(single, dual):
    assert lwr.FLANGE_HEIGHT_M == pytest.approx(1.1785, abs=1e-12)
    assert np.allclose(kinematics.flange_pose(np.zeros(7)), np.array(
        [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 1.1785], [0, 0, 0, 1]]), atol=1e-12)
    single.update_cfg(np.zeros(7))
    T = single.get_transform("flange", "base_link")
    assert np.allclose(T[:3, 3], (0, 0, 1.1785), atol=1e-12)
    dual.update_cfg(np.zeros(14))
    for side in cell.SIDES:
        T = dual.get_transform(f"{side}_flange", f"{side}_base_link")
        assert np.allclose(T[:3, 3], (0, 0, 1.1785), atol=1e-12)
        W = dual.get_transform(f"{side}_flange", "table")
        assert W[2, 3] == pytest.approx(cell.TABLE_HEIGHT_M + 1.1785, abs=1e-12)
        assert np.allclose(W[:2, 3], cell.BASE_XY_M[side], atol=1e-12)


def test_yourdfpy_fk_agrees_with_our_kinematics_at_random_q(single, dual):
    rng = np.random.default_rng(42)
    for _ in range(25):
        q = rng.uniform(-1.0, 1.0, 7) * lwr.LIMITS_RAD
        single.update_cfg(q)
        assert np.abs(single.get_transform("flange", "base_link")
                      - kinematics.flange_pose(q)).max() < 1e-9
        frames = kinematics.joint_frames(q)
        for i in range(7):
            T = single.get_transform(f"link_{i + 1}", "base_link")
            assert np.abs(T - frames[i]).max() < 1e-9
        q14 = rng.uniform(-1.0, 1.0, 14) * np.tile(lwr.LIMITS_RAD, 2)
        dual.update_cfg(q14)
        for k, side in enumerate(cell.SIDES):
            ours = cell.base_pose(side) @ kinematics.flange_pose(q14[7 * k: 7 * k + 7])
            assert np.abs(dual.get_transform(f"{side}_flange", "table") - ours).max() < 1e-9


def test_chain_equals_the_standard_dh_parameters():
    rng = np.random.default_rng(7)
    for _ in range(50):
        q = rng.uniform(-1.0, 1.0, 7) * lwr.LIMITS_RAD
        assert np.abs(kinematics.flange_pose(q) - kinematics.dh_flange_pose(q)).max() < 1e-12


def test_jacobian_matches_finite_differences():
    rng = np.random.default_rng(3)
    h = 1e-7
    for _ in range(10):
        q = rng.uniform(-1.0, 1.0, 7) * lwr.LIMITS_RAD
        T0 = kinematics.flange_pose(q)
        J = kinematics.jacobian(q)
        for i in range(7):
            dq = np.zeros(7)
            dq[i] = h
            T1 = kinematics.flange_pose(q + dq)
            dR = T1[:3, :3] @ T0[:3, :3].T
            w = np.array((dR[2, 1] - dR[1, 2], dR[0, 2] - dR[2, 0], dR[1, 0] - dR[0, 1])) / (2 * h)
            assert np.allclose(J[:3, i], (T1[:3, 3] - T0[:3, 3]) / h, atol=1e-6)
            assert np.allclose(J[3:, i], w, atol=1e-6)


def test_inertials_are_physical(single, dual):
    for robot in (single, dual):
        for link in robot.robot.links:
            assert link.inertial is not None, link.name
            m = link.inertial.mass
            I = link.inertial.inertia
            eig = np.linalg.eigvalsh(I)
            assert m > 0 and np.all(eig > 0), link.name
            a, b, c = eig
            assert a + b >= c and a + c >= b and b + c >= a, link.name  # triangle inequality
    arm_mass = sum(link.inertial.mass for link in single.robot.links)
    assert 10.0 < arm_mass < 20.0  # the real LWR 4+ weighs about 16 kg


def test_materials_kuka_orange_links_and_grey_joints(single):
    colours = {m.name: m.color.rgba for m in single.robot.materials}
    assert colours["kuka_orange"][0] == 1.0 and colours["kuka_orange"][2] == 0.0
    used = {v.material.name for link in single.robot.links for v in link.visuals}
    assert {"kuka_orange", "joint_grey"} <= used
    # every visual resolves to a colour, so viewers draw the URDF colours
    for link in single.robot.links:
        for v in link.visuals:
            assert v.material.name in colours


def test_monitor_screen_frame_is_documented_pose(dual):
    dual.update_cfg(np.zeros(14))
    T = dual.get_transform("monitor_screen", "table")
    assert np.abs(T - cell.monitor_screen_pose()).max() < 1e-12
    # screen x = world x, screen y = world up, normal towards the participants (-y)
    assert np.allclose(T[:3, :3], [[1, 0, 0], [0, 0, -1], [0, 1, 0]], atol=1e-12)


def test_arms_face_the_participants():
    for side in cell.SIDES:
        T = cell.base_pose(side)
        assert np.allclose(T[:3, 0], (0, -1, 0), atol=1e-12)  # base forward = world -y
    assert cell.base_pose("left")[0, 3] < 0 < cell.base_pose("right")[0, 3]


def test_load_urdf_helper_and_bad_side():
    u = load_urdf(DUAL_URDF, build_scene_graph=False)
    assert len(u.actuated_joint_names) == 14
    with pytest.raises(ValueError):
        cell.base_pose("middle")
    with pytest.raises(ValueError):
        kinematics.flange_pose(np.zeros(6))


def test_viser_urdf_accepts_the_dual_urdf():
    import viser
    from pathlib import Path

    from viser.extras import ViserUrdf

    from station.robot import DualArmTracker

    server = viser.ViserServer(host="127.0.0.1", port=_free_port(), verbose=False)
    try:
        urdf = ViserUrdf(server, Path(DUAL_URDF), root_node_name="/robots")
        assert urdf.get_actuated_joint_names() == DUAL_JOINT_NAMES
        tracker = DualArmTracker()
        tracker.update((0.0, -0.1), (0.01, -0.1))
        urdf.update_cfg(tracker.configuration())
    finally:
        server.stop()


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_revolute_joint_rotations_equal_the_urdf_joint_transforms(dual):
    from scipy.spatial.transform import Rotation

    from station.robot.urdf import revolute_joint_rotations

    rng = np.random.default_rng(9)
    q = rng.uniform(-1.0, 1.0, 14) * np.tile(lwr.LIMITS_RAD, 2)
    dual.update_cfg(q)
    W = revolute_joint_rotations(q)
    for name, w in zip(DUAL_JOINT_NAMES, W):
        j = dual.joint_map[name]
        T = dual.get_transform(j.child, j.parent)
        x, y, z, w0 = Rotation.from_matrix(T[:3, :3]).as_quat()
        assert abs(abs(np.dot((w0, x, y, z), w)) - 1.0) < 1e-12
        assert np.allclose(T[:3, 3], j.origin[:3, 3], atol=1e-15)
    with pytest.raises(ValueError):
        revolute_joint_rotations(np.zeros(7))
