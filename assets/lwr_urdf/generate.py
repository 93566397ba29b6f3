"""Write lwr4plus.urdf (one KUKA LWR 4+) and dual_lwr_table.urdf (the two-arm cell).

    python assets/lwr_urdf/generate.py           # rewrite both files in the package
    python assets/lwr_urdf/generate.py --check   # exit 1 if the committed files differ

The files are written to ``station/robot/lwr_urdf/``, the package data a wheel installs and
their one copy. The ``*.urdf`` next to this script are relative symlinks to them, so the
top-level path ``assets/lwr_urdf/`` shows the same files (``--check`` checks the links too).

Every number comes from :mod:`station.robot.lwr` (kinematics, limits, masses) and
:mod:`station.robot.cell` (table, base poses, monitor), the same constants the kinematics
module uses, so the URDF and :mod:`station.robot.kinematics` cannot drift apart
(``tests/test_robot_urdf.py`` checks that the committed files equal this output).

Geometry is primitive: each link is a KUKA-orange cylinder from its joint to the next,
pitch joints (A2, A3, A5) are grey spheres and roll joints (A1, E1, A4, A6) grey rings.
Inertials are those of the link cylinders (solid, uniform): for mass m, radius r and
length h about the centre, Ixx = Iyy = m (3 r^2 + h^2) / 12, Izz = m r^2 / 2; of a box
with sides a, b, c: Ixx = m (b^2 + c^2) / 12 and so on.
"""

from __future__ import annotations

import argparse
import math
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

HERE = Path(__file__).resolve().parent
PACKAGE_DIR = HERE.parents[1] / "station" / "robot" / "lwr_urdf"
"""Where the URDFs are written (the package data; ``HERE/*.urdf`` are symlinks to them)."""
sys.path.insert(0, str(HERE.parents[1]))

from station.robot import cell, lwr  # noqa: E402

SINGLE_NAME = "lwr4plus.urdf"
DUAL_NAME = "dual_lwr_table.urdf"
ARM_MATERIALS = {
    "kuka_orange": (1.0, 0.35, 0.0, 1.0),
    "joint_grey": (0.62, 0.62, 0.64, 1.0),
    "flange_dark": (0.18, 0.18, 0.2, 1.0),
}
CELL_MATERIALS = {
    **ARM_MATERIALS,
    "table_top": (0.78, 0.74, 0.66, 1.0),
    "table_leg": (0.35, 0.35, 0.37, 1.0),
    "monitor_black": (0.05, 0.05, 0.05, 1.0),
    "screen_grey": (0.25, 0.25, 0.25, 1.0),
}
HANDLE_RADIUS_M = 0.02
HANDLE_LENGTH_M = 0.06
HANDLE_MASS_KG = 0.2
RING_LENGTH_M = 0.02


def _num(v: float) -> str:
    """Short text of a float to 15 significant digits ('0.2005', '-1.5707963267949', '0')."""
    v = float(f"{float(v):.15g}")
    if v == 0.0:
        return "0"
    text = repr(v)
    return text[:-2] if text.endswith(".0") else text


def _vec(values) -> str:
    return " ".join(_num(v) for v in values)


def _origin(parent: ET.Element, xyz=(0.0, 0.0, 0.0), rpy=(0.0, 0.0, 0.0)) -> None:
    ET.SubElement(parent, "origin", xyz=_vec(xyz), rpy=_vec(rpy))


def _cylinder_inertia(m: float, r: float, h: float) -> tuple[float, float, float]:
    ixx = m * (3.0 * r * r + h * h) / 12.0
    return ixx, ixx, 0.5 * m * r * r


def _box_inertia(m: float, a: float, b: float, c: float) -> tuple[float, float, float]:
    return m * (b * b + c * c) / 12.0, m * (a * a + c * c) / 12.0, m * (a * a + b * b) / 12.0


def _inertial(link: ET.Element, mass: float, com, diag) -> None:
    el = ET.SubElement(link, "inertial")
    _origin(el, com)
    ET.SubElement(el, "mass", value=_num(mass))
    ixx, iyy, izz = diag
    ET.SubElement(el, "inertia", ixx=_num(ixx), ixy="0", ixz="0", iyy=_num(iyy), iyz="0",
                  izz=_num(izz))


