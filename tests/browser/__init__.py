"""Browser tests: real headless Chromium against a real viser server."""
