"""urdf/walker.urdf agrees with config/walkassist.yaml and with the frames and joints the nodes use."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
import yaml

from walkassist_ros.control.params import Config, load_config

ROOT = Path(__file__).resolve().parents[1]
URDF = ROOT / 'urdf' / 'walker.urdf'
#: nodes/topics.py's names, repeated so that this test needs no rclpy.
WHEEL_NAMES = ('wheel_right', 'wheel_left')
FRAME_BASE = 'base_link'


def _floats(text: str | None) -> list[float]:
    return [float(v) for v in (text or '').split()]


@pytest.fixture(scope='module')
def robot() -> ET.Element:
    return ET.parse(URDF).getroot()


def _joints(robot: ET.Element) -> dict[str, ET.Element]:
    return {j.get('name', ''): j for j in robot.findall('joint')}


def test_the_urdf_is_one_tree_rooted_at_base_link(robot: ET.Element) -> None:
    """Every link but base_link has exactly one parent joint, every joint names existing links, no cycles."""
    links = {link.get('name') for link in robot.findall('link')}
    parent_of: dict[str, str] = {}
    for joint in robot.findall('joint'):
        parent, child = joint.find('parent').get('link'), joint.find('child').get('link')  # type: ignore[union-attr]
        assert parent in links and child in links, joint.get('name')
        assert child not in parent_of, f'{child} has two parents'
        parent_of[str(child)] = str(parent)
    assert links - set(parent_of) == {FRAME_BASE}
    for link in links:
        seen = set()
        while link != FRAME_BASE:
            assert link not in seen, f'cycle through {link}'
            seen.add(link)
            link = parent_of[link]


def test_wheel_joints_are_continuous_and_named_as_in_wheel_states(robot: ET.Element) -> None:
    """wheel_right and wheel_left are continuous joints on base_link, axis +y, so wheel_states drives them."""
    joints = _joints(robot)
    for name in WHEEL_NAMES:
        assert name in joints, f'no joint {name}'
        joint = joints[name]
        assert joint.get('type') == 'continuous'
        assert joint.find('parent').get('link') == FRAME_BASE  # type: ignore[union-attr]
        assert _floats(joint.find('axis').get('xyz')) == [0.0, 1.0, 0.0]  # type: ignore[union-attr]
    movable = [n for n, j in joints.items() if j.get('type') != 'fixed']
    assert sorted(movable) == sorted(WHEEL_NAMES)  # robot_state_publisher gets states for all of them


@pytest.mark.parametrize('source', ['config/walkassist.yaml', 'library defaults'])
def test_wheel_radius_and_half_track_are_the_parameters(robot: ET.Element, source: str) -> None:
    """Wheel joints at y = -b (right) and +b (left), z = r; wheel cylinders of radius r: r, b of the config."""
    if source == 'library defaults':
        config = Config()
    else:
        config = load_config(ROOT / source)
        raw = yaml.safe_load((ROOT / source).read_text(encoding='utf-8'))['/**']['ros__parameters']['robot']
        assert (raw['wheel_radius'], raw['half_track']) == (config.robot.wheel_radius, config.robot.half_track)
    r, b = config.robot.wheel_radius, config.robot.half_track
    joints = _joints(robot)
    links = {link.get('name'): link for link in robot.findall('link')}
    for name, side in zip(WHEEL_NAMES, (-1.0, 1.0)):
        x, y, z = _floats(joints[name].find('origin').get('xyz'))  # type: ignore[union-attr]
        assert (x, y, z) == pytest.approx((0.0, side * b, r), abs=1e-12)
        child = links[joints[name].find('child').get('link')]  # type: ignore[union-attr]
        cylinders = child.findall('./visual/geometry/cylinder') + child.findall('./collision/geometry/cylinder')
        assert len(cylinders) == 2
        for cyl in cylinders:
            assert float(cyl.get('radius', 'nan')) == pytest.approx(r, abs=1e-12)
        # the cylinder axis along y: rolled by pi/2 about x
        for origin in child.findall('./visual/origin') + child.findall('./collision/origin'):
            assert _floats(origin.get('rpy')) == pytest.approx([math.pi / 2, 0.0, 0.0])


def test_casters_handles_and_the_force_sensor_frame_exist(robot: ET.Element) -> None:
    """Two casters on the ground in front, two handles and the force sensor frame above them."""
    links = {link.get('name') for link in robot.findall('link')}
    for name in ('caster_right_link', 'caster_left_link', 'handle_right_link', 'handle_left_link',
                 'force_sensor_link', 'slope_sensor_link'):
        assert name in links
    joints = _joints(robot)
    for name in ('caster_right_joint', 'caster_left_joint'):
        x, _, z = _floats(joints[name].find('origin').get('xyz'))  # type: ignore[union-attr]
        child = next(link for link in robot.findall('link')
                     if link.get('name') == joints[name].find('child').get('link'))  # type: ignore[union-attr]
        radius = float(child.find('./visual/geometry/cylinder').get('radius'))  # type: ignore[union-attr]
        assert x > 0.0 and z == pytest.approx(radius)  # in front, touching the ground
