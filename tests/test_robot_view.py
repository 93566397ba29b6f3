"""The 3D view's fast joint update equals viser's own update_cfg."""

from pathlib import Path

import numpy as np
import viser
from viser.extras import ViserUrdf

from station.robot.tracker import DualArmTracker
from station.robot.urdf import DUAL_URDF, revolute_joint_rotations
from station.ui.robot_view import _moving_joint_frames


def test_fast_joint_update_equals_update_cfg():
    server = viser.ViserServer(host="127.0.0.1", port=18_733, verbose=False)
    try:
        urdf = ViserUrdf(server, Path(DUAL_URDF), root_node_name="/robots")
        frames = _moving_joint_frames(urdf)
        assert frames is not None and len(frames) == 14
        tracker = DualArmTracker()
        for xy in [(0.0, -0.12), (0.03, 0.0), (-0.02, 0.1)]:
            tracker.update(xy, (0.0, -0.12))
        q = tracker.configuration()
        urdf.update_cfg(q)
        expected = [[np.array(f.wxyz) for f in fs] for fs in frames]
        urdf.update_cfg(np.zeros(14))
        for fs, wxyz in zip(frames, revolute_joint_rotations(q)):
            for f in fs:
                f.wxyz = tuple(wxyz)
        for fs, exp in zip(frames, expected):
            for f, e in zip(fs, exp):
                w = np.array(f.wxyz)
                assert min(np.abs(w - e).max(), np.abs(w + e).max()) < 1e-9  # q and -q
    finally:
        server.stop()
