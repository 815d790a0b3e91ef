"""What a clone must hold for every system and component to work, checked before any is built.

:func:`lipsync.bundle.check_bundle` proves the files are the ones the manifest describes (checksums,
array names, shapes, dtypes); it cannot tell a NaN mean or a missing frame store from a sound model.
:func:`manifest_faults` checks the manifest's fields and types (it never raises, whatever the JSON
holds), :func:`array_faults` the arrays each component and system reads: present, of the right kind,
of shapes consistent with each other and with the ``parameters``, finite, variances positive,
indices in range. Each fault is a :class:`~lipsync.errors.FieldError` naming the file and the key
(``manifest.json/frame_rate``, ``control.npz/store``) and, for a missing array, the system needing it.
The checks are vectorised reductions over arrays already in memory: a few milliseconds for models/jd3.
One file (over 500 lines) because it is one table of rules: every component's and system's arrays
checked against the same manifest, read top to bottom.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..bundle import FORMAT as BUNDLE_FORMAT
from ..errors import FieldError

MANIFEST = "manifest.json"
#: Component sections and their files (``lipsync.clone.COMPONENTS``).
SECTIONS = ("control", "shape", "appearance", "rigs")
#: A listed file must be a plain ``.npz`` name inside the clone directory (no path, no dot file).
FILE_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*\.npz")
#: Section formats this version reads. The shape and appearance sections were written without a
#: ``format`` key (their version is the clone format's); the names reserved for that version are
#: accepted as well, anything else is a newer or foreign layout.
SECTION_FORMATS: dict[str, tuple[str | None, ...]] = {
    "control": ("lipsync-control/1",),
    "rigs": ("lipsync-rigs/1",),
    "shape": (None, "lipsync-shape/1"),
    "appearance": (None, "lipsync-appearance/1"),
}
#: The unit dictionaries of the ``conc`` and ``tda`` systems (``lipsync.control.conc.UnitDictionary``).
UNIT_ARRAYS = ("a", "b", "prev", "next", "start", "join", "end", "lo", "hi", "utt_key", "left", "right")


# ---- manifest fields ------------------------------------------------------------------------------

def _is_number(x: object) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _is_int(x: object) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _positive_number(x: object) -> bool:
    return _is_number(x) and math.isfinite(float(x)) and float(x) > 0  # type: ignore[arg-type]


def _nonneg_number(x: object) -> bool:
    return _is_number(x) and math.isfinite(float(x)) and float(x) >= 0  # type: ignore[arg-type]


def _names_fault(x: object, *, empty_ok: bool = False) -> str | None:
    """Why ``x`` is not a list of unique non-empty strings (None when it is)."""
    if not isinstance(x, list):
        return f"must be a list of names, got {type(x).__name__} {_short(x)}"
    if not x and not empty_ok:
        return "must list at least one name"
    bad = [v for v in x if not isinstance(v, str) or not v]
    if bad:
        return f"every name must be a non-empty string, got {_short(bad[0])}"
    dup = sorted({v for v in x if x.count(v) > 1}) if len(set(x)) != len(x) else []
    if dup:
        return f"names must be unique; repeated: {', '.join(map(repr, dup[:5]))}"
    return None


def _names(x: object, *, empty_ok: bool = False) -> list[str] | None:
    """``x`` when it is a list of unique non-empty strings, else None."""
    return list(x) if isinstance(x, list) and _names_fault(x, empty_ok=empty_ok) is None else None


def _short(x: object, limit: int = 60) -> str:
    r = repr(x)
    return r if len(r) <= limit else r[: limit - 3] + "..."


def _ranges_faults(where: str, ranges: object, parameters: list[str] | None) -> list[FieldError]:
    """``ranges``: parameter name -> [low, high], finite, low <= high."""
    if not isinstance(ranges, dict):
        return [FieldError(where, f"must map parameter names to [low, high], got {_short(ranges)}")]
    faults = []
    unknown = [name for name in ranges if parameters is not None and name not in parameters]
    if unknown:
        faults.append(FieldError(where, f"names {', '.join(map(repr, unknown[:6]))}"
                                        f"{' ...' if len(unknown) > 6 else ''} that are not among "
                                        f"{MANIFEST}/parameters"))
    for name, pair in ranges.items():
        if name in unknown:
            continue
        if not (isinstance(pair, list) and len(pair) == 2 and all(_is_number(v) and math.isfinite(v)
                                                                     for v in pair) and pair[0] <= pair[1]):
            faults.append(FieldError(f"{where}/{name}", f"must be [low, high], finite numbers with "
                                                        f"low <= high, got {_short(pair)}"))
    return faults


def _files_faults(files: object) -> list[FieldError]:
    """The ``files`` table that :func:`lipsync.bundle.check_bundle` walks: file name -> {sha256,
    arrays: {name: {shape: [int...], dtype: str}}}."""
    where = f"{MANIFEST}/files"
    if not isinstance(files, dict) or not files:
        return [FieldError(where, f"must map the array files to their checksums, got {_short(files)}")]
    faults = []
    for fname, entry in files.items():
        at = f"{where}/{fname}"
        if not FILE_NAME.fullmatch(fname):
            faults.append(FieldError(at, "must be a plain .npz file name inside the clone directory"))
            continue
        if not isinstance(entry, dict):
            faults.append(FieldError(at, f"must be an object with sha256 and arrays, got {_short(entry)}"))
            continue
        if not isinstance(entry.get("sha256"), str):
            faults.append(FieldError(f"{at}/sha256", "must be the file's SHA-256 as a hex string"))
        arrays = entry.get("arrays")
        if not isinstance(arrays, dict):
            faults.append(FieldError(f"{at}/arrays", f"must map array names to shape and dtype, "
                                                     f"got {_short(arrays)}"))
            continue
        for name, spec in arrays.items():
            ok = (isinstance(spec, dict) and isinstance(spec.get("dtype"), str)
                  and isinstance(spec.get("shape"), list)
                  and all(_is_int(n) and n >= 0 for n in spec["shape"]))
            if not ok:
                faults.append(FieldError(f"{at}/arrays/{name}", f"must be {{shape: [sizes], dtype: name}}, "
                                                                f"got {_short(spec)}"))
    return faults


def manifest_faults(manifest: Mapping[str, Any]) -> tuple[list[FieldError], bool]:
    """Faults of the manifest's own fields, and whether its ``files`` table is sound enough for
    :func:`lipsync.bundle.check_bundle` and for loading the arrays. Never raises."""
    from ..phones import PHONE_SETS

    m = f"{MANIFEST}/"
    faults: list[FieldError] = []
    if manifest.get("format") != BUNDLE_FORMAT:
        faults.append(FieldError(m + "format", f"expected {BUNDLE_FORMAT!r}, got {manifest.get('format')!r}"))
    name = manifest.get("name")
    if name is None:
        faults.append(FieldError(m + "name", "missing"))
    elif not isinstance(name, str) or not name.strip() or any(c in name for c in "/\\\0"):
        faults.append(FieldError(m + "name", f"must be a non-empty string without path separators, "
                                             f"got {_short(name)}"))
    rate = manifest.get("frame_rate")
    if rate is None:
        faults.append(FieldError(m + "frame_rate", "missing"))
    elif not _positive_number(rate):
        faults.append(FieldError(m + "frame_rate", f"must be a positive finite number (Hz), "
                                                   f"got {_short(rate)}"))
    params = manifest.get("parameters")
    parameters: list[str] | None = None
    if params is None:
        faults.append(FieldError(m + "parameters", "missing"))
    elif (why := _names_fault(params)) is not None:
        faults.append(FieldError(m + "parameters", why))
    else:
        parameters = list(params)
    if "phone_set" in manifest and manifest["phone_set"] not in PHONE_SETS:
        faults.append(FieldError(m + "phone_set", f"must be one of {', '.join(PHONE_SETS)}, "
                                                  f"got {_short(manifest['phone_set'])}"))
    units = manifest.get("units")
    if units is not None:
        if isinstance(units, dict):
            if not all(isinstance(v, str) for v in units.values()):
                faults.append(FieldError(m + "units", "every unit must be a string"))
        elif not (isinstance(units, list) and all(isinstance(v, str) for v in units)
                  and (parameters is None or len(units) == len(parameters))):
            faults.append(FieldError(m + "units", "must map each parameter to its unit, or list one "
                                                  "unit string per parameter"))
    if "ranges" in manifest:
        faults += _ranges_faults(m + "ranges", manifest["ranges"], parameters)
    if "default_system" in manifest:  # what the service synthesizes when a request names no system
        ds = manifest["default_system"]
        control = manifest.get("control")
        systems = control.get("systems") if isinstance(control, dict) else None
        listed = systems if isinstance(systems, list) else None
        if not isinstance(ds, str) or (listed is not None and ds not in listed):
            faults.append(FieldError(m + "default_system", f"must name one of the control model's systems "
                                                           f"{listed}, got {_short(ds)}"))
    files_faults = _files_faults(manifest.get("files"))
    faults += files_faults
    files = manifest.get("files") if not files_faults else {}
    assert isinstance(files, dict)
    if "control" not in manifest:
        faults.append(FieldError(m + "control", "missing: every clone needs a control model"))
    for section in SECTIONS:
        if section not in manifest:
            continue
        body = manifest[section]
        if not isinstance(body, dict):
            faults.append(FieldError(m + section, f"must be an object, got {_short(body)}"))
            continue
        fmt = body.get("format")
        if fmt not in SECTION_FORMATS[section]:
            known = " or ".join(repr(f) if f else "absent" for f in SECTION_FORMATS[section])
            faults.append(FieldError(f"{m}{section}/format",
                                     f"unknown format {fmt!r}: this version reads {known}"))
        if not files_faults and f"{section}.npz" not in files:
            faults.append(FieldError(m + "files", f"lists no {section}.npz for the {section} section"))
        sp = body.get("parameters")
        if sp is None:
            faults.append(FieldError(f"{m}{section}/parameters", "missing"))
        elif (why := _names_fault(sp)) is not None:
            faults.append(FieldError(f"{m}{section}/parameters", why))
        elif parameters is not None and sp != parameters:
            faults.append(FieldError(f"{m}{section}/parameters",
                                     f"{len(sp)} name(s) {_short(sp)} differ from the {len(parameters)} "
                                     f"of {m}parameters {_short(parameters)}"))
        for key in ("report", "config"):
            if key in body and not isinstance(body[key], dict):
                faults.append(FieldError(f"{m}{section}/{key}",
                                         f"must be an object, got {_short(body[key])}"))
        faults += _SECTION_CHECKS[section](body, manifest, f"{m}{section}/")
    return faults, not files_faults


def _control_section(body: dict[str, Any], manifest: Mapping[str, Any], at: str) -> list[FieldError]:
    faults = []
    rate = body.get("frame_rate")
    if not _positive_number(rate):
        faults.append(FieldError(at + "frame_rate", f"must be a positive finite number (Hz), "
                                                    f"got {_short(rate)}"))
    elif _positive_number(manifest.get("frame_rate")) and rate != manifest["frame_rate"]:
        faults.append(FieldError(at + "frame_rate", f"{rate} differs from {MANIFEST}/frame_rate "
                                                    f"{manifest['frame_rate']}"))
    for key, empty_ok in (("phones", False), ("contexts", True)):
        if (why := _names_fault(body.get(key), empty_ok=empty_ok)) is not None:
            faults.append(FieldError(at + key, why))
    for key in ("n_states", "n_phmm_iterations"):
        if key in body and not (_is_int(body[key]) and body[key] >= 0):
            faults.append(FieldError(at + key, f"must be a non-negative integer, got {_short(body[key])}"))
    if "min_phone_s" in body and not _nonneg_number(body["min_phone_s"]):
        faults.append(FieldError(at + "min_phone_s", f"must be a non-negative number (s), "
                                                     f"got {_short(body['min_phone_s'])}"))
    systems = body.get("systems")
    if systems is not None:
        if (why := _names_fault(systems)) is not None:
            faults.append(FieldError(at + "systems", why))
        else:
            from ..control import systems as control_systems  # lazily: it imports the control model

            bad = [s for s in systems if control_systems.find(s) is None]
            if bad:
                faults.append(FieldError(at + "systems", f"unknown system(s) {bad}"))
    return faults


def _shape_section(body: dict[str, Any], manifest: Mapping[str, Any], at: str) -> list[FieldError]:
    faults = []
    if "regions" in body and (why := _names_fault(body["regions"], empty_ok=True)) is not None:
        faults.append(FieldError(at + "regions", why))
    spec = body.get("spec", [])
    if not (isinstance(spec, list) and all(isinstance(s, dict) for s in spec)):
        faults.append(FieldError(at + "spec", "must be a list of component objects"))
    if "ranges" in body:
        faults += _ranges_faults(at + "ranges", body["ranges"], _names(manifest.get("parameters")))
    ve = body.get("variance_explained", [])
    if not (isinstance(ve, list) and all(_is_number(v) for v in ve)):
        faults.append(FieldError(at + "variance_explained", "must be a list of numbers"))
    if "anatomy" in body:
        an = body["anatomy"]
        ok = isinstance(an, dict) and all(
            _is_number(v) or (isinstance(v, list) and all(_is_number(x) for x in v)) for v in an.values()
        )
        if not ok:
            faults.append(FieldError(at + "anatomy", f"must map names to numbers or lists of numbers, "
                                                     f"got {_short(an)}"))
    if "closure" in body and not isinstance(body["closure"], dict):
        faults.append(FieldError(at + "closure", f"must be an object, got {_short(body['closure'])}"))
    return faults


def _appearance_section(body: dict[str, Any], manifest: Mapping[str, Any], at: str) -> list[FieldError]:
    faults = []
    for key in ("coefficient_step", "texture_size"):
        if key in body and not (_is_int(body[key]) and body[key] >= 1):
            faults.append(FieldError(at + key, f"must be a positive integer, got {_short(body[key])}"))
    return faults


def _rigs_section(body: dict[str, Any], manifest: Mapping[str, Any], at: str) -> list[FieldError]:
    faults = []
    for key in ("arkit", "measures"):
        if (why := _names_fault(body.get(key))) is not None:
            faults.append(FieldError(at + key, why))
    for key in ("open_ref_mm", "close_ref_mm"):
        if not _positive_number(body.get(key)):
            faults.append(FieldError(at + key, f"must be a positive number (mm), "
                                               f"got {_short(body.get(key))}"))
    if "crossfade_s" in body and not _nonneg_number(body["crossfade_s"]):
        faults.append(FieldError(at + "crossfade_s", f"must be a non-negative number (s), "
                                                     f"got {_short(body['crossfade_s'])}"))
    return faults


_SECTION_CHECKS = {"control": _control_section, "shape": _shape_section,
                   "appearance": _appearance_section, "rigs": _rigs_section}


# ---- arrays ---------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Spec:
    """One array a component reads: ``kinds`` the accepted numpy dtype kinds (``"f"`` float, ``"iu"``
    integer), ``shape`` its axes, each a size or a symbol bound by the first array that has it (so
    that every array sharing a symbol agrees); ``values``: ``"finite"``, ``"positive"`` (finite and
    > 0), ``"nonneg"``, ``"index:X"`` (integers in ``[0, X)``), ``"index-1:X"`` (``[-1, X)``, -1 = none)
    or ``"upto:X"`` (``[0, X]``); ``who`` names what needs it (None: optional)."""

    kinds: str
    shape: tuple[int | str, ...]
    values: str = ""
    who: str | None = None


_F, _I = "f", "iu"
#: What the symbols bound from the manifest stand for, told where an array does not fit them.
_LEGEND = {"D": "the parameters", "3D": "3 x the parameters (static, delta, delta-delta)",
           "M": "the models: manifest.json/control phones + contexts", "P": "manifest.json/control/phones",
           "V": "the shape model's vertices", "arkit": "manifest.json/rigs/arkit",
           "measures": "manifest.json/rigs/measures"}


def _spec_faults(fname: str, arrays: Mapping[str, np.ndarray], specs: Mapping[str, Spec],
                 dims: dict[str, int]) -> list[FieldError]:
    """Check ``arrays`` against ``specs``, binding the symbols of ``dims`` as it goes: kinds and
    shapes first (every symbol bound), then values."""
    faults: list[FieldError] = []
    sound: list[str] = []
    for name, spec in specs.items():
        at = f"{fname}/{name}"
        arr = arrays.get(name)
        if arr is None:
            if spec.who is not None:
                faults.append(FieldError(at, f"missing: needed by {spec.who}"))
            continue
        if arr.dtype.kind not in spec.kinds:
            kind = "a floating-point" if spec.kinds == _F else "an integer"
            faults.append(FieldError(at, f"dtype {arr.dtype}, expected {kind} array"))
            continue
        want = [d if isinstance(d, int) else dims.get(d) for d in spec.shape]
        if arr.ndim != len(spec.shape) or any(w is not None and w != n
                                              for w, n in zip(want, arr.shape, strict=True)):
            shown = ", ".join(str(d) if isinstance(d, int) else f"{d}={dims[d]}" if d in dims else d
                              for d in spec.shape)
            off = [d for d, w, n in zip(spec.shape, want, arr.shape, strict=False)
                   if isinstance(d, str) and w is not None and w != n and d in _LEGEND]
            legend = "".join(f"; {d}: {_LEGEND[d]}" for d in dict.fromkeys(off))
            faults.append(FieldError(at, f"shape {tuple(arr.shape)} does not fit the model: "
                                         f"expected ({shown}){legend}"))
            continue
        for d, n in zip(spec.shape, arr.shape, strict=True):
            if isinstance(d, str):
                dims.setdefault(d, n)
        sound.append(name)
    for name in sound:
        spec, arr = specs[name], arrays[name]
        rule, _, dim = spec.values.partition(":")
        why = None
        if arr.dtype.kind == "f" and not np.isfinite(arr).all():
            why = "holds non-finite values (NaN or infinity)"
        elif rule == "positive" and not (arr > 0).all():
            why = f"holds values <= 0 (minimum {arr.min():.6g}): must be positive"
        elif rule == "nonneg" and arr.size and arr.min() < 0:
            why = f"holds negative values (minimum {arr.min():.6g})"
        elif rule in ("index", "index-1", "upto") and arr.size and dim in dims:
            lo = -1 if rule == "index-1" else 0
            hi = dims[dim] + (1 if rule == "upto" else 0)
            if arr.min() < lo or arr.max() >= hi:
                why = (f"values {arr.min()}..{arr.max()} fall outside {lo}..{hi - 1} "
                       f"({dim} = {dims[dim]})")
        if why is not None:
            faults.append(FieldError(f"{fname}/{name}", why))
    return faults


def _systems_present(section: Mapping[str, Any], arrays: Mapping[str, np.ndarray]) -> set[str]:
    """The systems the section claims, plus those whose arrays are there."""
    claimed = section.get("systems")
    out = {s for s in claimed if isinstance(s, str)} if isinstance(claimed, list) else set()
    out.add("hmm")
    for prefix, system in (("conc_", "conc"), ("tda_", "tda")):
        if any(k.startswith(prefix) for k in arrays):
            out.add(system)
    if "base_means" in arrays or "base_sigma" in arrays:
        out.add("baseline")
    return out


def _control_faults(section: Mapping[str, Any], arrays: Mapping[str, np.ndarray],
                    dims: dict[str, int]) -> list[FieldError]:
    f = "control.npz"
    phones, contexts = _names(section.get("phones")), _names(section.get("contexts"), empty_ok=True)
    if phones is not None and contexts is not None:
        dims["P"], dims["M"] = len(phones), len(phones) + len(contexts)
    systems = _systems_present(section, arrays)
    every = "every system (the HMMs)"
    specs: dict[str, Spec] = {
        "means": Spec(_F, ("K+1", "M", "S", "3D"), "finite", every),
        "variances": Spec(_F, ("K+1", "M", "S", "3D"), "positive", every),
        "dur_mean": Spec(_F, ("K+1", "M", "S"), "nonneg", every),
        "dur_var": Spec(_F, ("K+1", "M", "S"), "positive", every),
        "lags": Spec(_F, ("K+1", "M"), "finite", every),
    }
    units = sorted(systems & {"conc", "tda"})
    store_who = f"system{'s' if len(units) > 1 else ''} {' and '.join(units)}" if units else None
    specs["store"] = Spec(_F, ("F", "D"), "finite", store_who)
    specs["scale"] = Spec(_F, ("D",), "positive", store_who)
    for system in ("conc", "tda"):
        who = f"system {system}" if system in systems else None
        for key in UNIT_ARRAYS:
            units_axis = f"U_{system}"
            axes: tuple[int | str, ...] = (units_axis, "D") if key in ("left", "right") else (units_axis,)
            values = {"a": "index:P", "b": "index:P", "prev": "index-1:P", "next": "index-1:P",
                      "lo": "upto:F", "hi": "upto:F", "utt_key": ""}.get(key, "finite")
            specs[f"{system}_{key}"] = Spec(_I if values.startswith(("index", "upto")) or key == "utt_key"
                                            else _F, axes, values, who)
    base_who = "systems baseline and baseline_cd" if systems & {"baseline", "baseline_cd"} else None
    specs["base_means"] = Spec(_F, ("M", "D"), "finite", base_who)
    specs["base_sigma"] = Spec(_F, (2,), "nonneg", base_who)
    specs["train_keys"] = Spec(_I, ("N",))
    faults = _spec_faults(f, arrays, specs, dims)
    reported = {e.field for e in faults}
    for system in ("conc", "tda"):
        lo, hi = arrays.get(f"{system}_lo"), arrays.get(f"{system}_hi")
        sound = not reported & {f"{f}/{system}_lo", f"{f}/{system}_hi"}
        if sound and lo is not None and hi is not None and lo.shape == hi.shape and not (lo < hi).all():
            faults.append(FieldError(f"{f}/{system}_hi", "every unit's source range must end after it starts "
                                                         f"({system}_lo < {system}_hi)"))
    # The PHMM systems (and tda, which selects units by distance to a PHMM trajectory) need model
    # sets beyond iteration 0.
    if "K+1" in dims:
        n_iter = dims["K+1"] - 1
        need = [int(s[len("phmm_iter"):]) for s in systems if s.startswith("phmm_iter")]
        need += [1 for s in systems if s in ("phmm", "tda")]
        if need and max(need) > n_iter:
            faults.append(FieldError(f"{f}/means", f"{n_iter} PHMM iteration(s), but the systems "
                                                   f"{sorted(systems)} need {max(need)}"))
        for key, n in (("n_states", dims.get("S")), ("n_phmm_iterations", n_iter)):
            v = section.get(key)
            if _is_int(v) and n is not None and v != n:
                faults.append(FieldError(f"{MANIFEST}/control/{key}", f"{v} differs from the arrays' {n}"))
    return faults


def _shape_faults(section: Mapping[str, Any], arrays: Mapping[str, np.ndarray],
                  dims: dict[str, int]) -> list[FieldError]:
    who = "the shape model"
    specs = {
        "mean": Spec(_F, ("V", 3), "finite", who),
        "basis": Spec(_F, ("D", "V", 3), "finite", who),
        "triangles": Spec(_I, ("T", 3), "index:V", who),
        "uv": Spec(_F, ("V", 2), "finite", who),
        "mouth_opening": Spec(_I, ("L",), "index:V", who),
    }
    if "closure" in section:  # the optional closure component (lips that never cross)
        specs["closure"] = Spec(_F, ("V", 3), "finite", "the shape section's closure component")
        specs["contact"] = Spec(_I, ("contact_pairs", 2), "index:V", "the shape section's closure component")
    for name in _names(section.get("regions", []), empty_ok=True) or []:
        specs[f"region_{name}"] = Spec(_I, (f"R_{name}",), "index:V", f"the shape section's region {name!r}")
    return _spec_faults("shape.npz", arrays, specs, dims)


def _appearance_faults(section: Mapping[str, Any], arrays: Mapping[str, np.ndarray],
                       dims: dict[str, int]) -> list[FieldError]:
    who = "the appearance model"
    specs = {
        "mean": Spec("uf", ("S", "S", 3), "", who),
        "coefficients": Spec("if", ("D", "C", "C", 3), "", who),
        "coefficient_scale": Spec(_F, ("D",), "positive", who),
        "center": Spec(_F, ("D",), "finite", who),
        "scale": Spec(_F, ("D",), "positive", who),
        # the inner mouth: loop and carrier index the shape model's vertices (as the renderer checks)
        "mouth_loop": Spec(_I, ("mouth_L",), "index:V", who),
        "mouth_carrier": Spec(_I, ("mouth_C",), "index:V", who),
        "mouth_carrier_rest": Spec(_F, (3,), "finite", who),
        "mouth_vertices": Spec(_F, ("mouth_N", 3), "finite", who),
        "mouth_colors": Spec(_F, ("mouth_N", 4), "finite", who),
        "mouth_triangles": Spec(_I, ("mouth_T", 3), "index:mouth_N", who),
        "mouth_jaw_weight": Spec(_F, ("mouth_N",), "finite", who),
    }
    faults = _spec_faults("appearance.npz", arrays, specs, dims)
    step = section.get("coefficient_step", 1)
    if _is_int(step) and step >= 1 and "S" in dims and "C" in dims and dims["S"] != dims["C"] * step:
        faults.append(FieldError(f"{MANIFEST}/appearance/coefficient_step",
                                 f"{step}: the coefficient grid {dims['C']} x {step} does not cover "
                                 f"appearance.npz/mean's {dims['S']} texels"))
    size = section.get("texture_size")
    if _is_int(size) and "S" in dims and size != dims["S"]:
        faults.append(FieldError(f"{MANIFEST}/appearance/texture_size",
                                 f"{size} differs from appearance.npz/mean's {dims['S']}"))
    return faults


def _rigs_faults(section: Mapping[str, Any], arrays: Mapping[str, np.ndarray],
                 dims: dict[str, int]) -> list[FieldError]:
    who = "the rig maps"
    for key in ("measures", "arkit"):
        names = _names(section.get(key))
        if names is not None:
            dims[key] = len(names)
    specs = {
        "arkit_matrix": Spec(_F, ("arkit", "D"), "finite", who),
        "arkit_bias": Spec(_F, ("arkit",), "finite", who),
        "measure_matrix": Spec(_F, ("measures", "D"), "finite", who),
        "measure_bias": Spec(_F, ("measures",), "finite", who),
    }
    return _spec_faults("rigs.npz", arrays, specs, dims)


_ARRAY_CHECKS = {"control": _control_faults, "shape": _shape_faults,
                 "appearance": _appearance_faults, "rigs": _rigs_faults}


def array_faults(manifest: Mapping[str, Any], files: Mapping[str, Mapping[str, np.ndarray]]
                 ) -> list[FieldError]:
    """Faults of the arrays of every component section of ``manifest`` (``files``: stem -> arrays,
    as :func:`lipsync.bundle.read_bundle` returns them). The parameter count ``D`` comes from the
    section's ``parameters`` (else the manifest's); the shape model's vertex count ``V`` bounds the
    appearance model's mouth indices."""
    top = _names(manifest.get("parameters"))
    shared: dict[str, int] = {}
    faults: list[FieldError] = []
    for section in SECTIONS:
        body = manifest.get(section)
        if not isinstance(body, dict):
            continue
        dims = dict(shared)
        # Each component reads its own section's parameter list; manifest_faults holds every such
        # list equal to the manifest's, so a wrong count is reported once per section, not per array.
        params = _names(body.get("parameters")) or top
        if params is not None:
            dims["D"], dims["3D"] = len(params), 3 * len(params)
        faults += _ARRAY_CHECKS[section](body, files.get(section, {}), dims)
        if section == "shape" and "V" in dims:
            shared["V"] = dims["V"]
    return faults

