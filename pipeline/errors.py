"""The one kind of error a person is meant to read: bad input, with what to fix.

Every error the library raises about a file, a setting or an argument a user gave derives from
`UserError`, and its message names the file or key and the fix. Command-line faces (`lrstereo`,
the stage scripts) print such an error as one message and exit 1 (`exit_code_of`); anything else
is a bug and keeps its traceback.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Mapping


class UserError(Exception):
    """An expected failure caused by input a person can fix; the message says what and how."""


def exit_code_of(main: Callable[[], int | None], prog: str,
                 hints: Mapping[type, str] | None = None) -> int:
    """Run `main()`; on a UserError print `prog: error: <message>` to stderr and return 1.

    hints: error class -> a line the caller adds for errors of that class (e.g. how its own
    tooling remakes a missing file), printed after the message as `prog: hint: <line>`.
    """
    try:
        return main() or 0
    except UserError as error:
        print(f"{prog}: error: {error}", file=sys.stderr)
        for error_class, hint in (hints or {}).items():
            if isinstance(error, error_class):
                print(f"{prog}: hint: {hint}", file=sys.stderr)
        return 1
