"""Read trials and EMG envelopes; write result tables as CSV or OpenSim Storage (.sto/.mot).

Trial CSV (``#`` comment lines and extra columns allowed): ``time_s``; the angles as either
``flexion_deg, varus_deg, rotation_deg`` or ``flexion_rad, varus_rad, rotation_rad``;
``force_x_n, force_y_n, force_z_n`` [N]; ``point_x_m, point_y_m, point_z_m`` [m]; optional
``moment_x_nm, moment_y_nm, moment_z_nm`` [N m].

Trial .mot/.sto (OpenSim Storage: a name line, ``key=value`` lines that must include
``inDegrees=yes|no``, ``endheader``, then a tab- or space-separated table): ``time``,
``knee_flexion, knee_varus, knee_rotation`` (deg or rad as ``inDegrees`` says), ``force_x/y/z``
[N], ``point_x/y/z`` [m], optional ``moment_x/y/z`` [N m].

Loads are in the tibia frame (origin at the knee centre; x anterior, y superior, z lateral).
Every error in a file raises :class:`DataFileError` naming the file, the column and the row
("data row k" counts data rows from 1; "line L" is the line in the file).
"""

from __future__ import annotations

import csv
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pandas as pd

from kneepin.exceptions import DataFileError, InputError


class Columns(NamedTuple):
    """The column names of a trial file format (vectors as x, y, z)."""

    time: str
    angles: tuple[str, str, str]  # flexion, varus, rotation
    force: tuple[str, str, str]
    point: tuple[str, str, str]
    moment: tuple[str, str, str]  # optional, as a set of 3


TRIAL_SUFFIXES = (".csv", ".mot", ".sto")
CSV_RAD_ANGLES = ("flexion_rad", "varus_rad", "rotation_rad")
CSV_COLUMNS = Columns(time="time_s", angles=("flexion_deg", "varus_deg", "rotation_deg"),
                      force=("force_x_n", "force_y_n", "force_z_n"),
                      point=("point_x_m", "point_y_m", "point_z_m"),
                      moment=("moment_x_nm", "moment_y_nm", "moment_z_nm"))
STO_COLUMNS = Columns(time="time", angles=("knee_flexion", "knee_varus", "knee_rotation"),
                      force=("force_x", "force_y", "force_z"),
                      point=("point_x", "point_y", "point_z"),
                      moment=("moment_x", "moment_y", "moment_z"))
MAX_RAD = 2.0 * np.pi  # larger angles in a radian column are degrees
RADIAN_LIKE_DEG = (0.05, 2.2)  # a degree flexion column peaking in here looks like radians
RADIAN_LIKE_SPAN_S = 0.5  # ... over a trial longer than this [s]
UNIT_HINT = "check the angle unit (_deg/_rad columns in a CSV, inDegrees in a .mot/.sto)"


@dataclass(frozen=True, eq=False)
class TrialData:
    """A measured (or generated) trial, in SI units, loads in the tibia frame.

    The tibia frame has its origin at the knee centre; x anterior, y superior, z lateral
    (right knee). The arrays are copied to float and made read-only.

    Attributes:
        time_s: sample times [s], shape (n,), strictly increasing.
        q_rad: flexion, varus, internal rotation [rad], shape (n, 3).
        load_force_n: force applied to the tibia by the pad / load cell [N], shape (n, 3).
        load_point_m: where it acts, relative to the knee centre [m], shape (n, 3).
        load_moment_nm: free moment of the load cell [N m], shape (n, 3) (zeros if absent).
        source: the file it came from ("" if generated).
    """

    time_s: np.ndarray
    q_rad: np.ndarray
    load_force_n: np.ndarray
    load_point_m: np.ndarray
    load_moment_nm: np.ndarray
    source: str = ""

    def __post_init__(self) -> None:
        time_s = _frozen_array("time_s", self.time_s)
        if time_s.ndim != 1 or time_s.size == 0:
            raise InputError(f"time_s must have shape (n,) with n >= 1, got {time_s.shape}")
        for name in ("time_s", "q_rad", "load_force_n", "load_point_m", "load_moment_nm"):
            values = time_s if name == "time_s" else _frozen_array(name, getattr(self, name))
            if name != "time_s" and values.shape != (time_s.size, 3):
                raise InputError(f"{name} must have shape (n, 3) = ({time_s.size}, 3) like "
                                 f"time_s, got {values.shape}")
            bad = np.flatnonzero(~np.isfinite(values.reshape(time_s.size, -1)).all(axis=1))
            if bad.size:
                raise InputError(f"{name} has non-finite values (first at sample {bad[0]})")
            object.__setattr__(self, name, values)
        steps = np.flatnonzero(np.diff(time_s) <= 0.0)
        if steps.size:
            i = steps[0] + 1
            raise InputError(f"time_s must be strictly increasing; sample {i} (t = "
                             f"{time_s[i]:.9g} s) follows sample {i - 1} "
                             f"(t = {time_s[i - 1]:.9g} s)")

    @property
    def n_samples(self) -> int:
        """Number of samples n."""
        return int(self.time_s.size)


