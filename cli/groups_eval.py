"""``sinav groups-eval``: the surveillance output's pedestrian groups against annotated groups.

Protocol (stated in the output as ``protocol``):

* **Frames**: every annotated frame of the recording (0.4 s apart in ``obsmat.txt``), in time
  order. The groups of a frame come from :func:`sinav.cycle.pedestrian_groups`, the surveillance
  output, with ``min_group_size = 1`` so that every pedestrian is placed. With ``--method
  window`` (default) it is given the :class:`edm.MotionHistory` of the frames so far, as a
  service keeps it, and groups with :func:`edm.group_motion`; with ``--method frame`` it sees
  the frame alone (:func:`edm.group_pedestrians`, the :class:`sinav.CycleConfig` thresholds).
* **Pedestrians**: those annotated in the frame (``--source recorded``: the recorded
  positions and velocities), or the tracks a :class:`prediction.TrackBank` fed with the
  recorded positions reports (``--source tracked``, what the service sees).
* **Annotation**: ``groups.txt``, one group of pedestrian ids per line. Lines that share an id
  are merged into one group; ids the recording does not have are dropped (and counted). In each
  frame a group is restricted to its members present; a pedestrian in no group is a singleton.
* **Scores**: pairwise precision, recall and F1, and group-MITRE (Solera et al., TPAMI 2016),
  with counts pooled over all frames (:class:`edm.GroupScores`). Singletons take part in no
  pair; in G-MITRE each singleton counts as a link to its fake counterpart.
"""

from __future__ import annotations

import argparse
import itertools
from collections.abc import Iterator
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

from sinav.cli.reports import emit

if TYPE_CHECKING:
    from sinav.cycle import PedestrianGroup
    from sinav.edm import GroupingConfig, GroupScores
    from sinav.prediction import PredictedCrowd, Recording

NAME = "groups-eval"
HELP = (
    "score the pedestrian groups of the surveillance output against annotated groups "
    "(groups.txt): pairwise precision/recall/F1 and group-MITRE"
)

METHODS = ("window", "frame")
SOURCES = ("recorded", "tracked")

#: Thresholds searched by ``--tune`` (every combination).
TUNING_GRID: dict[str, tuple[float, ...]] = {
    "max_distance": (1.0, 1.25, 1.5, 1.75, 2.0, 2.5),
    "max_velocity_difference": (0.3, 0.4, 0.5, 0.6, 0.8),
    "min_speed": (0.0, 0.2, 0.4, 0.6),
    "window": (0.0, 1.2, 2.8, 4.4, 6.0),
}

PROTOCOL = (
    "every annotated frame; the pedestrians present in it; groups.txt lines sharing an id "
    "merged, unknown ids dropped, groups restricted to members present, others singletons; "
    "sinav.cycle.pedestrian_groups with min_group_size 1; counts pooled over frames"
)


def configure(parser: argparse.ArgumentParser) -> None:
    """Add the command's options."""
    parser.add_argument(
        "--data",
        required=True,
        nargs="+",
        metavar="PATH",
        help="bundled sequence names (seq_eth, seq_hotel, zara01) or folders with obsmat.txt "
        "and groups.txt; each is scored on its own",
    )
    parser.add_argument(
        "--groups",
        default=None,
        metavar="FILE",
        help="annotated groups file (default: groups.txt beside the trajectories; one --data)",
    )
    parser.add_argument(
        "--method",
        default="window",
        choices=METHODS,
        help="'window' (default): grouping over a short window of motion (edm.group_motion); "
        "'frame': one frame alone (edm.group_pedestrians, the service without history)",
    )
    parser.add_argument(
        "--source",
        default="recorded",
        choices=SOURCES,
        help="'recorded' (default): annotated positions and velocities; 'tracked': the "
        "estimates of a TrackBank fed with the annotated positions",
    )
    for option, field, unit in (
        ("--max-distance", "max_distance", "m"),
        ("--max-velocity-difference", "max_velocity_difference", "m/s"),
        ("--min-speed", "min_speed", "m/s"),
        ("--window", "window", "s"),
    ):
        parser.add_argument(
            option,
            type=float,
            default=None,
            dest=field,
            help=f"edm.GroupingConfig.{field} [{unit}] for --method window (default: its default)",
        )
    parser.add_argument(
        "--tune",
        action="store_true",
        help="grid-search the window grouping's thresholds on the data and report the best "
        "by pairwise F1 (ties: G-MITRE F1)",
    )
    parser.add_argument("--json", action="store_true", help="print the result as JSON")


