"""Build small drop-like C3D files (and session folders) with ezc3d's writer, for tests.

The file is written the way Vicon Nexus writes a force plate (CONTRACTS.md): plate z
axis pointing down (CORNERS ordered accordingly), ORIGIN (0, 0, +40 mm) from the surface
centre to the sensor origin, Fz recorded **negative** under load, moments in N*mm about
the sensor origin. The known truth (ground reaction force, centre of pressure in the lab,
markers in m) is returned so a reader can be checked against it.

Use from any test::

    from c3d_factory import make_drop_c3d, make_session
    truth = make_drop_c3d(tmp_path / "t.c3d", peak_n=300.0)
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import ezc3d
import numpy as np

MARKERS = ("LFHD", "RFHD", "LSHO", "RSHO", "LASI", "RASI", "LFIN", "RFIN", "LTOE", "RTOE")
PLATE_HALF_MM = (200.0, 300.0)  # AMTI BP400600: 400 x 600 mm
G = 9.81


def drop_force(t: np.ndarray, /, *, impact_s: float, peak_n: float, contact_s: float = 0.012,
               rest_n: float = 3.43) -> np.ndarray:
    """Vertical ground reaction (N, compression positive): a half-sine impact then rest."""
    f = np.zeros_like(t)
    tau = t - impact_s
    on = (tau >= 0) & (tau < contact_s)
    f[on] = peak_n * np.sin(np.pi * tau[on] / contact_s)
    f[tau >= contact_s] = rest_n
    return f


def _corners_mm(centre_mm: Sequence[float], z_down: bool) -> np.ndarray:
    a, b = PLATE_HALF_MM
    cx, cy = centre_mm[0], centre_mm[1]
    if z_down:  # plate x = lab x, plate y = -lab y, plate z = -lab z
        pts = [(cx + a, cy - b), (cx - a, cy - b), (cx - a, cy + b), (cx + a, cy + b)]
    else:       # plate axes = lab axes
        pts = [(cx + a, cy + b), (cx - a, cy + b), (cx - a, cy - b), (cx + a, cy - b)]
    return np.array([[x, y, 0.0] for x, y in pts]).T  # (3, 4)


def make_drop_c3d(path: str | Path, /, *, duration_s: float = 1.0, point_rate: float = 100.0,
                  analog_rate: float = 1000.0, impact_s: float = 0.5, peak_n: float = 300.0,
                  cop_offset_m: Sequence[float] = (0.05, -0.08), fx_n: float = 4.0,
                  plate_type: int = 2, cal_matrix: np.ndarray | None = None,
                  point_units: str = "mm", moment_units: str = "Nmm",
                  first_frame: int = 1, subject_prefix: str = "",
                  analog_prefix: str = "", duplicate_marker: bool = False,
                  marker_gaps: Sequence[tuple[str, int, int]] = (),
                  gap_style: str = "nan", z_down: bool = True,
                  origin_mm: Sequence[float] = (0.0, 0.0, 40.0),
                  plate_centre_mm: Sequence[float] = (200.0, 300.0),
                  analog_scale: float = 1.0, gen_scale: float = 1.0,
                  shuffle_channels: bool = False, n_emg: int = 2, second_plate: bool = False,
                  bad_plate2_channels: bool = False, fz_nan: tuple[int, int] | None = None,
                  clip_n: float | None = None, noise_n: float = 0.05, seed: int = 0,
                  empty_units: bool = False,
                  plate_channels: Sequence[int] | None = None,
                  degenerate_corners: bool = False, action_convention: bool = False,
                  plate_type_written: int | None = None, lab_up: str = "z",
                  kistler_ab_mm: tuple[float, float] = (120.0, 200.0)) -> dict[str, Any]:
    """Write a drop-like C3D to ``path`` and return the truth.

    ``plate_type`` 1 writes Fx Fy Fz, the COP (plate axes, mm) and Tz; 3 writes the eight
    Kistler channels for sensor offsets ``kistler_ab_mm`` (ORIGIN = a, b, -40 mm).
    ``lab_up='y'`` writes every coordinate in a y-up lab (file x = lab x, file y = up,
    file z = -lab y); the truth stays in the z-up lab.

    Returns
    -------
    dict
        ``fz`` (N, compression positive, analog rate), ``fx`` (lab, N), ``cop_lab_m``
        (x, y), ``centre_m``, ``markers`` ({name: (n, 3) m, NaN at gaps}),
        ``analog_rate``, ``point_rate``, ``n_frames``, ``impact_s``.
    """
    rng = np.random.default_rng(seed)
    n_frames = int(round(duration_s * point_rate))
    ratio = int(round(analog_rate / point_rate))
    n_an = n_frames * ratio
    ta = np.arange(n_an) / analog_rate
    fz = drop_force(ta, impact_s=impact_s, peak_n=peak_n)
    fx = np.where(fz > 10, fx_n * fz / peak_n, 0.0)
    f_lab = np.column_stack([fx, np.zeros_like(fz), fz])
    lf = {"mm": 1e-3, "m": 1.0}[point_units]
    centre = np.array([plate_centre_mm[0], plate_centre_mm[1], 0.0]) * 1e-3
    rot = np.diag([1.0, -1.0, -1.0]) if z_down else np.eye(3)  # plate axes in lab
    f_p = f_lab @ rot  # rot.T @ f per row
    dxy = np.array([cop_offset_m[0], cop_offset_m[1], 0.0])
    cop_p = rot.T @ dxy
    o = np.asarray(origin_mm, dtype=float) * 1e-3  # surface centre -> sensor origin (Vicon)
    r = cop_p - o  # COP relative to the sensor origin, plate axes
    m_p = np.cross(np.broadcast_to(r, f_p.shape), f_p)
    mm_factor = {"Nmm": 1e3, "N.mm": 1e3, "Nm": 1.0, "N.m": 1.0}[moment_units]
    six = np.column_stack([f_p, m_p * mm_factor])
    # moment noise 0.5 N*mm (= 5e-4 N*m) whatever the unit written
    six = six + rng.normal(0.0, noise_n, six.shape) * np.array([1, 1, 1] + [0.01 * mm_factor] * 3)
    if fz_nan is not None:
        six[fz_nan[0]:fz_nan[0] + fz_nan[1], 2] = np.nan
    if clip_n is not None:
        rec_fz = six[:, 2]
        lim = -clip_n if z_down else clip_n
        six[:, 2] = np.maximum(rec_fz, lim) if z_down else np.minimum(rec_fz, lim)
    if action_convention:  # Vicon Workstation / AMTI: the force on the plate, not on the body
        six = -six
    units = ["N", "N", "N"] + [moment_units] * 3
    if plate_type in (1, 3):
        assert not (shuffle_channels or second_plate or empty_units), "not for TYPE 1/3"
        f_rec, m_rec = six[:, :3], six[:, 3:6] / mm_factor  # N, N*m about the sensor origin
        if plate_type == 3:
            a, b = np.asarray(kistler_ab_mm) * 1e-3
            fx, fy, fzs = f_rec[:, 0], f_rec[:, 1], f_rec[:, 2] / 4
            p_, q_ = m_rec[:, 0] / (4 * b), m_rec[:, 1] / (4 * a)
            mz = m_rec[:, 2]
            sig8 = [fx / 2 - mz / (2 * b), fx / 2 + mz / (2 * b), fy / 2, fy / 2,
                    fzs + p_ - q_, fzs + p_ + q_, fzs - p_ + q_, fzs - p_ - q_]
            names8 = ["Fx12", "Fx34", "Fy14", "Fy23", "Fz1", "Fz2", "Fz3", "Fz4"]
            origin_mm = (kistler_ab_mm[0], kistler_ab_mm[1], -abs(origin_mm[2]))
            signals, channels, chan_units = sig8, names8, ["N"] * 8
        else:
            # the COP at the surface, plate axes from the plate centre; no free moment
            m_s = m_rec + np.cross(o, f_rec)  # moment about the surface centre
            with np.errstate(divide="ignore", invalid="ignore"):
                px = np.where(np.abs(f_rec[:, 2]) > 1e-9, -m_s[:, 1] / f_rec[:, 2], 0.0)
                py = np.where(np.abs(f_rec[:, 2]) > 1e-9, m_s[:, 0] / f_rec[:, 2], 0.0)
            signals = [f_rec[:, 0], f_rec[:, 1], f_rec[:, 2], px * 1e3, py * 1e3,
                       np.zeros(len(px))]
            channels = ["Fx1", "Fy1", "Fz1", "Px1", "Py1", "Tz1"]
            chan_units = ["N", "N", "N", "mm", "mm", "Nmm"]
        plate_ch = list(range(1, len(signals) + 1))
        for k in range(n_emg):
            channels.append(f"EMG{k + 1}")
            chan_units.append("V")
            signals.append(rng.normal(0, 1e-3, n_an))
    if plate_type == 4:
        cal = np.asarray(cal_matrix if cal_matrix is not None else default_cal(), float)
        six = six @ np.linalg.inv(cal).T  # volts such that CAL @ v = (F, M)
        units = ["V"] * 6
    if empty_units:
        units = [""] * 6
    names = ["Fx1", "Fy1", "Fz1", "Mx1", "My1", "Mz1"]
    if plate_type in (1, 3):
        pass
    elif shuffle_channels:  # EMG first, then the plate in a scrambled order
        channels = [analog_prefix + n for n in names]
        signals = [six[:, k] for k in range(6)]
        perm = [3, 0, 5, 1, 4, 2]
        emg = [rng.normal(0, 1e-3, n_an) for _ in range(n_emg)]
        channels = [f"EMG{k + 1}" for k in range(n_emg)] + [channels[p] for p in perm]
        chan_units = ["V"] * n_emg + [units[p] for p in perm]
        signals = emg + [signals[p] for p in perm]
        plate_ch = [n_emg + 1 + perm.index(k) for k in range(6)]
    else:
        channels = [analog_prefix + n for n in names]
        chan_units = list(units)
        signals = [six[:, k] for k in range(6)]
        plate_ch = list(range(1, 7))
        for k in range(n_emg):
            channels.append(f"EMG{k + 1}")
            chan_units.append("V")
            signals.append(rng.normal(0, 1e-3, n_an))
    if second_plate:
        start = len(channels) + 1
        for n in names:
            channels.append(analog_prefix + n.replace("1", "2"))
        chan_units += (["N"] * 3 + [moment_units] * 3) if plate_type == 2 else ["V"] * 6
        signals += [rng.normal(0, noise_n, n_an) for _ in range(6)]
        plate2 = list(range(start, start + 6))
        if bad_plate2_channels:
            plate2 = [len(channels) + 2 + k for k in range(6)]
            # drop plate 2's own channels so the CHANNEL entries point past the end
            del channels[start - 1:], chan_units[start - 1:], signals[start - 1:]
    analogs = np.array(signals)[None, :, :]

    # markers: a head-first drop; head reaches the plate at impact_s, then rests
    tp = np.arange(n_frames) / point_rate
    fall = np.clip(impact_s - tp, 0.0, None)
    z_head = 0.012 + 0.5 * G * fall ** 2
    base = {"LFHD": (-0.03, 0.02, 0.0), "RFHD": (0.03, 0.02, 0.0), "LSHO": (-0.06, 0.0, 0.12),
            "RSHO": (0.06, 0.0, 0.12), "LASI": (-0.05, 0.0, 0.28), "RASI": (0.05, 0.0, 0.28),
            "LFIN": (-0.12, 0.05, 0.2), "RFIN": (0.12, 0.05, 0.2), "LTOE": (-0.04, 0.0, 0.45),
            "RTOE": (0.04, 0.0, 0.45)}
    markers = {}
    for name in MARKERS:
        bx, by, bz = base[name]
        markers[name] = np.column_stack([np.full(n_frames, centre[0] + dxy[0] + bx),
                                         np.full(n_frames, centre[1] + dxy[1] + by),
                                         z_head + bz])
    labels = [subject_prefix + n for n in MARKERS]
    pts_list = [markers[n] for n in MARKERS]
    if duplicate_marker:
        labels.append(subject_prefix + "LFHD")
        pts_list.append(markers["LFHD"] + 0.001)
        markers["LFHD_2"] = markers["LFHD"] + 0.001
    # a y-up lab writes (x, y, z)_file = (x, z, -y)_lab
    to_file = {"z": np.eye(3), "y": np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])}[lab_up]
    pts = np.ones((4, len(labels), n_frames))
    for j, xyz in enumerate(pts_list):
        pts[:3, j, :] = (xyz @ to_file.T).T / lf
    for name, f0, nf in marker_gaps:
        j = MARKERS.index(name)
        pts[:3, j, f0:f0 + nf] = np.nan if gap_style == "nan" else 0.0
        markers[name] = markers[name].copy()
        markers[name][f0:f0 + nf] = np.nan

    c = ezc3d.c3d()
    P = c["parameters"]
    P["POINT"]["RATE"]["value"] = np.array([float(point_rate)])
    P["POINT"]["LABELS"]["value"] = tuple(labels)
    P["POINT"]["UNITS"]["value"] = [point_units]
    c["data"]["points"] = pts
    P["ANALOG"]["RATE"]["value"] = np.array([float(analog_rate)])
    P["ANALOG"]["LABELS"]["value"] = tuple(channels)
    P["ANALOG"]["UNITS"]["value"] = list(chan_units)
    P["ANALOG"]["SCALE"]["value"] = np.full(len(channels), float(analog_scale))
    P["ANALOG"]["OFFSET"]["value"] = np.zeros(len(channels))
    P["ANALOG"]["GEN_SCALE"]["value"] = np.array([float(gen_scale)])
    c["data"]["analogs"] = analogs
    n_plates = 2 if second_plate else 1
    corners = np.stack([_corners_mm(plate_centre_mm, z_down)] +
                       ([_corners_mm((plate_centre_mm[0] + 500, plate_centre_mm[1]), z_down)]
                        if second_plate else []), axis=2)
    if plate_channels is not None:  # e.g. point past the last analog channel
        plate_ch = list(plate_channels)
    chan = np.array([plate_ch] + ([plate2] if second_plate else []), dtype=float).T
    c.add_parameter("FORCE_PLATFORM", "USED", [float(n_plates)])
    c.add_parameter("FORCE_PLATFORM", "TYPE",
                    [float(plate_type_written or plate_type)] * n_plates)
    if degenerate_corners:  # some writers leave CORNERS all zero
        corners = np.zeros_like(corners)
    corners = np.einsum("ij,jkp->ikp", to_file, corners)
    c.add_parameter("FORCE_PLATFORM", "CORNERS", corners * (1e-3 / lf))
    c.add_parameter("FORCE_PLATFORM", "ORIGIN",
                    np.tile(np.asarray(origin_mm, float)[:, None] * (1e-3 / lf), (1, n_plates)))
    c.add_parameter("FORCE_PLATFORM", "CHANNEL", chan)
    for name in ("USED", "TYPE", "CHANNEL"):  # integers, as real writers store them
        P["FORCE_PLATFORM"][name]["type"] = 2  # ezc3d INT
        P["FORCE_PLATFORM"][name]["value"] = np.asarray(P["FORCE_PLATFORM"][name]["value"]).astype(int)
    if plate_type == 4:
        cal = np.asarray(cal_matrix if cal_matrix is not None else default_cal(), float)
        c.add_parameter("FORCE_PLATFORM", "CAL_MATRIX", np.stack([cal] * n_plates, axis=2))
    c["header"]["points"]["first_frame"] = first_frame - 1
    c.write(str(path))
    return {"fz": fz, "fx": fx, "cop_lab_m": (centre + dxy)[:2], "centre_m": centre,
            "cop_offset_m": dxy[:2],
            "markers": markers, "analog_rate": analog_rate, "point_rate": point_rate,
            "n_frames": n_frames, "impact_s": impact_s, "plate_channels": plate_ch}


def default_cal() -> np.ndarray:
    """An invertible TYPE-4 calibration matrix: gains with a little cross-talk."""
    cal = np.diag([500.0, 500.0, 1000.0, 80000.0, 60000.0, 40000.0])
    cal[0, 1] = cal[1, 0] = 2.0
    cal[2, 3] = 15.0
    cal[4, 2] = 30.0
    return cal


SESSION_TOML = """\
[session]
name = "factory session"

