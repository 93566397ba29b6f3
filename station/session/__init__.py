"""The session engine (UI-independent) and its headless drivers."""