# ---------------------------------------------------------------------- annotation
@dataclass(frozen=True, slots=True, kw_only=True)
class Annotation:
    """Annotated groups of one recording.

    Attributes
    ----------
    path : Path
        The groups file.
    membership : dict of int to int
        Pedestrian id -> group number, for pedestrians in a group of two or more.
    lines : int
        Non-empty lines of the file.
    groups : int
        Groups after merging lines that share an id and dropping unknown ids.
    merged_lines : int
        Lines that were merged into another line's group.
    unknown_ids : tuple of int
        Ids the recording does not have (dropped).
    """

    path: Path
    membership: dict[int, int]
    lines: int
    groups: int
    merged_lines: int
    unknown_ids: tuple[int, ...]

    def as_dict(self) -> dict[str, object]:
        """JSON-ready summary (without the membership)."""
        return {
            "path": str(self.path),
            "lines": self.lines,
            "groups": self.groups,
            "grouped_pedestrians": len(self.membership),
            "merged_lines": self.merged_lines,
            "unknown_ids": list(self.unknown_ids),
        }


def read_groups(path: Path, known_ids: set[int]) -> Annotation:
    """Parse a ``groups.txt`` (one group of whitespace-separated ids per line).

    Raises
    ------
    ValueError
        If the file is missing or a line holds something other than integers.
    """
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as error:
        raise ValueError(f"cannot read the groups file {path}: {error.strerror}") from None
    parent: dict[int, int] = {}

    def root(node: int) -> int:
        while parent[node] != node:
            parent[node] = parent[parent[node]]
            node = parent[node]
        return node

    lines = merged = 0
    unknown: set[int] = set()
    for number, line in enumerate(text.splitlines(), start=1):
        fields = line.split()
        if not fields:
            continue
        lines += 1
        try:
            ids = sorted({int(field) for field in fields})
        except ValueError:
            raise ValueError(f"{path}:{number}: expected pedestrian ids; got {line!r}") from None
        unknown.update(i for i in ids if i not in known_ids)
        ids = [i for i in ids if i in known_ids]
        merged += any(i in parent for i in ids)
        for i in ids:
            parent.setdefault(i, i)
        for i in ids[1:]:
            parent[root(i)] = root(ids[0])
    roots = {i: root(i) for i in parent}
    sizes: dict[int, int] = {}
    for group in roots.values():
        sizes[group] = sizes.get(group, 0) + 1
    numbers = {group: index for index, group in enumerate(sorted(g for g, n in sizes.items()))}
    membership = {i: numbers[g] for i, g in roots.items() if sizes[g] >= 2}
    return Annotation(
        path=path,
        membership=membership,
        lines=lines,
        groups=len({membership[i] for i in membership}),
        merged_lines=merged,
        unknown_ids=tuple(sorted(unknown)),
    )


def truth_labels(ids: object, annotation: Annotation) -> list[int]:
    """Annotated group label per id: the group number, or ``-1 - id`` for a singleton."""
    import numpy as np

    return [annotation.membership.get(int(i), -1 - int(i)) for i in np.asarray(ids)]


# ---------------------------------------------------------------------- data
def _resolve(data: str) -> tuple[Path, str]:
    from sinav.data import BUNDLED_SEQUENCES, dataset_dir

    path = Path(data)
    if not path.exists() and data in BUNDLED_SEQUENCES:
        return dataset_dir(data), data
    return path, path.name if path.is_dir() else path.parent.name


