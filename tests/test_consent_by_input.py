"""Consent per input source: the built-ins describe what each input really involves, and
the text a session shows is the text stored with the answer and hashed."""

from __future__ import annotations

import hashlib

import pytest
from pydantic import ValidationError

from station.protocol.load import load_protocol
from station.protocol.models import Consent
from station.session.engine import SessionEngine
from station.store.db import Store
from store_fixtures import raw_connection
from station.vocabulary import InputSource

BUILTINS = ("demo", "hrc_obstacle", "dyad_obstacle")
DEVICE_WORDS = ("robot arm", "handle", "emergency stop")


@pytest.fixture
def store(tmp_path):
    s = Store.open(tmp_path / "c.db")
    yield s
    s.close()


@pytest.mark.parametrize("name", BUILTINS)
def test_builtin_consents_describe_the_input(name: str) -> None:
    consent = load_protocol(name).protocol.consent
    browser = " ".join(consent.text_for(InputSource.BROWSER).split())  # one line: words
    device = " ".join(consent.text_for(InputSource.DEVICE).split())    # may wrap in the file
    assert "drag" in browser and "browser" in browser
    for words in DEVICE_WORDS:  # a browser drag has no handle and no emergency stop
        assert words not in browser.lower(), (name, words)
    assert "handle" in device and "emergency stop" in device
    assert "drag" not in device
    assert consent.text_sha256(InputSource.BROWSER) != consent.text_sha256(InputSource.DEVICE)


@pytest.mark.parametrize("source", [InputSource.BROWSER, InputSource.DEVICE])
def test_the_text_shown_is_the_text_stored_and_hashed(store, source) -> None:
    loaded = load_protocol("demo")
    engine = SessionEngine.create(store, loaded, f"P-{source}", 3, input_source=source)
    shown = engine.consent_text()
    assert shown == loaded.protocol.consent.text_for(source)
    engine.consent(True)
    version, text, digest = raw_connection(store).execute(
        "SELECT consent_version, consent_text, text_sha256 FROM consents").fetchone()
    assert text == shown
    assert digest == hashlib.sha256(shown.encode("utf-8")).hexdigest()
    assert version == loaded.protocol.consent.version


def test_an_input_without_a_variant_gets_the_common_text() -> None:
    consent = Consent(version="v1", text="common", by_input={"browser": "drag text"})
    assert consent.text_for("browser") == "drag text"
    assert consent.text_for("device") == "common"
    assert consent.text_for("simulated") == "common"


@pytest.mark.parametrize("variants, message", [
    ({"mouse": "x"}, "'mouse' is not an input source"),
    ({"browser": "  "}, "the text for 'browser' must not be blank"),
])
def test_bad_variants_are_rejected_naming_them(variants, message) -> None:
    with pytest.raises(ValidationError, match=message):
        Consent(version="v1", text="common", by_input=variants)
