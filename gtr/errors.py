"""User-facing errors: each carries one line per problem, naming the file and what is wrong."""

from __future__ import annotations

import errno
from dataclasses import dataclass
from pathlib import Path

FULL_OR_READ_ONLY = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EROFS})
REFUSED = frozenset({errno.EACCES, errno.EPERM})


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


def storage_failure(error: BaseException, folder: Path) -> OSError | None:
    """The ``OSError`` behind ``error`` that says ``folder`` cannot be written (a full disk or quota, a
    read-only file system, or permission refused on a path inside ``folder``), or None. Looks at the
    error itself, its ``cause`` (how Ray wraps a task's exception) and what it was raised from."""
    folder = Path(folder).resolve()
    seen: set[int] = set()
    while error is not None and id(error) not in seen:
        seen.add(id(error))
        if isinstance(error, OSError) and (error.errno in FULL_OR_READ_ONLY
                                           or error.errno in REFUSED and _inside(error.filename, folder)):
            return error
        error = getattr(error, "cause", None) or error.__cause__ or error.__context__
    return None


def _inside(filename, folder: Path) -> bool:
    return bool(filename) and Path(str(filename)).resolve().is_relative_to(folder)