def _crowds(recording: Recording, source: str) -> Iterator[PredictedCrowd]:
    """The crowd of each annotated frame, as the surveillance output would receive it."""
    from sinav.prediction import PredictedCrowd, TrackBank, TrackFrame

    dt = recording.step_dt
    if source == "recorded":
        if recording.velocities is None:
            raise ValueError(
                f"--source recorded needs stored velocities (obsmat.txt); {recording.source} "
                "has none: use --source tracked"
            )
        for frame in recording.iter_frames():
            assert frame.velocities is not None
            yield PredictedCrowd.constant_velocity(
                positions=frame.positions,
                velocities=frame.velocities,
                horizon=1,
                dt=dt,
                stamp=frame.stamp,
                ids=frame.ids,
            )
        return
    bank = TrackBank()
    for frame in recording.iter_frames():
        bank.update(TrackFrame(stamp=frame.stamp, ids=frame.ids, positions=frame.positions))
        yield bank.predict(1, dt)


# ---------------------------------------------------------------------- scoring
def _cycle_labels(groups: tuple[PedestrianGroup, ...], ids: object) -> list[int]:
    """Group label of each id (every id is in exactly one group: ``min_group_size`` 1)."""
    import numpy as np

    label_of = {int(member): group.label for group in groups for member in group.ids}
    return [label_of[int(i)] for i in np.asarray(ids)]


def evaluate(
    recording: Recording,
    annotation: Annotation,
    *,
    method: str,
    grouping: GroupingConfig,
    source: str,
) -> GroupScores:
    """Pooled scores of :func:`sinav.cycle.pedestrian_groups` over every frame (module doc)."""
    from sinav import edm
    from sinav.cycle import CycleConfig, pedestrian_groups

    total = edm.GroupScores()
    history = edm.MotionHistory.empty()
    for crowd in _crowds(recording, source):
        if crowd.count == 0:
            continue
        config = CycleConfig(min_group_size=1, max_groups=crowd.count)
        if method == "window":
            history = history.appended(
                crowd.stamp, crowd.ids, crowd.positions, crowd.velocities, keep=grouping.window
            )
            groups = pedestrian_groups(crowd, config, history=history, grouping=grouping)
        else:
            groups = pedestrian_groups(crowd, config)
        predicted = _cycle_labels(groups, crowd.ids)
        total = total + edm.score_grouping(truth_labels(crowd.ids, annotation), predicted)
    return total


def tune(
    recording: Recording, annotation: Annotation, *, source: str
) -> list[tuple[GroupingConfig, GroupScores]]:
    """Every :data:`TUNING_GRID` combination with its pooled scores, best first.

    Pair features are computed once per window length and per frame; each threshold set then
    groups them with :meth:`edm.PairMotion.groups`, the code :func:`edm.group_motion` runs.
    """
    from sinav import edm

    results: list[tuple[GroupingConfig, GroupScores]] = []
    for window in TUNING_GRID["window"]:
        frames = []
        history = edm.MotionHistory.empty()
        for crowd in _crowds(recording, source):
            if crowd.count == 0:
                continue
            history = history.appended(
                crowd.stamp, crowd.ids, crowd.positions, crowd.velocities, keep=window
            )
            features = edm.pair_motion(history, crowd.ids, window=window)
            frames.append((features, truth_labels(crowd.ids, annotation)))
        for distance, difference, speed in itertools.product(
            TUNING_GRID["max_distance"],
            TUNING_GRID["max_velocity_difference"],
            TUNING_GRID["min_speed"],
        ):
            config = edm.GroupingConfig(
                max_distance=distance,
                max_velocity_difference=difference,
                min_speed=speed,
                window=window,
            )
            total = edm.GroupScores()
            for features, truth in frames:
                total = total + edm.score_grouping(truth, features.groups(config))
            results.append((config, total))
    results.sort(key=lambda item: (-item[1].pair_f1, -item[1].mitre_f1))
    return results