[dummy]
mass_kg = 0.35

[plate]
model = "AMTI BP400600"
natural_frequency_hz = 370.0
damping_ratio = 0.01
top_mass_kg = 15.0
{plate_extra}
"""


def make_session(root: str | Path, /, *, trials: Sequence[dict[str, Any]] | None = None,
                 plate_extra: str = "", manifest_header: str | None = None,
                 extra_rows: Sequence[str] = ()) -> Path:
    """Write a session folder: session.toml, manifest.csv and one C3D per trial.

    ``trials``: dicts with ``trial_id``, ``test``, ``drop_height_m`` and optional
    ``c3d_kw`` (passed to :func:`make_drop_c3d`), ``c3d`` (path to put in the manifest,
    default ``trials/<id>.c3d``; the file is written only if it stays inside ``root``),
    ``write`` (False: leave the file out), ``note`` (an extra column).
    """
    root = Path(root)
    (root / "trials").mkdir(parents=True, exist_ok=True)
    (root / "session.toml").write_text(SESSION_TOML.format(plate_extra=plate_extra))
    if trials is None:
        trials = [{"trial_id": f"T02_{k:03d}", "test": "T02", "drop_height_m": 0.5,
                   "c3d_kw": {"seed": k, "peak_n": 250.0 + 10 * k}} for k in range(3)]
    header = manifest_header or "trial_id,test,drop_height_m,c3d,note"
    lines = [header]
    for tr in trials:
        rel = tr.get("c3d", f"trials/{tr['trial_id']}.c3d")
        if tr.get("write", True) and not rel.startswith(".."):
            make_drop_c3d(root / rel, **tr.get("c3d_kw", {}))
        lines.append(f"{tr['trial_id']},{tr['test']},{tr['drop_height_m']},{rel},"
                     f"{tr.get('note', 'ok')}")
    lines += list(extra_rows)
    (root / "manifest.csv").write_text("\n".join(lines) + "\n")
    return root


# --------------------------------------------------------------------------- text formats
def _lab_wrench(truth: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """Ground reaction (N) and its moment about the plate centre (N*m), lab axes."""
    fz, fx = truth["fz"], truth["fx"]
    f = np.column_stack([fx, np.zeros_like(fz), fz])
    d = np.array([truth["cop_offset_m"][0], truth["cop_offset_m"][1], 0.0])
    return f, np.cross(np.broadcast_to(d, f.shape), f)


def write_plate_csv(path: str | Path, truth: dict[str, Any], /) -> np.ndarray:
    """The package's plain plate CSV of ``truth``; returns the expected COP (m, lab)."""
    f, m = _lab_wrench(truth)
    t = np.arange(len(f)) / truth["analog_rate"]
    rows = ["time_s,Fx_N,Fy_N,Fz_N,Mx_Nm,My_Nm,Mz_Nm"]
    rows += [",".join(f"{v:.9g}" for v in (t[i], *f[i], *m[i])) for i in range(len(f))]
    Path(path).write_text("\n".join(rows) + "\n")
    return np.asarray(truth["cop_offset_m"])


