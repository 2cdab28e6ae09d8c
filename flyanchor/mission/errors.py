"""The mission's failure type, shared by the runner and the rigs without importing either."""

from __future__ import annotations

__all__ = ["PhaseFailure"]


class PhaseFailure(RuntimeError):
    """A phase failed; ``phase``, ``anchor`` and ``reason`` go into the report."""

    def __init__(self, phase: str, anchor: int | None, reason: str) -> None:
        super().__init__(f"{phase} (anchor {anchor}): {reason}")
        self.phase, self.anchor, self.reason = phase, anchor, reason
