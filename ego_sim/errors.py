"""Errors meant for a person.

Every mistake a user can make (a bad rules file, an unknown scenario string, a
campaign spec with a misspelled key) raises :class:`UserError`. The command
line prints it as one line on stderr and exits with status 2; no traceback.
"""

from __future__ import annotations

from pathlib import Path


class UserError(Exception):
    """A problem with the user's input, reported as ``where: what. hint``.

    Args:
        message: what is wrong, in words a user understands.
        where: the place, e.g. ``rules/driving.pl:12`` or ``campaigns/x.toml: seeds``.
        hint: what to do about it.
    """

    def __init__(self, message: str, *, where: str | Path | None = None, hint: str | None = None):
        self.message = message
        self.where = None if where is None else str(where)
        self.hint = hint
        super().__init__(self.one_line())

    def one_line(self) -> str:
        text = self.message if self.where is None else f"{self.where}: {self.message}"
        if self.hint:
            text = f"{text} ({self.hint})"
        return " ".join(text.split())


class EpisodeError(Exception):
    """Something inside an episode failed; the episode ends with this reason recorded."""
