"""The one object every reader returns: a :class:`Recording` (all plates + markers).

A reader turns a file into a ``Recording`` in the package's conventions (SI, lab frame
z up, vertical force compression positive, centre of pressure NaN where unloaded); a
:class:`~pipeline.trial.Trial` is then made from it for the plate that holds the drop
(:meth:`Recording.to_trial`). A plate that cannot be read (for instance its channels are
missing) does not make the whole file unreadable: its error is kept and raised only when
that plate is asked for.

Plate channels (see :mod:`pipeline.trial`)
------------------------------------------
``Fx Fy Fz`` (N): the ground reaction force on the body, lab axes, z up, so ``Fz`` is
compression positive. ``Mx My Mz`` (N*m): moment of that force about the centre of the
plate's top surface, lab axes. ``COPx COPy`` (m): centre of pressure in the lab frame,
NaN where ``|Fz|`` is below ``cop_min_fz_n``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, Mapping, Sequence

import numpy as np

from ..config import IngestConfig
from ..errors import InputError
from ..trial import PLATE_UNITS, TimeSeries, Trial

DEFAULT_COP_MIN_FZ_N = IngestConfig().cop_min_fz_n


def input_error(code: str, message: str, **where: Any) -> InputError:
    """An :class:`InputError` carrying a short machine-readable ``code`` (ingest's counts)."""
    exc = InputError(message, **where)
    exc.code = code  # type: ignore[attr-defined]
    return exc


def error_code(exc: BaseException) -> str:
    """The ``code`` of an error made by :func:`input_error` ('unreadable' otherwise)."""
    return str(getattr(exc, "code", "unreadable"))


# --------------------------------------------------------------------------- units
# Spellings as labs' software writes them, compared case-insensitively with blanks, dots,
# '*', '-' and '_' removed: 'N.mm' = 'Nmm' = 'n*mm'. Old c3d.org files write 'nt' (N),
# 'ntmm' (N*mm) and 'mete' (a 'meters' cut to four characters).
_LENGTH = {"mm": 1e-3, "cm": 1e-2, "m": 1.0, "mete": 1.0, "millimeter": 1e-3,
           "millimeters": 1e-3, "millimetre": 1e-3, "millimetres": 1e-3, "meter": 1.0,
           "meters": 1.0, "metre": 1.0, "metres": 1.0, "centimeters": 1e-2}
_FORCE = {"n": 1.0, "nt": 1.0, "kn": 1e3, "newton": 1.0, "newtons": 1.0}
#: A moment unit is a force unit followed by a length unit ('Nmm', 'ntmm', 'Nmete', 'kNm').
_MOMENT = {f + ln: fv * lv for f, fv in _FORCE.items() for ln, lv in _LENGTH.items()}


def _norm_unit(unit: str) -> str:
    return re.sub(r"[\s.*·_\-]", "", str(unit)).lower()


def _factor(table: dict[str, float], unit: str, *, kind: str, expected: str,
            file: str | None, field: str | None) -> float:
    """Look ``unit`` up in a conversion ``table``; InputError naming ``expected`` if absent."""
    u = _norm_unit(unit)
    if u not in table:
        raise input_error("bad_units", f"{kind} unit {unit!r} not understood (expected "
                          f"{expected})", file=file, field=field)
    return table[u]


def length_factor(unit: str, /, *, file: str | None = None, field: str | None = None) -> float:
    """Factor converting ``unit`` (mm, cm, m) to m.

    Raises
    ------
    InputError
        If the unit is not a length unit.
    """
    return _factor(_LENGTH, unit, kind="length", expected="mm, cm or m (also 'mete', "
                   "'meters', 'millimeters')", file=file,
                   field=field)


def force_factor(unit: str, /, *, file: str | None = None, field: str | None = None) -> float:
    """Factor converting ``unit`` (N, kN) to N. Raises InputError for anything else."""
    return _factor(_FORCE, unit, kind="force", expected="N, 'nt', 'Newtons' or kN", file=file,
                   field=field)


def moment_factor(unit: str, /, *, file: str | None = None, field: str | None = None) -> float:
    """Factor converting ``unit`` (N*mm, N.mm, Nmm, N*m, Nm, ...) to N*m.

    Raises
    ------
    InputError
        If the unit is not a moment unit.
    """
    return _factor(_MOMENT, unit, kind="moment", expected="N*mm, N.mm, Nmm, 'ntmm' or N*m",
                   file=file,
                   field=field)


def is_unit(unit: str, kind: str) -> bool:
    """True if ``unit`` parses as a unit of ``kind`` ('length', 'force', 'moment')."""
    table = {"length": _LENGTH, "force": _FORCE, "moment": _MOMENT}[kind]
    return _norm_unit(unit) in table


# --------------------------------------------------------------------------- names
def strip_prefix(label: str, /) -> str:
    """Marker name without its subject prefix: ``Name:LFHD`` -> ``LFHD`` (Vicon).

    Surrounding blanks are removed. (Analog labels such as ``Force.Fx1`` need no
    stripping: plate channels are found through FORCE_PLATFORM:CHANNEL, not by label.)
    """
    label = str(label).strip()
    if ":" in label:
        label = label.rsplit(":", 1)[1]
    return label.strip()


def unique_names(labels: Sequence[str], /) -> tuple[list[str], dict[str, str]]:
    """Make names unique (later duplicates get ``_2``, ``_3``... appended) and storable
    (``/`` and NUL become ``_``).

    Returns
    -------
    names : list of str
    renamed : dict
        ``{new_name: original}`` for every renamed duplicate (recorded, never silent).
    """
    seen: dict[str, int] = {}
    out, renamed = [], {}
    taken = set()
    for lab in labels:
        # '/' would nest HDF5 groups and '.' names the group itself: not a marker name
        name = lab.replace("/", "_").replace("\0", "_") if lab else "unnamed"
        if name in (".", ".."):
            name = name.replace(".", "_")
        if name in taken:
            k = seen.get(name, 1)
            while f"{name}_{k + 1}" in taken:
                k += 1
            seen[name] = k + 1
            name = f"{name}_{k + 1}"
        if name != lab and lab:
            renamed[name] = lab
        taken.add(name)
        out.append(name)
    return out, renamed


# --------------------------------------------------------------------------- plate maths
def plate_series(force: np.ndarray, moment: np.ndarray, /, *, rate: float,
                 rotation: np.ndarray | None = None, centre_m: Sequence[float] = (0, 0, 0),
                 origin_m: Sequence[float] = (0, 0, 0), cop_m: np.ndarray | None = None,
                 cop_min_fz_n: float = DEFAULT_COP_MIN_FZ_N) -> tuple[TimeSeries, list[str]]:
    """Plate channels in the lab frame from forces and moments in the plate frame.

    Parameters
    ----------
    force : ndarray, shape (n, 3)
        Force in the plate's axes, N, as recorded: either the ground reaction or the action
        on the plate (see Notes).
    moment : ndarray, shape (n, 3)
        Moment about the plate's sensor origin, plate axes, N*m (same sign as ``force``).
    rate : float
        Sampling rate in Hz.
    rotation : ndarray, shape (3, 3), optional
        Columns are the plate's x, y, z axes expressed in the lab frame (identity if None).
    centre_m : sequence of 3 floats
        Lab position of the centre of the plate's top surface, m.
    origin_m : sequence of 3 floats
        Vector from the sensor origin to the centre of the top surface, plate axes, m
        (its z is the surface's offset from the origin along the plate z axis).
    cop_m : ndarray, shape (n, 2), optional
        Centre of pressure already given by the file (lab x, y in m); used instead of the
        one computed from the moments, and masked the same way.
    cop_min_fz_n : float
        Centre of pressure is NaN where ``|Fz|`` is below this, N.

    Returns
    -------
    series : TimeSeries
        ``Fx Fy Fz Mx My Mz COPx COPy`` (N, N*m, m), time from 0 s.
    notes : list of str
        What was applied (for ``info['applied']``).

    Notes
    -----
    Writers differ in whether they record the ground reaction (Vicon Nexus C3D: plate z
    down, Fz negative when loaded) or the action on the plate (Vicon Workstation, AMTI:
    Fz positive along a z-down axis). A plate is only ever pushed, so after rotation to
    the lab the sample of largest ``|Fz|`` must be compression: if it is negative, forces
    and moments are negated (recorded in ``notes``). (The net impulse is not used: a
    sensor offset with plate ringing can make it negative for a real impact.) The centre
    of pressure, a ratio of moment to force, does not depend on this sign.
    """
    f = np.asarray(force, dtype=float)
    m = np.asarray(moment, dtype=float)
    r = np.eye(3) if rotation is None else np.asarray(rotation, dtype=float)
    o = np.asarray(origin_m, dtype=float)
    c = np.asarray(centre_m, dtype=float)
    notes: list[str] = []
    # moment about the surface centre: M_c = M_o - o x F
    m_c = m - np.cross(o, f)
    fz = f[:, 2]
    loaded = np.abs(fz) >= cop_min_fz_n
    with np.errstate(divide="ignore", invalid="ignore"):
        cop_p = np.stack([np.where(loaded, -m_c[:, 1] / fz, np.nan),
                          np.where(loaded, m_c[:, 0] / fz, np.nan),
                          np.zeros_like(fz)], axis=1)
    f_lab = f @ r.T
    m_lab = m_c @ r.T
    if cop_m is not None:
        cop_lab = np.column_stack([np.asarray(cop_m, dtype=float)[:, :2], np.zeros(len(f))])
    else:
        cop_lab = c + cop_p @ r.T
    fzl = f_lab[:, 2]
    if np.any(np.isfinite(fzl)):
        # the largest excursion is the load (impact or weight); ringing lobes after an
        # impact are smaller, and a sensor offset shifts the mean, not the extreme
        k = int(np.nanargmax(np.abs(fzl)))
        if abs(fzl[k]) >= cop_min_fz_n and fzl[k] < 0:
            f_lab, m_lab = -f_lab, -m_lab
            notes.append("recorded force is the action on the plate: negated to the ground "
                         "reaction (Fz compression positive)")
    lab_loaded = np.abs(f_lab[:, 2]) >= cop_min_fz_n
    cop_lab[~(loaded & lab_loaded)] = np.nan
    n = f.shape[0]
    data = {"Fx": f_lab[:, 0], "Fy": f_lab[:, 1], "Fz": f_lab[:, 2],
            "Mx": m_lab[:, 0], "My": m_lab[:, 1], "Mz": m_lab[:, 2],
            "COPx": cop_lab[:, 0], "COPy": cop_lab[:, 1]}
    return TimeSeries(np.arange(n) / float(rate), data, dict(PLATE_UNITS), float(rate)), notes


def rotation_from_corners(corners_m: np.ndarray, /) -> np.ndarray | None:
    """Plate axes in the lab from FORCE_PLATFORM:CORNERS (4 corners x 3, any length unit).

    The C3D convention numbers the corners so that corner 1 is in the (+x, +y) quadrant of
    the plate frame, 2 in (-x, +y), 3 in (-x, -y), 4 in (+x, -y); hence x = (1+4)-(2+3),
    y = (1+2)-(3+4), z = x cross y. Returns None if the corners are degenerate (all equal).
    """
    c = np.asarray(corners_m, dtype=float).reshape(4, 3)
    x = (c[0] + c[3]) - (c[1] + c[2])
    y = (c[0] + c[1]) - (c[2] + c[3])
    nx, ny = np.linalg.norm(x), np.linalg.norm(y)
    if not (np.isfinite(nx) and np.isfinite(ny)) or nx < 1e-9 or ny < 1e-9:
        return None
    x, y = x / nx, y / ny
    y = y - x * (x @ y)  # re-orthogonalise (corners are measured, not exact)
    y /= np.linalg.norm(y)
    z = np.cross(x, y)
    return np.column_stack([x, y, z])


def rotation_from_vertical_axis(vertical_axis: str, /, *, file: str | None = None) -> np.ndarray:
    """Plate axes for a declared vertical axis: 'z' (plate z up) or '-z' (plate z down).

    For '-z' the plate frame is the lab frame turned 180 degrees about x (x kept, y and z
    reversed), as for a Vicon/AMTI plate with z pointing into the floor.
    """
    if vertical_axis == "z":
        return np.eye(3)
    if vertical_axis == "-z":
        return np.diag([1.0, -1.0, -1.0])
    raise input_error("bad_config", f"vertical_axis must be 'z' or '-z', got {vertical_axis!r}",
                      file=file, field="plate.vertical_axis")


# --------------------------------------------------------------------------- plausibility
#: A plate whose largest force component stays below this is unloaded: its axes are not
#: judged, N (the 0.35 kg dummy at rest weighs 3.4 N; an impact is hundreds of N).
LOADED_N = 20.0


def check_vertical(force: np.ndarray, /, *, plate: int, lab: np.ndarray, chosen_from: str,
                   min_load_n: float = LOADED_N, file: str | None = None) -> None:
    """Fail if a horizontal force component exceeds the vertical one on a loaded plate.

    A body on a force plate pushes mostly down: friction keeps the horizontal force
    below the vertical one. If a horizontal component peaks higher, the lab's vertical
    was taken wrong (typically a y-up file read as z-up).

    Parameters
    ----------
    force : ndarray, shape (n, 3)
        The plate force in the package's lab frame, N.
    plate : int
        1-based plate number (for the message).
    lab : ndarray, shape (3, 3)
        The rotation applied (file -> package), to name the file's axes.
    chosen_from : str
        How the vertical was chosen (for the message).
    min_load_n : float
        A plate whose largest force is below this is unloaded and not judged, N.

    Raises
    ------
    InputError
        ``code='implausible_vertical'``, naming the axis that carries the load and the fix.
    """
    f = np.asarray(force, dtype=float)
    if f.size == 0 or not np.isfinite(f).any():
        return
    peaks = np.nanmax(np.abs(f), axis=0)
    if not np.nanmax(peaks) >= min_load_n:
        return
    k = int(np.nanargmax(peaks))
    if k == 2 or peaks[k] <= peaks[2]:
        return
    row = np.asarray(lab, dtype=float)[k]
    j = int(np.argmax(np.abs(row)))
    file_axis = ("+" if row[j] >= 0 else "-") + "XYZ"[j]
    up = file_axis[1].lower()
    raise input_error("implausible_vertical", f"plate {plate}: the horizontal force "
                      f"F{'xyz'[k]} (the file's {file_axis} axis) peaks at {peaks[k]:.1f} N, "
                      f"above the vertical Fz's {peaks[2]:.1f} N, so the lab's vertical axis "
                      f"is wrong (it was taken from {chosen_from}). The load is carried along "
                      f"the file's {file_axis[1]} axis: set [lab] vertical_axis = '{up}' (or "
                      f"'-{up}') in session.toml", file=file, field="lab.vertical_axis")



# --------------------------------------------------------------------------- recording
@dataclass(frozen=True)
class Recording:
    """Everything a file holds, in SI and the lab frame: all plates and the markers.

    Parameters
    ----------
    source : str
        Path of the file it was read from.
    format : str
        Reader that made it ('c3d', 'nexus_csv', 'amti_ascii', 'plate_csv', 'opensim_grf').
    plates : sequence of TimeSeries or None
        One entry per force plate, in the file's order; None where the plate could not be
        read (its error is in ``plate_errors``).
    plate_errors : mapping of int to InputError
        0-based plate index -> why that plate is unreadable.
    markers : TimeSeries or None
        Marker trajectories (n, 3) in m, names without subject prefix, NaN for gaps.
    info : mapping
        Reader facts: ``analog_rate_hz``, ``point_rate_hz``, ``n_analog_channels``,
        ``n_points``, ``first_frame``, ``applied`` (conversions done), ...
    """

    source: str
    format: str
    plates: tuple[TimeSeries | None, ...] = ()
    plate_errors: Mapping[int, InputError] = field(default_factory=dict)
    markers: TimeSeries | None = None
    info: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        plates, errors = list(self.plates), dict(self.plate_errors)
        lab = np.asarray(self.info.get("lab_rotation", np.eye(3)), dtype=float)
        chosen = str(self.info.get("lab_vertical_from", f"the {self.format} format's fixed "
                                   "frame (z up)"))
        for i, ts in enumerate(plates):
            if ts is None or not {"Fx", "Fy", "Fz"} <= set(ts.data):
                continue
            try:  # every reader's plates pass the same check: the vertical carries the load
                check_vertical(np.column_stack([ts["Fx"], ts["Fy"], ts["Fz"]]), plate=i + 1,
                               lab=lab, chosen_from=chosen, file=self.source)
            except InputError as exc:
                plates[i], errors[i] = None, exc
        object.__setattr__(self, "plates", tuple(plates))
        object.__setattr__(self, "plate_errors", MappingProxyType(errors))
        object.__setattr__(self, "info", MappingProxyType(dict(self.info)))

    @property
    def n_plates(self) -> int:
        return len(self.plates)

    def plate(self, index: int = 0, /) -> TimeSeries:
        """The plate ``index`` (0-based).

        Raises
        ------
        InputError
            If the file has no such plate or the plate could not be read (the stored
            reason names the plate, 1-based as in the file, and what is wrong).
        """
        if index in self.plate_errors:
            raise self.plate_errors[index]
        if not 0 <= index < len(self.plates) or self.plates[index] is None:
            raise input_error("missing_plate", f"plate {index + 1} requested but the file has "
                              f"{len(self.plates)} force plate(s)", file=self.source,
                              field="plate_index")
        return self.plates[index]  # type: ignore[return-value]

    def to_trial(self, trial_id: str, /, *, plate_index: int = 0,
                 info: Mapping[str, Any] | None = None) -> Trial:
        """Make the :class:`Trial` for one plate (markers shared by all plates).

        Raises
        ------
        InputError
            If that plate is missing or unreadable (message names trial and plate).
        """
        try:
            plate = self.plate(plate_index)
        except InputError as exc:
            raise input_error(error_code(exc), exc.detail, file=self.source, trial=trial_id,
                              field=exc.field) from None
        inf = {k: v for k, v in self.info.items()}
        inf.update({"format": self.format, "plate_index": plate_index,
                    "n_plates": self.n_plates})
        if info:
            inf.update(info)
        return Trial(trial_id, plate, self.markers, {}, inf)


def longest_nan_run(x: np.ndarray, /) -> tuple[int, int]:
    """Length and start index of the longest run of NaN in a 1-D array ((0, -1) if none)."""
    bad = np.isnan(np.asarray(x, dtype=float))
    if not bad.any():
        return 0, -1
    d = np.diff(np.concatenate([[0], bad.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    k = int(np.argmax(ends - starts))
    return int(ends[k] - starts[k]), int(starts[k])


__all__ = ["Recording", "plate_series", "rotation_from_corners", "rotation_from_vertical_axis",
           "strip_prefix", "unique_names", "length_factor", "force_factor", "moment_factor",
           "is_unit", "input_error", "error_code", "longest_nan_run", "DEFAULT_COP_MIN_FZ_N",
           "check_vertical", "LOADED_N"]
