"""A camera frame's stamp carried in a Float32MultiArray's layout (README, "Message conventions").

The monet node stamps its latent decision, the interpreter its probabilities, with one extra
layout dimension after the first: label ``stamp=<sec>.<nanosec, 9 digits>``, size 0
(``stamp_dimension``); ``stamp_of`` reads it back (the interpreter, the Foxglove server).
"""
from std_msgs.msg import MultiArrayDimension

STAMP_PREFIX = 'stamp='


def seconds_text(stamp_ns):
    """Return a stamp in nanoseconds as ``<sec>.<nanosec, 9 digits>``, exact (no float)."""
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    return f'{sec}.{nanosec:09d}'


def stamp_label(stamp_ns):
    """Return the layout label ``stamp=<sec>.<nanosec, 9 digits>`` of a stamp in nanoseconds."""
    return STAMP_PREFIX + seconds_text(stamp_ns)


def stamp_dimension(stamp_ns):
    """Return the size-0 MultiArrayDimension that carries a frame stamp in an array's layout."""
    return MultiArrayDimension(label=stamp_label(stamp_ns), size=0, stride=0)


def stamp_of(msg):
    """Return the stamp (ns) a Float32MultiArray carries in its layout, or None."""
    for dim in msg.layout.dim[1:]:
        if dim.label.startswith(STAMP_PREFIX) and dim.size == 0:
            sec, _, nanosec = dim.label[len(STAMP_PREFIX):].partition('.')
            try:
                return int(sec) * 1_000_000_000 + int(nanosec.ljust(9, '0')[:9])
            except ValueError:
                return None
    return None
