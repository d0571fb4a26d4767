"""A pickle that runs code when loaded: the planted payload of the no-unpickling tests."""

from __future__ import annotations

from pathlib import Path


class Payload:
    """Unpickling this calls `open(marker, "w")`: the marker file is the proof that code ran."""

    def __init__(self, marker: Path):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


def proven(marker: Path, unpickle) -> None:
    """The payload really runs when its format is unpickled without care; then the marker is cleared."""
    result = unpickle()
    for value in (result if isinstance(result, (list, tuple)) else [result]):
        getattr(value, "close", lambda: None)()
    assert marker.exists(), "the planted payload does not run: this test would prove nothing"
    marker.unlink()