def _frozen_array(name: str, values: np.ndarray) -> np.ndarray:
    """A read-only float copy of ``values``; InputError if they are not numbers."""
    try:
        array = np.array(values, dtype=float)
    except (TypeError, ValueError) as err:
        raise InputError(f"{name} must be an array of numbers: {err}") from err
    array.setflags(write=False)
    return array


@dataclass(frozen=True)
class _Table:
    """Cells of a data file as text: one column per header name, one row per data line."""

    path: Path
    cells: pd.DataFrame
    lines: list[int]  # the line in the file of each data row (1-based)

    def where(self, row: int) -> str:
        """Names data row ``row`` (0-based index) for a message."""
        return f"data row {row + 1} (line {self.lines[row]})"

    def has(self, name: str) -> bool:
        return name in self.cells.columns


def _read_lines(path: Path) -> list[str]:
    """The lines of a text file; DataFileError if it is missing or not text."""
    if not path.is_file():
        raise DataFileError(f"file not found: {path}")
    try:
        return path.read_text(encoding="utf-8-sig").splitlines()
    except UnicodeDecodeError as err:
        raise DataFileError(f"{path}: not a UTF-8 text file ({err})") from err


def _make_table(path: Path, rows: list[tuple[int, list[str]]]) -> _Table:
    """A table from (line number, cells) pairs; the first pair is the header."""
    if not rows:
        raise DataFileError(f"{path}: no header row with the column names")
    header_line, header = rows[0]
    for name in header:
        if header.count(name) > 1:
            raise DataFileError(f"{path}: column '{name}' appears more than once in the header "
                                f"(line {header_line})")
    for line, cells in rows[1:]:
        if len(cells) != len(header):
            raise DataFileError(f"{path}: line {line} has {len(cells)} cells but the header "
                                f"(line {header_line}) has {len(header)} columns")
    cells = pd.DataFrame([cells for _, cells in rows[1:]], columns=header, dtype=str)
    return _Table(path, cells, [line for line, _ in rows[1:]])


def _read_csv_table(path: Path) -> _Table:
    """A comma-separated file with a header row; blank and ``#`` lines are skipped."""
    rows = [(number, [cell.strip() for cell in next(csv.reader([text]))])
            for number, text in enumerate(_read_lines(path), start=1)
            if text.strip() and not text.lstrip().startswith("#")]
    return _make_table(path, rows)


def _read_storage_table(path: Path) -> tuple[_Table, bool]:
    """An OpenSim Storage file: its table and whether its angles are in degrees."""
    lines = _read_lines(path)
    ends = [i for i, text in enumerate(lines) if text.strip().lower() == "endheader"]
    if not ends:
        raise DataFileError(f"{path}: no 'endheader' line; an OpenSim .mot/.sto header ends "
                            "with 'endheader' before the column labels")
    header = {key.strip(): value.strip() for key, sep, value in
              (text.partition("=") for text in lines[: ends[0]]) if sep}
    in_degrees = header.get("inDegrees", "").lower()
    if in_degrees not in ("yes", "no"):
        raise DataFileError(f"{path}: the header must give inDegrees=yes or inDegrees=no "
                            f"before 'endheader' (found {header.get('inDegrees', 'none')!r})")
    rows = [(number, _split_storage_line(text))
            for number, text in enumerate(lines[ends[0] + 1:], start=ends[0] + 2) if text.strip()]
    table = _make_table(path, rows)
    for key, found in (("nRows", len(table.cells)), ("nColumns", len(table.cells.columns))):
        if key in header and header[key] != str(found):
            raise DataFileError(f"{path}: the header says {key}={header[key]} but the table has "
                                f"{found} (truncated or edited file?)")
    return table, in_degrees == "yes"