def write_amti_ascii(path: str | Path, truth: dict[str, Any], /) -> np.ndarray:
    """AMTI ASCII (no header; action on the plate, z down: Fz positive under load)."""
    f, m = _lab_wrench(truth)
    flip = np.array([1.0, -1.0, -1.0])  # lab -> AMTI plate axes (z into the plate)
    fa, ma = -f * flip, -m * flip       # action = -reaction
    t = np.arange(len(f)) / truth["analog_rate"]
    rows = [",".join(f"{v:.6f}" for v in (t[i], *fa[i], *ma[i])) for i in range(len(f))]
    Path(path).write_text("\n".join(rows) + "\n")
    d = np.asarray(truth["cop_offset_m"])
    return np.array([d[0], -d[1]])  # x, y kept in the plate's axes


def write_nexus_csv(path: str | Path, truth: dict[str, Any], /, *, pad: int = 20,
                    gap: tuple[str, int, int] | None = ("LTOE", 3, 4)) -> np.ndarray:
    """Vicon Nexus CSV (Devices with sub-frames, Trajectories with gaps, padded rows).

    Forces are written as Nexus exports them (action on the plate, lab axes: Fz negative
    under load), moments in N.mm, CoP in mm. Returns the expected COP (m, lab).
    """
    f, m = _lab_wrench(truth)
    ar, pr = truth["analog_rate"], truth["point_rate"]
    n_sub = int(round(ar / pr))
    cop = truth["centre_m"][:2] + np.asarray(truth["cop_offset_m"])
    width = 2 + 9 + 1 + pad
    def line(cells):  # noqa: E306
        cells = [str(c) for c in cells]
        return ",".join(cells + [""] * (width - len(cells)))
    out = [line(["Devices"]), line([f"{ar:g}"]),
           line(["", "", "Lab Plate #1 - Force", "", "", "Lab Plate #1 - Moment", "", "",
                 "Lab Plate #1 - CoP", "", "", "EMG - Voltage"]),
           line(["Frame", "Sub Frame", "Fx", "Fy", "Fz", "Mx", "My", "Mz", "Cx", "Cy", "Cz",
                 "EMG1"]),
           line(["", "", "N", "N", "N", "N.mm", "N.mm", "N.mm", "mm", "mm", "mm", "V"])]
    for i in range(len(f)):
        fr, sub = i // n_sub + 1, i % n_sub
        loaded = f[i, 2] > 1.0
        c = (cop * 1e3) if loaded else truth["centre_m"][:2] * 1e3
        out.append(line([fr, sub, *(f"{v:.6g}" for v in -f[i]), *(f"{v:.6g}" for v in -m[i] * 1e3),
                         f"{c[0]:.4f}", f"{c[1]:.4f}", 0, "0.001"]))
    out.append(line([]))
    names = list(truth["markers"])
    wt = 2 + 3 * len(names)
    out.append(",".join(["Trajectories"] + [""] * (wt - 1)))
    out.append(",".join([f"{pr:g}"] + [""] * (wt - 1)))
    out.append(",".join(["", ""] + sum([[f"Baby:{n}", "", ""] for n in names], [])))
    out.append(",".join(["Frame", "Sub Frame"] + ["X", "Y", "Z"] * len(names)))
    out.append(",".join(["", ""] + ["mm"] * (3 * len(names))))
    n = truth["n_frames"]
    for k in range(n):
        cells = [str(k + 1), "0"]
        for nm in names:
            xyz = truth["markers"][nm][k] * 1e3
            if gap and nm == gap[0] and gap[1] <= k < gap[1] + gap[2]:
                cells += ["", "", ""]
            else:
                cells += [f"{v:.4f}" for v in xyz]
        out.append(",".join(cells))
    Path(path).write_text("\n".join(out) + "\n")
    return cop


