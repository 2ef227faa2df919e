"""The one base of every error robotd raises on purpose.

A leaf module (it imports nothing of robotd), so that every layer, from ``robotd.vision`` and
``robotd.fusion`` at the bottom to the tools at the top, may derive its errors from it. A caller that
wants "anything robotd refused" catches :class:`RobotdError`; the command-line tools turn it into a
one-line message and an exit status instead of a traceback.
"""


class RobotdError(Exception):
    """Base of the errors robotd raises for bad input, bad configuration or a failed device."""
