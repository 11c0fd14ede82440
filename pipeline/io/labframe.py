"""The package's lab frame (z up) from a lab's own axes, and the check that it is right.

Labs write coordinates in their own frame: Vicon and most gait labs have z up, BTS,
The MotionMonitor and OpenSim have y up. Inside the package the lab frame has z up, so
every reader rotates markers and plates together by one proper rotation ``L`` (file
coordinates -> package coordinates, ``v_pkg = L @ v_file``) chosen here:

* from ``[lab] vertical_axis`` in session.toml ('x', '-x', 'y', '-y', 'z', '-z': the
  file's axis that points up), or, when that is absent,
* from the plate geometry: the force plates lie flat, so the lab axis closest to the
  normal of their FORCE_PLATFORM:CORNERS is the vertical. Geometry gives the axis but
  not its sign (whether a plate's own z points up or down is the writer's convention), so
  it is taken as the positive direction (+y, +z); a lab whose vertical is a negative axis
  must declare it.

Whatever is chosen is recorded in ``info['applied']`` and reported as a warning when it
was inferred. :class:`pipeline.io.recording.Recording` then fails a plate whose
"vertical" force is smaller than a horizontal one, naming the axis that carries the load
and the session.toml line that fixes it (:func:`pipeline.io.recording.check_vertical`).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from .recording import input_error

AXES = ("x", "-x", "y", "-y", "z", "-z")
#: Rows are the package's x, y, z expressed in file coordinates, for each file axis that
#: points up (each a proper rotation; 'y' is the usual y-up -> z-up turn about x).
_ROTATIONS = {
    "z": ((1, 0, 0), (0, 1, 0), (0, 0, 1)),
    "-z": ((1, 0, 0), (0, -1, 0), (0, 0, -1)),
    "y": ((1, 0, 0), (0, 0, -1), (0, 1, 0)),
    "-y": ((1, 0, 0), (0, 0, 1), (0, -1, 0)),
    "x": ((0, 1, 0), (0, 0, 1), (1, 0, 0)),
    "-x": ((0, 1, 0), (0, 0, -1), (-1, 0, 0)),
}
#: Largest angle between a plate normal and a lab axis for that axis to be the vertical.
MAX_TILT_DEG = 10.0


def lab_rotation(vertical_axis: str, /, *, file: str | None = None) -> np.ndarray:
    """The rotation ``L`` (3 x 3) taking file coordinates to the package's z-up lab frame.

    Parameters
    ----------
    vertical_axis : {'x', '-x', 'y', '-y', 'z', '-z'}
        The file's axis that points up.

    Raises
    ------
    InputError
        If ``vertical_axis`` is not one of the six axes.
    """
    key = str(vertical_axis).strip().lower()
    if key.startswith("+"):
        key = key[1:]
    if key not in _ROTATIONS:
        raise input_error("bad_config", f"lab vertical_axis must be one of "
                          f"{', '.join(AXES)}; got {vertical_axis!r}", file=file,
                          field="lab.vertical_axis")
    return np.array(_ROTATIONS[key], dtype=float)


def axis_name(direction: np.ndarray, /) -> str:
    """'+X', '-Y', ... for the file axis closest to ``direction`` (a unit vector)."""
    d = np.asarray(direction, dtype=float)
    k = int(np.argmax(np.abs(d)))
    return ("+" if d[k] >= 0 else "-") + "XYZ"[k]


def vertical_from_normals(normals: Sequence[np.ndarray], /, *,
                          file: str | None = None) -> str | None:
    """The file's vertical axis ('x', 'y' or 'z') from the plates' surface normals.

    Parameters
    ----------
    normals : sequence of ndarray, shape (3,)
        Normal of each plate's corner plane, file coordinates (any sign, any length).

    Returns
    -------
    str or None
        The positive axis the normals point along; None if there is no usable normal.

    Raises
    ------
    InputError
        If a plate is tilted more than :data:`MAX_TILT_DEG` from every lab axis, or the
        plates disagree, so the vertical must be declared.
    """
    found = []
    for k, n in enumerate(normals):
        n = np.asarray(n, dtype=float)
        norm = np.linalg.norm(n)
        if not np.isfinite(norm) or norm < 1e-12:
            continue
        n = n / norm
        j = int(np.argmax(np.abs(n)))
        tilt = float(np.degrees(np.arccos(min(1.0, abs(n[j])))))
        if tilt > MAX_TILT_DEG:
            raise input_error("bad_geometry", f"plate {k + 1}: its FORCE_PLATFORM:CORNERS are "
                              f"tilted {tilt:.1f} deg from the nearest lab axis ({'XYZ'[j]}), "
                              f"more than {MAX_TILT_DEG:g} deg, so the lab's vertical cannot "
                              "be read from them; declare [lab] vertical_axis in session.toml",
                              file=file, field="FORCE_PLATFORM:CORNERS")
        found.append("xyz"[j])
    if not found:
        return None
    if len(set(found)) > 1:
        raise input_error("bad_geometry", "the plates' FORCE_PLATFORM:CORNERS lie in "
                          f"different planes (normals along {', '.join(found)}), so the lab's "
                          "vertical cannot be read from them; declare [lab] vertical_axis in "
                          "session.toml", file=file, field="FORCE_PLATFORM:CORNERS")
    return found[0]


__all__ = ["AXES", "MAX_TILT_DEG", "lab_rotation", "axis_name", "vertical_from_normals"]