def write_opensim_grf(path: str | Path, truth: dict[str, Any], /) -> np.ndarray:
    """OpenSim GRF table (Y up): force, COP and free torque. Returns the expected COP."""
    f, _ = _lab_wrench(truth)
    d = np.asarray(truth["cop_offset_m"])
    t = np.arange(len(f)) / truth["analog_rate"]
    hdr = ["time"] + [f"ground_force1_{c}" for c in ("vx", "vy", "vz", "px", "py", "pz")] + \
        [f"ground_torque1_{c}" for c in "xyz"]
    rows = [",".join(hdr)]
    for i in range(len(f)):
        # lab (x, y, z) -> OpenSim (x, z_lab, -y_lab)
        v = (f[i, 0], f[i, 2], -f[i, 1])
        p = (d[0], 0.0, -d[1])
        rows.append(",".join(f"{x:.9g}" for x in (t[i], *v, *p, 0.0, 0.0, 0.0)))
    Path(path).write_text("\n".join(rows) + "\n")
    return d


def make_plate_only_c3d(path: str | Path, /, *, point_rate_zero: bool = True,
                        **kw: Any) -> dict[str, Any]:
    """A drop C3D without points (plate and analog only), as some plate software writes.

    Written as :func:`make_drop_c3d`, then rewritten byte by byte: POINT:USED 0, the
    header's point count 0, the data frames without their point values and, with
    ``point_rate_zero``, POINT:RATE and the header's frame rate 0 (the analog rate stays
    in ANALOG:RATE). The truth's ``markers`` is removed.
    """
    import struct

    from pipeline.io.c3d_layout import scan

    truth = make_drop_c3d(path, **kw)
    lay = scan(path)
    raw = bytearray(Path(path).read_bytes())
    start = (lay.data_block - 1) * 512
    per_frame = lay.frame_bytes() // 4
    n = truth["n_frames"]
    data = np.frombuffer(bytes(raw[start:start + n * per_frame * 4]), "<f4").reshape(n, -1)
    data = data[:, 4 * lay.n_points:]  # keep the analog samples of every frame
    used = lay.parameters[("POINT", "USED")]
    raw[used.offset:used.offset + 2] = struct.pack("<h", 0)
    raw[2:4] = struct.pack("<H", 0)
    if point_rate_zero:
        rate = lay.parameters[("POINT", "RATE")]
        raw[rate.offset:rate.offset + 4] = struct.pack("<f", 0.0)
        raw[20:24] = struct.pack("<f", 0.0)
    out = bytes(raw[:start]) + data.astype("<f4").tobytes()
    out += b"\0" * (-len(out) % 512)
    Path(path).write_bytes(out)
    truth = dict(truth)
    truth.pop("markers")
    return truth
