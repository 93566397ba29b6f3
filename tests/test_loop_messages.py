"""The messages across the loop process's boundary (station.loop.messages), fast, no loop:

* every :class:`LoopCommand` has one typed command message, and ``post`` of each sends it;
* what the spawned child unpickles (its entry point, its configuration, the commands)
  imports no heavy module: not the parent side, the session, the UI, pydantic or viser.
"""

from __future__ import annotations

import dataclasses
import subprocess
import sys
import typing

import pytest

from station.loop import messages
from station.loop.messages import (AbortTrial, ArmTrial, DisarmTrial, LoopCommand, PauseRunner,
                                   ResetStats, ResumeRunner, SetLanes, StopLoop)
from station.loop.process import LoopProcess


def test_every_command_has_one_frozen_message():
    classes = typing.get_args(messages.Command)
    assert sorted(c.command for c in classes) == sorted(LoopCommand)
    for cls in classes + typing.get_args(messages.Result):
        assert dataclasses.is_dataclass(cls) and cls.__dataclass_params__.frozen


def test_post_sends_the_typed_message_of_each_command():
    lp = LoopProcess(1000, 2.0, 8.0, ("browser",), on_trial=lambda done: None)
    sent: list = []
    try:
        lp._send = sent.append  # what would go down the command pipe
        lp.post(LoopCommand.ABORT)
        lp.post("abort", 0)
        lp.post(LoopCommand.DISARM)
        lp.post(LoopCommand.RESET_STATS, 3.0)
        lp.post(LoopCommand.PAUSE_RUNNER)
        lp.post(LoopCommand.RESUME_RUNNER)
        lp.set_lanes(((0,),), wait_s=0.0)
        with pytest.raises(ValueError):
            lp.post(LoopCommand.ABORT, 1)  # no lane 1 in a one-input loop: nothing sent
        assert sent == [AbortTrial(None), AbortTrial(0), DisarmTrial(None), ResetStats(3.0),
                        PauseRunner(), ResumeRunner(), SetLanes(((0,),), 1)]
    finally:
        del lp._send
        lp.stop()


_CHILD_IMPORTS = """
import pickle, sys
from multiprocessing.reduction import ForkingPickler
blob = bytes.fromhex(sys.argv[1])
loaded = pickle.loads(blob)
heavy = sorted(m for m in sys.modules if m == "station.loop.process"
               or m.split(".")[0] in ("pydantic", "viser", "scipy", "sqlite_utils")
               or m.startswith(("station.session", "station.ui", "station.store")))
print(len(loaded), ",".join(heavy))
"""


def test_what_the_child_unpickles_imports_nothing_heavy():
    from multiprocessing.reduction import ForkingPickler

    from station.loop.child import child_main
    from station.loop.messages import ChildConfig, DeviceSpec

    config = ChildConfig(1000, 2.0, 8.0, None, 1, (0.0, 0.0), 4, False,
                         inputs=(("browser",), ("device", DeviceSpec(port=0))))
    shipped = (child_main, config, ArmTrial(setup=None, tag_id=1), AbortTrial(), DisarmTrial(1),
               SetLanes(((0, 1),), 2), ResetStats(1.0), PauseRunner(), ResumeRunner(),
               StopLoop())
    blob = bytes(ForkingPickler.dumps(shipped))
    out = subprocess.run([sys.executable, "-c", _CHILD_IMPORTS, blob.hex()], check=True,
                         capture_output=True, text=True, timeout=60).stdout.split()
    assert out[0] == str(len(shipped))
    assert out[1:] == []  # no heavy module imported


def test_input_specs_are_typed_before_they_cross():
    from station.loop.messages import (BrowserInput, DeviceSpec, SimulatedInput, input_spec)

    spec = DeviceSpec(port=0)
    assert input_spec(("browser",)) == BrowserInput()
    assert input_spec(("simulated", "traits", 7)) == SimulatedInput("traits", 7)
    assert input_spec(("device", spec)) is spec
    assert input_spec(("device", "127.0.0.1", 9999)) == DeviceSpec("127.0.0.1", 9999)
    assert input_spec(spec) is spec
    for bad in (("mouse",), ("simulated", "traits"), (), "browser"):
        with pytest.raises(ValueError, match="unknown input spec"):
            input_spec(bad)
    with pytest.raises(ValueError, match="input 1: unknown input spec"):
        LoopProcess(1000, 2.0, 8.0, None, on_trial=lambda done: None,
                    inputs=(("browser",), ("joystick",)))
