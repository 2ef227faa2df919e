"""The one base of every error robotd raises on purpose.

A leaf module (it imports nothing of robotd), so that every layer, from ``robotd.vision`` and
``robotd.fusion`` at the bottom to the tools at the top, may derive its errors from it. A caller that
wants "anything robotd refused" catches :class:`RobotdError`; the command-line tools turn it into a
one-line message and an exit status instead of a traceback.
"""

import difflib
from collections.abc import Iterable


class RobotdError(Exception):
    """Base of the errors robotd raises for bad input, bad configuration or a failed device."""


def close_match(word: object, choices: Iterable[object], cutoff: float = 0.6) -> str | None:
    """The choice a misspelt ``word`` most likely meant (difflib's ratio >= ``cutoff``), or None.

    Every "did you mean" in robotd's messages comes from here; each caller words the hint itself.
    """
    close = difflib.get_close_matches(str(word), [str(choice) for choice in choices], n=1, cutoff=cutoff)
    return close[0] if close else None
