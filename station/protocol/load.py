"""Read a protocol TOML file (or a built-in protocol by name) into a validated model.

The built-in protocols are the files ``station/protocol/builtin/<name>.toml`` inside the
package; that folder is their one source (the top-level ``protocols/`` of a checkout is a
symlink to it, and a wheel carries it as package data). A name is looked up there; a path
(``protocols/demo.toml`` or any other file) is read as given.
"""

from __future__ import annotations

import hashlib
import os
import tomllib
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from station.errors import ProtocolError
from station.protocol._issues import ProtocolValidationError, issues_from_validation_error
from station.protocol.models import Protocol
from station.protocol.robot_model import RobotModel, robot_models

_HERE = Path(__file__).resolve().parent
PACKAGE_PROTOCOLS_DIR = _HERE / "builtin"
"""The built-in protocols (the one copy; ``protocols/`` of a checkout links here)."""


@dataclass(frozen=True)
class LoadedProtocol:
    """A validated protocol and the exact file it came from.

    ``text`` is the file's exact text and ``sha256`` the hex digest of its bytes; sessions
    store both name and digest so a result can always be traced to the protocol that made it.
    """

    protocol: Protocol
    name: str
    path: Path
    text: str
    sha256: str
    #: protocol block index -> the robot_model file's fit driving that robot block
    #: (:mod:`station.protocol.robot_model`; read and checked when the file is loaded)
    robot_models: Mapping[int, RobotModel] = field(default_factory=dict)

    @property
    def sha256_short(self) -> str:
        """First 12 hex digits of ``sha256`` (for one-line summaries)."""
        return self.sha256[:12]


MAX_NESTING = 8
"""Deepest nesting of tables and arrays a protocol file may have (the deepest real one is
``[[blocks]]`` with a two-number array: 3)."""


def nesting_depth(value: Any) -> int:
    """Levels of tables and arrays in a parsed TOML value (a scalar: 0), without
    recursion, so any depth tomllib returned can be measured."""
    deepest, stack = 0, [(value, 0)]
    while stack:
        item, depth = stack.pop()
        children: Iterable[Any]
        if isinstance(item, Mapping):
            children = item.values()
        elif isinstance(item, list | tuple):
            children = item
        else:
            continue
        deepest = max(deepest, depth + 1)
        if depth + 1 <= MAX_NESTING:  # deeper than the limit: that is all we need to know
            stack.extend((child, depth + 1) for child in children)
    return deepest


def builtin_dir() -> Path:
    """The directory built-in protocols are read from (see the module docstring)."""
    return PACKAGE_PROTOCOLS_DIR


def list_builtin() -> list[str]:
    """Names of the built-in protocols, sorted (``["demo", "dyad_obstacle", "hrc_obstacle"]``)."""
    directory = builtin_dir()
    if not directory.is_dir():
        return []
    return sorted(p.stem for p in directory.glob("*.toml") if p.is_file())


def _display(path: Path) -> str:
    """``path`` relative to the working directory when it lies below it, else absolute."""
    try:
        return str(path.resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)


def _builtin_hint() -> str:
    names = list_builtin()
    return f"built-in protocols: {', '.join(names)}" if names else "no built-in protocols are installed"


def _looks_like_path(text: str) -> bool:
    return text.endswith(".toml") or os.sep in text or "/" in text or text.startswith(".")


def resolve_protocol_path(name_or_path: str | os.PathLike[str]) -> Path:
    """The file for a built-in name or a path; :class:`ProtocolError` lists the built-ins.

    A string that names an existing file, ends in ``.toml`` or contains a path separator is a
    path; anything else is a built-in name. A name the file system refuses (too long, NUL
    bytes, no permission to look) is a ProtocolError as well, never an OSError.
    """
    try:
        return _resolve(name_or_path)
    except (OSError, ValueError) as exc:
        shown = str(name_or_path)
        shown = shown if len(shown) <= 80 else shown[:77] + "..."
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        raise ProtocolError(f"{shown!r}: not a usable protocol name or path ({reason}; "
                            f"{_builtin_hint()})") from None


def _resolve(name_or_path: str | os.PathLike[str]) -> Path:
    if isinstance(name_or_path, os.PathLike) or _looks_like_path(str(name_or_path)) \
            or Path(name_or_path).is_file():
        path = Path(name_or_path)
        if not path.is_file():
            what = "is a directory, not a file" if path.is_dir() else "no such file"
            raise ProtocolError(f"{_display(path)}: {what} ({_builtin_hint()})")
        return path
    name = str(name_or_path)
    path = builtin_dir() / f"{name}.toml"
    if not path.is_file():
        raise ProtocolError(f"unknown protocol {name!r}: not a file and not a built-in ({_builtin_hint()})")
    return path


def parse_protocol(data: Mapping[str, Any], source: str = "<protocol>") -> Protocol:
    """Validate a TOML-shaped mapping; every problem becomes one line of a ProtocolError.

    Raises :class:`~station.protocol.ProtocolValidationError` (a ProtocolError) whose message
    is ``<source>: <key path>: <problem>`` per problem and whose ``issues`` lists them.
    """
    try:
        return Protocol.model_validate(dict(data))
    except ValidationError as exc:
        issues = issues_from_validation_error(exc, Protocol)
        raise ProtocolValidationError(source, issues) from None


def load_protocol(name_or_path: str | os.PathLike[str]) -> LoadedProtocol:
    """Load and validate a built-in protocol by name, or any protocol TOML file by path."""
    path = resolve_protocol_path(name_or_path)
    source = _display(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ProtocolError(f"{source}: cannot read: {exc.strerror or exc}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ProtocolError(f"{source}: not UTF-8 text (byte {exc.start})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ProtocolError(f"{source}: not valid TOML: {exc}") from None
    except RecursionError:  # tomllib parses nested arrays and tables recursively
        raise ProtocolError(f"{source}: arrays or tables nested too deep (a protocol nests "
                            f"at most {MAX_NESTING} levels)") from None
    depth = nesting_depth(data)
    if depth > MAX_NESTING:
        raise ProtocolError(f"{source}: arrays or tables nested {depth} deep (a protocol "
                            f"nests at most {MAX_NESTING} levels)")
    protocol = parse_protocol(data, source)
    return LoadedProtocol(
        protocol=protocol,
        name=protocol.name,
        path=path,
        text=text,
        sha256=hashlib.sha256(raw).hexdigest(),
        robot_models=robot_models(protocol, path.parent, source),
    )


__all__ = [
    "LoadedProtocol",
    "PACKAGE_PROTOCOLS_DIR",
    "builtin_dir",
    "list_builtin",
    "load_protocol",
    "parse_protocol",
    "resolve_protocol_path",
]