def _visual(link: ET.Element, name: str, material: str, shape: str, xyz=(0.0, 0.0, 0.0),
            rpy=(0.0, 0.0, 0.0), collision: bool = True, **size) -> None:
    """A visual (and the same collision shape) of a primitive: box(size=...),
    cylinder(radius, length) or sphere(radius)."""
    attrs = {k: (_vec(v) if isinstance(v, tuple) else _num(v)) for k, v in size.items()}
    for tag in ("visual", "collision") if collision else ("visual",):
        el = ET.SubElement(link, tag, name=f"{link.get('name')}_{name}")
        _origin(el, xyz, rpy)
        geom = ET.SubElement(el, "geometry")
        ET.SubElement(geom, shape, **attrs)
        if tag == "visual":
            ET.SubElement(el, "material", name=material)


def _materials(robot: ET.Element, materials: dict) -> None:
    for name, rgba in materials.items():
        m = ET.SubElement(robot, "material", name=name)
        ET.SubElement(m, "color", rgba=_vec(rgba))


def _fixed(robot: ET.Element, name: str, parent: str, child: str, xyz, rpy=(0, 0, 0)) -> None:
    j = ET.SubElement(robot, "joint", name=name, type="fixed")
    _origin(j, xyz, rpy)
    ET.SubElement(j, "parent", link=parent)
    ET.SubElement(j, "child", link=child)


def add_arm(robot: ET.Element, prefix: str = "") -> str:
    """Append one arm's links and joints (names prefixed); returns its base link name."""
    radius, mass = lwr.LINK_RADIUS_M, lwr.LINK_MASS_KG
    offsets = lwr.OFFSETS_M
    names = [f"{prefix}base_link"] + [f"{prefix}link_{i}" for i in range(1, 8)]
    roll = {0, 2, 4, 6}  # joint indices turning about their link axis (z)
    for i, link_name in enumerate(names):
        link = ET.SubElement(robot, "link", name=link_name)
        if i < 7:  # base and links 1..6: a cylinder up to the next joint
            h, r = offsets[i], radius[i]
            _visual(link, "body", "kuka_orange", "cylinder", (0, 0, 0.5 * h), radius=r, length=h)
            if i in roll:  # the next joint turns about z: a grey ring at its plane
                _visual(link, "ring", "joint_grey", "cylinder", (0, 0, h - 0.5 * RING_LENGTH_M),
                        collision=False, radius=r + 0.004, length=RING_LENGTH_M)
            else:  # the next joint is a pitch joint: a grey sphere on it
                _visual(link, "joint", "joint_grey", "sphere", (0, 0, h), collision=False,
                        radius=lwr.JOINT_RADIUS_M)
            _inertial(link, mass[i], (0, 0, 0.5 * h), _cylinder_inertia(mass[i], r, h))
        else:  # link 7: the flange plate, just below the flange plane
            h, r = lwr.FLANGE_THICKNESS_M, lwr.FLANGE_RADIUS_M
            _visual(link, "plate", "flange_dark", "cylinder", (0, 0, -0.5 * h), radius=r, length=h)
            _inertial(link, mass[i], (0, 0, -0.5 * h), _cylinder_inertia(mass[i], r, h))
    for i, jname in enumerate(lwr.JOINT_NAMES):
        j = ET.SubElement(robot, "joint", name=f"{prefix}{jname}", type="revolute")
        _origin(j, (0, 0, offsets[i]))
        ET.SubElement(j, "parent", link=names[i])
        ET.SubElement(j, "child", link=names[i + 1])
        ET.SubElement(j, "axis", xyz=_vec(lwr.AXES[i]))
        lim = float(lwr.LIMITS_RAD[i])
        ET.SubElement(j, "limit", lower=_num(-lim), upper=_num(lim), effort="200",
                      velocity=_num(float(lwr.MAX_SPEED_RAD_S[i])))
    flange = ET.SubElement(robot, "link", name=f"{prefix}flange")
    _visual(flange, "handle", "flange_dark", "cylinder", (0, 0, 0.5 * HANDLE_LENGTH_M),
            radius=HANDLE_RADIUS_M, length=HANDLE_LENGTH_M)
    _inertial(flange, HANDLE_MASS_KG, (0, 0, 0.5 * HANDLE_LENGTH_M),
              _cylinder_inertia(HANDLE_MASS_KG, HANDLE_RADIUS_M, HANDLE_LENGTH_M))
    _fixed(robot, f"{prefix}flange_joint", names[7], f"{prefix}flange", (0, 0, 0))
    return names[0]


def single_arm() -> ET.Element:
    robot = ET.Element("robot", name="lwr4plus")
    _materials(robot, ARM_MATERIALS)
    add_arm(robot)
    return robot


def _box_link(robot: ET.Element, name: str, material: str, size, centre, mass: float) -> None:
    link = ET.SubElement(robot, "link", name=name)
    _visual(link, "box", material, "box", centre, size=tuple(size))
    _inertial(link, mass, centre, _box_inertia(mass, *size))


