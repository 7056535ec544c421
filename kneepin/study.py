"""The study: run the isometric and isokinetic exercises, write tables, figures and a report.

``kneepin study --out DIR`` runs both exercises with every criterion, 3-D and sagittal, and
writes into DIR: ``isometric.csv``/``.sto``, ``isokinetic.csv``/``.sto``, the input trial
(``isokinetic_trial.csv``), the figures (PNG + SVG) and ``report.md``. Nothing already in DIR
is overwritten without ``--force``.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from kneepin.allocation import PLANES, solve_trial
from kneepin.criteria import CRITERIA, STUDY_CRITERIA
from kneepin.exceptions import DataFileError, UnknownName
from kneepin.exercises import (
    generated_isokinetic_trial,
    isometric_samples,
    trial_samples,
)
from kneepin.io import (
    TrialData,
    read_emg_csv,
    read_trial,
    write_sto,
    write_table_csv,
    write_trial_csv,
)
from kneepin.model import POSTURES, load_knee_model
from kneepin.muscles import DEFAULT_MAX_STRESS_PA, MUSCLE_NAMES, MuscleSet

SCENE_HTML = "isokinetic_scene.html"
FIGURES = ("isokinetic_muscle_forces", "isokinetic_joint_reaction", "isometric",
           "antagonists_3d_vs_sagittal", "isokinetic_trial_moments")


@dataclass
class StudyOptions:
    """What to run. Defaults: the study of MISSION.md."""

    criteria: tuple[str, ...] = STUDY_CRITERIA
    planes: tuple[str, ...] = ("3d", "sagittal")
    max_stress_pa: float = DEFAULT_MAX_STRESS_PA
    reserves: bool = True
    posture: str = "seated"
    trial_path: Path | None = None
    emg_path: Path | None = None
    progress: bool = True
    notes: list[str] = field(default_factory=list)


def _progress(total: int, label: str, enabled: bool):
    from tqdm import tqdm

    return tqdm(total=total, desc=label, unit="sample", disable=not enabled, leave=False)


def run_isometric(muscles: MuscleSet, options: StudyOptions) -> pd.DataFrame:
    """The 12 isometric samples for every criterion and planes: one table."""
    samples, cases = isometric_samples(muscles.knee)
    with _progress(len(samples), "isometric", options.progress) as bar:
        result = solve_trial(muscles, samples, options.criteria, options.planes,
                             options.max_stress_pa, options.reserves,
                             extra_columns={"moment": [c.moment for c in cases]},
                             progress=bar.update)
    return result.to_dataframe()


def run_isokinetic(muscles: MuscleSet, trial: TrialData, options: StudyOptions) -> pd.DataFrame:
    """A trial for every criterion and planes: one table, ``phase`` = "extension" where the
    (smoothed) flexion decreases, "flexion" where it increases."""
    samples = trial_samples(muscles.knee, trial)
    phases = ["extension" if s.v[0] <= 0.0 else "flexion" for s in samples]
    with _progress(len(samples), "isokinetic", options.progress) as bar:
        result = solve_trial(muscles, samples, options.criteria, options.planes,
                             options.max_stress_pa, options.reserves,
                             extra_columns={"phase": phases}, progress=bar.update)
    return result.to_dataframe()


def planned_files(out: Path, with_emg: bool) -> list[Path]:
    names = ["isometric.csv", "isometric.sto", "isokinetic.csv", "isokinetic.sto",
             "isokinetic_trial.csv", "report.md", SCENE_HTML]
    names += [f"{f}.{ext}" for f in FIGURES for ext in ("png", "svg")]
    if with_emg:
        names += ["emg_agreement.png", "emg_agreement.svg"]
    return [out / n for n in names]


def check_output_folder(out: Path, files: Sequence[Path], force: bool) -> None:
    """Refuse to overwrite anything without force (names the files that exist)."""
    existing = [f.name for f in files if f.exists()]
    if existing and not force:
        raise DataFileError(f"{out} already has {', '.join(existing)}; pass --force to "
                            "overwrite them (nothing was written)")


def run_study(out: Path, options: StudyOptions, force: bool = False) -> dict[str, object]:
    """Run everything and write the outputs into ``out``; returns the key numbers."""
    from kneepin import plots
    from kneepin.report import study_report

    out = Path(out)
    check_output_folder(out, planned_files(out, options.emg_path is not None), force)
    knee = load_knee_model(options.posture)
    muscles = MuscleSet(knee)
    emg_data = None if options.emg_path is None else read_emg_csv(options.emg_path,
                                                                   MUSCLE_NAMES)
    if options.trial_path is not None:
        trial, generated = read_trial(options.trial_path), False
    else:
        trial, generated = generated_isokinetic_trial(knee), True
    isometric = run_isometric(muscles, options)
    isokinetic = run_isokinetic(muscles, trial, options)
    out.mkdir(parents=True, exist_ok=True)
    for name, table in (("isometric", isometric), ("isokinetic", isokinetic)):
        write_table_csv(table, out / f"{name}.csv", force=True)
        write_sto(table, out / f"{name}.sto", force=True, name=f"kneepin {name}")
    write_trial_csv(trial, out / "isokinetic_trial.csv", force=True)
    note = "generated trial (not measured)" if generated else f"trial {trial.source}"
    shown = "3d" if "3d" in options.planes else options.planes[0]
    figures = [plots.isokinetic_muscle_forces(isokinetic, out, note, shown),
               plots.isokinetic_reaction(isokinetic, out, note, shown),
               plots.isometric_summary(isometric, out, shown),
               plots.antagonists_3d_vs_sagittal(isometric, out),
               plots.trial_moments(isokinetic, out, note)]
    emg = None
    if emg_data is not None:
        emg = _emg(emg_data, isokinetic, out)
        figures.append(out / "emg_agreement.png")
    scene_file = _scene_html(knee, muscles, isokinetic, options, out, note)
    text, numbers = study_report(isometric, isokinetic, options, trial, generated,
                                 [f.name for f in figures], knee, emg, scene_file)
    (out / "report.md").write_text(text)
    return numbers


def _scene_html(knee, muscles, isokinetic: pd.DataFrame, options: StudyOptions, out: Path,
                note: str) -> str:
    """The animated 3-D scene of the isokinetic trial (first and last criteria side by side)."""
    from kneepin.show import scene_from_results

    planes = "3d" if "3d" in options.planes else options.planes[0]
    every = max(1, int(np.ceil(isokinetic["time_s"].nunique() / 200)))  # <= 200 frames
    shown = list(dict.fromkeys([options.criteria[0], options.criteria[-1]]))  # e.g. J1 vs J4
    scene = scene_from_results(knee, muscles, isokinetic, shown, planes, every)
    scene.export_html(out / SCENE_HTML, title=f"kneepin isokinetic - {note}")
    return SCENE_HTML


def _emg(emg_data, isokinetic: pd.DataFrame, out: Path):
    """EMG vs the first criterion's forces (3-D if run, else the kinematic model run)."""
    from kneepin import plots
    from kneepin.emg import compare_with_emg

    emg_time, envelopes = emg_data
    planes = "3d" if (isokinetic["planes"] == "3d").any() else isokinetic["planes"].iloc[0]
    rows = isokinetic[isokinetic["planes"] == planes]
    criterion = rows["criterion"].iloc[0]
    rows = rows[rows["criterion"] == criterion]
    comparison = compare_with_emg(rows["time_s"].to_numpy(), rows[list(MUSCLE_NAMES)].fillna(0.0),
                                  emg_time, envelopes)
    plots.emg_agreement(comparison.time_s, comparison.predicted_on, comparison.emg_on,
                        comparison.scores, out)
    return criterion, comparison