def _split_storage_line(text: str) -> list[str]:
    """Cells of a Storage line: tab-separated, or whitespace-separated without tabs."""
    text = text.strip()
    return [cell.strip() for cell in text.split("\t")] if "\t" in text else text.split()


def _require(table: _Table, names: Sequence[str], note: str = "") -> None:
    """DataFileError listing the missing columns and the columns the file has."""
    missing = [name for name in names if not table.has(name)]
    if missing:
        raise DataFileError(f"{table.path}: missing required column(s) {', '.join(missing)}"
                            f"{note}; the file has: {', '.join(table.cells.columns)}")


def _numeric(table: _Table, name: str) -> np.ndarray:
    """Column ``name`` as floats, shape (n,); DataFileError at the first bad cell."""
    text = table.cells[name]
    values = pd.to_numeric(text, errors="coerce").to_numpy(dtype=float)
    bad = np.flatnonzero(~np.isfinite(values))
    if bad.size:
        cell = text.iloc[bad[0]]
        if cell == "":
            what = "empty cell"
        elif cell.lower().lstrip("+-") == "nan":
            what = f"NaN value '{cell}'"
        elif np.isnan(values[bad[0]]):
            what = f"non-numeric value '{cell}'"
        else:
            what = f"infinite value '{cell}'"
        raise DataFileError(f"{table.path}: column '{name}', {table.where(bad[0])}: {what}; "
                            "every cell must be a finite number")
    return values


def _vectors(table: _Table, names: Sequence[str]) -> np.ndarray:
    """Columns ``names`` stacked as floats, shape (n, len(names))."""
    return np.column_stack([_numeric(table, name) for name in names])


def _time(table: _Table, name: str) -> np.ndarray:
    """The time column [s], shape (n,), n >= 2, strictly increasing."""
    if len(table.cells) < 2:
        raise DataFileError(f"{table.path}: needs at least 2 data rows, found {len(table.cells)}")
    time_s = _numeric(table, name)
    steps = np.flatnonzero(np.diff(time_s) <= 0.0)
    if steps.size:
        i = steps[0] + 1
        what = "duplicated time" if time_s[i] == time_s[i - 1] else "time goes backwards:"
        raise DataFileError(f"{table.path}: column '{name}', {table.where(i)}: {what} "
                            f"{time_s[i]:.9g} s after {time_s[i - 1]:.9g} s at "
                            f"{table.where(i - 1)}; time must be strictly increasing")
    return time_s


def _angles_rad(table: _Table, names: Sequence[str], in_degrees: bool, span_s: float) -> np.ndarray:
    """Flexion, varus, rotation [rad], shape (n, 3), refusing values in the other unit."""
    q = _vectors(table, names)
    if in_degrees:
        peak = float(np.max(np.abs(q[:, 0])))
        low, high = RADIAN_LIKE_DEG
        if low < peak <= high and span_s > RADIAN_LIKE_SPAN_S:
            raise DataFileError(f"{table.path}: column '{names[0]}': flexion stays within "
                                f"+-{peak:.3g} deg over {span_s:.3g} s, which looks like "
                                f"radians; {UNIT_HINT}")
        return np.deg2rad(q)
    too_large = np.argwhere(np.abs(q) > MAX_RAD)  # row-major: the first row comes first
    if too_large.size:
        row, col = too_large[0]
        raise DataFileError(f"{table.path}: column '{names[col]}', {table.where(row)}: "
                            f"{q[row, col]:.6g} rad exceeds 2*pi in magnitude, which looks like "
                            f"degrees; {UNIT_HINT}")
    return q


def _trial(table: _Table, names: Columns, in_degrees: bool) -> TrialData:
    """A trial from a table with the columns ``names``."""
    _require(table, [names.time, *names.angles, *names.force, *names.point])
    if any(table.has(name) for name in names.moment):
        _require(table, names.moment, " (the optional moment columns come as a set of 3)")
    time_s = _time(table, names.time)
    moment = (_vectors(table, names.moment) if table.has(names.moment[0])
              else np.zeros((time_s.size, 3)))
    return TrialData(time_s=time_s,
                     q_rad=_angles_rad(table, names.angles, in_degrees, time_s[-1] - time_s[0]),
                     load_force_n=_vectors(table, names.force),
                     load_point_m=_vectors(table, names.point),
                     load_moment_nm=moment, source=str(table.path))


