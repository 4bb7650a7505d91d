"""argparse value types shared by the sub-commands (stdlib only, cheap to import)."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable


def _parse(text: str, convert: Callable[[str], float], what: str) -> float:
    try:
        return convert(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not {what}") from None


def positive_float(text: str) -> float:
    """A number > 0."""
    value = _parse(text, float, "a number")
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be positive, got {text}")
    return value


def non_negative_float(text: str) -> float:
    """A finite number >= 0."""
    value = _parse(text, float, "a number")
    if not (value >= 0 and math.isfinite(value)):
        raise argparse.ArgumentTypeError(f"must be a finite number, 0 or more, got {text}")
    return value


def floor_window(text: str) -> float:
    """Seconds of a foot point's floor level: 0 (the whole take) or at least 0.5 (a
    shorter window would hold no stance and take every still frame for the floor)."""
    value = _parse(text, float, "a number of seconds")
    if not (value == 0 or value >= 0.5):
        raise argparse.ArgumentTypeError(f"0 (the whole take) or at least 0.5 s, got {text}")
    return value


def probability(text: str) -> float:
    """A probability in [0, 1)."""
    value = _parse(text, float, "a number")
    if not 0.0 <= value < 1.0:
        raise argparse.ArgumentTypeError(f"a probability in [0, 1), got {text}")
    return value


def positive_int(text: str) -> int:
    """A whole number > 0."""
    value = _parse(text, int, "a whole number")
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be positive, got {text}")
    return value


def segment_frames(text: str) -> int:
    """A training segment budget: a whole number of frames, at least 1000."""
    value = _parse(text, int, "a whole number")
    if value < 1000:
        raise argparse.ArgumentTypeError(f"at least 1000 frames, got {text}")
    return value


def fold_numbers(text: str) -> tuple[int, ...]:
    """Fold numbers, comma-separated, each at least 1 (``1,2``)."""
    values = tuple(positive_int(part.strip()) for part in text.split(",") if part.strip())
    if not values:
        raise argparse.ArgumentTypeError(f"fold numbers such as 1,2; got {text!r}")
    return values


def port(text: str) -> int:
    """A TCP port, 0 (pick a free one) to 65535."""
    value = _parse(text, int, "a port number")
    if not 0 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"a port in 0..65535, got {text}")
    return value


def subject_id(text: str) -> str:
    """A subject id of the wire protocol (``ped07``)."""
    from gaitcast.errors import ProtocolError
    from gaitcast.protocol.wire import check_subject

    try:
        return check_subject(text)
    except ProtocolError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