# ------------------------------------------------------------------------------------- CLI
def _names(text: str, valid: Sequence[str], kind: str) -> tuple[str, ...]:
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    for n in names:
        if n not in valid:
            raise UnknownName(kind, n, list(valid))
    return names


def _options(args: argparse.Namespace) -> StudyOptions:
    criteria = _names(args.criteria, list(CRITERIA), "criterion")
    return StudyOptions(criteria=criteria, planes=_names(args.planes, list(PLANES), "planes"),
                        max_stress_pa=args.sigma, reserves=args.reserves,
                        posture=args.posture,
                        trial_path=getattr(args, "trial", None),
                        emg_path=getattr(args, "emg", None), progress=not args.quiet)


def cmd_study(args: argparse.Namespace) -> int:
    import time

    start = time.perf_counter()
    numbers = run_study(args.out, _options(args), force=args.force)
    print(f"wrote {args.out}/report.md and the tables and figures beside it "
          f"({time.perf_counter() - start:.1f} s)")
    for line in numbers.get("summary", []):
        print(line)
    return 0


def cmd_exercise(args: argparse.Namespace) -> int:
    options = _options(args)
    out = Path(args.out)
    name = args.command
    files = [out / f"{name}.csv", out / f"{name}.sto"]
    check_output_folder(out, files, args.force)
    knee = load_knee_model(options.posture)
    muscles = MuscleSet(knee)
    if name == "isometric":
        table = run_isometric(muscles, options)
    else:
        trial = read_trial(args.trial) if args.trial else generated_isokinetic_trial(knee)
        table = run_isokinetic(muscles, trial, options)
    write_table_csv(table, files[0], force=True)
    write_sto(table, files[1], force=True, name=f"kneepin {name}")
    reserves = int((table["status"] == "reserves").sum())
    unsolved = int((~table["status"].isin(["solved", "reserves"])).sum())
    print(f"wrote {files[0]} and {files[1]}: {len(table)} rows; {reserves} solved only with "
          f"reserve actuators, {unsolved} not solved"
          + ("" if options.reserves or not unsolved else " (--reserves completes them)"))
    return 0


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a whole number >= 1, got {text}")
    return value