def read_trial_csv(path: str | Path) -> TrialData:
    """A trial from a CSV file (columns in the module docstring; extra columns ignored).

    Raises:
        DataFileError: missing/ambiguous columns, bad cells, time not strictly increasing,
            angles in the wrong unit, fewer than 2 rows, or no such file.
    """
    table = _read_csv_table(Path(path))
    deg = [name for name in CSV_COLUMNS.angles if table.has(name)]
    rad = [name for name in CSV_RAD_ANGLES if table.has(name)]
    if deg and rad:
        raise DataFileError(f"{table.path}: both degree and radian angle columns are present "
                            f"({', '.join(deg + rad)}); keep only one set")
    if not deg and not rad:
        _require(table, CSV_COLUMNS.angles,
                 " (or the angles in radians: " + ", ".join(CSV_RAD_ANGLES) + ")")
    names = CSV_COLUMNS if deg else CSV_COLUMNS._replace(angles=CSV_RAD_ANGLES)
    return _trial(table, names, in_degrees=bool(deg))


def read_trial_opensim(path: str | Path) -> TrialData:
    """A trial from an OpenSim .mot/.sto file (columns in the module docstring).

    Raises:
        DataFileError: as :func:`read_trial_csv`, and a header without ``endheader`` or
            ``inDegrees``, or whose ``nRows``/``nColumns`` disagree with the table.
    """
    table, in_degrees = _read_storage_table(Path(path))
    return _trial(table, STO_COLUMNS, in_degrees)


