"""The one base class of the errors a user can fix: bad input, named and explained.

`swarmbed` (cli.main) prints any of them as one line, `swarmbed VERB: error: ...`, and
exits 2, as argparse does for a bad option; anything else is a bug and keeps its
traceback. Raise a subclass (or `UserError` itself) whose message says which file or
option, what was wrong, and what was expected.
"""

from __future__ import annotations


class UserError(Exception):
    """Input that cannot be used (a file, a folder, an option): the message tells the fix."""
