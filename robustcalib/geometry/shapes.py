"""Shape checks at the geometry boundary: a wrong shape is a one-line error naming the function, the argument,
the expected and the actual shape, instead of an IndexError or a broadcasting accident deep inside.

A shape pattern is a comma-separated string: an integer is an exact size, ``>=k`` a minimum, a name (``B``,
``N``, ...) any size that must be the same wherever that name appears in one call, and a leading ``...`` any
number of leading dimensions (possibly none).

>>> import torch
>>> expect_shapes("project_points", points_cam=(torch.zeros(2, 5, 3), "B,N,3"), K=(torch.zeros(2, 3, 3), "B,3,3"))
{'B': 2, 'N': 5}
>>> expect_shapes("project_points", points_cam=(torch.zeros(2, 5, 3), "B,N,3"), K=(torch.zeros(3, 3), "B,3,3"))
Traceback (most recent call last):
...
robustcalib.errors.RobustCalibError: project_points: K must have shape (B, 3, 3), got (3, 3)
"""

from __future__ import annotations

from functools import lru_cache

from robustcalib.errors import fail


@lru_cache(maxsize=None)
def _parse(pattern: str) -> tuple[bool, tuple]:
    parts = [p.strip() for p in pattern.split(",")]
    leading = parts[0] == "..."
    dims = []
    for p in parts[1:] if leading else parts:
        if p.isdigit():
            dims.append(("eq", int(p)))
        elif p.startswith(">="):
            dims.append(("ge", int(p[2:])))
        else:
            dims.append(("name", p))
    return leading, tuple(dims)


def _shown(pattern: str) -> str:
    return "(" + ", ".join(p.strip() for p in pattern.split(",")) + ")"


def expect_shapes(where: str, **args) -> dict:
    """Check ``name=(array, pattern)`` pairs (``None`` arrays are skipped); returns the bound named sizes.

    Raises :class:`~robustcalib.errors.RobustCalibError` ``"<where>: <name> must have shape <pattern>, got
    <shape>"`` (or ``"... <dim> = <size> as in <other>"`` for a named size that disagrees between arguments).
    """
    bound: dict = {}
    for name, (x, pattern) in args.items():
        if x is None:
            continue
        shape = tuple(getattr(x, "shape", ()))
        leading, dims = _parse(pattern)
        if len(shape) < len(dims) or (not leading and len(shape) != len(dims)):
            raise fail(where, f"{name} must have shape {_shown(pattern)}, got {shape}")
        for (kind, val), size in zip(dims, shape[len(shape) - len(dims):]):
            if kind == "eq" and size != val or kind == "ge" and size < val:
                raise fail(where, f"{name} must have shape {_shown(pattern)}, got {shape}")
            if kind == "name":
                if val in bound and bound[val][0] != size:
                    raise fail(where, f"{name} must have shape {_shown(pattern)} with {val} = {bound[val][0]} as in "
                                      f"{bound[val][1]}, got {shape}")
                bound.setdefault(val, (size, name))
    return {k: v[0] for k, v in bound.items()}
