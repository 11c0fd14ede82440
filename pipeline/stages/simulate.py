"""The ``pipeline simulate`` command's logic: one impact simulation from command-line values.

Builds the child body and the surface from modal values, runs the contact model on the
surface and the non-interactive model (the same child on rigid ground with the same
impact velocity), and returns a JSON-ready summary; optionally writes the whole history
to ``.h5`` or ``.csv`` atomically. Unlike the archive stages it reads no archive.

Units at this edge: height m, masses kg, frequencies Hz, damping ratios (-), break points
m and m/s, times s; impact velocity ``sqrt(2 g h)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from ..config import SimulateConfig, as_dict
from ..errors import ConfigError, ModelError
from ..io import archive as arc
from ..model.bodies import BilinearBody, LinearBody
from ..model.simulate import SimulationResult, simulate
from ..model.surfaces import (FORCE_PLATE_FREQ_HZ, FORCE_PLATE_MASS_KG, FORCE_PLATE_ZETA, Rigid,
                              SDOFSurface)

SURFACES = ("plate", "rigid", "floor")
BODIES = ("linear", "bilinear")


@dataclass(frozen=True)
class SimulateOptions:
    """Command-line values of one simulation (SI; frequencies in Hz)."""

    height: float
    mass: float
    freq: float
    zeta: float
    surface: str = "plate"
    surface_mass: float | None = None
    surface_freq: float | None = None
    surface_zeta: float | None = None
    body: str = "linear"
    x_bl: float | None = None
    v_bl: float | None = None
    alpha_k: float | None = None
    alpha_c: float | None = None
    damper: str = "clip"


def build_parts(opts: SimulateOptions) -> tuple[LinearBody | BilinearBody, Rigid | SDOFSurface]:
    """Child body and surface from the options.

    Raises
    ------
    ConfigError
        For an unknown surface/body, or missing floor/bilinear values.
    ModelError
        For invalid physical values (negative mass, zeta out of [0, 1), ...).
    """
    if opts.surface not in SURFACES:
        raise ConfigError(f"--surface must be one of {', '.join(SURFACES)}, got {opts.surface!r}",
                          field="surface")
    if opts.body not in BODIES:
        raise ConfigError(f"--body must be one of {', '.join(BODIES)}, got {opts.body!r}",
                          field="body")
    if opts.body == "linear":
        given = [n for n in ("x_bl", "v_bl", "alpha_k", "alpha_c") if getattr(opts, n) is not None]
        if given:
            raise ConfigError(f"--{given[0].replace('_', '-')} needs --body bilinear", field=given[0])
        body = LinearBody.from_modal(opts.mass, opts.freq, opts.zeta)
    else:
        missing = [n for n in ("x_bl", "v_bl", "alpha_k", "alpha_c") if getattr(opts, n) is None]
        if missing:
            raise ConfigError("--body bilinear needs " + ", ".join(
                "--" + n.replace("_", "-") for n in missing), field=missing[0])
        body = BilinearBody.from_modal(opts.mass, opts.freq, opts.zeta, x_bl=opts.x_bl,
                                       v_bl=opts.v_bl, alpha_k=opts.alpha_k, alpha_c=opts.alpha_c)
    if opts.surface == "rigid":
        extra = [n for n in ("surface_mass", "surface_freq", "surface_zeta")
                 if getattr(opts, n) is not None]
        if extra:
            raise ConfigError(f"--{extra[0].replace('_', '-')} does not apply to a rigid surface",
                              field=extra[0])
        return body, Rigid()
    if opts.surface == "floor":
        missing = [n for n in ("surface_mass", "surface_freq", "surface_zeta")
                   if getattr(opts, n) is None]
        if missing:
            raise ConfigError("--surface floor needs " + ", ".join(
                "--" + n.replace("_", "-") for n in missing), field=missing[0])
    m = FORCE_PLATE_MASS_KG if opts.surface_mass is None else opts.surface_mass
    f = FORCE_PLATE_FREQ_HZ if opts.surface_freq is None else opts.surface_freq
    z = FORCE_PLATE_ZETA if opts.surface_zeta is None else opts.surface_zeta
    return body, SDOFSurface.from_modal(m, f, z)


def impact_velocity(height: float, g: float) -> float:
    """``sqrt(2 g h)`` in m/s (paper eq. 1).

    Raises
    ------
    ModelError
        For a negative or non-finite height.
    """
    h = float(height)
    if not math.isfinite(h) or h < 0:
        raise ModelError(f"drop height must be a finite number of metres >= 0, got {height!r}",
                         field="height")
    return math.sqrt(2.0 * g * h)


def run(opts: SimulateOptions, /, *, config: SimulateConfig = SimulateConfig(),
        out: str | Path | None = None) -> dict[str, Any]:
    """Simulate the impact and its non-interactive counterpart; return the summary.

    With ``out`` (``.h5`` or ``.csv``) the whole history of the simulation on the chosen
    surface is written atomically (HDF5 also holds the rigid-ground history and the
    summary as attributes).

    Raises
    ------
    ConfigError
        Bad option combinations or output suffix.
    ModelError
        Invalid physical values or time step.
    """
    if out is not None and Path(out).suffix.lower() not in (".h5", ".hdf5", ".csv"):
        raise ConfigError(f"--out must end in .h5 or .csv, got {str(out)!r}", field="out")
    body, surface = build_parts(opts)
    v0 = impact_velocity(opts.height, config.g)
    kw = dict(impact_velocity=v0, dt=config.dt, duration=config.duration,
              coupling=config.coupling, damper=opts.damper, g=config.g)
    res = simulate(body, surface, **kw)
    rigid = res if isinstance(surface, Rigid) else simulate(body, Rigid(), **kw)
    summary = summarize(res, rigid)
    summary["settings"] = dict(as_dict(config), height_m=opts.height,
                               impact_velocity_m_s=v0, surface=opts.surface, body=opts.body,
                               damper=opts.damper)
    if out is not None:
        write_history(out, res, rigid, summary)
        summary["out"] = str(out)
    return summary


def summarize(res: SimulationResult, rigid: SimulationResult) -> dict[str, Any]:
    """The printed summary (units in the key names)."""
    return {"peak_child_force_N": res.peak_child_force,
            "peak_plate_force_N": res.peak_plate_force,
            "contact_duration_s": res.contact_duration,
            "t_peak_child_s": res.t_peak_child, "t_peak_plate_s": res.t_peak_plate,
            "peak_child_force_rigid_N": rigid.peak_child_force,
            "contact_duration_rigid_s": rigid.contact_duration}


def write_history(path: str | Path, res: SimulationResult, rigid: SimulationResult,
                  summary: dict[str, Any]) -> None:
    """Write the time histories atomically: ``.csv`` (one column per history, SI units in
    the header) or ``.h5`` (``/simulation`` and ``/rigid`` groups, summary in attrs)."""
    path = Path(path)
    hist = res.histories()
    if path.suffix.lower() == ".csv":
        units = {"t": "s", "contact": "-"}
        names = list(hist)
        header = ",".join(f"{n} [{units.get(n, _unit(n))}]" for n in names)
        data = np.column_stack([np.asarray(hist[n], float) for n in names])
        with arc.atomic_path(path) as tmp:
            np.savetxt(tmp, data, delimiter=",", header=header, comments="", fmt="%.10g")
        return
    with arc.atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            for name, r in (("simulation", res), ("rigid", rigid)):
                g = f.create_group(name)
                for k, v in r.histories().items():
                    g.create_dataset(k, data=v)
                g.attrs["settings__json"] = arc.dumps(r.settings)
            f.attrs["summary__json"] = arc.dumps(summary)


def _unit(name: str) -> str:
    if name.startswith("x_"):
        return "m"
    if name.startswith("v_"):
        return "m/s"
    if name.startswith("a_"):
        return "m/s^2"
    return "N"
