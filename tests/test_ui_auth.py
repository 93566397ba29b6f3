"""Operator token file and login throttle (station.ui.auth)."""

from __future__ import annotations

import os
import stat

import pytest

from station.ui.auth import (
    LoginThrottle,
    TokenFileError,
    check_token,
    load_or_create_token,
    token_path,
)


@pytest.fixture
def db_path(tmp_path):
    return tmp_path / "study.sqlite"


def test_token_created_beside_db_with_owner_only_permissions(db_path) -> None:
    token = load_or_create_token(db_path)
    path = token_path(db_path)
    assert path == db_path.with_name("study.sqlite.token")
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert path.read_text().strip() == token
    assert len(token) >= 22  # token_urlsafe(16)


def test_permissions_are_0600_even_with_a_permissive_umask(db_path) -> None:
    old = os.umask(0)
    try:
        load_or_create_token(db_path)
    finally:
        os.umask(old)
    assert stat.S_IMODE(token_path(db_path).stat().st_mode) == 0o600


def test_token_is_reused_on_the_next_start(db_path) -> None:
    first = load_or_create_token(db_path)
    assert load_or_create_token(db_path) == first


def test_each_database_gets_its_own_random_token(tmp_path) -> None:
    tokens = {load_or_create_token(tmp_path / f"db{i}.sqlite") for i in range(5)}
    assert len(tokens) == 5


def test_token_file_readable_by_others_is_refused(db_path) -> None:
    load_or_create_token(db_path)
    os.chmod(token_path(db_path), 0o644)
    with pytest.raises(TokenFileError, match="other users"):
        load_or_create_token(db_path)


def test_empty_token_file_is_refused(db_path) -> None:
    fd = os.open(token_path(db_path), os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    os.close(fd)
    with pytest.raises(TokenFileError, match="empty"):
        load_or_create_token(db_path)


@pytest.mark.parametrize(
    "given, expected, ok",
    [
        ("abc", "abc", True),
        (" abc\n", "abc", True),  # pasted with whitespace
        ("abd", "abc", False),
        ("", "abc", False),
        ("abcabc", "abc", False),
        ("äbc", "abc", False),
    ],
)
def test_check_token(given: str, expected: str, ok: bool) -> None:
    assert check_token(given, expected) is ok


class FakeClock:
    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


def test_throttle_locks_out_after_max_attempts_then_recovers() -> None:
    clock = FakeClock()
    throttle = LoginThrottle(max_attempts=3, lockout_s=30.0, clock=clock)
    for _ in range(3):
        assert not throttle.attempt("client-1", "wrong", "right")
    assert throttle.seconds_locked("client-1") == pytest.approx(30.0)
    # Even the right token is refused while locked; other clients are not affected.
    assert not throttle.attempt("client-1", "right", "right")
    assert throttle.attempt("client-2", "right", "right")
    clock.now += 30.0
    assert throttle.seconds_locked("client-1") == 0.0
    assert throttle.attempt("client-1", "right", "right")


def test_correct_token_resets_the_failure_count() -> None:
    throttle = LoginThrottle(max_attempts=2, lockout_s=30.0, clock=FakeClock())
    assert not throttle.attempt("c", "wrong", "right")
    assert throttle.attempt("c", "right", "right")
    assert not throttle.attempt("c", "wrong", "right")
    assert throttle.seconds_locked("c") == 0.0
