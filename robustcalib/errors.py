"""The one exception type users see.

Every problem with user input (a file, a calibration, a config, a checkpoint) is raised as
:class:`RobustCalibError` with a one-line message that names the file (or object) and the problem, e.g.
``"frames/000001.bin: size 1000 bytes is not a multiple of the point size (16 bytes)"``. The CLI turns it
into ``robustcalib: error: <message>`` and exit status 2.
"""


class RobustCalibError(ValueError):
    """A user-facing error: one line, naming the offending file/object and what is wrong with it."""

    def __init__(self, message: str):
        super().__init__(" ".join(str(message).split()))  # keep it on one line


def fail(where, problem: str) -> "RobustCalibError":
    """Build a :class:`RobustCalibError` reading ``"<where>: <problem>"``.

    >>> str(fail("a.bin", "empty point cloud"))
    'a.bin: empty point cloud'
    """
    return RobustCalibError(f"{where}: {problem}")
