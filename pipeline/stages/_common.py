"""What every stage shares: the input hash, the skip rule, and the one archive view.

Each stage module has the same four parts:

* ``inputs(archive) -> dict``: what it reads (used for the input hash);
* its config section (a dataclass in :mod:`pipeline.config`);
* ``run(archive, /, *, config, force=False, ...) -> dict``: does the work, writes its own
  group(s) atomically, returns the summary;
* ``summary(archive) -> dict``: the stored summary, JSON-ready (what ``--json`` prints).

Every consumer reads trials for analysis through :class:`ArchiveView`: the impact instant
and the tare definition come from what screen recorded, so identify, validate, diagnose,
represent, export and the report all see the same tared samples of the same trial.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
from dataclasses import dataclass
from typing import Any, Mapping

import h5py
import numpy as np

from .. import config as cfgmod
from .. import dsp
from ..config import IdentifyConfig
from ..errors import ArchiveError, ConfigError, PipelineError
from ..io import archive as arc
from ..model.identification import modal_to_physical
from ..trial import Trial
from ._exclusions import NO_MOTION_CAPTURE, exclusions, no_trials_message, require_accepted
from ._needs import NEEDS, command_of, missing_stages

__all__ = ["NO_MOTION_CAPTURE", "exclusions", "no_trials_message", "require_accepted",
           "hash_groups", "skip_if_current", "require_stage", "missing_stages", "command_of",
           "warning", "NEEDS", "accepted_ids",
           "identify_record", "Window", "ArchiveView"]


def hash_groups(f: h5py.File, paths: list[str]) -> str:
    """Content hash of the named archive groups/datasets (absent ones hash as absent)."""
    parts = []
    for p in paths:
        parts.append([p, arc.group_hash(f[p]) if p in f else None])
    return arc.content_hash(parts)


def skip_if_current(f: h5py.File, stage: str, *, config: Mapping[str, Any],
                    input_hash: str, force: bool) -> bool:
    """True if the stage can be skipped: same config, same inputs, not forced."""
    return (not force) and arc.stage_is_current(f, stage, config=config, input_hash=input_hash)


def require_stage(f: h5py.File, stage: str, /, *, file: str, first: bool = False) -> dict:
    """The stage record of ``stage`` (see :func:`pipeline.io.archive.stage_record`).

    Parameters
    ----------
    f : h5py.File
        The open archive.
    stage : str
        Stage record name (its CLI command, or ``identify_<model>`` /
        ``diagnose_<baseline>``).
    file : str
        Archive path named in the error.
    first : bool
        The caller needs ``stage`` as its input: the message says to run it first.

    Raises
    ------
    ArchiveError
        If ``stage`` has not run (field ``stages/<stage>``). The message names every
        missing earlier stage it needs too, in order, with the commands to run: "needs
        screen, peaks, represent (run `pipeline screen`, then `pipeline peaks`, then
        `pipeline represent`)".
    """
    rec = arc.stage_record(f, stage)
    if rec is None:
        missing = missing_stages(f, stage) or [stage]
        if len(missing) == 1:
            msg = (f"{stage} has not run (run `{command_of(stage)}`"
                   f"{' first' if first else ''})")
        else:
            msg = (f"needs {', '.join(missing)} (run "
                   + ", then ".join(f"`{command_of(m)}`" for m in missing) + ")")
        raise ArchiveError(msg, file=file, field=f"stages/{stage}")
    return rec


def warning(code: str, message: str, /, **where: Any) -> dict[str, Any]:
    """One warning of a stage summary: ``{"code", "message", **where}``.

    The shape every stage summary's ``warnings`` list uses (``where``: ``trial``,
    ``field``, ``parameter``, ``value``, ``bound`` ... whatever locates it), so that
    ``pipeline run``'s summary table, ``--json`` and the report read them one way.
    """
    return {"code": str(code), "message": str(message),
            **{k: v for k, v in where.items() if v is not None}}


def accepted_ids(f: h5py.File, /) -> list[str]:
    """Ids of read trials whose screen verdict is 'accepted' (manifest order).

    Raises
    ------
    ArchiveError
        If screen has not run.
    """
    require_stage(f, "screen", file=f.filename, first=True)
    out = []
    for tid in arc.trial_ids(f, status="read"):
        g = f["trials"][tid]
        if "screen" in g and bool(g["screen"].attrs.get("accepted", False)):
            out.append(tid)
    return out


def identify_record(model: str, /) -> str:
    """The stage record of ``model``'s identification: ``stages/identify_<model>``."""
    return f"identify_{model}"


