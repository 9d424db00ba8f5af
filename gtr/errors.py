"""User-facing errors: each carries one line per problem, naming the file and what is wrong."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class Problem:
    """One problem with one file or folder."""

    path: Path
    message: str

    def __str__(self) -> str:
        return f"{self.path}: {self.message}"


class GtrError(Exception):
    """An error caused by the user's input or configuration; the CLI prints it without a traceback."""

    def __init__(self, problems: list[Problem] | str):
        if isinstance(problems, str):
            problems = [Problem(Path("."), problems)] if problems else []
        self.problems = list(problems)
        super().__init__("\n".join(str(p) for p in self.problems))


class SequenceError(GtrError):
    """The input sequence folder is malformed; ``problems`` lists every problem found."""