def _common(p: argparse.ArgumentParser, trial: bool) -> None:
    p.add_argument("--out", type=Path, required=True, metavar="DIR",
                   help="folder for the outputs (created if missing)")
    p.add_argument("--force", action="store_true", help="overwrite files already in DIR")
    p.add_argument("--criteria", default=",".join(STUDY_CRITERIA),
                   help=f"comma-separated criteria among {', '.join(CRITERIA)} "
                   "(default %(default)s)")
    p.add_argument("--planes", default="3d,sagittal",
                   help="3d (three knee moments balanced) and/or sagittal (flexion only) "
                   "(default %(default)s)")
    p.add_argument("--sigma", type=float, default=DEFAULT_MAX_STRESS_PA, metavar="PA",
                   help="maximum muscle stress [Pa] (default %(default).3g)")
    p.add_argument("--posture", default="seated", choices=list(POSTURES),
                   help="hip posture and gravity (default seated: hip 45 deg)")
    p.add_argument("--reserves", action=argparse.BooleanOptionalAction, default=True,
                   help="complete samples the muscles cannot hold with penalized reserve "
                   "actuators, reported per sample (default on; --no-reserves reports them "
                   "as infeasible with NaN forces)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    if trial:
        p.add_argument("--trial", type=Path, metavar="FILE",
                       help="your isokinetic trial (.csv, .mot or .sto; see README) instead "
                       "of the generated one")


def cmd_view(args: argparse.Namespace) -> int:
    import time

    from kneepin.io import read_results_csv
    from kneepin.show import scene_from_results

    knee = load_knee_model(args.posture)
    muscles = MuscleSet(knee)
    criteria = _names(args.criteria, list(CRITERIA), "criterion")
    if args.results is not None:
        table, source = read_results_csv(args.results), str(args.results)
    else:
        options = StudyOptions(criteria=criteria, planes=(args.planes,), progress=not args.quiet)
        trial = read_trial(args.trial) if args.trial else generated_isokinetic_trial(knee)
        table, source = run_isokinetic(muscles, trial, options), "computed trial"
    scene = scene_from_results(knee, muscles, table, criteria, args.planes, args.every, source)
    if args.export is not None:
        if args.export.exists() and not args.force:
            raise DataFileError(f"{args.export} exists; pass --force to overwrite it")
        scene.export_html(args.export, title=f"kneepin {', '.join(criteria)}")
        print(f"wrote {args.export} (open it in a browser; no server needed)")
    if args.serve_seconds != 0:
        url = scene.start_server()
        print(f"meshcat viewer: {url}  (Ctrl-C to stop)", flush=True)
        try:
            deadline = time.monotonic() + (args.serve_seconds if args.serve_seconds > 0
                                           else float("inf"))
            while time.monotonic() < deadline:
                time.sleep(0.2)
        except KeyboardInterrupt:
            pass
        finally:
            scene.close()
    return 0


def add_study_commands(sub) -> None:
    """Register ``isometric``, ``isokinetic`` and ``study`` on the CLI's subparsers."""
    iso = sub.add_parser("isometric", help="isometric extension at 0-100 deg",
                         description="Isometric extension at 0, 20, ..., 100 deg: 48 N m with "
                         "a 2.4 N m internal or external moment; writes isometric.csv/.sto.")
    _common(iso, trial=False)
    iso.set_defaults(func=cmd_exercise)
    kin = sub.add_parser("isokinetic", help="isokinetic flexion/extension at 60 deg/s",
                         description="Isokinetic flexion/extension at 60 deg/s over 0-100 deg "
                         "(a generated trial unless --trial); writes isokinetic.csv/.sto.")
    _common(kin, trial=True)
    kin.set_defaults(func=cmd_exercise)
    study = sub.add_parser("study", help="run the whole study: tables, figures, report",
                           description="Run both exercises with every criterion, 3-D and "
                           "sagittal, and write tables, figures and report.md into DIR.")
    _common(study, trial=True)
    study.add_argument("--emg", type=Path, metavar="FILE",
                       help="EMG envelopes (CSV: time_s and one column per muscle) to "
                       "compare on/off timing with the isokinetic predictions")
    study.set_defaults(func=cmd_study)
    view = sub.add_parser("view", help="see the knee, its muscles and loads in the browser",
                          description="Animate a trial in meshcat: bones, muscle lines coloured "
                          "and sized by force, the joint reaction force and the intersegmental "
                          "moment as arrows. Reads a results table (e.g. DIR/isokinetic.csv "
                          "from `kneepin study`) or computes the isokinetic trial.")
    view.add_argument("--results", type=Path, metavar="CSV",
                      help="a results table written by kneepin (isokinetic.csv)")
    view.add_argument("--trial", type=Path, metavar="FILE",
                      help="compute this trial instead (default: the generated one)")
    view.add_argument("--criteria", default="J1",
                      help="one criterion, or two comma-separated to compare side by side")
    view.add_argument("--planes", default="3d", choices=list(PLANES))
    view.add_argument("--posture", default="seated", choices=list(POSTURES))
    view.add_argument("--every", type=_positive_int, default=1, metavar="N",
                      help="show every N-th sample (default 1)")
    view.add_argument("--export", type=Path, metavar="HTML",
                      help="also write a standalone HTML file of the animated scene")
    view.add_argument("--force", action="store_true", help="overwrite --export")
    view.add_argument("--serve-seconds", type=float, default=-1, metavar="S",
                      help="serve the live viewer for S seconds (default: until Ctrl-C; "
                      "0: do not serve, with --export)")
    view.add_argument("--quiet", action="store_true", help="no progress bar")
    view.set_defaults(func=cmd_view)