def dual_cell() -> ET.Element:
    """Table (root link ``table``, origin on the floor) + two arms + the virtual monitor."""
    robot = ET.Element("robot", name="dual_lwr_table")
    _materials(robot, CELL_MATERIALS)
    w, d, h = cell.TABLE_WIDTH_M, cell.TABLE_DEPTH_M, cell.TABLE_HEIGHT_M
    t, leg = cell.TABLE_TOP_THICKNESS_M, cell.TABLE_LEG_SIZE_M
    table = ET.SubElement(robot, "link", name="table")
    _visual(table, "top", "table_top", "box", (0, 0, h - 0.5 * t), size=(w, d, t))
    leg_h = h - t
    for k, (sx, sy) in enumerate(((-1, -1), (1, -1), (-1, 1), (1, 1))):
        xy = (sx * (0.5 * w - leg), sy * (0.5 * d - leg))
        _visual(table, f"leg{k}", "table_leg", "box", (*xy, 0.5 * leg_h),
                size=(leg, leg, leg_h))
    _inertial(table, cell.TABLE_MASS_KG, (0, 0, h - 0.5 * t),
              _box_inertia(cell.TABLE_MASS_KG, w, d, t))
    for side in cell.SIDES:
        base = add_arm(robot, f"{side}_")
        x, y = cell.BASE_XY_M[side]
        _fixed(robot, f"{side}_mount", "table", base, (x, y, h), (0, 0, cell.BASE_YAW_RAD))
    # the monitor: a post from the floor, the monitor body, and the screen on its front
    mx, my, mz = cell.MONITOR_CENTRE_M
    mw, md, mh = cell.MONITOR_SIZE_M
    sw, sd = cell.MONITOR_STAND_SIZE_M
    post_h = mz - 0.5 * mh
    _box_link(robot, "monitor_stand", "table_leg", (sw, sd, post_h), (0, 0, 0.5 * post_h),
              cell.MONITOR_STAND_MASS_KG)
    _fixed(robot, "monitor_stand_joint", "table", "monitor_stand", (mx, my + md, 0))
    _box_link(robot, "monitor", "monitor_black", (mw, md, mh), (0, 0, 0), cell.MONITOR_MASS_KG)
    _fixed(robot, "monitor_joint", "table", "monitor", (mx, my, mz))
    screen = ET.SubElement(robot, "link", name="monitor_screen")
    sw_, sh_ = cell.SCREEN_SIZE_M
    sdepth = cell.SCREEN_DEPTH_M
    # the screen frame: origin on the front face, z towards the participants (see cell)
    _visual(screen, "panel", "screen_grey", "box", (0, 0, -0.5 * sdepth), collision=False,
            size=(sw_, sh_, sdepth))
    _inertial(screen, 0.1, (0, 0, -0.5 * sdepth), _box_inertia(0.1, sw_, sh_, sdepth))
    T = cell.monitor_screen_pose()
    _fixed(robot, "monitor_screen_joint", "table", "monitor_screen", tuple(T[:3, 3]),
           (math.pi / 2, 0, 0))
    return robot


def render(robot: ET.Element, title: str) -> str:
    ET.indent(robot, space="  ")
    head = (f'<?xml version="1.0"?>\n<!-- {title}\n     Generated by assets/lwr_urdf/'
            'generate.py from station/robot/lwr.py and station/robot/cell.py; '
            'do not edit by hand. -->\n')
    return head + ET.tostring(robot, encoding="unicode") + "\n"


def outputs() -> dict[str, str]:
    """File name -> text of both URDFs."""
    return {
        SINGLE_NAME: render(single_arm(), "KUKA LWR 4+ (one arm), primitive geometry."),
        DUAL_NAME: render(dual_cell(), "Two KUKA LWR 4+ on a table facing the participants, "
                          "with a virtual monitor."),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="compare instead of writing")
    args = ap.parse_args(argv)
    stale = []
    for name, text in outputs().items():
        path = PACKAGE_DIR / name
        if args.check:
            if not path.exists() or path.read_text() != text:
                stale.append(str(path.relative_to(HERE.parents[1])))
            link = HERE / name
            if not link.is_symlink() or link.resolve() != path.resolve():
                stale.append(f"{link.relative_to(HERE.parents[1])} (not a symlink to {path.name})")
        else:
            path.parent.mkdir(exist_ok=True)
            path.write_text(text)
    if stale:
        print("out of date: " + ", ".join(stale) + " (run assets/lwr_urdf/generate.py)")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
