"""The README keeps its promises: two quick-start commands, CI runs the test one, dictionary current."""

from pathlib import Path

from station.store.dictionary import render_markdown

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def _quick_start_commands():
    section = README.split("## Quick start", 1)[1].split("\n## ", 1)[0]
    blocks = section.split("```")[1::2]
    return [b.strip() for b in blocks]


def test_quick_start_has_exactly_two_commands_and_ci_runs_the_test_one():
    cmds = _quick_start_commands()
    assert len(cmds) == 2 and all("\n" not in c for c in cmds)
    assert "pytest" in cmds[1]
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    assert cmds[1] in ci


def _section(tag):
    return README.split(f"<!-- {tag}:start -->\n", 1)[1].split(f"<!-- {tag}:end -->", 1)[0]


def test_data_dictionary_section_is_current():
    assert _section("data-dictionary").strip() == render_markdown().strip()


def test_udp_protocol_section_is_the_protocol_document():
    doc = (ROOT / "station" / "loop" / "UDP_PROTOCOL.md").read_text()
    doc = doc.replace("## External device", "### External device", 1).replace("\n### ", "\n#### ")
    assert _section("udp-protocol").strip() == doc.strip()


def test_every_cli_command_is_documented():
    from station.cli import build_parser

    sub = next(a for a in build_parser()._actions if a.dest == "command")
    for name in sub.choices:
        assert f"`station {name}" in README, name