def read_trial(path: str | Path) -> TrialData:
    """A trial from a ``.csv``, ``.mot`` or ``.sto`` file, chosen by the suffix.

    Raises:
        DataFileError: an unsupported suffix (the message lists the supported ones), or any
            error of :func:`read_trial_csv` / :func:`read_trial_opensim`.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in TRIAL_SUFFIXES:
        raise DataFileError(f"{path}: unsupported trial file type '{path.suffix}'; supported: "
                            + ", ".join(TRIAL_SUFFIXES))
    return read_trial_csv(path) if suffix == ".csv" else read_trial_opensim(path)


def read_emg_csv(path: str | Path, muscle_names: Sequence[str]) -> tuple[np.ndarray, pd.DataFrame]:
    """EMG envelopes from a CSV with ``time_s`` and one column per muscle (any subset).

    Args:
        path: the CSV file.
        muscle_names: the valid muscle names (e.g. ``kneepin.muscles.MUSCLE_NAMES``).

    Returns:
        ``(time_s, envelopes)``: times [s], shape (n,); a DataFrame of the envelopes (>= 0,
        in the file's unit), one column per muscle in the order of ``muscle_names``, indexed
        by data row 0..n-1.

    Raises:
        DataFileError: unknown columns (the message lists the valid names), no muscle column,
            negative or bad cells, time not strictly increasing, fewer than 2 rows.
    """
    table = _read_csv_table(Path(path))
    _require(table, ["time_s"])
    valid = list(muscle_names)
    unknown = [name for name in table.cells.columns if name != "time_s" and name not in valid]
    if unknown:
        raise DataFileError(f"{table.path}: unknown column(s) {', '.join(unknown)}; besides "
                            f"time_s the columns must be muscles: {', '.join(valid)}")
    muscles = [name for name in valid if table.has(name)]
    if not muscles:
        raise DataFileError(f"{table.path}: no muscle column; give time_s and at least one of: "
                            + ", ".join(valid))
    time_s = _time(table, "time_s")
    envelopes = pd.DataFrame({name: _numeric(table, name) for name in muscles})
    for name in muscles:
        negative = np.flatnonzero(envelopes[name].to_numpy() < 0.0)
        if negative.size:
            raise DataFileError(f"{table.path}: column '{name}', {table.where(negative[0])}: "
                                f"negative value {envelopes[name].iloc[negative[0]]:.6g}; "
                                "EMG envelopes must be >= 0")
    return time_s, envelopes


def _writable(path: str | Path, force: bool) -> Path:
    """``path`` with its folder created; DataFileError if it exists and not ``force``."""
    path = Path(path)
    if path.exists() and not force:
        raise DataFileError(f"{path} exists; pass force=True (CLI: --force) to overwrite")
    path.parent.mkdir(parents=True, exist_ok=True)
    return path


def write_table_csv(df: pd.DataFrame, path: str | Path, force: bool = False) -> Path:
    """Write ``df`` as CSV (no index column, full float precision) and return the path.

    Raises:
        DataFileError: the file exists and ``force`` is False.
    """
    path = _writable(path, force)
    df.to_csv(path, index=False)
    return path


def write_sto(df: pd.DataFrame, path: str | Path, force: bool = False,
              name: str = "kneepin") -> Path:
    """Write the numeric columns of ``df`` as an OpenSim Storage file and return the path.

    The first column, ``time``, is ``df["time_s"]``. Text columns (``criterion``, ``planes``,
    ``status``, ``moment``, ``phase``...) and booleans cannot go into a .sto and are left out.
    The header says ``inDegrees=no``: every ``*_deg`` column is written in radians, renamed
    ``*_rad``; the other columns are written as they are.

    Args:
        df: the table, with a ``time_s`` column [s].
        path: the .sto/.mot file.
        force: overwrite an existing file.
        name: the first header line (the name OpenSim shows).

    Raises:
        InputError: ``df`` has no ``time_s`` column.
        DataFileError: the file exists and ``force`` is False.
    """
    if "time_s" not in df.columns:
        raise InputError("write_sto needs a 'time_s' column; the table has: "
                         + ", ".join(map(str, df.columns)))
    numeric = df.select_dtypes(include="number").drop(columns="time_s", errors="ignore")
    degrees = [c for c in numeric.columns if str(c).endswith("_deg")]
    numeric = numeric.copy()
    numeric[degrees] = np.deg2rad(numeric[degrees])
    numeric = numeric.rename(columns={c: str(c)[: -len("_deg")] + "_rad" for c in degrees})
    table = pd.concat([df["time_s"].rename("time"), numeric], axis=1)
    path = _writable(path, force)
    header = [name, "version=1", f"nRows={len(table)}", f"nColumns={len(table.columns)}",
              "inDegrees=no", "endheader"]
    with path.open("w", encoding="utf-8", newline="\n") as stream:
        stream.write("\n".join(header) + "\n")
        table.to_csv(stream, sep="\t", index=False, na_rep="NaN", lineterminator="\n")
    return path


def _trial_table(trial: TrialData, names: Columns, angles: np.ndarray) -> pd.DataFrame:
    """``trial`` as a table with the columns ``names``; ``angles`` (n, 3) in their unit."""
    columns = {"time_s": trial.time_s}
    for keys, values in ((names.angles, angles), (names.force, trial.load_force_n),
                         (names.point, trial.load_point_m), (names.moment, trial.load_moment_nm)):
        columns.update(zip(keys, values.T))
    return pd.DataFrame(columns)


def write_trial_csv(trial: TrialData, path: str | Path, force: bool = False) -> Path:
    """Write ``trial`` in the trial CSV format (angles in degrees); :func:`read_trial` reads it.

    Raises:
        DataFileError: the file exists and ``force`` is False.
    """
    table = _trial_table(trial, CSV_COLUMNS, np.rad2deg(trial.q_rad))
    return write_table_csv(table, path, force)


def write_trial_sto(trial: TrialData, path: str | Path, force: bool = False) -> Path:
    """Write ``trial`` as an OpenSim .mot/.sto (angles in radians); :func:`read_trial` reads it.

    Raises:
        DataFileError: the file exists and ``force`` is False.
    """
    return write_sto(_trial_table(trial, STO_COLUMNS, trial.q_rad), path, force, name="trial")


def read_results_csv(path: str | Path) -> pd.DataFrame:
    """A results table written by :func:`write_table_csv` (e.g. ``kneepin study``'s).

    Raises:
        DataFileError: the file is missing or is not a CSV table.
    """
    path = Path(path)
    if not path.is_file():
        raise DataFileError(f"{path}: results file not found")
    try:
        return pd.read_csv(path)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as err:
        raise DataFileError(f"{path}: not a results table ({err})") from err