# =========================================================================== the archive view
@dataclass(frozen=True)
class Window:
    """The tared measured vertical plate force of one trial around its impact.

    Attributes
    ----------
    trial_id, test : str
    drop_height_m : float
        From the manifest, m.
    impact_time_s : float
        Screen's sub-sample impact instant on the recording's clock, s.
    rate_hz : float
        The plate's own sample rate, Hz.
    t : ndarray
        Sample instants relative to the impact, s.
    force : ndarray
        Vertical force minus the tare level, N (compression positive).
    tare : pipeline.dsp.Tare
        The tare (level, noise, stretch) that was subtracted.
    baseline : ndarray
        The tared samples of the tare stretch, N (noise floor).
    """

    trial_id: str
    test: str
    drop_height_m: float
    impact_time_s: float
    rate_hz: float
    t: np.ndarray
    force: np.ndarray
    tare: dsp.Tare
    baseline: np.ndarray


class ArchiveView:
    """The one way to read trials for analysis (every stage, export and the report).

    Reads what screen decided (accepted trials, the impact instant and the tare
    definition it recorded) and serves each trial's measured force tared the same way
    for every consumer, at the trial's own rate. Errors name the archive, the trial and
    the field.

    Parameters
    ----------
    f : h5py.File
        An open archive (read or update).
    """

    def __init__(self, f: h5py.File, /) -> None:
        self.f = f
        self.file = str(f.filename)
        self._trials: dict[str, Trial] = {}
        self._manifests: dict[str, dict[str, Any]] = {}
        self._tares: dict[str, dsp.Tare] = {}

    # ------------------------------------------------------------------ session
    @functools.cached_property
    def session(self) -> dict[str, Any]:
        """session.toml as stored at ingest."""
        return arc.session_meta(self.f)

    def _positive(self, table: str, key: str) -> float:
        try:
            v = float(self.session[table][key])
        except (KeyError, TypeError, ValueError):
            raise ArchiveError(f"session.toml has no [{table}] {key}", file=self.file,
                               field=f"{table}.{key}") from None
        if not (math.isfinite(v) and v > 0):
            raise ArchiveError(f"[{table}] {key} must be a positive number, got {v}",
                               file=self.file, field=f"{table}.{key}")
        return v

    @property
    def dummy_mass_kg(self) -> float:
        """session.toml ``[dummy] mass_kg`` in kg (ArchiveError if absent or not > 0)."""
        return self._positive("dummy", "mass_kg")

    @property
    def plate(self) -> dict[str, float]:
        """The datasheet SDOF plate: modal values and kernel surface parameters (SI).

        Keys ``top_mass_kg``, ``natural_frequency_hz``, ``damping_ratio`` and
        ``surface_mass`` (kg), ``surface_stiffness`` (N/m), ``surface_damping`` (N*s/m).
        """
        m = self._positive("plate", "top_mass_kg")
        fn = self._positive("plate", "natural_frequency_hz")
        z = self._positive("plate", "damping_ratio")
        k, c = modal_to_physical(m, fn, z)
        return {"top_mass_kg": m, "natural_frequency_hz": fn, "damping_ratio": z,
                "surface_mass": m, "surface_stiffness": float(k), "surface_damping": float(c)}

    @property
    def surface(self) -> dict[str, float]:
        """Only the kernel's ``surface_*`` parameters of :attr:`plate`."""
        return {k: v for k, v in self.plate.items() if k.startswith("surface_")}

    # ------------------------------------------------------------------ trials
    def trial(self, trial_id: str, /) -> Trial:
        """The ingested trial (cached for the view's life)."""
        if trial_id not in self._trials:
            self._trials[trial_id] = arc.read_trial(self.f, trial_id)
        return self._trials[trial_id]

    def manifest(self, trial_id: str, /) -> dict[str, Any]:
        """The trial's manifest row (parsed once for the view's life)."""
        if trial_id not in self._manifests:
            self._manifests[trial_id] = json.loads(self._group(trial_id).attrs["manifest_row"])
        return self._manifests[trial_id]

    def test_of(self, trial_id: str, /) -> str:
        """The trial's test (drop height label) from the manifest."""
        return str(self.manifest(trial_id).get("test", ""))

    def drop_height_m(self, trial_id: str, /) -> float:
        """The trial's drop height from the manifest, m."""
        try:
            h = float(self.manifest(trial_id)["drop_height_m"])
        except (KeyError, TypeError, ValueError):
            raise ArchiveError("manifest row has no drop_height_m", file=self.file,
                               trial=trial_id, field="drop_height_m") from None
        return h

    def _group(self, trial_id: str) -> h5py.Group:
        if "trials" not in self.f or trial_id not in self.f["trials"]:
            raise ArchiveError("no such trial in archive", file=self.file, trial=trial_id)
        return self.f["trials"][trial_id]

    def _result(self, trial_id: str, stage: str) -> dict[str, Any]:
        g = self._group(trial_id)
        if stage not in g:
            raise ArchiveError(f"no {stage} result (run `pipeline {stage}` first)",
                               file=self.file, trial=trial_id, field=stage)
        return arc.read_dict(g[stage])

    def screen(self, trial_id: str, /) -> dict[str, Any]:
        """The trial's screen result (ArchiveError if screen has not judged it)."""
        return self._result(trial_id, "screen")

    def peaks(self, trial_id: str, /) -> dict[str, Any]:
        """The trial's peaks result (ArchiveError if peaks has not measured it)."""
        return self._result(trial_id, "peaks")

    def impact_time_s(self, trial_id: str, /) -> float:
        """Screen's sub-sample impact instant, s on the recording's clock."""
        g = self._group(trial_id)
        if "screen" not in g or "impact_time_s" not in g["screen"].attrs:
            raise ArchiveError("no screen impact_time_s (run `pipeline screen` first)",
                               file=self.file, trial=trial_id, field="screen/impact_time_s")
        t = float(g["screen"].attrs["impact_time_s"])
        if not math.isfinite(t):
            raise ArchiveError("screen found no impact in this trial", file=self.file,
                               trial=trial_id, field="screen/impact_time_s")
        return t

    def accepted(self, test: str | None = None, /) -> list[str]:
        """Accepted trial ids (manifest order), of one test if given."""
        ids = accepted_ids(self.f)
        return ids if test is None else [t for t in ids if self.test_of(t) == test]

    def no_trials_message(self, test: str | None = None, /) -> str:
        """Why no trial (of ``test``) is accepted (:func:`no_trials_message`)."""
        return no_trials_message(self.f, test=test)

    def require_accepted(self, test: str | None = None, /, *, stage: str) -> list[str]:
        """Accepted trial ids (of ``test``), or ArchiveError saying why there are none
        (:func:`require_accepted`)."""
        return require_accepted(self.f, stage=stage, test=test)

    def by_test(self) -> dict[str, list[str]]:
        """Accepted trial ids grouped by test, in manifest order."""
        out: dict[str, list[str]] = {}
        for tid in accepted_ids(self.f):
            out.setdefault(self.test_of(tid), []).append(tid)
        return out

    def represent(self, test: str, /) -> dict[str, Any]:
        """The represent result of ``test`` (ArchiveError if represent has not run)."""
        path = f"tests/{test}/represent"
        if path not in self.f:
            raise ArchiveError(f"no /{path} (run `pipeline represent` first)",
                               file=self.file, field=path)
        return arc.read_dict(self.f[path])

    def representative(self, test: str, /) -> str:
        """The representative trial of ``test`` (ArchiveError if represent has not run)."""
        return str(self.represent(test)["representative"])

    def identify_config(self, model: str, /) -> IdentifyConfig:
        """The config identify recorded for ``model`` (``/stages/identify_<model>``).

        Later stages use it instead of today's defaults. Keys the current
        :class:`~pipeline.config.IdentifyConfig` no longer has (settings of older
        versions) are ignored; missing ones take today's defaults.

        Raises
        ------
        ArchiveError
            If identify has no record for ``model`` or the recorded config is invalid.
        """
        name = identify_record(model)
        rec = arc.stage_record(self.f, name)
        if rec is None or "config" not in rec:
            raise ArchiveError(f"identify left no record of its {model} config (run "
                               f"`pipeline identify --model {model}` again)", file=self.file,
                               field=f"stages/{name}")
        recorded = json.loads(rec["config"]) if isinstance(rec["config"], str) else rec["config"]
        known = {fl.name for fl in dataclasses.fields(IdentifyConfig)}
        try:
            return cfgmod.section_from_dict(
                IdentifyConfig, {k: v for k, v in recorded.items() if k in known},
                where="identify.")
        except ConfigError as exc:
            raise ArchiveError(f"recorded identify config is not valid: {exc.detail}",
                               file=self.file, field=f"stages/{name}") from None

    # ------------------------------------------------------------------ the tare
    def tare_settings(self, trial_id: str, /) -> tuple[float, float]:
        """``(window_s, guard_s)`` of the tare that screen recorded for the trial."""
        scr = self._group(trial_id)
        attrs = scr["screen"].attrs if "screen" in scr else {}
        if "tare_s" not in attrs or "tare_guard_s" not in attrs:
            raise ArchiveError("screen result has no tare definition (re-run `pipeline "
                               "screen --force`)", file=self.file, trial=trial_id,
                               field="screen/tare_s")
        return float(attrs["tare_s"]), float(attrs["tare_guard_s"])

    def tare(self, trial_id: str, /) -> dsp.Tare:
        """The trial's tare (mean and scatter of Fz over screen's tare stretch; computed
        once for the view's life).

        Raises
        ------
        ArchiveError
            If the stretch is empty or not finite (the message says which and where).
        """
        if trial_id not in self._tares:
            window_s, guard_s = self.tare_settings(trial_id)
            tr = self.trial(trial_id)
            try:
                self._tares[trial_id] = dsp.tare(
                    tr.plate.time, tr.plate["Fz"], impact_time=self.impact_time_s(trial_id),
                    window_s=window_s, guard_s=guard_s)
            except PipelineError as exc:
                raise ArchiveError(exc.detail, file=self.file, trial=trial_id,
                                   field="raw/plate/Fz") from None
        return self._tares[trial_id]

    def window(self, trial_id: str, /, *, start_s: float, stop_s: float,
               open_start: bool = False) -> Window:
        """The tared force in ``[impact + start_s, impact + stop_s]`` (s, both included).

        Parameters
        ----------
        trial_id : str
        start_s, stop_s : float, keyword-only
            Window relative to the impact instant, s (``start_s`` may be negative).
        open_start : bool, keyword-only
            Exclude the sample at exactly ``start_s`` (e.g. only samples after impact).

        Raises
        ------
        ArchiveError
            If the window holds no sample or a non-finite one, or the tare fails.
        """
        t_imp = self.impact_time_s(trial_id)
        tr = self.trial(trial_id)
        ta = self.tare(trial_id)
        time = np.asarray(tr.plate.time, float)
        fz = np.asarray(tr.plate["Fz"], float)
        rel = time - t_imp
        # a tiny tolerance so that a sample exactly at an edge counts (float rounding)
        lo = rel > start_s if open_start else rel >= start_s - 1e-9
        sel = lo & (rel <= stop_s + 1e-9)
        if not sel.any():
            raise ArchiveError(f"no samples in the window {start_s:g} .. {stop_s:g} s around "
                               f"the impact at {t_imp:.6f} s", file=self.file,
                               trial=trial_id, field="raw/plate/Fz")
        if not np.all(np.isfinite(fz[sel])):
            raise ArchiveError(f"NaN or inf in the plate force within {start_s:g} .. "
                               f"{stop_s:g} s of the impact", file=self.file, trial=trial_id,
                               field="raw/plate/Fz")
        return Window(trial_id, self.test_of(trial_id), self.drop_height_m(trial_id), t_imp,
                      float(tr.plate.rate), rel[sel], fz[sel] - ta.level, ta,
                      fz[ta.mask(time)] - ta.level)

    def tared(self, trial_id: str, /) -> tuple[np.ndarray, np.ndarray]:
        """The whole recording's ``(time - impact, Fz - tare)``, s and N (figures, logs)."""
        t_imp = self.impact_time_s(trial_id)
        tr = self.trial(trial_id)
        return (np.asarray(tr.plate.time, float) - t_imp,
                np.asarray(tr.plate["Fz"], float) - self.tare(trial_id).level)
