"""The attempt outcome codes, in the order results and summaries list them."""

from __future__ import annotations

import enum


class Outcome(str, enum.Enum):
    """One grasp attempt's outcome. A ``str`` enum: a member equals (and hashes, prints, formats
    and JSON-encodes as) its plain string, so result rows keep plain strings."""

    SUCCESS = "success"
    NO_GRASP = "no_grasp"
    UNREACHABLE = "unreachable"
    COLLISION = "collision"
    EMPTY = "empty"
    SLIPPED = "slipped"
    WRONG_OBJECT = "wrong_object"
    PHYSICS_ERROR = "physics_error"

    # the value, not "Outcome.SUCCESS", in str() / f-strings on every Python (3.11's ReprEnum does this)
    __str__ = str.__str__
    __format__ = str.__format__


#: the outcome codes as plain strings, in :class:`Outcome`'s order
OUTCOMES: tuple[str, ...] = tuple(o.value for o in Outcome)
