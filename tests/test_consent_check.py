"""station protocol check warns when the consent text's counts differ from the blocks."""

import subprocess
import sys

from station.protocol.consent_check import consent_warnings
from station.protocol.load import builtin_dir, load_protocol


def _variant(tmp_path, old, new, name="v.toml"):
    text = (builtin_dir() / "hrc_obstacle.toml").read_text(encoding="utf-8")
    assert old in text
    path = tmp_path / name
    path.write_text(text.replace(old, new), encoding="utf-8")
    return path


def test_builtin_protocols_promise_what_they_run():
    for name in ("hrc_obstacle", "dyad_obstacle", "demo"):
        assert consent_warnings(load_protocol(name).protocol) == [], name


def test_fewer_repeats_or_another_set_count_are_warned(tmp_path):
    fewer = load_protocol(_variant(tmp_path, "repeats = 5", "repeats = 3")).protocol
    w = consent_warnings(fewer)
    assert len(w) == 1 and "4 sets of 45" in w[0] and "27+27+27+27" in w[0]
    three = load_protocol(_variant(tmp_path, "4 sets of 45", "three sets of 45", "t.toml")).protocol
    assert any("the protocol has 4 blocks" in x for x in consent_warnings(three))
    total = load_protocol(_variant(tmp_path, "You do 4 sets of 45 such movements",
                                   "You do 150 movements", "n.toml")).protocol
    assert any("150 movements" in x and "180 in all" in x for x in consent_warnings(total))


def test_the_cli_prints_the_warning_and_still_succeeds(tmp_path):
    path = _variant(tmp_path, "repeats = 5", "repeats = 3")
    out = subprocess.run([sys.executable, "-m", "station", "protocol", "check", str(path)],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0
    assert "warning: consent text says '4 sets of 45 such movements'" in out.stdout
