"""Loading protocols: built-in names, paths, file identity, and `station protocol check|list`."""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest

from station.cli import main
from station.errors import ProtocolError
from station.protocol import list_builtin, load_protocol
from station.protocol.load import PACKAGE_PROTOCOLS_DIR, builtin_dir

REPO = Path(__file__).resolve().parents[1]
BUILTINS = ("demo", "dyad_obstacle", "hrc_obstacle")


def test_builtin_names_are_listed_from_the_package_folder() -> None:
    assert list_builtin() == list(BUILTINS)
    assert builtin_dir() == PACKAGE_PROTOCOLS_DIR


def test_the_top_level_protocols_folder_is_the_package_folder() -> None:
    # one copy: protocols/ is a relative symlink to station/protocol/builtin/ (what a wheel ships)
    top = REPO / "protocols"
    assert top.is_symlink() and not Path(top.readlink()).is_absolute()
    assert top.resolve() == PACKAGE_PROTOCOLS_DIR.resolve()
    assert sorted(p.stem for p in PACKAGE_PROTOCOLS_DIR.glob("*.toml")) == list(BUILTINS)


@pytest.mark.parametrize("name", BUILTINS)
def test_name_and_path_load_the_same_file(name: str) -> None:
    by_name = load_protocol(name)
    path = REPO / "protocols" / f"{name}.toml"
    by_path = load_protocol(path)
    assert by_name.name == by_path.name == name
    assert by_name.sha256 == by_path.sha256 == hashlib.sha256(path.read_bytes()).hexdigest()
    assert by_name.text == path.read_text(encoding="utf-8")
    assert by_name.protocol == by_path.protocol


def test_hrc_obstacle_is_the_papers_protocol() -> None:
    p = load_protocol("hrc_obstacle").protocol
    assert p.participants_per_session == 1
    assert [b.kind for b in p.blocks] == ["individual", "robot_follower", "robot_equal", "robot_leader"]
    assert [b.leader_coefficient for b in p.blocks] == [0.0, 0.75, 1.0, 1.25]
    assert [p.block_trial_count(i) for i in range(4)] == [45, 45, 45, 45]
    assert all(b.obstacles and not b.show_partner_plan for b in p.blocks)
    assert [b.counterbalance for b in p.blocks] == [False, True, True, True]
    assert p.counterbalancing.scheme == "balanced_complete"
    assert p.break_.duration_s == 300 and p.break_.tlx and p.tlx.enabled
    assert p.tlx.pairwise == "once_per_session" and p.tlx.step == 5
    assert p.fit.beta_range[0] > 1
    assert p.consent.version and len(p.consent.text.splitlines()) > 10


def test_dyad_obstacle_is_the_dyad_study() -> None:
    p = load_protocol("dyad_obstacle").protocol
    assert p.participants_per_session == 2
    assert [(b.kind, b.obstacles) for b in p.blocks] == [("individual", False), ("dyad", True)]
    assert [p.block_trial_count(i) for i in range(2)] == [90, 90]


def test_demo_is_short_and_shows_a_partner_plan() -> None:
    p = load_protocol("demo").protocol
    assert [b.kind for b in p.blocks] == ["individual", "robot_follower", "robot_equal", "robot_leader"]
    assert [p.block_trial_count(i) for i in range(4)] == [9, 9, 9, 9]
    assert p.break_.duration_s == 20
    assert sum(b.show_partner_plan for b in p.blocks) == 1


def test_unknown_name_lists_the_builtins() -> None:
    with pytest.raises(ProtocolError, match="unknown protocol 'hrc'.*demo, dyad_obstacle, hrc_obstacle"):
        load_protocol("hrc")


def test_missing_file_lists_the_builtins(tmp_path: Path) -> None:
    with pytest.raises(ProtocolError, match="no such file.*built-in protocols: demo, dyad_obstacle, hrc_obstacle"):
        load_protocol(tmp_path / "nope.toml")
    with pytest.raises(ProtocolError, match="is a directory"):
        load_protocol(tmp_path)


def test_invalid_toml_and_invalid_utf8_are_protocol_errors(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x\n', encoding="utf-8")
    with pytest.raises(ProtocolError, match=r"bad\.toml: not valid TOML"):
        load_protocol(bad)
    bad.write_bytes(b'name = "\xff"\n')
    with pytest.raises(ProtocolError, match=r"bad\.toml: not UTF-8"):
        load_protocol(bad)


def test_sha256_is_of_the_exact_bytes(tmp_path: Path) -> None:
    text = (REPO / "protocols" / "demo.toml").read_text(encoding="utf-8")
    a = tmp_path / "a.toml"
    b = tmp_path / "b.toml"
    a.write_text(text, encoding="utf-8")
    b.write_text(text + "\n# a comment changes the file, not the protocol\n", encoding="utf-8")
    la, lb = load_protocol(a), load_protocol(b)
    assert la.protocol == lb.protocol
    assert la.sha256 != lb.sha256
    assert la.sha256 == hashlib.sha256(a.read_bytes()).hexdigest()


def test_cli_check_good_file(capsys: pytest.CaptureFixture[str]) -> None:
    path = REPO / "protocols" / "hrc_obstacle.toml"
    assert main(["protocol", "check", str(path)]) == 0
    out, err = capsys.readouterr()
    sha = hashlib.sha256(path.read_bytes()).hexdigest()[:12]
    assert out.splitlines() == [out.strip()]
    assert out.startswith("OK hrc_obstacle: 4 blocks, 180 trials")
    assert sha in out and err == ""


def test_cli_check_bad_file_is_one_line_on_stderr(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    text = (REPO / "protocols" / "demo.toml").read_text(encoding="utf-8")
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("[break]\nduration_s = 20.0", "[break]\nduration_s = -20.0"), encoding="utf-8")
    assert main(["protocol", "check", str(bad)]) == 1
    out, err = capsys.readouterr()
    assert out == ""
    assert err.count("\n") == 1
    assert err.startswith("station: error: ")
    assert "break.duration_s: must be > 0 (got -20.0)" in err
    assert "Traceback" not in err


def test_cli_check_accepts_a_builtin_name(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["protocol", "check", "demo"]) == 0
    assert capsys.readouterr().out.startswith("OK demo: 4 blocks, 36 trials")


def test_cli_list(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["protocol", "list"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [line.split(":")[0] for line in lines] == list(BUILTINS)


def test_a_builtin_loads_from_the_package_folder() -> None:
    loaded = load_protocol("hrc_obstacle")
    assert loaded.path.parent == PACKAGE_PROTOCOLS_DIR
    assert loaded.sha256 == hashlib.sha256((REPO / "protocols" / "hrc_obstacle.toml").read_bytes()).hexdigest()

