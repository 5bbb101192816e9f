"""The one validity rule of a normalised command (steering + = left, throttle + = forward).

A command is valid when both values are real numbers (not a bool), finite and in [-1, 1]. An
invalid command is refused (neutral, not driven, not published), never clipped
(docs/safety.md, section 1). The bridge (``bridge_core``), the arbiter (``control/arbiter.py``)
and the nodes (``nodes/conversions.py``) all judge a command by this rule;
``protocol.Command.from_normalised`` refuses the same values on the wire, with its own messages.
"""
import math
import numbers

# What ``classify_values`` returns: 'ok', or why the command is refused.
VERDICTS = ('ok', 'non_finite', 'out_of_range')


def classify_values(steering, throttle):
    """'ok', 'non_finite' or 'out_of_range' for a normalised pair (nothing is clipped).

    Anything that is not a real number (None, a string, a bool) counts as non-finite.
    """
    values = (steering, throttle)
    if not all(isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v)
               for v in values):
        return 'non_finite'
    if not all(-1.0 <= v <= 1.0 for v in values):
        return 'out_of_range'
    return 'ok'


def command_is_valid(steering, throttle):
    """Whether a normalised pair may drive: real, finite and in [-1, 1] (``classify_values``)."""
    return classify_values(steering, throttle) == 'ok'