# ---------------------------------------------------------------------- command
def _grouping(args: argparse.Namespace) -> GroupingConfig:
    from sinav import edm

    overrides = {
        field: getattr(args, field)
        for field in ("max_distance", "max_velocity_difference", "min_speed", "window")
        if getattr(args, field) is not None
    }
    if overrides and args.method != "window":
        raise ValueError(
            "--max-distance, --max-velocity-difference, --min-speed and --window "
            "need --method window"
        )
    return replace(edm.GroupingConfig(), **overrides)


def _scores(scores: GroupScores) -> dict[str, float | int]:
    return {
        key: round(value, 4) if isinstance(value, float) else value
        for key, value in scores.as_dict().items()
    }


def run(args: argparse.Namespace) -> int:
    """Load each sequence and its annotation, evaluate (or tune), print a table or JSON."""
    return emit(evaluate_report(args), as_json=args.json, table=_print_table)


def evaluate_report(args: argparse.Namespace) -> dict[str, object]:
    """Evaluate (or tune) every ``--data`` sequence: the report ``--json`` prints."""
    from sinav.prediction import load_recording

    if args.groups is not None and len(args.data) != 1:
        raise ValueError("--groups goes with a single --data")
    if args.tune and args.method != "window":
        raise ValueError("--tune searches the window grouping: leave --method at 'window'")
    grouping = _grouping(args)
    report: dict[str, object] = {
        "protocol": PROTOCOL,
        "method": args.method,
        "source": args.source,
    }
    if args.method == "window" and not args.tune:
        report["grouping"] = asdict(grouping)
    sequences = []
    for data in args.data:
        path, name = _resolve(data)
        recording = load_recording(path)
        groups_path = (
            Path(args.groups) if args.groups is not None else recording.source.parent / "groups.txt"
        )
        annotation = read_groups(groups_path, set(recording.pedestrian_ids.tolist()))
        entry: dict[str, object] = {
            "name": name,
            "data": str(recording.source),
            "dt": recording.step_dt,
            "annotation": annotation.as_dict(),
        }
        if args.tune:
            ranked = tune(recording, annotation, source=args.source)
            entry["grid"] = {key: list(values) for key, values in TUNING_GRID.items()}
            entry["best"] = [
                {"grouping": asdict(config), "scores": _scores(scores)}
                for config, scores in ranked[:10]
            ]
        else:
            scores = evaluate(
                recording, annotation, method=args.method, grouping=grouping, source=args.source
            )
            entry["scores"] = _scores(scores)
        sequences.append(entry)
    report["sequences"] = sequences
    return report


_HEADER = (
    f"{'pair P':>8}{'pair R':>8}{'pair F1':>9}{'MITRE P':>9}{'MITRE R':>9}{'MITRE F1':>10}"
    f"{'frames':>8}"
)


def _score_cells(scores: dict[str, float | int]) -> str:
    return (
        f"{scores['pair_precision']:8.3f}{scores['pair_recall']:8.3f}{scores['pair_f1']:9.3f}"
        f"{scores['mitre_precision']:9.3f}{scores['mitre_recall']:9.3f}"
        f"{scores['mitre_f1']:10.3f}{scores['frames']:8d}"
    )


def _print_table(report: dict[str, object]) -> None:
    print(f"method {report['method']}, source {report['source']}")
    if "grouping" in report:
        print(f"grouping {report['grouping']}")
    sequences = report["sequences"]
    assert isinstance(sequences, list)
    if all("scores" in entry for entry in sequences):
        print(f"{'sequence':12}{_HEADER}")
        for entry in sequences:
            print(f"{entry['name']:12}{_score_cells(entry['scores'])}")
        return
    for entry in sequences:
        print(f"{entry['name']}: the grid's best by pair F1")
        print("max_distance, max_velocity_difference, min_speed, window")
        print(f"{'':24}{_HEADER}")
        for best in entry["best"]:
            g = best["grouping"]
            cells = (
                f"{g['max_distance']:5.2f} {g['max_velocity_difference']:4.2f} "
                f"{g['min_speed']:4.2f} {g['window']:4.1f}s"
            )
            print(f"{cells:24}{_score_cells(best['scores'])}")
