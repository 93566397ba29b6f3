"""The README keeps its promises: two quick-start commands, CI runs the test one, every
command documented, short, and one home for each fact it links to."""

from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def _quick_start_commands():
    section = README.split("## Quick start", 1)[1].split("\n## ", 1)[0]
    blocks = section.split("```")[1::2]
    return [b.strip() for b in blocks]


def test_quick_start_has_exactly_two_commands_and_ci_runs_the_test_one():
    cmds = _quick_start_commands()
    assert len(cmds) == 2 and all("\n" not in c for c in cmds)
    assert "station serve" in cmds[0] and "pytest" in cmds[1]
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    assert cmds[1] in ci


def test_the_readme_says_how_to_run_the_fast_subset():
    assert 'python -m pytest -q -m "not slow"' in README


def test_every_cli_command_is_documented():
    from station.cli import build_parser

    sub = next(a for a in build_parser()._actions if a.dest == "command")
    for name in sub.choices:
        assert f"`station {name}" in README, name


def test_the_readme_is_short_and_links_the_documents():
    assert len(README.encode("utf-8")) <= 10_500
    for doc in ("operator", "protocols", "model", "udp", "data_dictionary", "development"):
        assert f"(docs/{doc}.md)" in README, doc
    assert "(bench/README.md)" in README


def test_the_wire_spec_and_the_dictionary_have_one_home():
    from station.loop import udp_input

    spec = (ROOT / "docs" / "udp.md").read_text()
    assert udp_input.PACKET.format in spec and udp_input.REPLY.format in spec
    assert not list((ROOT / "station").rglob("*.md"))  # no second copy inside the package
    # the README links them instead of carrying copies
    assert udp_input.PACKET.format not in README and udp_input.REPLY.format not in README
    assert "### `samples`" not in README
